"""``cryo-gym dnn``: the DNN imitation of S1's local NMPC from the command line.

  cryo-gym dnn generate [--out DIR] [--episodes N] [--seed S] [--workers W]
                        [--backend process|ray] [--address ADDR] [--episode-length S]
                        [--dt S] [--hierarchy-setting defaults|plain]
                        [--data-design cover|prbs] [--json]
  cryo-gym dnn train    --data DIR [--arch 1x25|2x25|3x25|all] [--epochs N] [--seed S]
                        [--val-fraction F] [--threads K] [--time-budget S] [--chunk C]
                        [--eval-every E] [--out DIR] [--force] [--json]
  cryo-gym dnn table2   [--models DIR] [--json]
  cryo-gym dnn bench    [--model PATH] [--data DIR] [--n N] [--json]
  cryo-gym dnn compare  [--scenario NAME] [--model PATH] [--out DIR] [--figures DIR]
                        [--episode-length S] [--seed S] [--jobs J] [--no-progress] [--json]
  cryo-gym dnn export   --format onnx|st [--model NAME|PATH] --out DIR [--n N] [--seed S]
                        [--json]

``generate`` writes a sharded data set of closed-loop S1 solves
(``cryo_gym.controllers.dnn.generate``) and resumes a killed run when called again with the
same arguments; called again with more ``--episodes`` (same other arguments), it grows the data set.

``train`` fits one network (or the three of Table 2 with ``--arch all``) on the successful
samples of a data set written by ``dnn generate`` and saves ``nn-<L>-<H>.npz`` in ``--out``
with the architecture, scaling, input/output names and the data set's manifest hash;
``--out`` is checked before the training, and a model file already there is kept unless
``--force`` is given.
``compare`` runs hier-fg at 2 s, hier-dnn at 2 s and at 0.7 s on one scenario and writes
the J_c_cl table, the overlay figure and the S1 computation-time figure
(``cryo_gym.evaluation.bench.dnn_compare``).
``table2`` prints the paper's Table 2 from the model files in ``--models``: markdown, or
with ``--json`` one object with ``rows``, each with ``structure``, ``architecture``,
``val_mse``, ``train_time_s``, ``n_train``, ``n_val``, ``epochs``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from cryo_gym.controllers.dnn.train import STRUCTURES, parse_arch
from cryo_gym.evaluation.cli.options import (
    OptionError,
    add_executor_options,
    in_range,
    writable_folder,
)
from cryo_gym.evaluation.executor import check_backend_args
from cryo_gym.signals import CONTROL_PERIOD_RANGE

DEFAULT_MODELS = Path("out/dnn/models")
DEFAULT_DATA = Path("out/dnn/data")


def add_parser(sub: Any) -> None:
    """Add ``dnn`` and its subcommands to the ``cryo-gym`` parser's subparsers."""
    dn = sub.add_parser("dnn", help="DNN imitation of S1's local NMPC (paper, section 4)")
    dsub = dn.add_subparsers(dest="dnn_command", required=True)

    ge = dsub.add_parser("generate", help="closed-loop data of S1's NMPC in the hierarchy")
    ge.add_argument("--out", default=str(DEFAULT_DATA), help="data set folder")
    ge.add_argument("--episodes", type=int, default=4, help="episodes [1, 100000]")
    ge.add_argument("--seed", type=int, default=0, help="data set seed >= 0")
    ge.add_argument("--workers", type=int, default=1,
                    help="local worker processes [1, 64] (1: in this process)")  # fmt: skip
    ge.add_argument("--backend", choices=["process", "ray"], default="process")
    ge.add_argument("--address", help="Ray cluster address (with --backend ray)")
    ge.add_argument("--episode-length", type=float, default=600.0,
                    help="s per episode [dt, 1e5]")  # fmt: skip
    ge.add_argument("--dt", type=float, default=2.0,
                    help="control period of the data, s [0.01, 60]")  # fmt: skip
    ge.add_argument("--hierarchy-setting", choices=["defaults", "plain", "issue10"],
                    default="defaults",
                    help="hierarchy the data are recorded with: its current defaults, or "
                    "plain (CV155 >= 45 %%, R4 = 0, Jacobi; issue10 is its older "
                    "name)")  # fmt: skip
    ge.add_argument("--data-design", choices=["cover", "wide", "prbs"], default="cover",
                    help="cover: loads 170-430 W, levels and pulses, heater drawn (default); "
                    "wide: loads up to 520 W, beyond the capacity edge; prbs: binary load "
                    "300/420 W, CV155 drawn (the data sets before)")  # fmt: skip
    ge.add_argument("--policy", help="DAgger: a model file or shipped name whose network "
                    "drives S1, its S1 queries labelled by the fast gradient (the data then "
                    "run in the model's recorded hierarchy)")  # fmt: skip
    ge.add_argument("--no-progress", action="store_true")
    ge.add_argument("--json", action="store_true", help="print one JSON object")

    tr = dsub.add_parser("train", help="train NN-L-25 networks by RPROP (Table 2)")
    tr.add_argument("--data", required=True, nargs="+",
                    help="data set folder(s) from dnn generate; several are aggregated "
                    "(DAgger: the first data and each round's)")  # fmt: skip
    tr.add_argument("--arch", default="2x25", help="1x25, 2x25, 3x25, LxH, or all")
    tr.add_argument("--epochs", type=int, default=10_000, help="RPROP epochs [1, 1e6]")
    tr.add_argument("--seed", type=int, default=0, help="split and initialisation seed >= 0")
    tr.add_argument("--val-fraction", type=float, default=0.5, help="validation share (0, 1)")
    tr.add_argument("--threads", type=int, default=0,
                    help="worker threads sharing each epoch's gradient, one torch thread each, "
                    "[0, 16] (0: the machine's cores, at most 16); any count gives the same "
                    "model")  # fmt: skip
    tr.add_argument("--chunk", type=int, default=8192,
                    help="samples per chunk of the gradient's accumulation [1, 1e7]")  # fmt: skip
    tr.add_argument("--eval-every", type=int, default=20,
                    help="epochs between validation checks [1, 1e6]")  # fmt: skip
    tr.add_argument("--time-budget", type=float, default=None,
                    help="stop each network's training after this many s (> 0)")  # fmt: skip
    tr.add_argument("--out", default=str(DEFAULT_MODELS), help="folder for the model files "
                    "(checked before training)")  # fmt: skip
    tr.add_argument("--force", action="store_true",
                    help="overwrite a model file of the same name in --out")  # fmt: skip
    tr.add_argument("--no-progress", action="store_true")
    tr.add_argument("--json", action="store_true", help="print one JSON object")

    t2 = dsub.add_parser("table2", help="the paper's Table 2 from trained model files")
    t2.add_argument("--models", default=str(DEFAULT_MODELS), help="folder of nn-*.npz files")
    t2.add_argument("--json", action="store_true", help="print one JSON object")

    bn = dsub.add_parser("bench", help="DNN inference against S1's fast-gradient solve")
    bn.add_argument("--model", help="model file or shipped name (default: nn-2-25)")
    bn.add_argument("--data", help="data set for the inputs (default: the model's own if it "
                    "is on this machine, else S1 instances of short closed-loop runs)")  # fmt: skip
    bn.add_argument("--n", type=int, default=200, help="instances [1, 100000]")
    bn.add_argument("--seed", type=int, default=0,
                    help="seed of the closed-loop runs without a data set (>= 0)")  # fmt: skip
    bn.add_argument("--json", action="store_true", help="print one JSON object")

    cp = dsub.add_parser("compare", help="hier-fg 2 s vs hier-dnn 2 s and 0.7 s: table, figures")
    cp.add_argument("--scenario", default="paper-pulses", help="scenario name or file")
    cp.add_argument("--model", help="model file (default: the shipped NN-2-25)")
    cp.add_argument("--out", default="results/dnn-compare", help="folder for the table, JSON")
    cp.add_argument("--figures", help="folder for the two PNGs (default: --out)")
    cp.add_argument("--episode-length", type=float, default=None,
                    help="simulate only the first S s, [2, 1e5] (default: the whole "
                    "scenario)")  # fmt: skip
    cp.add_argument("--seed", type=int, default=0, help="episode seed >= 0")
    cp.add_argument("--jobs", type=int, default=1,
                    help="processes [1, 3] (1: sequential, undisturbed timings)")  # fmt: skip
    add_executor_options(cp, imports=False)
    cp.add_argument("--no-progress", action="store_true")
    cp.add_argument("--json", action="store_true", help="print one JSON object")

    add_export_parser(dsub)


