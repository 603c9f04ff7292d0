"""``cryo-gym steady-state``: a steady state that holds the bath level (table, or --json:
one flat SI object with the keys of ``cryo_gym.steady_state.STEADY_STATE_KEYS``)."""

from __future__ import annotations

import argparse
from typing import Any

from cryo_gym.evaluation.cli.options import OptionError, in_range
from cryo_gym.parameters import BAR
from cryo_gym.signals import HEATER_RANGE, REFERENCE_CV155, REFERENCE_LEVEL


class NoSteadyStateError(OptionError):
    """The steady state asked for needs its unknown outside its range (exit status 2)."""


def add_parser(sub: Any) -> None:
    """Add ``steady-state`` to the ``cryo-gym`` subparsers."""
    ss = sub.add_parser(
        "steady-state",
        help="steady state holding the bath level",
        description="Solve for a steady state that holds the bath level LTB131. By default "
        "(or with --hold-level) the unknown is the heat load NCR22_w; with --load W given, "
        "the unknown is the heater NCR22_a (or CV155 with --solve-for cv155).",
    )
    ss.add_argument(
        "--cv155", type=float, default=REFERENCE_CV155, help="JT valve opening, %% [0, 100]"
    )
    g = ss.add_mutually_exclusive_group()
    g.add_argument("--cv156", type=float, help="CV156 opening, %% [0, 100] (default 50)")
    g.add_argument("--dp156", type=float, help="DeltaP156 through the PI loop, bar [0, 12]")
    ss.add_argument(
        "--level", type=float, default=REFERENCE_LEVEL, help="bath level LTB131, %% [1, 99]"
    )
    ss.add_argument("--load", type=float, help="heat load NCR22_w, W [0, 1000]")
    ss.add_argument(
        "--heater",
        type=float,
        help=f"heater NCR22_a, W [{HEATER_RANGE[0]:g}, {HEATER_RANGE[1]:g}] (default 0)",
    )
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


def command(args: argparse.Namespace) -> dict[str, Any]:
    """Run ``cryo-gym steady-state``; returns the flat SI dictionary."""
    from cryo_gym.plant import ColdBoxPlant
    from cryo_gym.steady_state import solve_steady_state, steady_state_record

    in_range("--cv155", args.cv155, 0.0, 100.0, "%")
    in_range("--cv156", args.cv156, 0.0, 100.0, "%")
    in_range("--dp156", args.dp156, 0.0, 12.0, "bar")
    in_range("--level", args.level, 1.0, 99.0, "%")
    in_range("--load", args.load, 0.0, 1000.0, "W")
    in_range("--heater", args.heater, *HEATER_RANGE, "W")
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
    _check_unknownin_range(rec, solve_for, args)
    return rec


def _check_unknownin_range(rec: dict[str, Any], solve_for: str, args: argparse.Namespace) -> None:
    """NoSteadyStateError if the solved unknown lies outside its physical range."""
    level = f"LTB131 at {args.level:g} %"
    if solve_for == "heater" and not HEATER_RANGE[0] <= rec["NCR22_a"] <= HEATER_RANGE[1]:
        raise NoSteadyStateError(
            f"no steady state holds {level} with the heater in [{HEATER_RANGE[0]:g}, "
            f"{HEATER_RANGE[1]:g}] W at --load {args.load:g} W: the heater would have to be "
            f"{rec['NCR22_a']:.1f} W. "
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


def print_record(rec: dict[str, Any]) -> None:
    """The record as a table."""
    print(f"steady state (unknown holding the level: {rec['solve_for']})")
    for key, label, scale, unit in _TABLE:
        print(f"  {label:<34s} {rec[key] * scale:12.4f} {unit}")
