"""Benchmark of the hierarchical controller against PI and decentralised NMPC (one command).

    python -m cryo_gym.evaluation.hierarchy_benchmark [--quick] [--jobs 2] [--out results/hierarchy]
        [--controllers pi,nmpc-fg,...] [--scenarios paper-pulses,...] [--ablation]
        [--option KEY=VALUE ...]   (options of hier-fg / hier-ipopt)
        [--backend process|ray] [--address ADDR] [--fresh] [--import MODULE ...]
    cryo-gym hierarchy-benchmark ...   (the same command)

Runs every (controller, scenario) episode at dt = 2 s, seed 0, on ``--jobs`` workers of the
sweep executor (``cryo_gym.evaluation.executor``; ``--backend ray`` for a Ray cluster), each
episode's record kept in ``OUT/episodes/`` as it finishes and reused when run again (a
killed benchmark resumes; ``--fresh`` reruns every episode). It writes ``results.json``
(one ``cryo-gym run --json`` record per run, with ``hierarchy`` for the coordinators),
``results.md`` (the results table of docs/hierarchy.md) and the overlay figure ``--figure`` (default
docs/img/hierarchy-paper-pulses.png: the trajectories of every controller on paper-pulses,
the paper's comparison figure). ``--quick``: paper-pulses only.
``--ablation``: hier-fg on paper-pulses with each of the default's choices undone (CV155
bound, R4, sweep: together the plain setting) and the cuts of docs/hierarchy.md (budget,
fixed-point iterations, FG iterations), to measure what each costs in J_c_cl against the
default run of the main table (``ablation.json``, ``ablation.md``). These are single
episodes; the medians over seeds and load shifts come from ``cryo_gym.evaluation.robustness``.

Update times are measured while the other job of the pool runs on the other core.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from matplotlib.figure import Figure

CONTROLLERS = ("pi", "nmpc-fg", "nmpc-ipopt", "hier-fg", "hier-ipopt")
SCENARIOS = ("paper-pulses", "load-step-up", "load-step-down", "prbs")
ABLATION: list[tuple[str, dict[str, Any]]] = [  # the default run is in the main table
    ("plain setting (CV155 >= 45 %, R4 = 0, Jacobi)",
     {"cv155_min": 45.0, "R4": 0.0, "sweep": "jacobi"}),
    ("CV155 >= 45 %", {"cv155_min": 45.0}),
    ("R4 = 0 (the paper's R)", {"R4": 0.0}),
    ("Jacobi sweep", {"sweep": "jacobi"}),
    ("budget 0 (r = r^d, fixed point only)", {"budget": 0}),
    ("fixed point 1 iteration", {"fp_max": 1}),
    ("FG 20 iterations per solve", {"fg_iters": 20}),
]  # fmt: skip
TRACES = ("LTB131", "TTb108", "TTb130", "M_out")


def _run(job: tuple[str, str, dict[str, Any], str]) -> dict[str, Any]:
    """One episode; returns its JSON record plus the traces for the overlay figure."""
    name, scenario, options, label = tuple(job)
    from cryo_gym.controllers import make_controller
    from cryo_gym.evaluation import run_episode

    kw = options if name.startswith("hier") else {}
    ctrl = make_controller(name, period=2.0, **kw)
    t0 = time.perf_counter()
    res = run_episode(ctrl, scenario, dt=2.0, seed=0)
    rec = res.summary()
    rec["label"] = label
    rec["options"] = kw
    rec["episode_wall_s"] = time.perf_counter() - t0
    rec["traces"] = {
        "t": res.t.tolist(),
        **{k: res.tags[k].tolist() for k in TRACES},
        "actions": res.actions.tolist(),
        **{f"r_{k}": res.setpoints[k].tolist() for k in res.setpoints},
    }
    return rec


def level_response(
    dps: tuple[float, ...] = (2.0, 4.0), times: tuple[int, ...] = (20, 60, 120, 180, 300, 600)
) -> str:
    """LTB131 after a DeltaP156 step from the reference steady state (other inputs held):
    why a 60 s horizon cannot use DeltaP156 for the level (docs/hierarchy.md)."""
    from cryo_gym.parameters import PlantParams
    from cryo_gym.plant import shared_plant
    from cryo_gym.signals import INPUTS
    from cryo_gym.simulator import PlantSimulator
    from cryo_gym.steady_state import initial_steady_state

    plant = shared_plant(PlantParams())
    load = 407.39
    x0, u0, _ = initial_steady_state(plant, load, 60.5)
    sim = PlantSimulator(plant, 1.0)
    i_dp = plant.input_names.index("DeltaP156")
    head = "| DeltaP156 step | " + " | ".join(f"{t} s" for t in times) + " |"
    rows = [head, "|---" * (len(times) + 1) + "|"]
    for dp in dps:
        x, u = x0.copy(), u0.copy()
        u[i_dp] = dp * INPUTS["DeltaP156"].action_to_plant
        vals = {}
        for t in range(1, max(times) + 1):
            x = sim.step(x, u, load, 1.0)
            if t in times:
                vals[t] = sim.outputs(x, u, load).tags["LTB131"]
        start = u0[i_dp] / INPUTS["DeltaP156"].action_to_plant
        rows.append(f"| {start:.2f} -> {dp:g} bar | "
                    + " | ".join(f"{vals[t] - 60.5:+.3f} %" for t in times) + " |")  # fmt: skip
    return "\n".join(rows)


def table(records: list[dict[str, Any]]) -> str:
    """The markdown results table (J_s per subsystem, max errors, violation, update time)."""
    head = (
        "| scenario | controller | J_c_cl | J_S1 | J_S3 | J_S4 | max err LTB131 / TTb108 / "
        "TTb130 | M_out > 70 g/s | update median / max (ms) | critical path max (ms) | "
        "terminated |\n|---|---|---|---|---|---|---|---|---|---|---|"
    )
    rows = [head]
    for r in records:
        e, ct = r["max_abs_error"], r["compute_time_s"]
        h = r.get("hierarchy") or {}
        cp = f"{h['critical_path_s']['max'] * 1e3:.0f}" if h else "-"
        rows.append(
            f"| {r['scenario']} | {r['label']} | {r['J_c_cl']:,.0f} | {r['J_s']['S1']:,.0f} | "
            f"{r['J_s']['S3']:,.0f} | {r['J_s']['S4']:,.0f} | {e['LTB131']:.2f} % / "
            f"{e['TTb108']:.2f} K / {e['TTb130']:.2f} K | {r['violation_time_s']:g} s | "
            f"{ct['median'] * 1e3:.1f} / {ct['max'] * 1e3:.1f} | {cp} | "
            f"{'yes (' + str(r['termination_reason']) + ')' if r['terminated'] else 'no'} |"
        )
    return "\n".join(rows)


def overlay(
    records: list[dict[str, Any]], path: str | Path | None = None, scenario: str = "paper-pulses"
) -> Figure | None:
    """Trajectories of every controller on ``scenario``, one panel and one unit per output
    and input (inputs held over each control step, the desired set-points held between
    their breakpoints). Returns the ``matplotlib.figure.Figure`` (None when no record is
    on ``scenario``); with ``path`` it is also written there (PNG, 90 dpi)."""
    from cryo_gym.envs.render import HELD, input_steps, new_figure

    recs = [r for r in records if r["scenario"] == scenario]
    if not recs:
        return None
    panels = [("LTB131", "%"), ("TTb108", "K"), ("TTb130", "K"), ("M_out", "g/s")]
    inputs = [("CV155", "%"), ("NCR22_a", "W"), ("DeltaP156", "bar")]
    fig = new_figure((9, 14))
    axes = fig.subplots(len(panels) + len(inputs), 1, sharex=True)
    for r in recs:
        tr = r["traces"]
        t = np.array(tr["t"])
        for ax, (k, unit) in zip(axes, panels):
            y = np.array(tr[k]) * (1e3 if k == "M_out" else 1.0)
            ax.plot(t, y, lw=1, label=r["label"])
            ax.set_ylabel(f"{k} [{unit}]")
        a = np.array(tr["actions"])
        for i, (ax, (k, unit)) in enumerate(zip(axes[len(panels) :], inputs)):
            ax.plot(*input_steps(t, a[:, i]), lw=1, label=r["label"], **HELD)
            ax.set_ylabel(f"{k} [{unit}]")
    tr = recs[0]["traces"]
    for ax, k in zip(axes, ("LTB131", "TTb108", "TTb130")):
        ax.plot(tr["t"], tr[f"r_{k}"], "k--", lw=0.8, label="r^d", **HELD)
    axes[3].axhline(70.0, color="k", ls="--", lw=0.8)
    axes[0].legend(fontsize=7, ncol=3)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(f"{scenario}, dt = 2 s, seed 0")
    if path is not None:
        fig.savefig(path, dpi=90)
    return fig


def main(
    argv: list[str] | None = None, prog: str = "python -m cryo_gym.evaluation.hierarchy_benchmark"
) -> int:
    """The command line (module docstring); returns the exit status."""
    ap = argparse.ArgumentParser(prog=prog,
                                 description=__doc__.split("\n")[0])  # fmt: skip
    ap.add_argument("--quick", action="store_true", help="paper-pulses only")
    ap.add_argument("--ablation", action="store_true", help="hier-fg cuts on paper-pulses")
    ap.add_argument("--sensitivity", action="store_true",
                    help="print the level's response to DeltaP156 steps")  # fmt: skip
    ap.add_argument("--jobs", type=int, default=2, help="workers (default 2)")
    from cryo_gym.evaluation.cli.options import add_executor_options

    add_executor_options(ap)
    ap.add_argument("--out", default="results/hierarchy", help="output directory")
    ap.add_argument("--figure", default="docs/img/hierarchy-paper-pulses.png",
                    help="overlay figure (default: the one in docs/hierarchy.md)")  # fmt: skip
    ap.add_argument("--controllers", default=",".join(CONTROLLERS))
    ap.add_argument("--scenarios", default=",".join(SCENARIOS))
    ap.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                    help="option of hier-fg / hier-ipopt, repeatable")  # fmt: skip
    args = ap.parse_args(argv)
    if not 1 <= args.jobs <= 64:
        ap.error(f"--jobs must be in [1, 64], got {args.jobs}")
    from cryo_gym.evaluation.executor import check_backend_args
    from cryo_gym.plugins import import_modules

    try:
        check_backend_args(args.backend, args.address)
        import_modules(args.imports)
    except ValueError as err:
        ap.error(str(err))
    if args.sensitivity:
        print(level_response())
        return 0
    from cryo_gym.evaluation.cli.options import parse_option_value

    opts = {}
    for item in args.option:
        k, sep, v = item.partition("=")
        if not sep:
            ap.error(f"--option must be KEY=VALUE, got {item!r}")
        opts[k] = parse_option_value(v)
    if args.ablation:
        jobs = [("hier-fg", "paper-pulses", opts | o, f"hier-fg {lab}") for lab, o in ABLATION]
    else:
        scen = ["paper-pulses"] if args.quick else args.scenarios.split(",")
        ctrls = args.controllers.split(",")
        jobs = [(c, s, opts, c) for s in scen for c in ctrls]
    # longest first, so that the pool's two cores finish together
    weight = {"hier-fg": 4, "hier-ipopt": 3, "nmpc-fg": 1, "nmpc-ipopt": 1, "pi": 0}
    length = {"prbs": 4, "paper-pulses": 1.7, "load-step-up": 1, "load-step-down": 1}
    jobs.sort(key=lambda j: -weight.get(j[0], 1) * length.get(j[1], 1) - ("steps" in j[2]))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    from cryo_gym.evaluation.executor import Executor, content_key, run_stored
    from cryo_gym.scenarios import get_scenario

    try:
        keys = [content_key(list(j), dataclasses.asdict(get_scenario(j[1]))) for j in jobs]
    except ValueError as err:  # an unknown scenario, before any episode
        ap.error(str(err))
    executor = Executor(backend=args.backend, workers=args.jobs, address=args.address,
                        imports=args.imports)  # fmt: skip

    def line(n: int, total: int, rec: dict[str, Any]) -> None:
        print(f"[{n}/{total}] {rec['label']} {rec['scenario']}: J_c_cl {rec['J_c_cl']:,.1f}",
              file=sys.stderr, flush=True)  # fmt: skip

    records = run_stored(_run, jobs, keys, executor, out / "episodes", args.fresh, line)
    # by scenario, then in the order of the jobs (run_stored keeps it, and the sort is
    # stable); a record's "controller" is the controller's own name, which a registered
    # alias need not share
    records.sort(key=lambda r: r["scenario"])
    name = "ablation" if args.ablation else "results"
    (out / f"{name}.json").write_text(
        json.dumps([{k: v for k, v in r.items() if k != "traces"} for r in records], indent=1)
    )
    md = table(records)
    (out / f"{name}.md").write_text(md + "\n")
    if not args.ablation:
        Path(args.figure).parent.mkdir(parents=True, exist_ok=True)
        overlay(records, Path(args.figure))
    print(md)
    print(f"\n{len(records)} runs in {time.perf_counter() - t0:.0f} s with {args.jobs} jobs; "
          f"written to {out}/")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