def model_filename(hidden: tuple[int, ...]) -> str:
    return (
        f"nn-{len(hidden)}-{hidden[0]}.npz"
        if len(set(hidden)) == 1
        else ("nn-" + "-".join(map(str, hidden)) + ".npz")
    )


def generation_record(manifest: dict[str, Any]) -> dict[str, Any]:
    """What made a data set, from its manifest, for the models trained on it: its hash,
    source, seed, episodes and config (its layout and any DAgger policy by a content hash,
    not inline): with ``dnn generate``'s options these regenerate it."""
    from cryo_gym.controllers.dnn.dataset import json_hash

    cfg = dict(manifest.get("config") or {})
    cfg.pop("features", None)
    policy = cfg.pop("policy", None)
    if policy is not None:
        cfg["policy_hash"] = json_hash(policy)
    keys = ("hash", "source", "seed", "n_episodes", "code_version")
    return {**{k: manifest.get(k) for k in keys}, "config": cfg}


def train_command(args: argparse.Namespace) -> dict[str, Any]:
    """Train and save; returns {"models": [...], "rows": [...]}."""
    import numpy as np

    from cryo_gym.controllers.dnn.dataset import ShardedDataset
    from cryo_gym.controllers.dnn.train import TrainConfig, train

    if not 1 <= args.epochs <= 1_000_000:
        raise OptionError(f"--epochs must be in [1, 1e6], got {args.epochs}")
    if args.seed < 0:
        raise OptionError(f"--seed must be >= 0, got {args.seed}")
    if not 0 < args.val_fraction < 1:
        raise OptionError(f"--val-fraction must be in (0, 1), got {args.val_fraction}")
    if not 0 <= args.threads <= 16:
        raise OptionError(f"--threads must be in [0, 16], got {args.threads}")
    if not 1 <= args.chunk <= 10**7:
        raise OptionError(f"--chunk must be in [1, 1e7], got {args.chunk}")
    if not 1 <= args.eval_every <= 1_000_000:
        raise OptionError(f"--eval-every must be in [1, 1e6], got {args.eval_every}")
    if args.time_budget is not None and not args.time_budget > 0:
        raise OptionError(f"--time-budget must be > 0 s, got {args.time_budget}")
    try:
        archs = list(STRUCTURES.values()) if args.arch == "all" else [parse_arch(args.arch)]
    except ValueError as err:
        raise OptionError(str(err)) from err
    out = writable_folder("--out", args.out)
    taken = [str(out / model_filename(h)) for h in archs if (out / model_filename(h)).exists()]
    if taken and not args.force:
        raise OptionError(f"--out: {', '.join(taken)} exists; --force overwrites it, or give "
                          "another --out")  # fmt: skip
    from cryo_gym.controllers.dnn.dataset import json_hash
    from cryo_gym.controllers.dnn.generate import hierarchy_kwargs

    folders = [str(d) for d in args.data]
    parts, manifests = [], []
    spec: dict[str, Any] = {}
    for folder in folders:
        ds = ShardedDataset(folder)
        try:
            manifest = ds.manifest()
            spec_i = data_features(ds, manifest)
            if len(manifest["shards"]) != manifest["n_episodes"]:
                raise OptionError(
                    f"--data: {folder} is incomplete ({len(manifest['shards'])} of "
                    f"{manifest['n_episodes']} episodes): run dnn generate again to finish it"
                )
            part = ds.load(require=("z", "u", "success"))
            check_columns(ds, part, spec_i)
        except (FileNotFoundError, ValueError) as err:
            raise OptionError(f"--data: {err}") from err
        if manifests:  # aggregated data sets: one layout, one hierarchy, each once
            first = manifests[0]
            same = [f for f, m in zip(folders, manifests) if m.get("hash") == manifest.get("hash")]
            if same:
                raise OptionError(f"--data: {folder} is the data set of {same[0]} (hash "
                                  f"{manifest.get('hash')}): give each data set once")  # fmt: skip
            for key in ("subsystem", "N", "step", "dt"):
                if manifest["config"].get(key) != first["config"].get(key):
                    raise OptionError(
                        f"--data: {folder} has {key} = {manifest['config'].get(key)}, "
                        f"{folders[0]} {first['config'].get(key)}"
                    )
            if spec_i != spec:
                raise OptionError(f"--data: {folder} has another layout (config.features) "
                                  f"than {folders[0]}")  # fmt: skip
            if hierarchy_kwargs(manifest["config"]) != hierarchy_kwargs(first["config"]):
                raise OptionError(f"--data: {folder} was recorded in another hierarchy "
                                  f"({hierarchy_kwargs(manifest['config'])}) than {folders[0]} "
                                  f"({hierarchy_kwargs(first['config'])})")  # fmt: skip
        else:
            spec = spec_i
        parts.append(part)
        manifests.append(manifest)
    manifest = manifests[0]
    data = {k: np.concatenate([p[k] for p in parts]) for k in ("z", "u", "success")}
    hashes = [m.get("hash") for m in manifests]
    ok = np.asarray(data["success"], bool)
    meta = {
        "subsystem": manifest["config"].get("subsystem", "S1"),
        "N": manifest["config"].get("N"),
        "step": manifest["config"].get("step"),
        "input_names": spec["input_names"],
        "output_names": spec["output_names"],
        # one data set: its hash; several: a hash of theirs, each in data_hashes
        "data_hash": hashes[0] if len(hashes) == 1 else json_hash(hashes),
        "data_dir": folders[0],  # as given: a hint for dnn bench, not a machine path
        # the hierarchy the data were recorded in: hier-dnn runs the network in it
        "hierarchy": hierarchy_kwargs(manifest["config"]),
    }  # fmt: skip
    if len(folders) > 1:
        meta["data_hashes"] = hashes
        meta["data_dirs"] = folders
    meta["data_generation"] = [generation_record(m) for m in manifests]
    rows, paths = [], []
    for hidden in archs:
        cfg = TrainConfig(hidden=hidden, epochs=args.epochs, val_fraction=args.val_fraction,
                          seed=args.seed, threads=args.threads,
                          time_budget_s=args.time_budget, chunk=args.chunk,
                          eval_every=args.eval_every)  # fmt: skip
        try:
            model, rec = train(
                data["z"][ok], data["u"][ok], cfg, np.asarray(spec["u_lo"]),
                np.asarray(spec["u_hi"]), meta=meta, progress=not args.no_progress,
            )  # fmt: skip
        except ValueError as err:  # e.g. a split that leaves no validation sample
            raise OptionError(f"--val-fraction {args.val_fraction:g}: {err}") from err
        path = model.save(out / model_filename(hidden))
        paths.append(str(path))
        rows.append(table_row(model))
    return {"models": paths, "rows": rows, "n_failed_excluded": int(np.count_nonzero(~ok))}


