"""The paper's closed-loop comparison of section 5: the DNN for S1 inside the hierarchy.

    cryo-gym dnn compare [--scenario paper-pulses] [--model PATH] [--out DIR]
                         [--figures DIR] [--episode-length S] [--seed S] [--jobs J]
                         [--backend process|ray] [--address ADDR] [--fresh] [--json]

Runs three episodes on one scenario (seed 0 by default): ``hier-fg`` at 2 s (S1 and S4 by
their NMPCs, the fast gradient), ``hier-dnn`` at 2 s and ``hier-dnn`` at 0.7 s (S1 by the
network, ``--model`` or the shipped NN-2-25), and writes to ``--out``:

- ``compare.json``: ``scenario``, ``seed``, ``model``, ``runs`` (one ``cryo-gym run --json``
  record per run, plus ``label``, ``period``, ``s1_time_per_update_s`` and, for hier-dnn,
  ``dnn``) and ``figures``;
- ``compare.md``: the J_c_cl table (the paper's table of section 5);
- ``series.json``: per run and update: ``t``, ``s1_time_s``, ``s1_solves`` (S1 answers),
  ``update_time_s`` and, for hier-dnn, ``inference_time_s`` (the network alone);

and to ``--figures`` (default: ``--out``):

- ``dnn-<scenario>-overlay.png``: LTB131, TTb108, TTb130 (with the desired set-points) and
  the inputs NCR22_a, CV155, DeltaP156 of the three runs on shared time axes (the paper's
  overlay figure);
- ``dnn-<scenario>-s1-time.png``: per hierarchy update, the time spent in S1's local solves
  (all J_c evaluations and fixed-point iterations of the update: the NMPC's fast-gradient
  solves, or the network's evaluations with their horizon predictions), and the whole
  update's time against the control periods (the paper's computation-time figure).

The S1 time per update is the hierarchy's own accounting (``UpdateStats.solve_time_s``,
reported by ``HierarchicalController.statistics()`` as ``local_time_per_update_s``). With
``--jobs 1`` (default) the runs are sequential, so the times are not disturbed by each
other; ``--jobs 2`` runs them side by side on two cores.

The episodes run on the sweep executor (``cryo_gym.evaluation.executor``: ``--jobs`` local
workers, or ``--backend ray [--address ADDR]``), and each one's record is kept in
``OUT/episodes`` as it finishes, keyed by the run, the scenario's content, the seed, the
episode length, the model file's content and the package version: run again, the command
reuses what is there (a killed comparison resumes; ``--fresh`` reruns everything). A
reused record keeps the times measured when it ran.
"""

from __future__ import annotations

import dataclasses
import hashlib
import re
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cryo_gym import jsonio

if TYPE_CHECKING:
    from matplotlib.figure import Figure

RUNS: tuple[tuple[str, float], ...] = (("hier-fg", 2.0), ("hier-dnn", 2.0), ("hier-dnn", 0.7))
OUTPUTS = (("LTB131", "%"), ("TTb108", "K"), ("TTb130", "K"))
# The runner's action columns (cryo_gym.evaluation.plots.episode_history): CV155, NCR22_a,
# DeltaP156.
INPUTS = (("NCR22_a", "W", 1), ("CV155", "%", 0), ("DeltaP156", "bar", 2))


def label(controller: str, period: float) -> str:
    what = "S1: NMPC, fast gradient" if controller == "hier-fg" else "S1: DNN"
    return f"{controller} {period:g} s ({what})"


