"""Robustness of a closed-loop J_c_cl: its spread under small shifts of the scenario's load.

    python -m cryo_gym.evaluation.robustness [--scenario paper-pulses] [--runs hier-fg@2 ...]
                                     [--load-offsets -1,-0.5,0,0.5,1] [--model PATH]
                                     [--observation-noise X] [--jobs J] [--out DIR] [--json]
                                     [--backend process|ray] [--address ADDR] [--fresh]
                                     [--import MODULE ...]
    python -m cryo_gym.evaluation.robustness --suite [--runs hier-fg@2 ...] [--scenarios a,b,...]
                                     [--seeds 0,1,2] [--load-offsets -1,0,1]
                                     [--baselines pi@2,pi-classic@2] [--episode-length S]
                                     [--model PATH] [--observation-noise X] [--jobs J]
                                     [--out DIR] [--json] [--backend process|ray]
                                     [--address ADDR] [--fresh] [--import MODULE ...]

(``cryo-gym robustness ...`` is the same command.)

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

Episodes run on ``--jobs`` workers of the sweep executor (``cryo_gym.evaluation.executor``: local
processes, or a Ray cluster with ``--backend ray [--address ADDR]``). Each episode's record
is kept in ``OUT/episodes/`` as it finishes, under a hash of the run spec, the scenario's
content, seed, shift, noise, episode length, a model file's content and the package
version: a killed sweep run again resumes where it stopped, and a sweep that shares
episodes with an earlier one reuses them (``--fresh`` reruns every episode). ``--import
MODULE`` (repeatable) imports a module first, here and in every worker, so that its
registrations of controllers and scenarios can be named in run specs and ``--scenarios``.

Writes ``robustness.md``, ``robustness.json`` and ``robustness.png`` (J_c_cl against the
shift) to ``--out``: ``scenario``, ``load_offsets_W``, ``observation_noise``, ``runs`` (one
record per episode: ``label``, ``controller``, ``period``, ``options``, ``scenario``,
``seed``, ``offset_W``, ``J_c_cl``, ``terminated``, ``termination_reason``,
``update_max_s``, ``simulated_s``, ``oracles``, ``failed_updates``, ``observer_update_s``:
the estimator's {median, max, mean} update time or None) and ``summary`` (per label:
``median``, ``min``, ``max``, ``n_terminated``, ``oracles``).

``--suite`` runs every controller of ``--runs`` and the two PI pairings (``--baselines``) on
every built-in scenario (or ``--scenarios``), for each seed of ``--seeds`` where the
scenario draws from the seed (PRBS; the others once, seed 0) and each load shift of
``--load-offsets`` (default -1, 0, +1 W; a PRBS of the load is shifted with it). It reports
per run and scenario the median, minimum and maximum J_c_cl over the episodes, their spread
max / min, the ratio of the median to the better baseline's median (``better_baseline``:
the lower median), the terminations, and those where every baseline completed the same
episode. Writes ``robustness.json``, ``robustness.md`` and ``robustness.png`` (median with
min-max bars per scenario, log scale; ``--figure PATH`` writes it there instead) to
``--out``. The suite's JSON record: ``suite`` (True), ``scenarios``, ``seeds``,
``load_offsets_W``, ``baselines`` (their specs), ``labels`` (the runs' specs, the labels of
the suite), ``observation_noise``, ``runs`` (one record per episode, as above) and
``summary`` (label -> scenario -> ``median``, ``min``, ``max``, ``spread``, ``n``,
``n_terminated``, ``n_terminated_where_baselines_complete``, ``update_max_s``,
``ratio_to_better_baseline``, ``better_baseline``).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import sys
from pathlib import Path
from typing import Any

import numpy as np

from cryo_gym import jsonio
from cryo_gym.evaluation.cli.options import add_executor_options
from cryo_gym.evaluation.executor import check_backend_args
from cryo_gym.signals import OBSERVATION_NOISE_RANGE

DEFAULT_RUNS = ("hier-fg@2", "hier-dnn@2", "hier-dnn@0.7")
DEFAULT_OFFSETS = (-1.0, -0.5, 0.0, 0.5, 1.0)
SUITE_RUNS = ("hier-fg@2",)
SUITE_OFFSETS = (-1.0, 0.0, 1.0)
SUITE_SEEDS = (0, 1, 2)
SUITE_BASELINES = ("pi@2", "pi-classic@2")


def _split(spec: str) -> tuple[str, str, str, str]:
    """spec -> (name, "@" or "", period text, comma-separated options after a colon)."""
    first = spec.split()[0] if spec.split() else ""
    name, sep, rest = first.rpartition("@")  # a name may hold a colon (rl:DIR)
    if not sep:
        name, rest = first.partition(":")[0], ""
    period, _, opts = rest.partition(":")
    return name, sep, period, opts


def parse_run(spec: str) -> tuple[str, float]:
    """``"name@period"`` -> (name, period [s]); ValueError naming the spec otherwise."""
    name, sep, period, _ = _split(spec)
    try:
        value = float(period) if sep else float("nan")
    except ValueError:
        value = float("nan")
    if not name or not np.isfinite(value) or value <= 0:
        raise ValueError(f"--runs: expected name@period with a period > 0 s, got {spec!r}")
    return name, value


def parse_spec(spec: str) -> tuple[str, float, dict[str, Any]]:
    """A run spec -> (name, period [s], options). Options follow the period after a colon,
    comma-separated (``"hier-fg@2:tail=0,budget=8"``), or after a space in the same argument
    (``"hier-fg+ekf@2 mismatch=0.03"``); values are read as ``--option``'s: int, else float,
    else string. The name may hold a colon (``"rl:ppo@2"``)."""
    name, period = parse_run(spec)
    items = [*filter(None, _split(spec)[3].split(",")), *spec.split()[1:]]
    options: dict[str, Any] = {}
    for item in items:
        key, eq, text = item.partition("=")
        if not key or not eq:
            raise ValueError(f"--runs: options must be KEY=VALUE, got {item!r} in {spec!r}")
        options[key] = _value(text)
    return name, period, options


def run_options(spec: str) -> dict[str, Any]:
    """The controller options of a run spec (``parse_spec``)."""
    return parse_spec(spec)[2]


def _value(text: str) -> Any:
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def label(spec: str) -> str:
    """A run's label: "name period s", then its options if the spec has any."""
    name, period, options = parse_spec(spec)
    opts = ",".join(f"{k}={v}" for k, v in options.items())
    return f"{name} {period:g} s" + (f" {opts}" if opts else "")