def data_features(ds: Any, manifest: dict[str, Any]) -> dict[str, Any]:
    """The data set's layout (``config.features``: input and output names, output
    bounds), checked; ValueError naming the manifest if it lacks a part."""
    spec = manifest["config"].get("features")
    keys = ("input_names", "output_names", "u_lo", "u_hi")
    if not isinstance(spec, dict) or any(not isinstance(spec.get(k), list) for k in keys):
        raise ValueError(
            f"{ds.manifest_path}: config.features must hold the lists {', '.join(keys)} "
            "(a data set written by dnn generate)"
        )
    if len(spec["u_lo"]) != len(spec["output_names"]) or len(spec["u_hi"]) != len(
        spec["output_names"]
    ):
        raise ValueError(f"{ds.manifest_path}: config.features: u_lo and u_hi must have one "
                         "entry per output name")  # fmt: skip
    return spec


def check_columns(ds: Any, data: dict[str, Any], spec: dict[str, Any]) -> None:
    """ValueError naming the data set unless z and u have the columns its layout names."""
    for key, names in (("z", "input_names"), ("u", "output_names")):
        a = data[key]
        if a.ndim != 2 or a.shape[1] != len(spec[names]):
            raise ValueError(f"{ds.out}: {key} has shape {a.shape}, the manifest names "
                             f"{len(spec[names])} {names}")  # fmt: skip