def run_one(job: tuple[str, float, str, str | None, int, float | None, bool]) -> dict[str, Any]:
    """One episode; returns its ``cryo-gym run --json`` record plus ``label``, ``period``,
    the per-update series (``series``: t, S1 time, S1 solves, update time, network time)
    and the traces of the overlay figure (``traces``)."""
    controller, period, scenario, model, seed, episode_length, progress = job
    from cryo_gym.controllers import make_controller
    from cryo_gym.evaluation import run_episode

    kw: dict[str, Any] = {"model": model} if controller == "hier-dnn" and model else {}
    ctrl = make_controller(controller, period=period, **kw)
    env_kw = {"episode_length": episode_length} if episode_length else {}
    t0 = time.perf_counter()
    res = run_episode(ctrl, scenario, dt=period, seed=seed, progress=progress, **env_kw)
    rec = res.summary()
    rec["label"] = label(controller, period)
    rec["period"] = period
    rec["episode_wall_s"] = time.perf_counter() - t0
    ups = ctrl.updates
    s1 = np.array([u.solve_time_s["S1"] for u in ups])
    solves = np.array([u.solves["S1"] for u in ups], dtype=int)
    series: dict[str, list[float]] = {
        "t": (np.arange(len(ups)) * period).tolist(),
        "s1_time_s": s1.tolist(),
        "s1_solves": solves.tolist(),
        "update_time_s": res.compute_time[: len(ups)].tolist(),
    }
    agent = getattr(ctrl, "dnn_agent", None)
    if agent is not None and len(agent.inference_s) == int(solves.sum()):
        # the network's own evaluations, grouped by update (one per S1 answer)
        edges = np.concatenate([[0], np.cumsum(solves)])
        inf = np.array(agent.inference_s)
        series["inference_time_s"] = [float(inf[a:b].sum()) for a, b in zip(edges[:-1], edges[1:])]
    rec["series"] = series
    rec["s1_time_per_update_s"] = {
        "median": float(np.median(s1)),
        "max": float(np.max(s1)),
        "mean": float(np.mean(s1)),
    }
    if "dnn" in rec.get("hierarchy", {}):
        rec["dnn"] = rec["hierarchy"]["dnn"]
    rec["traces"] = {
        "t": res.t.tolist(),
        **{k: res.tags[k].tolist() for k, _ in OUTPUTS},
        **{f"r_{k}": res.setpoints[k].tolist() for k, _ in OUTPUTS},
        **{k: res.actions[:, i].tolist() for k, _, i in INPUTS},
    }
    return rec


