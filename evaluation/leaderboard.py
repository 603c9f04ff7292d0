"""``cryo-gym leaderboard``: every controller on every scenario and seed, one table.

Each (controller, scenario, seed) episode runs through ``cryo_gym.evaluation.run_episode`` (the same
runner and J_c_cl as ``cryo-gym run``) on the sweep executor (``cryo_gym.evaluation.executor``:
local warm workers or a Ray cluster); the episodes of a pair are then aggregated into one
row (keys in ``ROW_KEYS``, documented in docs/leaderboard.md) and written as
``leaderboard.md`` (a markdown table), ``leaderboard.json`` and ``leaderboard.png`` (J_c_cl
per controller and scenario) in the output folder. Each episode's result is kept in
``OUT/episodes/`` as it finishes, so a killed leaderboard resumes where it stopped
(``fresh=True`` ignores them).

Fairness: the scenario instance is drawn from the episode seed by ``env.reset(seed=...)``,
so every controller sees the same load and set-point profiles for a seed; each row lists
the oracles its controller declares (``controller.oracles``, e.g. ``{"state": "true",
"load": "true"}`` for full-state feedback with the true load; ``{}`` when it declares none).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Sequence
from pathlib import Path
from statistics import median
from typing import TYPE_CHECKING, Any

import numpy as np

from cryo_gym import jsonio
from cryo_gym.evaluation.executor import EpisodeJob, Executor, run_episodes, run_job
from cryo_gym.evaluation.runner import FAILED_UPDATE_SHARE
from cryo_gym.fileio import quote
from cryo_gym.signals import CONTROL_PERIOD_RANGE

if TYPE_CHECKING:
    from matplotlib.figure import Figure

DEFAULT_SCENARIOS = ("paper-pulses", "load-step-up", "load-step-down", "prbs")
DEFAULT_SEEDS = (0, 1, 2)
QUICK_SCENARIOS = ("paper-pulses", "load-step-up")
QUICK_SEEDS = (0,)
ROW_KEYS = (
    "controller",
    "scenario",
    "seeds",
    "dt",
    "J_c_cl_mean",
    "J_c_cl_std",
    "J_c_cl_per_seed",
    "J_s",
    "max_abs_error",
    "M_out_max",
    "violation_time_s",
    "terminated",
    "terminated_seeds",
    "termination_reasons",
    "simulated_s_min",
    "compute_time_s_median",
    "compute_time_s_max",
    "real_time_margin",
    "oracles",
    "controller_failed",
    "controller_failed_seeds",
    "wall_time_s",
    "errors",
)


def default_controllers() -> list[str]:
    """Every registered controller (pi, pi-classic, nmpc-fg, nmpc-ipopt, and whatever else
    is registered, e.g. hierarchical and DNN controllers), in registration order."""
    from cryo_gym.controllers.registry import CONTROLLERS

    return list(CONTROLLERS)


def _options(controller: str, trust_pickle: bool) -> dict[str, Any]:
    """The options of ``controller`` beyond its period: ``trust_pickle`` goes to rl:DIR
    rows only."""
    return {"trust_pickle": True} if trust_pickle and controller.startswith("rl:") else {}


def run_one(
    controller: str,
    scenario: str,
    seed: int,
    dt: float,
    episode_length: float | None,
    trust_pickle: bool = False,
) -> dict[str, Any]:
    """One episode; the runner's summary plus ``oracles``, or ``{"error": ...}``
    (``trust_pickle``: see ``run_leaderboard``)."""
    return run_job(
        EpisodeJob(
            controller, scenario, seed, dt, episode_length, _options(controller, trust_pickle)
        )
    )


def _std(values: Sequence[float]) -> float:
    return float(np.std(values, ddof=1)) if len(values) > 1 else 0.0


def aggregate(
    controller: str, scenario: str, dt: float, episodes: Sequence[dict[str, Any]]
) -> dict[str, Any]:
    """One leaderboard row from the episodes (one per seed) of a pair."""
    ok = [e for e in episodes if "error" not in e]
    ok.sort(key=lambda e: e["seed"])
    errors = {str(e["seed"]): e["error"] for e in episodes if "error" in e}
    row: dict[str, Any] = {
        "controller": controller,
        "scenario": ok[0]["scenario"] if ok else scenario,
        "seeds": sorted(e["seed"] for e in episodes),
        "dt": dt,
        "errors": errors,
        "wall_time_s": float(sum(e["wall_time_s"] for e in episodes)),
    }
    if not ok:
        row |= {
            k: None
            for k in (
                "J_c_cl_mean",
                "J_c_cl_std",
                "M_out_max",
                "violation_time_s",
                "simulated_s_min",
                "compute_time_s_median",
                "compute_time_s_max",
                "real_time_margin",
            )
        }
        row |= {
            "J_c_cl_per_seed": [],
            "J_s": {},
            "max_abs_error": {},
            "terminated": False,
            "terminated_seeds": [],
            "termination_reasons": {},
            "oracles": {},
            "controller_failed": False,
            "controller_failed_seeds": [],
        }
        return row
    J = [e["J_c_cl"] for e in ok]
    ct_max = max(e["compute_time_s"]["max"] for e in ok)
    term = [e for e in ok if e["terminated"]]
    row |= {
        "J_c_cl_mean": float(np.mean(J)),
        "J_c_cl_std": _std(J),
        "J_c_cl_per_seed": J,
        "J_s": {k: float(np.mean([e["J_s"][k] for e in ok])) for k in ok[0]["J_s"]},
        "max_abs_error": {
            k: float(max(e["max_abs_error"][k] for e in ok)) for k in ok[0]["max_abs_error"]
        },
        "M_out_max": float(max(e["M_out_max"] for e in ok)),
        "violation_time_s": float(np.mean([e["violation_time_s"] for e in ok])),
        "terminated": bool(term),
        "terminated_seeds": [e["seed"] for e in term],
        "termination_reasons": {str(e["seed"]): e["termination_reason"] for e in term},
        "simulated_s_min": float(min(e["simulated_s"] for e in ok)),
        "compute_time_s_median": float(median(e["compute_time_s"]["median"] for e in ok)),
        "compute_time_s_max": float(ct_max),
        "real_time_margin": float(dt / ct_max) if ct_max > 0 else None,  # JSON: no inf
        "oracles": ok[0]["oracles"],
        "controller_failed": any(e.get("controller_failed") for e in ok),
        "controller_failed_seeds": [e["seed"] for e in ok if e.get("controller_failed")],
    }
    return row


def run_leaderboard(
    controllers: Sequence[str] | None = None,
    scenarios: Sequence[str] | None = None,
    seeds: Sequence[int] | None = None,
    workers: int | None = None,
    out: str | Path | None = "out/leaderboard",
    dt: float = 2.0,
    episode_length: float | None = None,
    progress: bool = False,
    backend: str = "process",
    address: str | None = None,
    fresh: bool = False,
    imports: Sequence[str] = (),
    trust_pickle: bool = False,
) -> dict[str, Any]:
    """Run every (controller, scenario, seed); write the table, JSON and figure to ``out``
    (None: write nothing, keep no episodes). ``backend``/``workers``/``address``: the
    executor (``cryo_gym.evaluation.executor``); ``imports``: modules every worker imports first;
    ``fresh``: rerun episodes kept in ``OUT/episodes`` by an earlier run.
    ``trust_pickle``: let rl:DIR rows read SB3's pickles of folders without
    ``policy.npz`` (``cryo_gym.controllers.rl.policy``; a pickle runs any code planted in it). The
    rl:DIR folders are checked (and read) before anything runs. Returns ``{"rows": [...],
    "controllers", "scenarios", "seeds", "dt", "episode_length", "workers", "backend",
    "throughput", "wall_time_s", "files"}``."""
    from cryo_gym.controllers import make_controller
    from cryo_gym.controllers.registry import resolve_factory
    from cryo_gym.plugins import import_modules
    from cryo_gym.scenarios import get_scenario

    executor = Executor(backend, workers, address, imports)  # ValueError for bad arguments
    import_modules(list(imports))

    for what, given in (("controllers", controllers), ("scenarios", scenarios)):
        if given is not None and not list(given):
            raise ValueError(f"{what}: an empty list (None runs the defaults)")
    controllers = list(controllers) if controllers is not None else default_controllers()
    scenarios = list(scenarios) if scenarios is not None else list(DEFAULT_SCENARIOS)
    seeds = list(seeds if seeds is not None else DEFAULT_SEEDS)
    if not seeds or any(
        isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 0 for s in seeds
    ):
        raise ValueError(f"seeds must be one or more integers >= 0, got {quote(seeds)}")
    seeds = [int(s) for s in seeds]
    for what, items in (("controllers", controllers), ("scenarios", scenarios)):
        bad = [x for x in items if not isinstance(x, (str, Path)) or not str(x)]
        if bad or (what == "controllers" and any(isinstance(x, Path) for x in items)):
            raise ValueError(f"{what} must be names (strings), got {quote(bad or items)}")

    def same(x: Any) -> str:  # a scenario file by the file it is (short.yaml, ./short.yaml)
        return str(Path(x).resolve()) if Path(x).is_file() else str(x)

    for what, items in (("controllers", controllers), ("scenarios", scenarios), ("seeds", seeds)):
        keys = [same(x) if what == "scenarios" else str(x) for x in items]
        repeated = sorted({str(x) for x, k in zip(items, keys) if keys.count(k) > 1})
        if repeated:
            raise ValueError(f"{what}: {', '.join(repeated)} given more than once")
    workers = executor.workers
    if not (
        isinstance(dt, (int, float)) and CONTROL_PERIOD_RANGE[0] <= dt <= CONTROL_PERIOD_RANGE[1]
    ):
        lo, hi = CONTROL_PERIOD_RANGE
        raise ValueError(f"dt must be in [{lo:g}, {hi:g}] s, got {quote(dt)}")
    if episode_length is not None and not (
        math.isfinite(episode_length) and dt <= episode_length <= 1e6
    ):
        raise ValueError(f"episode_length must be in [dt = {dt:g}, 1e6] s, got {episode_length}")
    if out is not None:
        check_writable_folder(Path(out), "out")
    durations = {s: get_scenario(s).duration for s in scenarios}  # ScenarioError if unknown
    for name in controllers:  # fail before running anything on a name that cannot run
        if name.startswith("rl:"):
            # checks the folder, its files and dt; reads no pickle unless trusted
            make_controller(name, period=dt, **_options(name, trust_pickle))
        elif resolve_factory(name) is None:
            make_controller(name, period=dt)  # raises the "unknown controller" error

    jobs = [
        EpisodeJob(c, s, seed, dt, episode_length, _options(c, trust_pickle))
        for c in controllers
        for s in scenarios
        for seed in seeds
    ]
    jobs.sort(key=lambda j: -durations[j.scenario])  # long episodes first: better packing
    t0 = time.perf_counter()
    store = None if out is None else Path(out) / "episodes"
    results = run_episodes(jobs, executor, store, fresh, progress, desc="leaderboard")
    rows = []
    for c in controllers:
        for s in scenarios:
            eps = [r for r in results if r["controller_key"] == c and r["scenario_key"] == s]
            rows.append(aggregate(c, s, dt, eps))
    record: dict[str, Any] = {
        "rows": rows,
        "controllers": controllers,
        "scenarios": [r["scenario"] for r in rows[: len(scenarios)]],
        "seeds": seeds,
        "dt": dt,
        "episode_length": episode_length,
        "workers": workers,
        "backend": backend,
        "throughput": executor.throughput.as_dict(),
        "wall_time_s": time.perf_counter() - t0,
    }
    if out is not None:
        record["files"] = write_outputs(record, Path(out))
    return record


def _fmt(x: float | None, digits: int = 4) -> str:
    if x is None or not math.isfinite(x):
        return "-"
    return f"{x:,.0f}" if abs(x) >= 10**digits else f"{x:.{digits}g}"


def _spread(row: dict[str, Any]) -> float:
    """The std over seeds, shown as 0 below 1e-9 of the mean (rounding between processes
    on a deterministic scenario)."""
    std, mean = row["J_c_cl_std"], row["J_c_cl_mean"]
    return 0.0 if std < 1e-9 * abs(mean) else std


def oracles_label(o: dict[str, Any]) -> str:
    """The oracles column of the table: "key: value, ..." or "none declared"."""
    return ", ".join(f"{k}: {v}" for k, v in sorted(o.items())) if o else "none declared"


def markdown_table(record: dict[str, Any]) -> str:
    """The leaderboard as a markdown table (one row per controller and scenario)."""
    lines = [
        "| controller | scenario | J_c_cl mean ± std | J_S1 | J_S2 | J_S3 | J_S4 | "
        "max error LTB131 / TTb108 / TTb130 | M_out > 70 g/s | terminated | "
        "update median / max | real-time margin | oracles |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in record["rows"]:
        if not r["J_c_cl_per_seed"]:
            lines.append(
                f"| `{r['controller']}` | {r['scenario']} | failed: "
                f"{next(iter(r['errors'].values()))[:80]} |" + " |" * 10
            )
            continue
        flag = (" †" if r["terminated"] else "") + (" ‡" if r.get("controller_failed") else "")
        e = r["max_abs_error"]
        term = (
            f"{len(r['terminated_seeds'])}/{len(r['seeds'])} "
            f"({', '.join(sorted(set(r['termination_reasons'].values())))})"
            if r["terminated"]
            else "no"
        )
        if r["errors"]:
            term += f"; {len(r['errors'])} failed"
        lines.append(
            f"| `{r['controller']}` | {r['scenario']} | "
            f"{_fmt(r['J_c_cl_mean'])} ± {_fmt(_spread(r))}{flag} | "
            + " | ".join(_fmt(r["J_s"].get(k)) for k in ("S1", "S2", "S3", "S4"))
            + f" | {e['LTB131']:.2f} % / {e['TTb108']:.2f} K / {e['TTb130']:.2f} K | "
            f"{r['violation_time_s']:.0f} s | {term} | "
            f"{r['compute_time_s_median'] * 1e3:.2f} / {r['compute_time_s_max'] * 1e3:.2f} ms | "
            f"{_fmt(r['real_time_margin'], 3)}x | {oracles_label(r['oracles'])} |"
        )
    lines.append("")
    lines.append(
        f"Seeds {', '.join(map(str, record['seeds']))}; dt = {record['dt']:g} s; J_c_cl mean "
        "± standard deviation over seeds; J_S1..J_S4, M_out violation time: means over seeds; "
        "max errors: the largest over seeds. † the plant left its domain in some seed: that "
        "seed's J_c_cl is over the time it survived. ‡ the controller failed more than "
        f"{FAILED_UPDATE_SHARE:.0%} of its updates in some seed (that seed scores its "
        "fallback, not the controller). Real-time margin: dt / the slowest control update."
    )
    return "\n".join(lines)


def plot_leaderboard(record: dict[str, Any], path: str | Path | None = None) -> Figure:
    """Grouped bars of J_c_cl (log scale, std as error bars) per scenario and controller;
    hatched where the plant left its domain. Returns the ``matplotlib.figure.Figure`` (no
    pyplot state); with ``path`` it is also written there (PNG, 90 dpi)."""
    from matplotlib.figure import Figure

    controllers, scenarios = record["controllers"], record["scenarios"]
    width = 0.8 / max(len(controllers), 1)
    fig = Figure(
        figsize=(max(6, 1.6 * len(scenarios) * max(1, len(controllers) / 3)), 4.5),
        layout="constrained",
    )
    ax = fig.subplots()
    values = [r["J_c_cl_mean"] for r in record["rows"] if r["J_c_cl_mean"] is not None]
    positive = any(math.isfinite(v) and v > 0 for v in values)
    for i, c in enumerate(controllers):
        rows = [r for r in record["rows"] if r["controller"] == c]
        x = np.arange(len(rows)) + (i - (len(controllers) - 1) / 2) * width
        failed = [r["J_c_cl_mean"] is None for r in rows]  # every seed failed: no bar
        y = [np.nan if f else r["J_c_cl_mean"] for r, f in zip(rows, failed)]
        err = [0.0 if f else r["J_c_cl_std"] for r, f in zip(rows, failed)]
        bars = ax.bar(x, y, width, yerr=err, label=c, color=f"C{i}", capsize=2)
        for b, r in zip(bars, rows):
            if r["terminated"]:
                b.set_hatch("//")
        for xi, f in zip(x, failed):
            if f:
                ax.annotate("failed", (xi, 0.02), xycoords=("data", "axes fraction"),
                            ha="center", rotation=90, fontsize=7, color=f"C{i}")  # fmt: skip
    ax.set_xticks(np.arange(len(scenarios)))
    ax.set_xticklabels(scenarios)
    ax.set_xlabel("scenario")
    if positive:  # a log axis needs a positive bar; with every row failed, a linear one
        ax.set_yscale("log")
    else:
        ax.set_ylim(0.0, 1.0)
    ax.set_ylabel("J_c_cl [-] (lower is better)")
    ax.set_title(
        f"cryo-gym leaderboard, seeds {record['seeds']}, dt = {record['dt']:g} s "
        "(hatched: left the domain; failed: no seed ran)",
        fontsize=9,
    )
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=7)
    if path is not None:
        fig.savefig(path, dpi=90)
    return fig


def check_writable_folder(folder: Path, option: str) -> None:
    """Before any work: ``folder`` exists or can be created and a file can be written in
    it; ValueError naming ``option`` otherwise."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / f".write-test-{os.getpid()}"
        probe.write_text("")
        probe.unlink()
    except OSError as err:
        raise ValueError(f"{option}: cannot write in {str(folder)!r}: {err.strerror}") from err


def write_outputs(record: dict[str, Any], out: Path) -> dict[str, str]:
    """leaderboard.md, leaderboard.json and leaderboard.png in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    md = out / "leaderboard.md"
    md.write_text(markdown_table(record) + "\n")
    js = out / "leaderboard.json"
    files = {"markdown": str(md), "json": str(js), "figure": str(out / "leaderboard.png")}
    jsonio.write(js, {**record, "files": files}, indent=2)
    plot_leaderboard(record, out / "leaderboard.png")
    return files


__all__ = [
    "DEFAULT_SCENARIOS",
    "DEFAULT_SEEDS",
    "ROW_KEYS",
    "aggregate",
    "default_controllers",
    "markdown_table",
    "plot_leaderboard",
    "run_leaderboard",
    "write_outputs",
]
