"""Robustness of a closed-loop J_c_cl: its spread under small shifts of the scenario's load.

    python -m evaluation.robustness [--scenario paper-pulses] [--runs hier-fg@2 ...]
                                     [--load-offsets -1,-0.5,0,0.5,1] [--model PATH]
                                     [--jobs J] [--out DIR] [--json]

The hierarchy's set-point optimiser (Py-BOBYQA with a fixed budget) and the truncated local
solves make J_c_cl on one deterministic scenario sensitive to rounding-level changes of the
model or the solvers: a single episode is one sample, not a figure. This benchmark runs every
controller of ``--runs`` (``name@period``, period in s) on copies of ``--scenario`` whose
whole load profile is shifted by each of ``--load-offsets`` [W] (a shift of 1 W is 0.25 %
of the baseline), and reports per controller the J_c_cl of every copy and their median,
minimum and maximum. ``--model`` is passed to ``hier-dnn`` runs.

Writes ``robustness.md`` and ``robustness.json`` to ``--out``: ``scenario``,
``load_offsets_W``, ``runs`` (one record per episode: ``label``, ``controller``,
``period``, ``offset_W``, ``J_c_cl``, ``terminated``, ``termination_reason``,
``update_max_s``) and ``summary`` (per label: ``median``, ``min``, ``max``,
``n_terminated``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

DEFAULT_RUNS = ("hier-fg@2", "hier-dnn@2", "hier-dnn@0.7")
DEFAULT_OFFSETS = (-1.0, -0.5, 0.0, 0.5, 1.0)


def parse_run(spec: str) -> tuple[str, float]:
    """``"name@period"`` -> (name, period [s]); ValueError naming the spec otherwise."""
    name, sep, period = spec.partition("@")
    try:
        value = float(period) if sep else float("nan")
    except ValueError:
        value = float("nan")
    if not name or not np.isfinite(value) or value <= 0:
        raise ValueError(f"--runs: expected name@period with a period > 0 s, got {spec!r}")
    return name, value


def shifted(scenario: Any, offset: float) -> Any:
    """A copy of ``scenario`` (a Scenario) with its load profile shifted by offset [W]."""
    load = scenario.load
    if isinstance(load, (int, float)):
        new = float(load) + offset
    else:
        new = [(float(t), float(w) + offset) for t, w in load]
    return dataclasses.replace(scenario, name=f"{scenario.name}{offset:+g}W", load=new)


def _run(job: tuple[str, float, str, float, str | None]) -> dict[str, Any]:
    name, period, scenario_name, offset, model = job
    from controllers import make_controller
    from cryo_gym.scenarios import get_scenario
    from evaluation import run_episode

    kw: dict[str, Any] = {"model": model} if name == "hier-dnn" and model else {}
    ctrl = make_controller(name, period=period, **kw)
    res = run_episode(ctrl, shifted(get_scenario(scenario_name), offset), dt=period, seed=0)
    rec = res.summary()
    return {
        "label": f"{name} {period:g} s",
        "controller": name,
        "period": period,
        "offset_W": offset,
        "J_c_cl": float(rec["J_c_cl"]),
        "terminated": bool(rec["terminated"]),
        "termination_reason": rec["termination_reason"],
        "update_max_s": float(rec["compute_time_s"]["max"]),
    }


def robustness(
    scenario: str = "paper-pulses",
    runs: tuple[str, ...] = DEFAULT_RUNS,
    offsets: tuple[float, ...] = DEFAULT_OFFSETS,
    model: str | None = None,
    jobs: int = 1,
) -> dict[str, Any]:
    """Run every (controller, offset) episode; returns the JSON record of the module."""
    from cryo_gym.scenarios import get_scenario

    get_scenario(scenario)  # a bad name fails here, before any episode
    if not offsets:
        raise ValueError("--load-offsets: at least one offset is needed")
    if jobs < 1:
        raise ValueError(f"--jobs must be >= 1, got {jobs}")
    specs = [parse_run(s) for s in runs]
    todo = [(n, p, scenario, float(o), model) for n, p in specs for o in offsets]
    records: list[dict[str, Any]] = []
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        for i, rec in enumerate(pool.map(_run, todo), 1):
            records.append(rec)
            print(f"[{i}/{len(todo)}] {rec['label']} {rec['offset_W']:+g} W: "
                  f"J_c_cl {rec['J_c_cl']:,.0f}", file=sys.stderr, flush=True)  # fmt: skip
    summary: dict[str, dict[str, float]] = {}
    for n, p in specs:
        lab = f"{n} {p:g} s"
        js = np.array([r["J_c_cl"] for r in records if r["label"] == lab])
        summary[lab] = {
            "median": float(np.median(js)),
            "min": float(js.min()),
            "max": float(js.max()),
            "n_terminated": int(sum(r["terminated"] for r in records if r["label"] == lab)),
        }
    return {"scenario": scenario, "load_offsets_W": [float(o) for o in offsets],
            "runs": records, "summary": summary}  # fmt: skip


def table(result: dict[str, Any]) -> str:
    """Markdown: one row per controller, one column per load offset, then the spread."""
    offs = result["load_offsets_W"]
    head = " | ".join(f"{o:+g} W" for o in offs)
    rows = [f"| run | {head} | median | min - max | terminated |",
            "|---|" + "---|" * (len(offs) + 3)]  # fmt: skip
    for lab, s in result["summary"].items():
        cells = []
        for o in offs:
            r = next(r for r in result["runs"] if r["label"] == lab and r["offset_W"] == o)
            cells.append(f"{r['J_c_cl']:,.0f}" + ("†" if r["terminated"] else ""))
        rows.append(f"| {lab} | {' | '.join(cells)} | {s['median']:,.0f} | "
                    f"{s['min']:,.0f} - {s['max']:,.0f} | {s['n_terminated']} |")  # fmt: skip
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m evaluation.robustness", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("--scenario", default="paper-pulses")
    ap.add_argument("--runs", nargs="+", default=list(DEFAULT_RUNS), help="name@period [s]")
    ap.add_argument("--load-offsets", default=",".join(f"{o:g}" for o in DEFAULT_OFFSETS),
                    help="comma-separated load shifts [W]")  # fmt: skip
    ap.add_argument("--model", default=None, help="model file for hier-dnn runs")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--out", default="results/robustness")
    ap.add_argument("--json", action="store_true", help="print the JSON record")
    a = ap.parse_args(argv)
    try:
        offsets = tuple(float(x) for x in a.load_offsets.split(",") if x.strip())
    except ValueError:
        ap.error(f"--load-offsets: comma-separated numbers expected, got {a.load_offsets!r}")
    try:
        result = robustness(a.scenario, tuple(a.runs), offsets, a.model, a.jobs)
    except ValueError as err:
        ap.error(str(err))
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "robustness.json").write_text(json.dumps(result, indent=1))
    (out / "robustness.md").write_text(table(result) + "\n")
    print(json.dumps(result) if a.json else table(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