def shifted(scenario: Any, offset: float) -> Any:
    """A copy of ``scenario`` (a Scenario) with its load profile shifted by offset [W]
    (a PRBS of the load is shifted with it: its low and high levels)."""
    load = scenario.load
    if isinstance(load, (int, float)):
        new = float(load) + offset
    else:
        new = [(float(t), float(w) + offset) for t, w in load]
    prbs = tuple(
        dataclasses.replace(p, low=p.low + offset, high=p.high + offset)
        if p.signal == "load" else p
        for p in scenario.prbs
    )  # fmt: skip
    return dataclasses.replace(scenario, name=f"{scenario.name}{offset:+g}W", load=new,
                               prbs=prbs)  # fmt: skip


def _check_noise(observation_noise: float) -> float:
    lo, hi = OBSERVATION_NOISE_RANGE
    if not lo <= observation_noise <= hi:
        raise ValueError(f"--observation-noise must be in [{lo:g}, {hi:g}] x SENSOR_NOISE_STD, "
                         f"got {observation_noise:g}")  # fmt: skip
    return float(observation_noise)


def _episode(job: dict[str, Any]) -> dict[str, Any]:
    """One episode of a run spec on a shifted scenario; the record of both modes."""
    from cryo_gym.controllers import make_controller
    from cryo_gym.evaluation import run_episode
    from cryo_gym.scenarios import get_scenario

    spec, model, noise = job["spec"], job["model"], job["noise"]
    name, period, options = parse_spec(spec)
    kw: dict[str, Any] = dict(options)
    if name.startswith("hier-dnn") and model:
        kw.setdefault("model", model)
    ctrl = make_controller(name, period=period, **kw)
    env_kw: dict[str, Any] = {"observation_noise": noise} if noise else {}
    if job.get("episode_length") is not None:
        env_kw["episode_length"] = float(job["episode_length"])
    scen = shifted(get_scenario(job["scenario"]), job["offset"])
    res = run_episode(ctrl, scen, dt=period, seed=job["seed"], **env_kw)
    rec = res.summary()
    return {
        "label": job.get("label") or label(spec), "controller": name, "period": period,
        "options": options,
        "scenario": job["scenario"], "seed": job["seed"], "offset_W": job["offset"],
        "J_c_cl": float(rec["J_c_cl"]), "terminated": bool(rec["terminated"]),
        "termination_reason": rec["termination_reason"],
        "update_max_s": float(rec["compute_time_s"]["max"]),
        "simulated_s": float(rec["simulated_s"]),
        "oracles": dict(rec.get("oracles", {})),
        "failed_updates": int(rec.get("failed_updates", 0)),
        "observer_update_s": rec.get("observer", {}).get("update_time_s"),
    }  # fmt: skip