def table_row(model: Any) -> dict[str, Any]:
    """One Table 2 row from a model's metadata."""
    t = model.meta.get("training", {})
    hidden = model.architecture[1:-1]
    return {
        "structure": f"NN-{len(hidden)}-{hidden[0]}"
        if len(set(hidden)) == 1
        else "NN-" + "-".join(map(str, hidden)),
        "architecture": model.architecture[1:],
        "val_mse": t.get("val_mse"),
        "train_time_s": t.get("train_time_s"),
        "n_train": t.get("n_train"),
        "n_val": t.get("n_val"),
        "epochs": t.get("epochs"),
        "data_hash": model.meta.get("data_hash"),
        "ms_per_epoch": t.get("ms_per_epoch"),
        "threads": t.get("threads"),
    }


def table2_command(args: argparse.Namespace) -> dict[str, Any]:
    from cryo_gym.controllers.dnn.model import DNNModel

    files = sorted(Path(args.models).glob("nn-*.npz"))
    if not files:
        raise OptionError(f"--models: no nn-*.npz model files in {args.models}")
    rows = []
    for f in files:
        try:
            rows.append({**table_row(DNNModel.load(f)), "file": str(f)})
        except ValueError as err:
            raise OptionError(f"--models: {err}") from err
    return {"rows": rows}


