"""``cryo-gym run``: a controller on a scenario, scored with J_c_cl (text, or --json: the
record of ``cryo_gym.evaluation.runner.EpisodeResult.summary``, docs/evaluation.md)."""

from __future__ import annotations

import argparse
from typing import Any

from cryo_gym.evaluation.cli.options import (
    OptionError,
    add_import_option,
    check_png_path,
    in_range,
    parse_options,
)
from cryo_gym.signals import OBSERVATION_NOISE_RANGE


def add_parser(sub: Any) -> None:
    """Add ``run`` to the ``cryo-gym`` subparsers."""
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
    rn.add_argument(
        "--observation-noise",
        type=float,
        default=0.0,
        help="sensor noise on the measured tags, a multiple of SENSOR_NOISE_STD [0, 10] "
        "(default 0)",
    )
    rn.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    rn.add_argument(
        "--plot",
        metavar="PNG",
        help="write the trajectory figure to this .png file (checked before the run; "
        "creates at most its missing directory)",
    )
    rn.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_import_option(rn)
    rn.add_argument(
        "--trust-pickle",
        action="store_true",
        help="for --controller rl:DIR: also read SB3's pickles (model.zip, vecnormalize.pkl) "
        "of a folder without policy.npz; a pickle runs any code planted in it, so only for "
        "folders from someone you trust (docs/rl.md)",
    )
    rn.add_argument(
        "--option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="controller option, repeatable (e.g. --option step=20 --option N=6 for NMPC, "
        "--option pairing=classic for pi)",
    )


def command(args: argparse.Namespace) -> dict[str, Any]:
    """Run ``cryo-gym run``; returns the JSON record."""
    from cryo_gym.controllers import make_controller
    from cryo_gym.evaluation import plot_episode, run_episode
    from cryo_gym.plugins import import_modules
    from cryo_gym.scenarios import ScenarioError, get_scenario

    if not 0 < args.dt <= 600:
        raise OptionError(f"--dt must be in (0, 600] s, got {args.dt:g}")
    in_range("--seed", args.seed, 0, 2**63 - 1, "")
    in_range("--observation-noise", args.observation_noise, *OBSERVATION_NOISE_RANGE,
             "x SENSOR_NOISE_STD")  # fmt: skip
    if args.plot:
        check_png_path("--plot", args.plot)
    try:
        import_modules(args.imports)
    except ValueError as err:
        raise OptionError(str(err)) from err
    try:
        get_scenario(args.scenario)
    except ScenarioError as err:
        raise OptionError(f"--scenario: {err}") from err
    options = parse_options(args.option)
    if args.trust_pickle:
        if not args.controller.startswith("rl:"):
            raise OptionError("--trust-pickle applies to --controller rl:DIR only")
        options["trust_pickle"] = True
    try:
        controller = make_controller(args.controller, period=args.dt, **options)
    except (ValueError, TypeError) as err:
        raise OptionError(f"--controller {args.controller}: {err}") from err
    kwargs = {}
    if args.episode_length is not None:
        kwargs["episode_length"] = args.episode_length
    if args.observation_noise:
        kwargs["observation_noise"] = args.observation_noise
    try:
        result = run_episode(
            controller, args.scenario, dt=args.dt, seed=args.seed,
            progress=not args.no_progress, **kwargs,
        )  # fmt: skip
    except ValueError as err:
        raise OptionError(str(err)) from err
    rec = result.summary()
    rec["observation_noise"] = float(args.observation_noise)
    if args.plot:
        plot_episode(result, args.plot)
        rec["plot"] = str(args.plot)
    return rec


def print_record(rec: dict[str, Any]) -> None:
    """The record as text."""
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
    print(f"  failed updates: {rec['failed_updates']} of {rec['updates']}"
          + (" (the controller failed)" if rec["controller_failed"] else ""))  # fmt: skip
    if rec.get("oracles"):
        print("  oracles: " + ", ".join(f"{k} {v}" for k, v in rec["oracles"].items()))
    if rec.get("observation_noise"):
        print(f"  sensor noise: {rec['observation_noise']:g} x SENSOR_NOISE_STD")
    if "observer" in rec:
        print_observer(rec["observer"])
    if "hierarchy" in rec:
        print_hierarchy(rec["hierarchy"])
    if "plot" in rec:
        print(f"  figure: {rec['plot']}")


def print_hierarchy(h: dict[str, Any]) -> None:
    """The coordinator's real-time accounting (``run --json`` key ``hierarchy``) as text."""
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


def print_observer(o: dict[str, Any]) -> None:
    """The estimator's accounting (``run --json`` key ``observer``) as text."""
    mismatch = ", ".join(f"{k} {100 * v:+g} %" for k, v in o.get("mismatch", {}).items())
    print(f"  observer: {o['observer']}" + (f", model mismatch {mismatch}" if mismatch else ""))
    if "updates" in o:
        line = f"    {o['updates']} updates, {o['failed_updates']} failed"
        if "update_time_s" in o:
            ut = o["update_time_s"]
            line += (f"; update median {ut['median'] * 1e6:.0f} us, max "
                     f"{ut['max'] * 1e6:.0f} us")  # fmt: skip
        print(line)
