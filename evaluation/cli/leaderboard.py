"""``cryo-gym leaderboard``: the parser and the command (dispatched from
``cryo_gym.evaluation.cli.commands``)."""

from __future__ import annotations

import argparse
from typing import Any

from cryo_gym.evaluation.cli.options import OptionError, add_executor_options, writable_folder
from cryo_gym.evaluation.leaderboard import (
    DEFAULT_SCENARIOS,
    DEFAULT_SEEDS,
    QUICK_SCENARIOS,
    QUICK_SEEDS,
)


def add_leaderboard_parser(sub: Any) -> None:
    """Add ``leaderboard`` to the ``cryo-gym`` subparsers."""
    lb = sub.add_parser(
        "leaderboard",
        help="every controller on every scenario and seed: one table",
        description="Run every (controller, scenario, seed) in a process pool through the "
        "same runner as `cryo-gym run`, and write leaderboard.md, leaderboard.json and "
        "leaderboard.png to --out (docs/leaderboard.md). Lists are separated by spaces.",
    )
    lb.add_argument(
        "--controllers", nargs="+", metavar="NAME", help="default: every registered controller"
    )
    lb.add_argument(
        "--rl",
        nargs="+",
        default=[],
        metavar="DIR",
        help="add trained policies (rl train --out folders) as rl:DIR rows",
    )
    lb.add_argument(
        "--trust-pickle",
        action="store_true",
        help="for --rl: also read SB3's pickles (model.zip, vecnormalize.pkl) of folders "
        "without policy.npz; a pickle runs any code planted in it (docs/rl.md)",
    )
    lb.add_argument(
        "--scenarios",
        nargs="+",
        metavar="NAME|FILE",
        help=f"default: {' '.join(DEFAULT_SCENARIOS)}",
    )
    lb.add_argument(
        "--seeds",
        nargs="+",
        type=int,
        metavar="N",
        help=f"default: {' '.join(map(str, DEFAULT_SEEDS))}",
    )
    lb.add_argument(
        "--quick",
        action="store_true",
        help=f"subset: scenarios {' '.join(QUICK_SCENARIOS)}, seed "
        f"{' '.join(map(str, QUICK_SEEDS))} (explicit lists win)",
    )
    lb.add_argument("--workers", type=int, help="processes [1, 64] (default: the CPU count)")
    add_executor_options(lb)
    lb.add_argument("--dt", type=float, default=2.0, help="control period, s [0.01, 600]")
    lb.add_argument("--episode-length", type=float, help="s (default: each scenario's)")
    lb.add_argument("--out", default="out/leaderboard", help="output folder")
    lb.add_argument("--no-progress", action="store_true", help="no progress bar")
    lb.add_argument("--json", action="store_true", help="print one JSON object with rows")


def leaderboard_command(args: argparse.Namespace) -> dict[str, Any]:
    """Run ``cryo-gym leaderboard``; returns the JSON record."""
    from cryo_gym.evaluation.leaderboard import default_controllers, run_leaderboard

    controllers = list(args.controllers or default_controllers())
    controllers += [f"rl:{d}" for d in args.rl]
    scenarios = args.scenarios or (list(QUICK_SCENARIOS) if args.quick else None)
    seeds = args.seeds or (list(QUICK_SEEDS) if args.quick else None)
    if args.trust_pickle and not any(c.startswith("rl:") for c in controllers):
        raise OptionError("--trust-pickle applies to rl:DIR rows (--rl) only")
    if args.address is not None and args.backend != "ray":
        raise OptionError("--address: a Ray cluster address needs backend ray (--backend ray)")
    if args.out is not None:
        writable_folder("--out", args.out)  # the option's own name in the message
    try:
        return run_leaderboard(
            controllers,
            scenarios,
            seeds,
            workers=args.workers,
            out=args.out,
            dt=args.dt,
            episode_length=args.episode_length,
            progress=not args.no_progress,
            backend=args.backend,
            address=args.address,
            fresh=args.fresh,
            imports=args.imports,
            trust_pickle=args.trust_pickle,
        )
    except ValueError as err:
        raise OptionError(str(err)) from err


def print_leaderboard(rec: dict[str, Any]) -> None:
    from cryo_gym.evaluation.leaderboard import markdown_table

    print(markdown_table(rec))
    if "files" in rec:
        print(f"\nwritten: {', '.join(rec['files'].values())}")


__all__ = ["add_leaderboard_parser", "leaderboard_command", "print_leaderboard"]