def markdown_table2(rec: dict[str, Any]) -> str:
    lines = [
        "| Structure | NN architecture | validation MSE | training time | samples (train / val) "
        "| epochs | ms per epoch | threads |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rec["rows"]:
        ms = r.get("ms_per_epoch") or 1e3 * r["train_time_s"] / max(r["epochs"], 1)
        lines.append(
            f"| {r['structure']} | {r['architecture']} | {r['val_mse']:.4f} | "
            f"{r['train_time_s']:.0f} s | {r['n_train']:,} / {r['n_val']:,} | {r['epochs']:,} | "
            f"{ms:.1f} | {r.get('threads') or '-'} |"
        )
    return "\n".join(lines)


def policy_config(cfg: dict[str, Any], policy: str) -> dict[str, Any]:
    """``cfg`` for DAgger data of the model ``policy`` (a path or shipped name): the model
    inline (``DNNModel.to_dict``) and its recorded hierarchy (``meta["hierarchy"]``) on top
    of the config's; OptionError naming ``--policy`` for a model that does not fit."""
    from cryo_gym.controllers.dnn.controller import resolve_model
    from cryo_gym.controllers.dnn.generate import feature_config
    from cryo_gym.controllers.dnn.model import DNNModel, name_mismatch

    try:
        model = DNNModel.load(resolve_model(policy))
    except (FileNotFoundError, ValueError) as err:
        raise OptionError(f"--policy: {err}") from err
    for key in ("N", "step"):
        if model.meta.get(key) is not None and float(model.meta[key]) != float(cfg[key]):
            raise OptionError(f"--policy: the model imitates {key} = {model.meta[key]}, the "
                              f"data are recorded with {cfg[key]}")  # fmt: skip
    recorded = model.meta.get("hierarchy") or {}
    out = {**cfg, "hierarchy": {**cfg["hierarchy"], **recorded}, "policy": model.to_dict()}
    bad = name_mismatch("input_names", model.meta.get("input_names"),
                        feature_config(out)["input_names"])  # fmt: skip
    if bad is not None:
        raise OptionError(f"--policy: the model does not fit S1 of this plant: {bad}")
    return out


def generate_command(args: argparse.Namespace) -> dict[str, Any]:
    """Generate (or resume) a data set; returns its manifest summary and the speed."""
    import time

    from cryo_gym.controllers.dnn.dataset import ShardedDataset
    from cryo_gym.controllers.dnn.generate import DATA_DESIGNS, feature_config, make_config
    from cryo_gym.evaluation.executor import Executor

    for opt, v, lo, hi in (("--episodes", args.episodes, 1, 100_000),
                           ("--workers", args.workers, 1, 64)):  # fmt: skip
        if not lo <= v <= hi:
            raise OptionError(f"{opt} must be in [{lo}, {hi}], got {v}")
    if args.seed < 0:
        raise OptionError(f"--seed must be >= 0, got {args.seed}")
    in_range("--dt", args.dt, CONTROL_PERIOD_RANGE[0], 60.0, "s")
    if Path(args.out).exists() and not Path(args.out).is_dir():  # nothing created here
        raise OptionError(f"--out: {args.out!r} is not a directory")
    in_range("--episode-length", args.episode_length, args.dt, 1e5, "s")
    try:
        check_backend_args(args.backend, args.address)
    except ValueError as err:
        raise OptionError(str(err)) from err
    cfg = make_config(**DATA_DESIGNS[args.data_design], episode_length=args.episode_length,
                      dt=args.dt, hierarchy_setting=args.hierarchy_setting)  # fmt: skip
    if args.policy is not None:
        cfg = policy_config(cfg, args.policy)
    cfg["features"] = feature_config(cfg)
    ds = ShardedDataset(args.out)
    try:
        executor = Executor(backend=args.backend, workers=args.workers, address=args.address)
    except ValueError as err:
        raise OptionError(f"--backend: {err}") from err
    t0 = time.perf_counter()
    try:
        source = "cryo_gym.controllers.dnn.generate:hierarchy_episode"
        m = ds.generate(source, args.episodes, args.seed, cfg, executor=executor,
                        progress=not args.no_progress)  # fmt: skip
    except ValueError as err:
        raise OptionError(f"--out: {err}") from err
    wall = time.perf_counter() - t0
    made = len(ds.last_run["generated"])
    # Samples made in this call per second, in total and per worker: the workers that ran
    # (Ray: the CPUs the cluster offered), not the --workers asked for.
    workers = executor.throughput.workers if made else None
    rate = m["n_samples"] * made / max(len(m["shards"]), 1) / wall
    per_worker = rate / workers if made and workers else None
    return {
        "out": str(ds.out), "hash": m["hash"], "complete": m["complete"],
        "episodes": len(m["shards"]), "episodes_generated_now": made,
        "episodes_regenerated": len(ds.last_run["regenerated"]),
        "shards_adopted": len(ds.last_run["adopted"]),
        "manifest_rebuilt": ds.last_run["manifest_rebuilt"],
        "policy": None if args.policy is None else str(args.policy),
        "n_samples": m["n_samples"], "n_failed": m["n_failed"], "wall_s": wall,
        "workers": workers, "samples_per_s": rate if made else None,
        "samples_per_s_per_worker": per_worker,
        "hours_for_900k_per_worker": 9e5 / per_worker / 3600 if made and per_worker else None,
    }  # fmt: skip


# Closed-loop instances for ``dnn bench`` without a data set: episodes of this length [s]
# (about 150 S1 solves each at the data design's defaults, about 4 s), at most this many
# episodes, and at most this many instances asked for (--n).
BENCH_EPISODE_S = 40.0
BENCH_MAX_EPISODES = 200
BENCH_MAX_CLOSED_LOOP_N = 5000


def closed_loop_instances(model: Any, n: int, seed: int, progress: bool = True) -> dict[str, Any]:
    """S1 instances of short closed-loop runs for ``model``, as ``dnn generate`` records
    them: episodes of ``BENCH_EPISODE_S`` s of the default data design (``generate.
    hierarchy_episode``, ``SeedSequence(seed)``'s children) in the hierarchy the model's
    data were recorded in (its ``meta["hierarchy"]``), until ``n`` solves succeeded.
    Returns {"z": (m, n_in), "success": (m,), "source": {...}}."""
    import numpy as np

    from cryo_gym.controllers.dnn.generate import hierarchy_episode, make_config

    recorded = model.meta.get("hierarchy") or {}
    cfg = make_config(N=int(model.meta.get("N") or 6), step=float(model.meta.get("step") or 10.0),
                      episode_length=BENCH_EPISODE_S, hierarchy=dict(recorded))  # fmt: skip
    if n > BENCH_MAX_CLOSED_LOOP_N:
        raise OptionError(f"--n: at most {BENCH_MAX_CLOSED_LOOP_N} instances without a data set "
                          f"(closed-loop runs), got {n}; give --data DIR")  # fmt: skip
    seqs = np.random.SeedSequence(seed).spawn(BENCH_MAX_EPISODES)
    zs, oks, skipped = [], [], 0
    done = 0
    for episode, seq in enumerate(seqs):
        if done >= n:
            break
        if progress:
            print(f"dnn bench: closed-loop run {episode + 1} ({BENCH_EPISODE_S:.0f} s) for S1 "
                  f"instances, {done}/{n} so far", file=sys.stderr, flush=True)  # fmt: skip
        try:
            rows = hierarchy_episode(episode, seq, cfg)
        except RuntimeError:  # a draw without a steady state to start from: the next one
            skipped += 1
            continue
        zs.append(rows["z"])
        oks.append(rows["success"])
        done += int(np.sum(rows["success"]))
    if done < n:
        raise OptionError(f"--data: {len(seqs)} closed-loop runs gave {done} successful S1 "
                          f"solves, fewer than --n {n}; give --data DIR")  # fmt: skip
    z, ok = np.concatenate(zs), np.concatenate(oks)
    source = {"episodes": len(zs), "episodes_skipped": skipped, "episode_s": BENCH_EPISODE_S,
              "seed": seed, "hierarchy": dict(recorded), "solves": int(z.shape[0])}  # fmt: skip
    return {"z": z, "success": ok, "source": source}


def bench_command(args: argparse.Namespace) -> dict[str, Any]:
    """DNN inference against the fast gradient on the same S1 instances."""
    import time

    import numpy as np

    from cryo_gym.controllers.dnn.controller import resolve_model
    from cryo_gym.controllers.dnn.dataset import ShardedDataset
    from cryo_gym.controllers.dnn.features import FeatureSpec
    from cryo_gym.controllers.dnn.model import DNNModel, name_mismatch
    from cryo_gym.controllers.hierarchy.agents import stage_cost
    from cryo_gym.controllers.hierarchy.controller import hierarchy_nmpc
    from cryo_gym.controllers.nmpc.problem import ProblemData
    from cryo_gym.plant import ColdBoxPlant

    if not 1 <= args.n <= 100_000:
        raise OptionError(f"--n must be in [1, 100000], got {args.n}")
    path = resolve_model(args.model)
    try:
        model = DNNModel.load(path)
    except (FileNotFoundError, ValueError) as err:
        raise OptionError(f"--model: {err}") from err
    if args.seed < 0:
        raise OptionError(f"--seed must be >= 0, got {args.seed}")
    data_dir = args.data or model.meta.get("data_dir")
    if data_dir and not args.data and not Path(data_dir).is_dir():
        data_dir = None  # the model's data set is not on this machine: closed-loop runs
    if data_dir:
        try:
            ds = ShardedDataset(data_dir)
            layout = data_features(ds, ds.manifest())  # the data's input names, checked below
            data = ds.load(require=("z", "success"))
        except (FileNotFoundError, ValueError) as err:
            raise OptionError(f"--data: {err}") from err
        bad = name_mismatch("input_names", model.meta.get("input_names"), layout["input_names"])
        if bad is not None:
            raise OptionError(f"--data: {data_dir} is not this model's data: {bad}")
    plant = ColdBoxPlant(cv156_mode="pi")
    N = int(model.meta.get("N") or 6)
    spec = FeatureSpec.for_subsystem(plant.subsystems["S1"], N)
    mismatch = name_mismatch("input_names", model.meta.get("input_names"),
                             spec.input_feature_names)  # fmt: skip
    if mismatch is not None:
        raise OptionError(f"--model: {path} does not fit S1 of this plant: {mismatch}")
    if not data_dir:
        data = closed_loop_instances(model, args.n, args.seed, progress=not args.json)
    if data["z"].ndim != 2 or data["z"].shape[1] != spec.n_in:
        raise OptionError(f"--data: {data_dir}: z has shape {data['z'].shape}, the model "
                          f"takes {spec.n_in} inputs")  # fmt: skip
    # The fast gradient on S1's local problem of the model's data: CV155 from the model's
    # lower output bound (25 % for data of the hierarchy's defaults, 45 % for plain data).
    cv = [i for i, n in enumerate(spec.output_feature_names) if n.endswith(":CV155")]
    cv155_min = float(np.min(model.u_lo[cv]))
    step = float(model.meta.get("step") or 10.0)
    nmpc = hierarchy_nmpc(plant, "S1", N, step, None, cv155_min, 0.0)
    pred = nmpc.problem.prediction
    rng = np.random.default_rng(0)
    ok = np.flatnonzero(data["success"])
    idx = rng.choice(ok, size=min(args.n, ok.size), replace=False)
    t_dnn, t_fg, ratios = [], [], []
    for i in idx:
        z = data["z"][i]
        r, x, v, d = spec.split(z)
        for _ in range(3):  # the median of 3 calls per instance: one evaluation's cost
            t0 = time.perf_counter()
            u = model(z)
            t_dnn.append(time.perf_counter() - t0)
        sol = nmpc.solve(ProblemData(x, r, v, d), None, "fast_gradient")
        t_fg.append(sol.time_s)
        p = pred.predict(x, spec.profile(u), v, d)
        ratios.append(stage_cost("S1", p.y, r) / max(sol.J, 1e-12))
    us = np.array(t_dnn) * 1e6
    fg = np.array(t_fg) * 1e6
    rec = {
        "model": str(path), "n": int(idx.size), "cv155_min": cv155_min,
        "instances": "data" if data_dir else "closed-loop",
        "data": str(data_dir) if data_dir else None,
        "closed_loop": data.get("source"),
        "inference_us_median": float(np.median(us)), "inference_us_max": float(np.max(us)),
        "fast_gradient_us_median": float(np.median(fg)),
        "fast_gradient_us_max": float(np.max(fg)),
        "speedup_median": float(np.median(fg) / np.median(us)),
    }  # fmt: skip
    # over the instances where the fast gradient returned a finite cost
    rec["J_loc_ratio_dnn_vs_fg_median"] = float(np.nanmedian(ratios))
    rec["J_loc_ratio_dnn_vs_fg_mean"] = float(np.nanmean(ratios))
    return rec


def compare_command(args: argparse.Namespace) -> dict[str, Any]:
    """The closed-loop comparison of the paper's section 5
    (``cryo_gym.evaluation.bench.dnn_compare``)."""
    from cryo_gym.controllers.dnn.model import DNNModel
    from cryo_gym.evaluation.bench.dnn_compare import RUNS, compare
    from cryo_gym.scenarios import ScenarioError, get_scenario

    if not 1 <= args.jobs <= 3:
        raise OptionError(f"--jobs must be in [1, 3], got {args.jobs}")
    try:
        check_backend_args(args.backend, args.address)
    except ValueError as err:
        raise OptionError(str(err)) from err
    if args.backend == "ray":
        from cryo_gym.extras import require

        require("ray", "dnn compare --backend ray")
    if args.seed < 0:
        raise OptionError(f"--seed must be >= 0, got {args.seed}")
    longest = max(period for _name, period in RUNS)  # every run makes at least one step
    in_range("--episode-length", args.episode_length, longest, 1e5, "s")
    try:
        get_scenario(args.scenario)
    except ScenarioError as err:
        raise OptionError(f"--scenario: {err}") from err
    if args.model:
        try:
            DNNModel.load(args.model)
        except (FileNotFoundError, ValueError) as err:
            raise OptionError(f"--model: {err}") from err
    writable_folder("--out", args.out)
    if args.figures is not None:
        writable_folder("--figures", args.figures)
    return compare(scenario=args.scenario, model=args.model, out=args.out,
                   figures=args.figures, seed=args.seed, episode_length=args.episode_length,
                   jobs=args.jobs, progress=not args.no_progress, backend=args.backend,
                   address=args.address, fresh=args.fresh)  # fmt: skip


# -- dnn export -----------------------------------------------------------------------------------
def add_export_parser(dsub: Any) -> None:
    """``cryo-gym dnn export --format onnx|st [--model NAME|PATH] --out DIR [--n N]
    [--seed S] [--json]``: the model as ``DIR/<model>.onnx`` or ``DIR/<model>.st``
    (IEC 61131-3 Structured Text), checked against the Python model on N inputs drawn in
    its training input box (``cryo_gym.controllers.dnn.export``)."""
    ex = dsub.add_parser("export", help="the model as ONNX or IEC 61131-3 Structured Text, "
                         "checked against the Python model")  # fmt: skip
    ex.add_argument("--format", required=True, choices=["onnx", "st"],
                    help="onnx (onnxruntime checks it) or st (Structured Text, checked by "
                    "its translation to C, compiled and run)")  # fmt: skip
    ex.add_argument("--model", help="model file or shipped name (default: nn-2-25)")
    ex.add_argument("--out", required=True, help="folder for the exported file")
    ex.add_argument("--n", type=int, default=10_000,
                    help="validation inputs of the check [1, 1000000]")  # fmt: skip
    ex.add_argument("--seed", type=int, default=0, help="seed of the validation inputs >= 0")
    ex.add_argument("--json", action="store_true", help="print one JSON object")


def export_command(args: argparse.Namespace) -> dict[str, Any]:
    """Export and check; returns the record of ``cryo_gym.controllers.dnn.export.export`` with the
    model's path and size."""
    from cryo_gym.controllers.dnn.controller import resolve_model
    from cryo_gym.controllers.dnn.export import export
    from cryo_gym.controllers.dnn.model import DNNModel

    if not 1 <= args.n <= 1_000_000:
        raise OptionError(f"--n must be in [1, 1000000], got {args.n}")
    if args.seed < 0:
        raise OptionError(f"--seed must be >= 0, got {args.seed}")
    path = resolve_model(args.model)
    try:
        model = DNNModel.load(path)
    except (FileNotFoundError, ValueError) as err:
        raise OptionError(f"--model: {err}") from err
    if args.format == "onnx":
        try:
            import onnx  # noqa: F401
            import onnxruntime  # noqa: F401
        except ImportError as err:
            raise OptionError(
                f"--format onnx needs the packages onnx and onnxruntime ({err}): "
                "pip install 'cryo-gym[dnn]'"
            ) from err
    out = writable_folder("--out", args.out)
    rec = export(model, args.format, out, path.stem, source=path.name, n=args.n, seed=args.seed)
    if not rec["checked"]:
        print(f"cryo-gym dnn export: warning: {rec['path']} is not checked: {rec['reason']}",
              file=sys.stderr)  # fmt: skip
    return {"model": str(path), "model_bytes": path.stat().st_size, **rec}


COMMANDS = {
    "generate": generate_command,
    "train": train_command,
    "table2": table2_command,
    "bench": bench_command,
    "compare": compare_command,
    "export": export_command,
}


def dnn_command(args: argparse.Namespace) -> dict[str, Any]:
    """Run ``cryo-gym dnn <subcommand>``; returns its JSON record."""
    return COMMANDS[args.dnn_command](args)


def print_dnn(rec: dict[str, Any]) -> None:
    if "runs" in rec and "table" in rec:  # dnn compare
        print(rec["table"])
        print(f"written to {rec['out']}/ (compare.md, compare.json); figures:")
        for p in rec["figures"].values():
            print(f"  {p}")
    elif "rows" in rec:
        print(markdown_table2(rec))
        for p in rec.get("models", []):
            print(f"saved {p}")
    else:
        for k, v in rec.items():
            print(f"{k}: {v:.6g}" if isinstance(v, float) else f"{k}: {v}")