def episode_key(job: dict[str, Any]) -> str:
    """A hash of everything that makes an episode's record: the job (run spec, scenario
    name, seed, load shift, observation noise, episode length, model), the scenario's
    content, a model file's content and the package version."""
    from cryo_gym.evaluation.executor import content_key
    from cryo_gym.scenarios import get_scenario

    model = job.get("model")
    model_hash = None
    if model and Path(str(model)).is_file():
        model_hash = hashlib.sha256(Path(str(model)).read_bytes()).hexdigest()
    return content_key(job, dataclasses.asdict(get_scenario(job["scenario"])), model_hash)


def _sweep(
    todo: list[dict[str, Any]],
    workers: int,
    backend: str,
    address: str | None,
    store: str | Path | None,
    fresh: bool,
    imports: tuple[str, ...] = (),
) -> list[dict[str, Any]]:
    """Every job's record, in the order of ``todo``: the stored ones reused, the others run
    on the executor and stored as they finish; a line on stderr per finished episode."""
    from cryo_gym.evaluation.executor import Executor, run_stored

    executor = Executor(backend=backend, workers=workers, address=address, imports=imports)

    def line(n: int, total: int, rec: dict[str, Any]) -> None:
        print(f"[{n}/{total}] {rec['label']} {rec['scenario']} seed {rec['seed']} "
              f"{rec['offset_W']:+g} W: J_c_cl {rec['J_c_cl']:,.1f}"
              + (f" (terminated: {rec['termination_reason']})" if rec["terminated"] else ""),
              file=sys.stderr, flush=True)  # fmt: skip

    records = run_stored(_episode, todo, [episode_key(j) for j in todo], executor, store,
                         fresh, line)  # fmt: skip
    if executor.throughput.skipped:
        print(f"{executor.throughput.skipped} of {len(todo)} episodes reused from {store}",
              file=sys.stderr, flush=True)  # fmt: skip
    return records


def _labels(runs: tuple[str, ...]) -> list[str]:
    labels = [label(s) for s in runs]  # a bad spec fails here, before any episode
    repeated = sorted({lab for lab in labels if labels.count(lab) > 1})
    if repeated:
        raise ValueError(f"--runs: {', '.join(repeated)} given more than once")
    return labels


def robustness(
    scenario: str = "paper-pulses",
    runs: tuple[str, ...] = DEFAULT_RUNS,
    offsets: tuple[float, ...] = DEFAULT_OFFSETS,
    model: str | None = None,
    jobs: int = 1,
    observation_noise: float = 0.0,
    backend: str = "process",
    address: str | None = None,
    store: str | Path | None = None,
    fresh: bool = False,
    imports: tuple[str, ...] = (),
) -> dict[str, Any]:
    """Run every (controller, offset) episode; returns the JSON record of the module.
    ``jobs`` workers of ``backend`` (``cryo_gym.evaluation.executor``); with ``store`` (a folder)
    each episode's record is kept there as it finishes and reused when run again (not with
    ``fresh``); ``imports``: modules imported first, here and in every worker (their
    registrations of controllers and scenarios take effect)."""
    from cryo_gym.plugins import import_modules
    from cryo_gym.scenarios import get_scenario

    import_modules(list(imports))
    get_scenario(scenario)  # a bad name fails here, before any episode
    if not offsets:
        raise ValueError("--load-offsets: at least one offset is needed")
    if jobs < 1:
        raise ValueError(f"--jobs must be >= 1, got {jobs}")
    labels = _labels(runs)
    noise = _check_noise(observation_noise)
    todo = [{"spec": s, "scenario": scenario, "seed": 0, "offset": float(o), "model": model,
             "noise": noise} for s in runs for o in offsets]  # fmt: skip
    records = _sweep(todo, jobs, backend, address, store, fresh, imports)
    summary: dict[str, dict[str, Any]] = {}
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


