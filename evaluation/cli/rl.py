"""``cryo-gym rl train``: the parser and the command (dispatched from
``evaluation.cli.commands``)."""

from __future__ import annotations

import argparse
from typing import Any

from controllers.rl.hyperparams import ALGOS
from controllers.rl.train import DEFAULT_SCENARIOS
from evaluation.cli.options import OptionError


def add_rl_parser(sub: Any) -> None:
    """Add ``rl`` (with its ``train`` subcommand) to the ``cryo-gym`` subparsers."""
    rl = sub.add_parser("rl", help="reinforcement learning with Stable-Baselines3")
    rl_sub = rl.add_subparsers(dest="rl_command", required=True)
    tr = rl_sub.add_parser(
        "train",
        help="train PPO, SAC or TD3 on CryoColdBox-v0",
        description="Train an SB3 agent on a mix of scenarios (each sub-env cycles through "
        "them), actions rescaled to [-1, 1], observations normalised by VecNormalize, "
        "hyperparameters from an rl-zoo3-format YAML file. Writes policy.npz and "
        "vecnormalize.json (read by rl:DIR, no pickles), SB3's model.zip and vecnormalize.pkl, "
        "config.json, monitor/, eval.csv and learning_curves.png to --out; "
        "evaluate with `cryo-gym run --controller rl:DIR` (docs/rl.md).",
    )
    tr.add_argument("--algo", required=True, choices=ALGOS, help="algorithm")
    tr.add_argument("--timesteps", type=int, help="env steps [1, 1e9] (default: the file's)")
    tr.add_argument("--seed", type=int, default=0, help="seed of the agent and envs (0)")
    tr.add_argument("--n-envs", type=int, help="vectorised envs [1, 64] (default: the file's)")
    tr.add_argument(
        "--scenario",
        nargs="+",
        default=list(DEFAULT_SCENARIOS),
        metavar="NAME|FILE",
        help=f"training scenarios (default {' '.join(DEFAULT_SCENARIOS)})",
    )
    tr.add_argument("--out", help="output folder (default runs/ALGO)")
    tr.add_argument(
        "--hyperparams",
        metavar="YAML",
        help="rl-zoo3-format file (default: the one shipped for --algo)",
    )
    tr.add_argument(
        "--tensorboard",
        action="store_true",
        help="write TensorBoard logs to OUT/tensorboard (needs tensorboard)",
    )
    tr.add_argument(
        "--eval-scenario",
        default="paper-pulses",
        help="scenario of the periodic evaluation (default paper-pulses)",
    )
    tr.add_argument(
        "--eval-freq",
        type=int,
        help="env steps between evaluations (default timesteps/10; 0: end only)",
    )
    tr.add_argument(
        "--max-wall-time",
        type=float,
        metavar="S",
        help="stop and save after S wall seconds, even before --timesteps",
    )
    tr.add_argument("--threads", type=int, default=1, help="torch CPU threads [1, 64] (1)")
    tr.add_argument("--no-progress", action="store_true", help="no progress bar")
    tr.add_argument("--json", action="store_true", help="print the config record as JSON")


def rl_command(args: argparse.Namespace) -> dict[str, Any]:
    """Run ``cryo-gym rl train``; returns the record saved as config.json."""
    from controllers.rl.train import train
    from evaluation.runner import score

    try:
        return train(
            args.algo,
            timesteps=args.timesteps,
            seed=args.seed,
            n_envs=args.n_envs,
            scenarios=args.scenario,
            out=args.out or f"runs/{args.algo}",
            hyperparams=args.hyperparams,
            tensorboard=args.tensorboard,
            progress=not args.no_progress,
            eval_scenario=args.eval_scenario,
            eval_freq=args.eval_freq,
            threads=args.threads,
            max_wall_time=args.max_wall_time,
            scorer=score,
        )
    except ValueError as err:
        raise OptionError(str(err)) from err


def print_rl(rec: dict[str, Any]) -> None:
    """The training record as text."""
    ev = rec["final_eval"]
    print(
        f"{rec['algo']}: {rec['timesteps_done']} steps in {rec['wall_time_s']:.0f} s "
        f"({rec['steps_per_s']:.0f} steps/s), {rec['n_episodes']} training episodes, "
        f"{rec['n_episodes_terminated']} left the domain"
    )
    print(
        f"  {rec['eval_scenario']}: J_c_cl {ev['J_c_cl']:.6g} (pi {rec['eval_pi_J_c_cl']:.6g}), "
        f"terminated {ev['terminated']} ({ev['termination_reason']}), "
        f"survived {ev['survived_s']:g} s"
    )
    print(
        f"  saved to {rec['learning_curves'].rsplit('/', 1)[0]}; curves: {rec['learning_curves']}"
    )


__all__ = ["add_rl_parser", "print_rl", "rl_command"]
