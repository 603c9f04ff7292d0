"""``cryo-gym observe``: the heat-load and state estimator beside any controller.

Runs ``--controller`` on ``--scenario`` with the extended Kalman filter reading the same
observations (``cryo_gym.evaluation.observer``), prints the RMS errors of the estimated load and
level, the load steps' settling times and the steady biases (``--json``: the record,
strict JSON), and with ``--plot PNG`` draws the estimate against the truth.
"""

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
    """Add ``observe`` to the ``cryo-gym`` subparsers."""
    ob = sub.add_parser(
        "observe",
        help="run the heat-load and state estimator beside a controller",
        description="Closed-loop episode of a controller with the extended Kalman filter "
        "(cryo_gym.controllers.estimation) beside it on the same observations: the RMS errors of "
        "the estimated load [W] and level [%%], the settling time after each load step and the "
        "steady biases; --json prints one JSON object instead (docs/observer.md).",
    )
    ob.add_argument("--controller", default="pi", help="controller name (default pi)")
    ob.add_argument("--scenario", default="paper-pulses", help="scenario name or file path")
    ob.add_argument("--dt", type=float, default=2.0, help="control period, s (0, 600]")
    ob.add_argument("--seed", type=int, default=0, help="episode seed [0, 2^63) (default 0)")
    ob.add_argument("--episode-length", type=float, help="s (default: the scenario's)")
    ob.add_argument(
        "--observation-noise",
        type=float,
        default=0.0,
        help="sensor noise on the measured tags, a multiple of SENSOR_NOISE_STD [0, 10] "
        "(default 0)",
    )
    ob.add_argument(
        "--band", type=float, default=5.0, help="W: settling band after a load step (default 5)"
    )
    ob.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    ob.add_argument(
        "--plot",
        metavar="PNG",
        help="write the estimate against the truth to this .png file (checked before the "
        "run; creates at most its missing directory)",
    )
    ob.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_import_option(ob)
    ob.add_argument(
        "--option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="controller option, repeatable (as for run)",
    )
    ob.add_argument(
        "--observer-option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="estimator option, repeatable: mismatch (e.g. 0.03, or UA:0.03,eta:-0.03,Cv:0.03) "
        "and the tuning ekf_q_load, ekf_q_state, ekf_r, ekf_p0_load, ekf_p0_state, ekf_h_max, "
        "ekf_inflation (docs/observer.md)",
    )


def command(args: argparse.Namespace) -> dict[str, Any]:
    """Run ``cryo-gym observe``; returns the JSON record."""
    from cryo_gym.controllers import make_controller
    from cryo_gym.controllers.estimation import Feedback
    from cryo_gym.evaluation.observer import observe, plot_observer
    from cryo_gym.plugins import import_modules
    from cryo_gym.scenarios import ScenarioError, get_scenario

    if not 0 < args.dt <= 600:
        raise OptionError(f"--dt must be in (0, 600] s, got {args.dt:g}")
    in_range("--seed", args.seed, 0, 2**63 - 1, "")
    in_range("--observation-noise", args.observation_noise, *OBSERVATION_NOISE_RANGE,
             "x SENSOR_NOISE_STD")  # fmt: skip
    in_range("--band", args.band, 0.01, 1000.0, "W")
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
    estimator = parse_options(args.observer_option, "--observer-option")
    mismatch = estimator.pop("mismatch", 0.0)
    try:
        Feedback("ekf", mismatch, **estimator)  # a bad estimator option fails here
    except (ValueError, TypeError) as err:
        raise OptionError(f"--observer-option: {err}") from err
    try:
        controller = make_controller(args.controller, period=args.dt, **options)
    except (ValueError, TypeError) as err:
        raise OptionError(f"--controller {args.controller}: {err}") from err
    kwargs: dict[str, Any] = {}
    if args.episode_length is not None:
        kwargs["episode_length"] = args.episode_length
    if args.observation_noise:
        kwargs["observation_noise"] = args.observation_noise
    try:
        rec, trace, _result = observe(
            controller, args.scenario, dt=args.dt, seed=args.seed, mismatch=mismatch,
            band=args.band, progress=not args.no_progress, estimator_options=estimator,
            **kwargs,
        )  # fmt: skip
    except ValueError as err:
        raise OptionError(str(err)) from err
    if args.plot:
        plot_observer(trace, rec, args.plot)
        rec["plot"] = str(args.plot)
    return rec


def _num(v: float | None, fmt: str) -> str:
    return "n/a" if v is None else format(v, fmt)


def print_record(rec: dict[str, Any]) -> None:
    """The record as text."""
    from cryo_gym.controllers.estimation.feedback import describe_mismatch

    print(f"EKF beside {rec['controller']} on {rec['scenario']}, dt = {rec['dt']:g} s, seed "
          f"{rec['seed']}, sensor noise {rec['observation_noise']:g} x, model mismatch "
          f"{describe_mismatch(rec['mismatch'])}")  # fmt: skip
    le, ve, me = rec["load_error_W"], rec["level_error_pct"], rec["measured_level_error_pct"]
    print(f"  load error: RMS {le['rms']:.2f} W, mean {le['mean']:+.2f} W, max "
          f"{le['max_abs']:.1f} W over {rec['observations']} observations")  # fmt: skip
    print(f"  level error: RMS {ve['rms']:.4f} %, mean {ve['mean']:+.4f} % (the measurement's "
          f"own: RMS {me['rms']:.4f} %)")  # fmt: skip
    for s in rec["load_steps"]:
        print(f"  load step at {s['t']:g} s, {s['from_W']:.1f} -> {s['to_W']:.1f} W: within "
              f"{rec['settle_band_W']:g} W after {_num(s['settle_s'], '.0f')} s; largest error "
              f"from 60 s on {_num(s['max_error_after_60s_W'], '.2f')} W")  # fmt: skip
    if rec["steady_bias_W"]:
        print(
            f"  steady bias (last 60 s of each hold): largest "
            f"{rec['steady_bias_max_abs_W']:.3f} W over {len(rec['steady_bias_W'])} holds"
        )
    ut, uc = rec["update_time_us"], rec["update_cpu_time_us"]
    print(f"  estimator update: wall median {_num(ut['median'], '.0f')} us, p90 "
          f"{_num(ut['p90'], '.0f')} us, max {_num(ut['max'], '.0f')} us; CPU median "
          f"{_num(uc['median'], '.0f')} us, mean {_num(uc['mean'], '.0f')} us, p99 "
          f"{_num(uc['p99'], '.0f')} us")  # fmt: skip
    st = rec["estimator"]
    print(f"  {st.get('updates', 0)} updates, {st.get('failed_updates', 0)} failed "
          f"({st.get('skipped_corrections', 0)} corrections skipped, "
          f"{st.get('failed_predictions', 0)} predictions failed)")  # fmt: skip
    print(f"  controller: J_c_cl = {rec['J_c_cl']:.6g}, terminated: {rec['terminated']}")
    if "plot" in rec:
        print(f"  figure: {rec['plot']}")
