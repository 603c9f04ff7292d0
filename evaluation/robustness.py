"""Robustness of a closed-loop J_c_cl: its spread under small shifts of the scenario's load.

    python -m evaluation.robustness [--scenario paper-pulses] [--runs hier-fg@2 ...]
                                     [--load-offsets -1,-0.5,0,0.5,1] [--model PATH]
                                     [--observation-noise X] [--jobs J] [--out DIR] [--json]

The hierarchy's set-point optimiser (Py-BOBYQA with a fixed budget) and the truncated local
solves make J_c_cl on one deterministic scenario sensitive to rounding-level changes of the
model or the solvers: a single episode is one sample, not a figure. This benchmark runs every
controller of ``--runs`` (``name@period``, period in s) on copies of ``--scenario`` whose
whole load profile is shifted by each of ``--load-offsets`` [W] (a shift of 1 W is 0.25 %
of the baseline), and reports per controller the J_c_cl of every copy and their median,
minimum and maximum. ``--model`` is passed to ``hier-dnn`` runs. A run may carry controller
options after its name, in the same argument: ``"hier-fg+ekf@2 mismatch=0.03"`` (the
label then holds them). ``--observation-noise`` turns the env's sensor noise on (a multiple
of ``SENSOR_NOISE_STD``) for every episode.

Writes ``robustness.md`` and ``robustness.json`` to ``--out``: ``scenario``,
``load_offsets_W``, ``observation_noise``, ``runs`` (one record per episode: ``label``,
``controller``, ``period``, ``options``, ``offset_W``, ``J_c_cl``, ``terminated``,
``termination_reason``, ``update_max_s``, ``oracles``, ``failed_updates``,
``observer_update_s``: the estimator's {median, max, mean} update time or None) and
``summary`` (per label:
``median``, ``min``, ``max``, ``n_terminated``, ``oracles``).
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

from cryo_gym.signals import OBSERVATION_NOISE_RANGE

DEFAULT_RUNS = ("hier-fg@2", "hier-dnn@2", "hier-dnn@0.7")
DEFAULT_OFFSETS = (-1.0, -0.5, 0.0, 0.5, 1.0)


def parse_run(spec: str) -> tuple[str, float]:
    """``"name@period"`` -> (name, period [s]); ValueError naming the spec otherwise."""
    name, sep, period = spec.split()[0].partition("@") if spec.split() else ("", "", "")
    try:
        value = float(period) if sep else float("nan")
    except ValueError:
        value = float("nan")
    if not name or not np.isfinite(value) or value <= 0:
        raise ValueError(f"--runs: expected name@period with a period > 0 s, got {spec!r}")
    return name, value


def run_options(spec: str) -> dict[str, Any]:
    """The controller options after the name of a run, ``"name@period KEY=VALUE ..."``
    (values parsed as ``--option``'s: int, else float, else string)."""
    options: dict[str, Any] = {}
    for item in spec.split()[1:]:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--runs: options must be KEY=VALUE, got {item!r} in {spec!r}")
        value: Any = text
        for cast in (int, float):
            try:
                value = cast(text)
                break
            except ValueError:
                pass
        options[key] = value
    return options


def label(spec: str) -> str:
    """The label of a run: "name period s" and its options, e.g. "hier-fg 2 s"."""
    name, period = parse_run(spec)
    opts = " ".join(spec.split()[1:])
    return f"{name} {period:g} s" + (f" {opts}" if opts else "")


def shifted(scenario: Any, offset: float) -> Any:
    """A copy of ``scenario`` (a Scenario) with its load profile shifted by offset [W]."""
    load = scenario.load
    if isinstance(load, (int, float)):
        new = float(load) + offset
    else:
        new = [(float(t), float(w) + offset) for t, w in load]
    return dataclasses.replace(scenario, name=f"{scenario.name}{offset:+g}W", load=new)


def _run(job: tuple[str, str, float, str | None, float]) -> dict[str, Any]:
    spec, scenario_name, offset, model, noise = job
    from controllers import make_controller
    from cryo_gym.scenarios import get_scenario
    from evaluation import run_episode

    name, period = parse_run(spec)
    kw: dict[str, Any] = {"model": model} if name.startswith("hier-dnn") and model else {}
    kw |= run_options(spec)
    ctrl = make_controller(name, period=period, **kw)
    env_kw = {"observation_noise": noise} if noise else {}
    res = run_episode(
        ctrl, shifted(get_scenario(scenario_name), offset), dt=period, seed=0, **env_kw
    )
    rec = res.summary()
    return {
        "label": label(spec),
        "controller": name,
        "period": period,
        "options": run_options(spec),
        "offset_W": offset,
        "J_c_cl": float(rec["J_c_cl"]),
        "terminated": bool(rec["terminated"]),
        "termination_reason": rec["termination_reason"],
        "update_max_s": float(rec["compute_time_s"]["max"]),
        "oracles": dict(rec.get("oracles", {})),
        "failed_updates": int(rec.get("failed_updates", 0)),
        "observer_update_s": rec.get("observer", {}).get("update_time_s"),
    }


def robustness(
    scenario: str = "paper-pulses",
    runs: tuple[str, ...] = DEFAULT_RUNS,
    offsets: tuple[float, ...] = DEFAULT_OFFSETS,
    model: str | None = None,
    jobs: int = 1,
    observation_noise: float = 0.0,
) -> dict[str, Any]:
    """Run every (controller, offset) episode; returns the JSON record of the module."""
    from cryo_gym.scenarios import get_scenario

    get_scenario(scenario)  # a bad name fails here, before any episode
    if not offsets:
        raise ValueError("--load-offsets: at least one offset is needed")
    if jobs < 1:
        raise ValueError(f"--jobs must be >= 1, got {jobs}")
    for s in runs:
        parse_run(s), run_options(s)  # a bad spec fails here, before any episode
    labels = [label(s) for s in runs]
    repeated = sorted({lab for lab in labels if labels.count(lab) > 1})
    if repeated:
        raise ValueError(f"--runs: {', '.join(repeated)} given more than once")
    lo, hi = OBSERVATION_NOISE_RANGE
    if not lo <= observation_noise <= hi:
        raise ValueError(f"--observation-noise must be in [{lo:g}, {hi:g}] x SENSOR_NOISE_STD, "
                         f"got {observation_noise:g}")  # fmt: skip
    noise = float(observation_noise)
    todo = [(s, scenario, float(o), model, noise) for s in runs for o in offsets]
    records: list[dict[str, Any]] = []
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        for i, rec in enumerate(pool.map(_run, todo), 1):
            records.append(rec)
            print(f"[{i}/{len(todo)}] {rec['label']} {rec['offset_W']:+g} W: "
                  f"J_c_cl {rec['J_c_cl']:,.0f}", file=sys.stderr, flush=True)  # fmt: skip
    summary: dict[str, dict[str, float]] = {}
    for lab in labels:
        mine = [r for r in records if r["label"] == lab]
        js = np.array([r["J_c_cl"] for r in mine])
        summary[lab] = {
            "median": float(np.median(js)),
            "min": float(js.min()),
            "max": float(js.max()),
            "n_terminated": int(sum(r["terminated"] for r in mine)),
            "oracles": mine[0]["oracles"],
        }
    return {"scenario": scenario, "load_offsets_W": [float(o) for o in offsets],
            "observation_noise": noise, "runs": records, "summary": summary}  # fmt: skip


def table(result: dict[str, Any]) -> str:
    """Markdown: one row per controller, one column per load offset, then the spread."""
    offs = result["load_offsets_W"]
    head = " | ".join(f"{o:+g} W" for o in offs)
    rows = [f"| run | {head} | median | min - max | terminated | oracles |",
            "|---|" + "---|" * (len(offs) + 4)]  # fmt: skip
    for lab, s in result["summary"].items():
        cells = []
        for o in offs:
            r = next(r for r in result["runs"] if r["label"] == lab and r["offset_W"] == o)
            cells.append(f"{r['J_c_cl']:,.0f}" + ("†" if r["terminated"] else ""))
        oracles = ", ".join(f"{k}: {v}" for k, v in sorted(s["oracles"].items())) or "none"
        spread = f"{s['min']:,.0f} - {s['max']:,.0f}"
        rows.append(f"| {lab} | {' | '.join(cells)} | {s['median']:,.0f} | {spread} | "
                    f"{s['n_terminated']} | {oracles} |")  # fmt: skip
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m evaluation.robustness", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("--scenario", default="paper-pulses")
    ap.add_argument("--runs", nargs="+", default=list(DEFAULT_RUNS),
                    help='name@period [s], optionally with controller options in the same '
                    'argument: "hier-fg+ekf@2 mismatch=0.03"')  # fmt: skip
    ap.add_argument("--load-offsets", default=",".join(f"{o:g}" for o in DEFAULT_OFFSETS),
                    help="comma-separated load shifts [W]")  # fmt: skip
    ap.add_argument("--model", default=None, help="model file for hier-dnn runs")
    ap.add_argument(
        "--observation-noise",
        type=float,
        default=0.0,
        help="sensor noise, a multiple of SENSOR_NOISE_STD [0, 10] (default 0)",
    )
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--out", default="results/robustness")
    ap.add_argument("--json", action="store_true", help="print the JSON record")
    a = ap.parse_args(argv)
    try:
        offsets = tuple(float(x) for x in a.load_offsets.split(",") if x.strip())
    except ValueError:
        ap.error(f"--load-offsets: comma-separated numbers expected, got {a.load_offsets!r}")
    try:
        result = robustness(a.scenario, tuple(a.runs), offsets, a.model, a.jobs,
                            a.observation_noise)  # fmt: skip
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