def suite(
    runs: tuple[str, ...] = SUITE_RUNS,
    scenarios: tuple[str, ...] | None = None,
    seeds: tuple[int, ...] = SUITE_SEEDS,
    offsets: tuple[float, ...] = SUITE_OFFSETS,
    baselines: tuple[str, ...] = SUITE_BASELINES,
    model: str | None = None,
    jobs: int = 1,
    episode_length: float | None = None,
    observation_noise: float = 0.0,
    backend: str = "process",
    address: str | None = None,
    store: str | Path | None = None,
    fresh: bool = False,
    imports: tuple[str, ...] = (),
) -> dict[str, Any]:
    """Every run and baseline on every scenario, seed (random scenarios) and load shift;
    returns the suite's JSON record (module docstring). Workers and the store as for
    ``robustness``."""
    from cryo_gym.plugins import import_modules
    from cryo_gym.scenarios import builtin_scenarios, get_scenario

    import_modules(list(imports))
    names = tuple(scenarios) if scenarios else tuple(builtin_scenarios())
    scen = {n: get_scenario(n) for n in names}  # a bad name fails here, before any episode
    if not offsets or not seeds:
        raise ValueError("--load-offsets and --seeds: at least one value each")
    if jobs < 1:
        raise ValueError(f"--jobs must be >= 1, got {jobs}")
    if episode_length is not None and not episode_length > 0:
        raise ValueError(f"--episode-length must be > 0 s, got {episode_length}")
    labels = list(dict.fromkeys([*runs, *baselines]))
    for spec in labels:
        parse_spec(spec)  # a bad spec fails here
    noise = _check_noise(observation_noise)
    todo = [
        {"spec": spec, "label": spec, "scenario": n, "seed": seed, "offset": float(o),
         "model": model, "noise": noise, "episode_length": episode_length}
        for n in names for seed in (seeds if scen[n].random else (0,))
        for o in offsets for spec in labels
    ]  # fmt: skip
    records = _sweep(todo, jobs, backend, address, store, fresh, imports)
    return {
        "suite": True, "scenarios": list(names), "seeds": [int(x) for x in seeds],
        "load_offsets_W": [float(o) for o in offsets], "baselines": list(baselines),
        "labels": labels, "observation_noise": noise, "runs": records,
        "summary": _suite_summary(records, labels, names, tuple(baselines)),
    }  # fmt: skip


def _suite_summary(records: list[dict[str, Any]], labels: list[str], names: tuple[str, ...],
                   baselines: tuple[str, ...]) -> dict[str, Any]:  # fmt: skip
    """label -> scenario -> median, min, max, spread, n, terminations, update max, ratio."""
    out: dict[str, Any] = {}
    for lab in labels:
        out[lab] = {}
        for n in names:
            rs = [r for r in records if r["label"] == lab and r["scenario"] == n]
            js = np.array([r["J_c_cl"] for r in rs])
            where = 0
            for r in rs:
                same = [b for b in records if b["label"] in baselines and b["scenario"] == n
                        and b["seed"] == r["seed"] and b["offset_W"] == r["offset_W"]]  # fmt: skip
                if r["terminated"] and same and not any(b["terminated"] for b in same):
                    where += 1
            out[lab][n] = {
                "median": float(np.median(js)), "min": float(js.min()), "max": float(js.max()),
                "spread": float(js.max() / js.min()) if js.min() > 0 else float("inf"),
                "n": len(rs), "n_terminated": int(sum(r["terminated"] for r in rs)),
                "n_terminated_where_baselines_complete": where,
                "update_max_s": float(max(r["update_max_s"] for r in rs)),
            }  # fmt: skip
    for lab in labels:
        for n in names:
            base = {b: out[b][n]["median"] for b in baselines if b in out}
            cell = out[lab][n]
            if base:
                best = min(base, key=base.get)
                ref = base[best]
                cell["better_baseline"] = best
                cell["ratio_to_better_baseline"] = (
                    float(cell["median"] / ref) if ref > 0 else
                    (1.0 if cell["median"] == 0 else float("inf"))
                )  # fmt: skip
            else:
                cell["better_baseline"], cell["ratio_to_better_baseline"] = None, None
    return out


