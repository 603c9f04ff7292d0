"""The ``cryo-gym`` command line: one parser, each subcommand in its own module.

Subcommands:
  run               a controller on a scenario, scored with J_c_cl (``run``)
  steady-state      a steady state that holds the bath level (``steady_state``)
  bench-env         environment steps per second (``bench``)
  bench-plant       real-time factor of the coupled plant (``bench``)
  solver-benchmark  truncated fast gradient against IPOPT on a local NMPC, paper Table 3
  rl train          train PPO / SAC / TD3 with Stable-Baselines3 (``rl``)
  leaderboard       every controller on every scenario and seed (``leaderboard``)
  dnn               DNN imitation of S1's NMPC: generate, train, table2, bench, compare (``dnn``)
  observe           the heat-load and state estimator beside a controller (``observe``)
  robustness        J_c_cl over seeds and load shifts (``cryo_gym.evaluation.robustness``)
  hierarchy-benchmark  the hierarchy against PI and decentralised NMPC (its own module)

Every value in JSON output is SI (Pa, K, kg/s, W, J/kg; openings and level in %).
Exit status: 0 done; 2 a bad option value (the message names the option and its valid
range), a request that has no answer in range (``steady-state``: no steady state holds the
level with the unknown inside its range), or an output file that cannot be written
(checked before running); 1 a solver failure, or a run whose controller failed more than
``cryo_gym.evaluation.runner.FAILED_UPDATE_SHARE`` of its updates (the record is printed first,
``controller_failed: true``).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable, Sequence
from typing import Any

import cryo_gym.evaluation.cli.bench as bench
import cryo_gym.evaluation.cli.dnn as dnn
import cryo_gym.evaluation.cli.leaderboard as leaderboard
import cryo_gym.evaluation.cli.observe as observe
import cryo_gym.evaluation.cli.rl as rl
import cryo_gym.evaluation.cli.run as run
import cryo_gym.evaluation.cli.steady_state as steady_state
from cryo_gym import jsonio
from cryo_gym.evaluation.cli.options import OptionError
from cryo_gym.evaluation.runner import FAILED_UPDATE_SHARE
from cryo_gym.extras import MissingExtraError

Command = tuple[Callable[[argparse.Namespace], dict[str, Any]], Callable[[dict[str, Any]], None]]

COMMANDS: dict[str, Command] = {  # subcommand -> (run it and return the record, print it)
    "steady-state": (steady_state.command, steady_state.print_record),
    "run": (run.command, run.print_record),
    "solver-benchmark": (bench.solver_benchmark_command, bench.print_solver_benchmark),
    "bench-env": (bench.bench_env_command, bench.print_bench_env_record),
    "bench-plant": (bench.bench_plant_command, bench.print_bench_plant_record),
    "rl": (rl.rl_command, rl.print_rl),
    "leaderboard": (leaderboard.leaderboard_command, leaderboard.print_leaderboard),
    "dnn": (dnn.dnn_command, dnn.print_dnn),
    "observe": (observe.command, observe.print_record),
}


FORWARDED = {  # subcommand -> module whose main(argv, prog) takes the rest of the line
    "robustness": "cryo_gym.evaluation.robustness",
    "hierarchy-benchmark": "cryo_gym.evaluation.hierarchy_benchmark",
}


def parser() -> argparse.ArgumentParser:
    """The ``cryo-gym`` argument parser with every subcommand."""
    ap = argparse.ArgumentParser(prog="cryo-gym", description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)
    steady_state.add_parser(sub)
    run.add_parser(sub)
    bench.add_parsers(sub)
    rl.add_rl_parser(sub)
    leaderboard.add_leaderboard_parser(sub)
    dnn.add_parser(sub)
    observe.add_parser(sub)
    for name, module in FORWARDED.items():
        fw = sub.add_parser(name, add_help=False, help=f"{module} (its options: {name} -h)")
        fw.add_argument("args", nargs=argparse.REMAINDER)
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``cryo-gym`` console script; returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in FORWARDED:
        module = importlib.import_module(FORWARDED[argv[0]])
        return int(module.main(argv[1:], prog=f"cryo-gym {argv[0]}"))
    args = parser().parse_args(argv)
    command, printer = COMMANDS[args.command]
    try:
        rec = command(args)
        if args.json:
            print(jsonio.dumps(rec))
        else:
            printer(rec)
        if isinstance(rec, dict) and rec.get("controller_failed"):
            print(
                f"cryo-gym {args.command}: failed: the controller failed "
                f"{rec['failed_updates']} of {rec['updates']} updates (more than "
                f"{FAILED_UPDATE_SHARE:.0%}): J_c_cl scores its fallback, not the controller",
                file=sys.stderr,
            )
            return 1
    except (OptionError, MissingExtraError) as err:
        print(f"cryo-gym {args.command}: error: {err}", file=sys.stderr)
        return 2
    except RuntimeError as err:
        print(f"cryo-gym {args.command}: failed: {err}", file=sys.stderr)
        return 1
    return 0


__all__ = ["COMMANDS", "FORWARDED", "main", "parser"]
