"""``cryo-gym bench-env``, ``bench-plant`` and ``solver-benchmark``: the speed benchmarks
(``cryo_gym.evaluation.bench``), text or --json."""

from __future__ import annotations

import argparse
from typing import Any

from cryo_gym.evaluation.cli.options import OptionError, in_range
from cryo_gym.fileio import quote
from cryo_gym.signals import CONTROL_PERIOD_RANGE


def add_parsers(sub: Any) -> None:
    """Add ``bench-env``, ``solver-benchmark`` and ``bench-plant`` to the subparsers."""
    be = sub.add_parser("bench-env", help="environment steps per second")
    be.add_argument("--steps", type=int, default=300, help="steps per run [10, 1e5]")
    be.add_argument("--runs", type=int, default=5, help="runs, the median is reported [1, 50]")
    be.add_argument(
        "--n-envs",
        default="1,8,64",
        help="batch sizes K of the native batched env, comma-separated, each in [1, 4096] "
        "(default 1,8,64); 'none' skips it",
    )
    be.add_argument("--sync-envs", type=int, default=4,
                    help="envs of the gymnasium make_vec sync comparison [1, 64]")  # fmt: skip
    be.add_argument("--parallel", choices=["serial", "thread", "simd"], default="simd",
                    help="map of the batched env's plant calls: simd (default: lane-parallel "
                    "C, 8 plants per vector instruction, bitwise the serial map), CasADi's "
                    "serial map, or its thread map (2 workers)")  # fmt: skip
    be.add_argument("--jacobian-across-steps", type=int, default=None, metavar="N",
                    help="batched envs with the opt-in W^-1 every N sub-steps across "
                    "control steps [1, 1000] (not the single env's trajectory)")  # fmt: skip
    be.add_argument("--dt", type=float, default=2.0, help="control period, s [0.01, 600]")
    be.add_argument("--json", action="store_true", help="print one JSON object")

    sb = sub.add_parser(
        "solver-benchmark",
        help="truncated fast gradient against IPOPT on a local NMPC (paper Table 3)",
    )
    sb.add_argument("--subsystem", choices=["S1", "S4"], default="S1")
    sb.add_argument("--n-data", type=int, default=500, help="instances [1, 100000]")
    sb.add_argument("--n-converged", type=int, default=30,
                    help="instances also solved by converged IPOPT [0, n-data]")  # fmt: skip
    sb.add_argument("--seed", type=int, default=0, help="instance seed [0, 2^63)")
    sb.add_argument("--pg-tol", type=float, default=None,
                    help="fast gradient's projected-gradient stopping tolerance, relative "
                         "[0, 1]; 0: always N_max iterations (default per subsystem)")  # fmt: skip
    sb.add_argument("--n-max", type=int, default=None,
                    help="fast gradient's iteration budget N_max [1, 1000] of the first row "
                         "(default per subsystem: S1 40, S4 50)")  # fmt: skip
    sb.add_argument(
        "--scaling",
        choices=["jacobi", "none"],
        default=None,
        help="fast gradient's decision scaling (default per subsystem)",
    )
    sb.add_argument("--clock-probe-s", type=float, default=5.0,
                    help="seconds spinning on the clock after the timed solves to measure the "
                         "machine's own stalls, key clock_gaps [0, 600]; 0: none")  # fmt: skip
    sb.add_argument("--json", action="store_true", help="print one JSON object")
    sb.add_argument("--no-progress", action="store_true")

    bp = sub.add_parser("bench-plant", help="real-time factor of the coupled plant")
    bp.add_argument("--seconds", type=float, default=600.0, help="simulated s per run [10, 1e5]")
    bp.add_argument("--runs", type=int, default=5, help="runs, the median is reported [1, 50]")
    bp.add_argument("--dt", type=float, default=1.0, help="step, s [0.01, 10]")
    bp.add_argument(
        "--cells", default="", help="also measure these exchanger cell counts, e.g. 2,3,4,6"
    )
    bp.add_argument("--json", action="store_true", help="print one JSON object")