def suite_table(result: dict[str, Any]) -> str:
    """Markdown: one row per scenario and run: median, min - max, spread, the ratio to the
    better baseline, terminations (and those where the baselines complete), update max."""
    rows = ["| scenario | run | median J_c_cl | min - max | spread | / better baseline | "
            "terminated (where the baselines complete) | update max (ms) |",
            "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for n in result["scenarios"]:
        for lab in result["labels"]:
            c = result["summary"][lab][n]
            ratio = c["ratio_to_better_baseline"]
            rat = "-" if ratio is None or lab in result["baselines"] else f"{ratio:.2f}"
            if ratio is not None and lab not in result["baselines"]:
                rat += f" ({c['better_baseline']})"
            rows.append(
                f"| {n} | {lab} | {c['median']:,.0f} | {c['min']:,.0f} - {c['max']:,.0f} | "
                f"{c['spread']:.2f} | {rat} | {c['n_terminated']}/{c['n']} "
                f"({c['n_terminated_where_baselines_complete']}) | "
                f"{1e3 * c['update_max_s']:.0f} |"
            )
    return "\n".join(rows)


def suite_figure(result: dict[str, Any], path: Path) -> Path:
    """Median J_c_cl per scenario and run, min-max as error bars, log scale (PNG)."""
    from cryo_gym.envs.render import new_figure

    names, labels = result["scenarios"], result["labels"]
    fig = new_figure((max(7.0, 1.3 * len(names) * max(1, len(labels) / 3)), 4.5))
    ax = fig.subplots()
    width = 0.8 / max(len(labels), 1)
    x = np.arange(len(names))
    floor = 1e-2  # a zero cost drawn at the axis floor (log scale)
    for k, lab in enumerate(labels):
        cells = [result["summary"][lab][n] for n in names]
        med = np.array([max(c["median"], floor) for c in cells])
        lo = med - np.array([max(c["min"], floor) for c in cells])
        hi = np.array([max(c["max"], floor) for c in cells]) - med
        ax.bar(x + (k - (len(labels) - 1) / 2) * width, med, width, yerr=[lo, hi], capsize=2,
               label=lab)  # fmt: skip
    ax.set_yscale("log")
    ax.set_xticks(x)
    ax.set_xticklabels(names, rotation=20, ha="right")
    ax.set_ylabel("J_c_cl (median, min-max)")
    ax.set_title("J_c_cl over seeds and load shifts "
                 f"({', '.join(f'{o:+g}' for o in result['load_offsets_W'])} W)")  # fmt: skip
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=90)  # a Figure outside pyplot: nothing to close, no backend set
    return path


def figure(result: dict[str, Any], path: Path) -> Path:
    """The single-scenario benchmark's figure: J_c_cl against the load shift per run."""
    from cryo_gym.envs.render import new_figure

    fig = new_figure((6.5, 4.0))
    ax = fig.subplots()
    for lab in result["summary"]:
        rs = sorted((r for r in result["runs"] if r["label"] == lab), key=lambda r: r["offset_W"])
        ax.plot([r["offset_W"] for r in rs], [max(r["J_c_cl"], 1e-2) for r in rs], "o-",
                label=lab)  # fmt: skip
    ax.set_yscale("log")
    ax.set_xlabel("load shift (W)")
    ax.set_ylabel("J_c_cl")
    ax.set_title(f"J_c_cl on {result['scenario']} under load shifts")
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=90)  # a Figure outside pyplot: nothing to close, no backend set
    return path


