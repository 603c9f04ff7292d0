"""The ``cryo-gym`` command line.

Subcommands:
  run               a controller on a scenario, scored with J_c_cl (text, or --json)
  solver-benchmark  truncated fast gradient against IPOPT on a local NMPC (paper Table 3)
  bench-env         environment steps per second (text, or --json)
  steady-state      a steady state that holds the bath level (table, or --json: one flat object)
  bench-plant       real-time factor of the coupled plant (table, or --json)
  rl train          train PPO / SAC / TD3 with Stable-Baselines3 (cryo_gym.rl.cli)
  leaderboard       every controller on every scenario and seed (evaluation.leaderboard_cli)
  dnn               DNN imitation of S1's NMPC: generate, train, table2, bench (docs/dnn.md)

Every value in JSON output is SI (Pa, K, kg/s, W, J/kg; openings and level in %).
Exit status: 0 done; 2 a bad option value (the message names the option and its valid
range), a request that has no answer in range (``steady-state``: no steady state holds the
level with the unknown inside its range), or an output file that cannot be written
(checked before running); 1 a solver failure.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from cryo_gym.parameters import BAR

STEADY_STATE_TAGS = [
    "Feb150", "M_out", "TTb104", "TTb106", "TTb108", "TTb113", "TTb114", "TTb128", "TTb130",
    "TTb230", "TTb231", "LTB131", "PTb207", "PTb218",
]  # fmt: skip
STEADY_STATE_KEYS = STEADY_STATE_TAGS + [
    "m_jt", "m_turbine", "m_total", "W_T", "Q_bath",
    "CV155", "CV156", "DeltaP156", "NCR22_a", "NCR22_w",
    "P_hp_in", "T_hp_in", "h_hp_in", "P_lp_out", "T_lp_out", "h_lp_out",
]  # fmt: skip


class OptionError(ValueError):
    """A command-line option out of its range (exit status 2)."""


class NoSteadyStateError(OptionError):
    """The steady state asked for needs its unknown outside its range (exit status 2)."""


def _in_range(option: str, value: float | None, lo: float, hi: float, unit: str) -> None:
    if value is not None and not lo <= value <= hi:
        span = f"[{lo}, {hi}]" if isinstance(hi, int) else f"[{lo:g}, {hi:g}]"
        unit = f" {unit}" if unit else ""
        raise OptionError(f"{option} must be in {span}{unit}, got {value:g}")


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="cryo-gym", description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)

    ss = sub.add_parser(
        "steady-state",
        help="steady state holding the bath level",
        description="Solve for a steady state that holds the bath level LTB131. By default "
        "(or with --hold-level) the unknown is the heat load NCR22_w; with --load W given, "
        "the unknown is the heater NCR22_a (or CV155 with --solve-for cv155).",
    )
    ss.add_argument("--cv155", type=float, default=55.0, help="JT valve opening, %% [0, 100]")
    g = ss.add_mutually_exclusive_group()
    g.add_argument("--cv156", type=float, help="CV156 opening, %% [0, 100] (default 50)")
    g.add_argument("--dp156", type=float, help="DeltaP156 through the PI loop, bar [0, 12]")
    ss.add_argument("--level", type=float, default=60.5, help="bath level LTB131, %% [1, 99]")
    ss.add_argument("--load", type=float, help="heat load NCR22_w, W [0, 1000]")
    ss.add_argument("--heater", type=float, help="heater NCR22_a, W [0, 55] (default 0)")
    ss.add_argument(
        "--hold-level",
        action="store_true",
        help="solve for the heat load that holds the level (the default without --load)",
    )
    ss.add_argument(
        "--solve-for",
        choices=["load", "heater", "cv155"],
        help="the unknown that holds the level (default: load, or heater if --load given)",
    )
    ss.add_argument("--json", action="store_true", help="print one flat JSON object (SI)")

    rn = sub.add_parser(
        "run",
        help="run a controller on a scenario and score it with J_c_cl",
        description="Closed-loop episode of a controller on a scenario (a registered name or "
        "a .yaml/.toml file). Prints J_c_cl per subsystem and in total; --json prints one "
        "JSON object instead (docs/evaluation.md). A progress bar goes to stderr.",
    )
    rn.add_argument("--controller", default="pi", help="controller name (default pi)")
    rn.add_argument("--scenario", default="paper-pulses", help="scenario name or file path")
    rn.add_argument("--dt", type=float, default=2.0, help="control period, s (0, 600]")
    rn.add_argument("--seed", type=int, default=0, help="episode seed [0, 2^63) (default 0)")
    rn.add_argument("--episode-length", type=float, help="s (default: the scenario's)")
    rn.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    rn.add_argument(
        "--plot",
        metavar="PNG",
        help="write the trajectory figure to this .png file (checked before the run; "
        "creates at most its missing directory)",
    )
    rn.add_argument("--no-progress", action="store_true", help="no progress bar")
    rn.add_argument(
        "--option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="controller option, repeatable (e.g. --option step=20 --option N=6 for NMPC, "
        "--option pairing=classic for pi)",
    )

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
    be.add_argument("--dt", type=float, default=2.0, help="control period, s (0, 600]")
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
    bp.add_argument("--dt", type=float, default=1.0, help="step, s (0, 10]")
    bp.add_argument(
        "--cells", default="", help="also measure these exchanger cell counts, e.g. 2,3,4,6"
    )
    bp.add_argument("--json", action="store_true", help="print one JSON object")

    from cryo_gym.rl.cli import add_rl_parser
    from evaluation.leaderboard_cli import add_leaderboard_parser

    add_rl_parser(sub)
    add_leaderboard_parser(sub)

    from controllers.dnn.cli import add_parser as add_dnn_parser

    add_dnn_parser(sub)
    return ap


def steady_state_command(args: argparse.Namespace) -> dict[str, Any]:
    """Run ``cryo-gym steady-state``; returns the flat SI dictionary."""
    from cryo_gym.plant import ColdBoxPlant
    from cryo_gym.steady_state import solve_steady_state

    _in_range("--cv155", args.cv155, 0.0, 100.0, "%")
    _in_range("--cv156", args.cv156, 0.0, 100.0, "%")
    _in_range("--dp156", args.dp156, 0.0, 12.0, "bar")
    _in_range("--level", args.level, 1.0, 99.0, "%")
    _in_range("--load", args.load, 0.0, 1000.0, "W")
    _in_range("--heater", args.heater, 0.0, 55.0, "W")
    solve_for = args.solve_for or ("heater" if args.load is not None else "load")
    if args.hold_level:
        if args.solve_for not in (None, "load"):
            raise OptionError(
                f"--hold-level solves for the load; it excludes --solve-for {args.solve_for}"
            )
        if args.load is not None:
            raise OptionError("--hold-level solves for the load; do not also give --load")
        solve_for = "load"
    if solve_for != "load" and args.load is None:
        raise OptionError(f"--solve-for {solve_for} needs --load W")
    if solve_for == "heater" and args.heater is not None:
        raise OptionError("--solve-for heater: the heater is the unknown; drop --heater")
    mode = "pi" if args.dp156 is not None else "direct"
    plant = ColdBoxPlant(cv156_mode=mode)
    inputs = {"CV155": args.cv155, "NCR22_a": args.heater or 0.0}
    if mode == "pi":
        inputs["DeltaP156"] = args.dp156 * BAR
    else:
        inputs["CV156"] = 50.0 if args.cv156 is None else args.cv156
    ss = solve_steady_state(plant, inputs, load=args.load, level=args.level, solve_for=solve_for)
    rec = steady_state_record(ss)
    _check_unknown_in_range(rec, solve_for, args)
    return rec


def _check_unknown_in_range(rec: dict[str, Any], solve_for: str, args: argparse.Namespace) -> None:
    """NoSteadyStateError if the solved unknown lies outside its physical range."""
    level = f"LTB131 at {args.level:g} %"
    if solve_for == "heater" and not 0.0 <= rec["NCR22_a"] <= 55.0:
        raise NoSteadyStateError(
            f"no steady state holds {level} with the heater in [0, 55] W at --load "
            f"{args.load:g} W: the heater would have to be {rec['NCR22_a']:.1f} W. "
            "--solve-for cv155 lets CV155 hold the level instead; without --load the load "
            "that is held is solved for"
        )
    if solve_for == "cv155" and not 0.0 <= rec["CV155"] <= 100.0:
        raise NoSteadyStateError(
            f"no steady state holds {level} with CV155 in [0, 100] % at --load {args.load:g} W "
            f"and heater {args.heater or 0.0:g} W: CV155 would have to be {rec['CV155']:.1f} %"
        )
    if solve_for == "load" and rec["NCR22_w"] < 0.0:
        raise NoSteadyStateError(
            f"no steady state holds {level} with a non-negative load at these inputs: the "
            f"load would have to be {rec['NCR22_w']:.1f} W"
        )


def steady_state_record(ss: Any) -> dict[str, Any]:
    """Flat SI dictionary of a SteadyState with the documented keys (and extras)."""
    t = dict(ss.outputs.tags)
    t["m_total"] = t["Feb150"]
    t["DeltaP156"] = t["DeltaP156_measured"]
    t["NCR22_w"] = float(ss.d[0])
    t["NCR22_a"] = t["Q_bath"] - t["NCR22_w"]
    t["CV155"] = float(ss.u[0])
    rec = {k: float(t[k]) for k in STEADY_STATE_KEYS}
    rec |= {
        "x_jt": t["x_jt"],
        "level_geometric": t["level_geometric"],
        "P_bath": t["P_bath"],
        "T_bath": t["T_bath"],
        "energy_balance_error": t["W_T"]
        - t["Q_bath"]
        - t["m_total"] * (t["h_hp_in"] - t["h_lp_out"]),
        "solve_for": ss.solve_for,
        "residual": ss.residual,
        "coupling_residual": ss.outputs.coupling_residual,
        "property_margin": ss.outputs.margin,
    }
    return rec


_TABLE = [  # key, label, scale, unit
    ("Q_bath", "bath heat load Q_bath", 1.0, "W"),
    ("NCR22_w", "  load NCR22_w", 1.0, "W"),
    ("NCR22_a", "  heater NCR22_a", 1.0, "W"),
    ("CV155", "CV155 opening", 1.0, "%"),
    ("CV156", "CV156 opening", 1.0, "%"),
    ("DeltaP156", "DeltaP156", 1 / BAR, "bar"),
    ("LTB131", "LTB131 level", 1.0, "%"),
    ("m_total", "total flow Feb150", 1e3, "g/s"),
    ("m_jt", "JT flow", 1e3, "g/s"),
    ("m_turbine", "turbine flow", 1e3, "g/s"),
    ("M_out", "M_out (cap 70 g/s)", 1e3, "g/s"),
    ("W_T", "turbine power W_T", 1e-3, "kW"),
    ("TTb104", "TTb104 HP inlet", 1.0, "K"),
    ("TTb106", "TTb106 NEF34 hot outlet", 1.0, "K"),
    ("TTb128", "TTb128 turbine inlet", 1.0, "K"),
    ("PTb207", "PTb207 turbine inlet", 1 / BAR, "bar"),
    ("TTb130", "TTb130 turbine outlet", 1.0, "K"),
    ("TTb108", "TTb108 JT inlet", 1.0, "K"),
    ("x_jt", "JT outlet vapour fraction", 1.0, "-"),
    ("PTb218", "PTb218 bath pressure", 1 / BAR, "bar"),
    ("T_bath", "bath temperature", 1.0, "K"),
    ("TTb230", "TTb230 NEF1 cold outlet", 1.0, "K"),
    ("TTb231", "TTb231 mixer outlet", 1.0, "K"),
    ("TTb113", "TTb113 NEF2 cold outlet", 1.0, "K"),
    ("TTb114", "TTb114 NEF34 cold outlet", 1.0, "K"),
    ("energy_balance_error", "W_T - Q_bath - m (h_in - h_out)", 1.0, "W"),
]


def _print_table(rec: dict[str, Any]) -> None:
    print(f"steady state (unknown holding the level: {rec['solve_for']})")
    for key, label, scale, unit in _TABLE:
        print(f"  {label:<34s} {rec[key] * scale:12.4f} {unit}")


def bench_plant_command(args: argparse.Namespace) -> dict[str, Any]:
    """Run ``cryo-gym bench-plant``; returns the JSON record."""
    from cryo_gym.bench import bench_plant

    _in_range("--seconds", args.seconds, 10.0, 1e5, "s")
    _in_range("--runs", args.runs, 1, 50, "")
    if not 0 < args.dt <= 10:
        raise OptionError(f"--dt must be in (0, 10] s, got {args.dt:g}")
    try:
        cells = [int(c) for c in args.cells.split(",") if c.strip()]
    except ValueError:
        msg = f"--cells must be a comma-separated list of integers, got {args.cells!r}"
        raise OptionError(msg) from None
    if any(not 1 <= c <= 40 for c in cells):
        raise OptionError(f"--cells must be in [1, 40], got {args.cells!r}")
    return bench_plant(seconds=args.seconds, runs=args.runs, dt=args.dt, cells=cells)


def run_command(args: argparse.Namespace) -> dict[str, Any]:
    """Run ``cryo-gym run``; returns the JSON record."""
    from controllers import make_controller
    from cryo_gym.scenarios import ScenarioError, get_scenario
    from evaluation import plot_episode, run_episode

    if not 0 < args.dt <= 600:
        raise OptionError(f"--dt must be in (0, 600] s, got {args.dt:g}")
    _in_range("--seed", args.seed, 0, 2**63 - 1, "")
    if args.plot:
        _check_plot_path(args.plot)
    try:
        get_scenario(args.scenario)
    except ScenarioError as err:
        raise OptionError(f"--scenario: {err}") from err
    options = {}
    for item in args.option:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise OptionError(f"--option must be KEY=VALUE, got {item!r}")
        options[key] = _parse_value(value)
    try:
        controller = make_controller(args.controller, period=args.dt, **options)
    except (ValueError, TypeError) as err:
        raise OptionError(f"--controller {args.controller}: {err}") from err
    kwargs = {}
    if args.episode_length is not None:
        kwargs["episode_length"] = args.episode_length
    try:
        result = run_episode(
            controller, args.scenario, dt=args.dt, seed=args.seed,
            progress=not args.no_progress, **kwargs,
        )  # fmt: skip
    except ValueError as err:
        raise OptionError(str(err)) from err
    rec = result.summary()
    if args.plot:
        plot_episode(result, args.plot)
        rec["plot"] = str(Path(args.plot))
    return rec


def _check_plot_path(name: str) -> None:
    """Before the episode runs: ``--plot`` names a writable .png file whose directory exists
    (or is a single missing directory inside an existing one, created now, as ``out/`` in
    ``--plot out/pi.png``); nothing else is created."""
    path = Path(name)
    if path.suffix.lower() != ".png":
        raise OptionError(f"--plot must name a .png file, got {name!r}")
    if path.is_dir():
        raise OptionError(f"--plot: {name!r} is a directory; name a .png file")
    parent = path.parent
    if not parent.exists():
        if not parent.parent.is_dir():
            raise OptionError(f"--plot: directory {str(parent.parent)!r} does not exist")
        try:
            parent.mkdir()
        except OSError as err:
            raise OptionError(f"--plot: cannot create directory {str(parent)!r}: {err}") from err
    elif not parent.is_dir():
        raise OptionError(f"--plot: {str(parent)!r} is not a directory")
    existed = path.exists()
    try:
        with open(path, "ab"):
            pass
    except OSError as err:
        raise OptionError(f"--plot: cannot write {name!r}: {err.strerror}") from err
    if not existed:
        path.unlink()


def _parse_value(text: str) -> Any:
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return text


def _print_run(rec: dict[str, Any]) -> None:
    print(f"{rec['controller']} on {rec['scenario']}, dt = {rec['dt']:g} s, seed {rec['seed']}")
    print(f"  J_c_cl = {rec['J_c_cl']:.6g}")
    for k, v in rec["J_s"].items():
        print(f"    J_{k} = {v:.6g}")
    e = rec["max_abs_error"]
    print(f"  max |error|: LTB131 {e['LTB131']:.3f} %, TTb108 {e['TTb108']:.3f} K, "
          f"TTb130 {e['TTb130']:.3f} K")  # fmt: skip
    print(f"  M_out max {rec['M_out_max'] * 1e3:.2f} g/s, above 70 g/s for "
          f"{rec['violation_time_s']:g} s")  # fmt: skip
    ct = rec["compute_time_s"]
    print(f"  control update: median {ct['median'] * 1e3:.3f} ms, max {ct['max'] * 1e3:.3f} ms; "
          f"{rec['env_steps_per_s']:.0f} env steps/s")  # fmt: skip
    print(f"  terminated: {rec['terminated']} ({rec['termination_reason']})")
    if rec.get("oracles"):
        print("  oracles: " + ", ".join(f"{k} {v}" for k, v in rec["oracles"].items()))
    if "hierarchy" in rec:
        _print_hierarchy(rec["hierarchy"])
    if "plot" in rec:
        print(f"  figure: {rec['plot']}")


def _print_hierarchy(h: dict[str, Any]) -> None:
    ms = 1e3
    u, c, m = h["update_time_s"], h["critical_path_s"], h["real_time_margin"]
    print(f"  coordinator: {h['updates']} updates; update (sequential, one core) median "
          f"{u['median'] * ms:.0f} ms, max {u['max'] * ms:.0f} ms; critical path (parallel "
          f"agents) median {c['median'] * ms:.0f} ms, max {c['max'] * ms:.0f} ms")  # fmt: skip
    print(f"    real-time margin (update / period): median {m['median']:.2f}, max {m['max']:.2f}")
    it, ev = h["fp_iterations_per_evaluation"], h["evaluations"]
    print(f"    fixed-point iterations per evaluation: median {it['median']:g}, max "
          f"{it['max']:g}; J_c evaluations per update: median {ev['median']:g}, max "
          f"{ev['max']:g}")  # fmt: skip
    print(f"    not converged: {h['not_converged_updates']} updates "
          f"({h['not_converged_evaluations']} evaluations); failed updates: "
          f"{h['failed_updates']}; final eps median {h['eps']['median']:.3g}")  # fmt: skip
    solves = ", ".join(
        f"{n} {v['median'] * ms:.1f}/{v['max'] * ms:.1f} ms"
        for n, v in h["local_solve_time_s"].items()
    )
    print(f"    local solve time median/max: {solves}")


def bench_env_command(args: argparse.Namespace) -> dict[str, Any]:
    """Run ``cryo-gym bench-env``; returns the JSON record."""
    from cryo_gym.bench import bench_env

    _in_range("--steps", args.steps, 10, 100000, "")
    _in_range("--runs", args.runs, 1, 50, "")
    _in_range("--sync-envs", args.sync_envs, 1, 64, "")
    sizes: list[int] = []
    if str(args.n_envs).strip().lower() != "none":
        try:
            sizes = [int(k) for k in str(args.n_envs).split(",")]
        except ValueError:
            raise OptionError(
                f"--n-envs must be comma-separated integers in [1, 4096] or 'none', "
                f"got {args.n_envs!r}"
            ) from None
        for k in sizes:
            _in_range("--n-envs", k, 1, 4096, "")
    if not 0 < args.dt <= 600:
        raise OptionError(f"--dt must be in (0, 600] s, got {args.dt:g}")
    if args.jacobian_across_steps is not None:
        _in_range("--jacobian-across-steps", args.jacobian_across_steps, 1, 1000, "")
    return bench_env(
        steps=args.steps, runs=args.runs, n_envs=sizes, dt=args.dt,
        sync_envs=args.sync_envs, parallel=args.parallel,
        jacobian_across_steps=args.jacobian_across_steps,
    )  # fmt: skip


def solver_benchmark_command(args: argparse.Namespace) -> dict[str, Any]:
    """Run ``cryo-gym solver-benchmark``; returns the JSON record."""
    from evaluation.solver_benchmark import run_solver_benchmark

    _in_range("--n-data", args.n_data, 1, 100000, "")
    _in_range("--seed", args.seed, 0, 2**63 - 1, "")
    _in_range("--n-converged", args.n_converged, 0, args.n_data, "")
    _in_range("--pg-tol", args.pg_tol, 0.0, 1.0, "")
    _in_range("--n-max", args.n_max, 1, 1000, "")
    _in_range("--clock-probe-s", args.clock_probe_s, 0.0, 600.0, "")
    return run_solver_benchmark(
        args.subsystem, args.n_data, args.n_converged, seed=args.seed,
        progress=not args.no_progress, pg_tol=args.pg_tol, scaling=args.scaling,
        n_max=args.n_max, clock_probe_s=args.clock_probe_s,
    )  # fmt: skip


def _print_solver_benchmark(rec: dict[str, Any]) -> None:
    from evaluation.solver_benchmark import markdown_table

    print(markdown_table(rec))


def _print_bench_env(rec: dict[str, Any]) -> None:
    from cryo_gym.bench import print_bench_env

    print_bench_env(rec)


def _print_bench_plant(rec: dict[str, Any]) -> None:
    from cryo_gym.bench import print_bench

    print_bench(rec)


def dnn_command(args: argparse.Namespace) -> dict[str, Any]:
    """Run ``cryo-gym dnn ...`` (controllers/dnn/cli.py); returns the JSON record."""
    from controllers.dnn.cli import DNNOptionError
    from controllers.dnn.cli import dnn_command as run

    try:
        return run(args)
    except DNNOptionError as err:
        raise OptionError(str(err)) from err


def _print_dnn(rec: dict[str, Any]) -> None:
    from controllers.dnn.cli import print_dnn

    print_dnn(rec)


_COMMANDS = {  # subcommand -> (run it and return the JSON record, print it as text)
    "steady-state": (steady_state_command, _print_table),
    "run": (run_command, _print_run),
    "solver-benchmark": (solver_benchmark_command, _print_solver_benchmark),
    "bench-env": (bench_env_command, _print_bench_env),
    "bench-plant": (bench_plant_command, _print_bench_plant),
    "rl": ("cryo_gym.rl.cli:rl_command", "cryo_gym.rl.cli:print_rl"),
    "leaderboard": (
        "evaluation.leaderboard_cli:leaderboard_command",
        "evaluation.leaderboard_cli:print_leaderboard",
    ),
    "dnn": (dnn_command, _print_dnn),
}


def _resolve(f: Any) -> Any:
    """A function, or "module:name" imported on use (commands in their own modules)."""
    if isinstance(f, str):
        import importlib

        module, name = f.split(":")
        return getattr(importlib.import_module(module), name)
    return f


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``cryo-gym`` console script."""
    args = _parser().parse_args(argv)
    command, printer = (_resolve(f) for f in _COMMANDS[args.command])
    try:
        rec = command(args)
        if args.json:
            print(json.dumps(rec))
        else:
            printer(rec)
    except OptionError as err:
        print(f"cryo-gym {args.command}: error: {err}", file=sys.stderr)
        return 2
    except RuntimeError as err:
        print(f"cryo-gym {args.command}: failed: {err}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    # run the imported module's main, so that OptionError raised by commands in other
    # modules (which import cryo_gym.cli) is the class main catches under `python -m`
    from cryo_gym.cli import main as _main

    sys.exit(_main())