def bench_plant_command(args: argparse.Namespace) -> dict[str, Any]:
    """Run ``cryo-gym bench-plant``; returns the JSON record."""
    from cryo_gym.evaluation.bench.plant import bench_plant

    in_range("--seconds", args.seconds, 10.0, 1e5, "s")
    in_range("--runs", args.runs, 1, 50, "")
    in_range("--dt", args.dt, CONTROL_PERIOD_RANGE[0], 10.0, "s")
    try:
        cells = [int(c) for c in args.cells.split(",") if c.strip()]
    except ValueError:
        msg = f"--cells must be a comma-separated list of integers, got {quote(args.cells)}"
        raise OptionError(msg) from None
    if any(not 1 <= c <= 40 for c in cells):
        raise OptionError(f"--cells must be in [1, 40], got {quote(args.cells)}")
    return bench_plant(seconds=args.seconds, runs=args.runs, dt=args.dt, cells=cells)


def bench_env_command(args: argparse.Namespace) -> dict[str, Any]:
    """Run ``cryo-gym bench-env``; returns the JSON record."""
    from cryo_gym.evaluation.bench.plant import bench_env

    in_range("--steps", args.steps, 10, 100000, "")
    in_range("--runs", args.runs, 1, 50, "")
    in_range("--sync-envs", args.sync_envs, 1, 64, "")
    sizes: list[int] = []
    if str(args.n_envs).strip().lower() != "none":
        try:
            sizes = [int(k) for k in str(args.n_envs).split(",")]
        except ValueError:
            raise OptionError(
                f"--n-envs must be comma-separated integers in [1, 4096] or 'none', "
                f"got {quote(args.n_envs)}"
            ) from None
        for k in sizes:
            in_range("--n-envs", k, 1, 4096, "")
    in_range("--dt", args.dt, *CONTROL_PERIOD_RANGE, "s")
    if args.jacobian_across_steps is not None:
        in_range("--jacobian-across-steps", args.jacobian_across_steps, 1, 1000, "")
    return bench_env(
        steps=args.steps, runs=args.runs, n_envs=sizes, dt=args.dt,
        sync_envs=args.sync_envs, parallel=args.parallel,
        jacobian_across_steps=args.jacobian_across_steps,
    )  # fmt: skip


def solver_benchmark_command(args: argparse.Namespace) -> dict[str, Any]:
    """Run ``cryo-gym solver-benchmark``; returns the JSON record."""
    from cryo_gym.evaluation.bench.solver import run_solver_benchmark

    in_range("--n-data", args.n_data, 1, 100000, "")
    in_range("--seed", args.seed, 0, 2**63 - 1, "")
    in_range("--n-converged", args.n_converged, 0, args.n_data, "")
    in_range("--pg-tol", args.pg_tol, 0.0, 1.0, "")
    in_range("--n-max", args.n_max, 1, 1000, "")
    in_range("--clock-probe-s", args.clock_probe_s, 0.0, 600.0, "")
    return run_solver_benchmark(
        args.subsystem, args.n_data, args.n_converged, seed=args.seed,
        progress=not args.no_progress, pg_tol=args.pg_tol, scaling=args.scaling,
        n_max=args.n_max, clock_probe_s=args.clock_probe_s,
    )  # fmt: skip


def print_solver_benchmark(rec: dict[str, Any]) -> None:
    from cryo_gym.evaluation.bench.solver import markdown_table

    print(markdown_table(rec))


def print_bench_env_record(rec: dict[str, Any]) -> None:
    from cryo_gym.evaluation.bench.plant import print_bench_env

    print_bench_env(rec)


def print_bench_plant_record(rec: dict[str, Any]) -> None:
    from cryo_gym.evaluation.bench.plant import print_bench

    print_bench(rec)