def _floats(text: str, what: str) -> tuple[float, ...]:
    try:
        return tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError as err:
        raise ValueError(f"{what}: comma-separated numbers expected, got {text!r}") from err


def main(
    argv: list[str] | None = None, prog: str = "python -m cryo_gym.evaluation.robustness"
) -> int:
    """The command line (module docstring); returns the exit status."""
    ap = argparse.ArgumentParser(prog=prog, description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("--scenario", default="paper-pulses")
    ap.add_argument("--runs", nargs="+", default=None,
                    help='name@period [s], optionally with controller options: '
                         '"hier-fg@2:tail=0,budget=8" or '
                         '"hier-fg+ekf@2 mismatch=0.03"')  # fmt: skip
    ap.add_argument("--load-offsets", default=None,
                    help="comma-separated load shifts [W] (default -1,-0.5,0,0.5,1; suite "
                         "-1,0,1)")  # fmt: skip
    ap.add_argument("--model", default=None, help="model file for hier-dnn runs")
    ap.add_argument(
        "--observation-noise",
        type=float,
        default=0.0,
        help="sensor noise, a multiple of SENSOR_NOISE_STD [0, 10] (default 0)",
    )
    ap.add_argument("--jobs", type=int, default=1, help="workers (default 1)")
    add_executor_options(ap)
    ap.add_argument("--out", default="results/robustness")
    ap.add_argument("--json", action="store_true", help="print the JSON record")
    ap.add_argument("--figure", default=None,
                    help="write the figure here (default: robustness.png in --out)")  # fmt: skip
    ap.add_argument("--suite", action="store_true",
                    help="every built-in scenario (or --scenarios), seeds and load shifts, "
                         "against the PI baselines")  # fmt: skip
    ap.add_argument(
        "--scenarios",
        default=None,
        help="suite: comma-separated scenario names (default: every built-in)",
    )
    ap.add_argument("--seeds", default="0,1,2", help="suite: seeds of the random scenarios")
    ap.add_argument("--baselines", default=",".join(SUITE_BASELINES),
                    help="suite: comma-separated baseline runs (name@period)")  # fmt: skip
    ap.add_argument(
        "--episode-length",
        type=float,
        default=None,
        help="suite: simulate only the first S seconds of each scenario",
    )
    a = ap.parse_args(argv)
    suite_mode = a.suite or a.scenarios is not None
    default = SUITE_OFFSETS if suite_mode else DEFAULT_OFFSETS
    sweep = {"backend": a.backend, "address": a.address, "fresh": a.fresh,
             "store": Path(a.out) / "episodes", "imports": tuple(a.imports)}  # fmt: skip
    try:
        check_backend_args(a.backend, a.address)
        offsets = _floats(a.load_offsets, "--load-offsets") if a.load_offsets else default
        if suite_mode:
            seeds = tuple(int(x) for x in _floats(a.seeds, "--seeds"))
            names = tuple(x.strip() for x in a.scenarios.split(",")) if a.scenarios else None
            base = tuple(x.strip() for x in a.baselines.split(",") if x.strip())
            result = suite(tuple(a.runs or SUITE_RUNS), names, seeds, offsets, base, a.model,
                           a.jobs, a.episode_length, a.observation_noise, **sweep)  # fmt: skip
        else:
            result = robustness(a.scenario, tuple(a.runs or DEFAULT_RUNS), offsets, a.model,
                                a.jobs, a.observation_noise, **sweep)  # fmt: skip
    except ValueError as err:
        ap.error(str(err))
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    text = suite_table(result) if suite_mode else table(result)
    jsonio.write(out / "robustness.json", result, indent=1)
    (out / "robustness.md").write_text(text + "\n")
    fig_path = Path(a.figure) if a.figure else out / "robustness.png"
    fig_path.parent.mkdir(parents=True, exist_ok=True)
    (suite_figure if suite_mode else figure)(result, fig_path)
    print(jsonio.dumps(result) if a.json else text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