def table(records: list[dict[str, Any]]) -> str:
    """The J_c_cl table (markdown), one row per run."""
    rows = [
        "| run | period | J_c_cl | J_S1 | J_S3 | J_S4 | max err LTB131 / TTb108 / TTb130 | "
        "M_out > 70 g/s | update median / max (ms) | S1 per update median / max (ms) | "
        "S1 answers per update (median) | out-of-range calls | terminated |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in records:
        e, ct, s1 = r["max_abs_error"], r["compute_time_s"], r["s1_time_per_update_s"]
        d = r.get("dnn")
        oor = f"{d['out_of_range']:,} of {d['calls']:,}" if d else "-"
        term = f"yes ({r['termination_reason']})" if r["terminated"] else "no"
        n_s1 = float(np.median(r["series"]["s1_solves"])) if r.get("series") else float("nan")
        rows.append(
            f"| {r['label']} | {r['period']:g} s | {r['J_c_cl']:,.0f} | {r['J_s']['S1']:,.0f} | "
            f"{r['J_s']['S3']:,.0f} | {r['J_s']['S4']:,.0f} | {e['LTB131']:.2f} % / "
            f"{e['TTb108']:.2f} K / {e['TTb130']:.2f} K | {r['violation_time_s']:g} s | "
            f"{ct['median'] * 1e3:.1f} / {ct['max'] * 1e3:.1f} | "
            f"{s1['median'] * 1e3:.2f} / {s1['max'] * 1e3:.2f} | {n_s1:g} | {oor} | {term} |"
        )
    return "\n".join(rows)


def overlay_figure(
    records: list[dict[str, Any]], path: str | Path | None = None, title: str = ""
) -> Figure:
    """Outputs (left, with the desired set-points) and inputs (right, held over each
    control step) of every run, one unit per axis. Returns the ``matplotlib.figure.Figure``
    (no pyplot state); with ``path`` it is also written there (PNG, 90 dpi)."""
    from cryo_gym.envs.render import HELD, input_steps, new_figure

    fig = new_figure((12, 8))
    axes = fig.subplots(3, 2, sharex=True)
    for r in records:
        tr = r["traces"]
        for ax, (k, unit) in zip(axes[:, 0], OUTPUTS):
            ax.plot(tr["t"], tr[k], lw=1, label=r["label"])
            ax.set_ylabel(f"{k} [{unit}]")
        for ax, (k, unit, _) in zip(axes[:, 1], INPUTS):
            ax.plot(*input_steps(tr["t"], tr[k]), lw=1, label=r["label"], **HELD)
            ax.set_ylabel(f"{k} [{unit}]")
    tr = records[0]["traces"]
    for ax, (k, _) in zip(axes[:, 0], OUTPUTS):
        ax.plot(tr["t"], tr[f"r_{k}"], "k--", lw=0.8, label="desired set-point r^d", **HELD)
    axes[0, 0].legend(fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.suptitle(title)
    if path is not None:
        fig.savefig(path, dpi=90)
    return fig


def timing_figure(
    records: list[dict[str, Any]], path: str | Path | None = None, title: str = ""
) -> Figure:
    """Per update: S1's local-solve time (top) and the whole update's time (bottom), both
    in ms. Returns the ``matplotlib.figure.Figure`` (no pyplot state); with ``path`` it is
    also written there (PNG, 90 dpi)."""
    from cryo_gym.envs.render import new_figure

    fig = new_figure((10, 7))
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    for r in records:
        s = r["series"]
        ax1.plot(s["t"], np.array(s["s1_time_s"]) * 1e3, ".", ms=2, label=r["label"])
        ax2.plot(s["t"], np.array(s["update_time_s"]) * 1e3, ".", ms=2, label=r["label"])
    for period in sorted({r["period"] for r in records}):
        ax2.axhline(period * 1e3, color="k", ls="--", lw=0.8)
        ax2.annotate(f"control period {period:g} s", (0, period * 1e3), fontsize=7,
                     xytext=(2, 2), textcoords="offset points")  # fmt: skip
    ax1.set_yscale("log")
    ax2.set_yscale("log")
    ax1.set_ylabel("S1's local solves per update [ms]")
    ax2.set_ylabel("whole update [ms]")
    ax2.set_xlabel("t [s]")
    ax1.legend(fontsize=7, markerscale=4)
    fig.suptitle(title)
    if path is not None:
        fig.savefig(path, dpi=90)
    return fig


def compare(
    scenario: str = "paper-pulses",
    model: str | None = None,
    out: str | Path = "results/dnn-compare",
    figures: str | Path | None = None,
    seed: int = 0,
    episode_length: float | None = None,
    jobs: int = 1,
    progress: bool = True,
    backend: str = "process",
    address: str | None = None,
    fresh: bool = False,
) -> dict[str, Any]:
    """Run the three episodes (those kept in ``out/episodes`` reused unless ``fresh``),
    write the table, JSON and figures; returns the JSON record."""
    from cryo_gym.controllers.dnn.controller import default_model_path
    from cryo_gym.evaluation.executor import Executor, content_key, run_stored
    from cryo_gym.scenarios import get_scenario

    out = Path(out)
    fig_dir = Path(figures) if figures is not None else out
    out.mkdir(parents=True, exist_ok=True)
    fig_dir.mkdir(parents=True, exist_ok=True)
    model_path = str(Path(model) if model else default_model_path())
    jobs_list = [(c, p, scenario, model_path, seed, episode_length, progress and jobs == 1)
                 for c, p in RUNS]  # fmt: skip
    scenario_content = dataclasses.asdict(get_scenario(scenario))
    model_hash = hashlib.sha256(Path(model_path).read_bytes()).hexdigest()
    keys = [content_key("dnn-compare", list(j[:2]), j[2], j[4], j[5], scenario_content,
                        model_hash) for j in jobs_list]  # fmt: skip
    executor = Executor(backend=backend, workers=jobs, address=address)
    t0 = time.perf_counter()

    def line(n: int, total: int, rec: dict[str, Any]) -> None:
        if progress:
            print(f"done: {rec['label']} in {rec['episode_wall_s']:.0f} s "
                  f"({time.perf_counter() - t0:.0f} s)", file=sys.stderr)  # fmt: skip

    records = run_stored(run_one, jobs_list, keys, executor, out / "episodes", fresh, line)
    if executor.throughput.skipped and progress:
        print(f"{executor.throughput.skipped} of {len(jobs_list)} episodes reused from "
              f"{out / 'episodes'} (--fresh reruns them)", file=sys.stderr)  # fmt: skip
    length = f", first {episode_length:g} s" if episode_length else ""
    title = f"{scenario}{length}, seed {seed}: hierarchy with S1 by NMPC or by DNN"
    stem = re.sub(r"[^A-Za-z0-9_.-]", "_", Path(scenario).stem)
    figs = {
        "overlay": str(fig_dir / f"dnn-{stem}-overlay.png"),
        "s1_time": str(fig_dir / f"dnn-{stem}-s1-time.png"),
    }
    overlay_figure(records, figs["overlay"], title)
    timing_figure(records, figs["s1_time"], title)
    md = table(records)
    rec = {
        "scenario": scenario,
        "seed": seed,
        "episode_length": episode_length,
        "model": model_path,
        "jobs": jobs,
        "backend": backend,
        "episodes_reused": executor.throughput.skipped,
        "wall_s": time.perf_counter() - t0,
        "runs": [{k: v for k, v in r.items() if k not in ("traces", "series")} for r in records],
        "figures": figs,
        "table": md,
    }
    jsonio.write(out / "compare.json", rec, indent=1)
    series = [{"label": r["label"], "period": r["period"], **r["series"]} for r in records]
    jsonio.write(out / "series.json", series)
    (out / "compare.md").write_text(md + "\n")
    rec["out"] = str(out)
    return rec


__all__ = ["RUNS", "compare", "overlay_figure", "run_one", "table", "timing_figure"]
