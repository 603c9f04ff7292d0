"""``cryo-gym dnn``: the DNN imitation of S1's local NMPC from the command line.

  cryo-gym dnn train  --data DIR [--arch 1x25|2x25|3x25|all] [--epochs N] [--seed S]
                      [--val-fraction F] [--threads K] [--out DIR] [--json]
  cryo-gym dnn table2 [--models DIR] [--json]

``train`` fits one network (or the three of Table 2 with ``--arch all``) on the successful
samples of a data set written by ``dnn generate`` and saves ``nn-<L>-<H>.npz`` in ``--out``
with the architecture, scaling, input/output names and the data set's manifest hash.
``table2`` prints the paper's Table 2 from the model files in ``--models``: markdown, or
with ``--json`` one object with ``rows``, each with ``structure``, ``architecture``,
``val_mse``, ``train_time_s``, ``n_train``, ``n_val``, ``epochs``.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from controllers.dnn.train import STRUCTURES, parse_arch

DEFAULT_MODELS = Path("out/dnn/models")


class DNNOptionError(ValueError):
    """A ``cryo-gym dnn`` option out of its range (exit status 2)."""


def add_parser(sub: Any) -> None:
    """Add ``dnn`` and its subcommands to the ``cryo-gym`` parser's subparsers."""
    dn = sub.add_parser("dnn", help="DNN imitation of S1's local NMPC (paper, section 4)")
    dsub = dn.add_subparsers(dest="dnn_command", required=True)

    tr = dsub.add_parser("train", help="train NN-L-25 networks by RPROP (Table 2)")
    tr.add_argument("--data", required=True, help="data set folder (from dnn generate)")
    tr.add_argument("--arch", default="2x25", help="1x25, 2x25, 3x25, LxH, or all")
    tr.add_argument("--epochs", type=int, default=10_000, help="RPROP epochs [1, 1e6]")
    tr.add_argument("--seed", type=int, default=0, help="split and initialisation seed >= 0")
    tr.add_argument("--val-fraction", type=float, default=0.5, help="validation share (0, 1)")
    tr.add_argument("--threads", type=int, default=0, help="torch threads (0: default)")
    tr.add_argument("--out", default=str(DEFAULT_MODELS), help="folder for the model files")
    tr.add_argument("--no-progress", action="store_true")
    tr.add_argument("--json", action="store_true", help="print one JSON object")

    t2 = dsub.add_parser("table2", help="the paper's Table 2 from trained model files")
    t2.add_argument("--models", default=str(DEFAULT_MODELS), help="folder of nn-*.npz files")
    t2.add_argument("--json", action="store_true", help="print one JSON object")


def model_filename(hidden: tuple[int, ...]) -> str:
    return (
        f"nn-{len(hidden)}-{hidden[0]}.npz"
        if len(set(hidden)) == 1
        else ("nn-" + "-".join(map(str, hidden)) + ".npz")
    )


def train_command(args: argparse.Namespace) -> dict[str, Any]:
    """Train and save; returns {"models": [...], "rows": [...]}."""
    import numpy as np

    from controllers.dnn.dataset import ShardedDataset
    from controllers.dnn.train import TrainConfig, train

    if not 1 <= args.epochs <= 1_000_000:
        raise DNNOptionError(f"--epochs must be in [1, 1e6], got {args.epochs}")
    if args.seed < 0:
        raise DNNOptionError(f"--seed must be >= 0, got {args.seed}")
    if not 0 < args.val_fraction < 1:
        raise DNNOptionError(f"--val-fraction must be in (0, 1), got {args.val_fraction}")
    if args.threads < 0:
        raise DNNOptionError(f"--threads must be >= 0, got {args.threads}")
    try:
        archs = list(STRUCTURES.values()) if args.arch == "all" else [parse_arch(args.arch)]
    except ValueError as err:
        raise DNNOptionError(str(err)) from err
    ds = ShardedDataset(args.data)
    try:
        manifest = ds.manifest()
        data = ds.load()
    except (FileNotFoundError, ValueError) as err:
        raise DNNOptionError(f"--data: {err}") from err
    if not manifest.get("complete"):
        raise DNNOptionError(
            f"--data: {args.data} is incomplete ({len(manifest['shards'])} of "
            f"{manifest['n_episodes']} episodes): run dnn generate again to finish it"
        )
    ok = np.asarray(data["success"], bool)
    spec = manifest["config"]["features"]
    meta = {
        "subsystem": manifest["config"].get("subsystem", "S1"),
        "N": manifest["config"].get("N"),
        "input_names": spec["input_names"],
        "output_names": spec["output_names"],
        "data_hash": manifest["hash"],
        "data_dir": str(Path(args.data).resolve()),
    }
    rows, paths = [], []
    for hidden in archs:
        cfg = TrainConfig(hidden=hidden, epochs=args.epochs, val_fraction=args.val_fraction,
                          seed=args.seed, threads=args.threads)  # fmt: skip
        model, rec = train(
            data["z"][ok], data["u"][ok], cfg, np.asarray(spec["u_lo"]), np.asarray(spec["u_hi"]),
            meta=meta, progress=not args.no_progress,
        )  # fmt: skip
        path = model.save(Path(args.out) / model_filename(hidden))
        paths.append(str(path))
        rows.append(table_row(model))
    return {"models": paths, "rows": rows, "n_failed_excluded": int(np.count_nonzero(~ok))}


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
    }


def table2_command(args: argparse.Namespace) -> dict[str, Any]:
    from controllers.dnn.model import DNNModel

    files = sorted(Path(args.models).glob("nn-*.npz"))
    if not files:
        raise DNNOptionError(f"--models: no nn-*.npz model files in {args.models}")
    rows = []
    for f in files:
        try:
            rows.append({**table_row(DNNModel.load(f)), "file": str(f)})
        except ValueError as err:
            raise DNNOptionError(f"--models: {err}") from err
    return {"rows": rows}


def markdown_table2(rec: dict[str, Any]) -> str:
    lines = [
        "| Structure | NN architecture | validation MSE | training time | samples (train / val) "
        "| epochs |",
        "|---|---|---|---|---|---|",
    ]
    for r in rec["rows"]:
        lines.append(
            f"| {r['structure']} | {r['architecture']} | {r['val_mse']:.4f} | "
            f"{r['train_time_s']:.0f} s | {r['n_train']:,} / {r['n_val']:,} | {r['epochs']} |"
        )
    return "\n".join(lines)


COMMANDS = {"train": train_command, "table2": table2_command}


def dnn_command(args: argparse.Namespace) -> dict[str, Any]:
    """Run ``cryo-gym dnn <subcommand>``; returns its JSON record."""
    return COMMANDS[args.dnn_command](args)


def print_dnn(rec: dict[str, Any]) -> None:
    print(markdown_table2(rec))
    for p in rec.get("models", []):
        print(f"saved {p}")
