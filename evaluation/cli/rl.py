"""``cryo-gym rl train``: the parser and the command (dispatched from
``cryo_gym.evaluation.cli.commands``)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from cryo_gym.controllers.rl.hyperparams import ALGOS
from cryo_gym.controllers.rl.scenarios import VALIDATION_SCENARIOS
from cryo_gym.controllers.rl.train import DEFAULT_SCENARIOS
from cryo_gym.controllers.rl.vec import VEC_ENVS
from cryo_gym.evaluation.cli.options import OptionError, writable_folder
from cryo_gym.fileio import quote

SAVED = ("config.json", "policy.npz", "model.zip")


def add_rl_parser(sub: Any) -> None:
    """Add ``rl`` (with its ``train`` subcommand) to the ``cryo-gym`` subparsers."""
    rl = sub.add_parser("rl", help="reinforcement learning with Stable-Baselines3")
    rl_sub = rl.add_subparsers(dest="rl_command", required=True)
    tr = rl_sub.add_parser(
        "train",
        help="train PPO, SAC or TD3 on CryoColdBoxNormalized-v0",
        description="Train an SB3 agent on CryoColdBoxNormalized-v0 (the batched env by "
        "default; env i runs training scenario i mod their number), optionally as residual "
        "actions around a PI, observations normalised by VecNormalize, hyperparameters from "
        "an rl-zoo3-format YAML file. Writes policy.npz and vecnormalize.json (read by "
        "rl:DIR, no pickles), best/ (the best policy on the validation scenarios), SB3's "
        "model.zip and vecnormalize.pkl, config.json, monitor/, eval.csv and "
        "learning_curves.png to --out; evaluate with `cryo-gym run --controller rl:DIR` "
        "(docs/rl.md).",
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
    tr.add_argument("--out", help="output folder (default runs/ALGO; checked before training)")
    tr.add_argument("--force", action="store_true",
                    help="overwrite a policy already saved in --out")  # fmt: skip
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
        nargs="+",
        default=list(VALIDATION_SCENARIOS),
        metavar="NAME|FILE",
        help="validation scenarios of the periodic evaluation and the best-policy checkpoint "
        f"(default {' '.join(VALIDATION_SCENARIOS)}; never a scoring scenario)",
    )
    tr.add_argument(
        "--vec-env",
        choices=VEC_ENVS,
        default="batched",
        help="the vector env: the native batched env in one process (default), SB3's "
        "DummyVecEnv or SubprocVecEnv of single envs",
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
    from cryo_gym.controllers.rl.train import train
    from cryo_gym.evaluation.runner import score

    out = args.out or f"runs/{args.algo}"
    saved = [f for f in SAVED if (Path(out) / f).exists()]
    if saved and not args.force and Path(out).is_dir():
        raise OptionError(f"--out: {quote(out)} holds a saved policy ({', '.join(saved)}); "
                          "--force overwrites it, or give another --out")  # fmt: skip
    writable_folder("--out", out)
    try:
        return train(
            args.algo,
            timesteps=args.timesteps,
            seed=args.seed,
            n_envs=args.n_envs,
            scenarios=args.scenario,
            out=out,
            hyperparams=args.hyperparams,
            tensorboard=args.tensorboard,
            progress=not args.no_progress,
            eval_scenarios=args.eval_scenario,
            vec_env=args.vec_env,
            eval_freq=args.eval_freq,
            threads=args.threads,
            max_wall_time=args.max_wall_time,
            scorer=score,
        )
    except ValueError as err:
        raise OptionError(str(err)) from err


def print_rl(rec: dict[str, Any]) -> None:
    """The training record as text."""
    print(
        f"{rec['algo']}: {rec['timesteps_done']} steps in {rec['train_time_s']:.0f} s of "
        f"training ({rec['steps_per_s']:.0f} steps/s, {rec['vec_env']} vec env), "
        f"{rec['n_episodes']} training episodes, {rec['n_episodes_terminated']} left the domain"
    )
    ev, best, pi = rec["final_eval"], rec["best_eval"], rec["eval_pi"]
    if ev is not None:
        for r in ev["rows"]:
            ref = f" (pi {pi['J_c_cl'][r['scenario']]:.6g})" if pi else ""
            print(
                f"  {r['scenario']}: final J_c_cl {r['J_c_cl']:.6g}{ref}, terminated "
                f"{r['terminated']} ({r['termination_reason']}), survived {r['survived_s']:g} s"
            )
    if best is not None:
        print(f"  best validation score {best['score']:.6g} at {best['timesteps']} steps, in "
              f"{best['folder']}/")  # fmt: skip
    print(
        f"  saved to {rec['learning_curves'].rsplit('/', 1)[0]}; curves: {rec['learning_curves']}"
    )


__all__ = ["add_rl_parser", "print_rl", "rl_command"]
