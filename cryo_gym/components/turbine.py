"""Expansion turbine T1: equivalent nozzle flow, constant isentropic efficiency.

    m = C(gamma, r) P_in A / sqrt(Z R_s T_in),   r = max(r_crit, min(P_out / P_in, 1))
    C = sqrt(2 gamma / (gamma - 1) (r^(2/gamma) - r^((gamma+1)/gamma)))
    (at r = r_crit this is the choked C = sqrt(gamma (2/(gamma+1))^((gamma+1)/(gamma-1))))
    h_out = h_in - eta (h_in - h_is),  h_is = h(P_out, s_in),   W_T = m (h_in - h_out)

Properties at the inlet. The rotor settles in milliseconds: flow and outlet enthalpy are
static maps. The limits on r are smooth (width ``R_SOFT``): r = 1 - 5e-4 at zero drop,
where the flow is about 4 % of the choked one.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import casadi as ca

from cryo_gym.components.smooth import positive_part, smax
from cryo_gym.parameters import TurbineParams
from cryo_gym.properties import R_SPECIFIC

R_SOFT = 1e-3


@dataclass
class TurbineResult:
    """m [kg/s], h_out [J/kg], W [W] extracted, h_is [J/kg], r [-] effective pressure ratio."""

    m: Any
    h_out: Any
    W: Any
    h_is: Any
    r: Any


def critical_ratio(gamma: Any) -> Any:
    """Critical pressure ratio (2/(gamma+1))^(gamma/(gamma-1)) [-]."""
    return (2.0 / (gamma + 1.0)) ** (gamma / (gamma - 1.0))


def nozzle_coefficient(gamma: Any, r: Any) -> Any:
    """Flow function C(gamma, r) of the subsonic nozzle law (r already limited)."""
    arg = 2.0 * gamma / (gamma - 1.0) * (r ** (2.0 / gamma) - r ** ((gamma + 1.0) / gamma))
    return ca.sqrt(positive_part(arg, 1e-9))


def turbine(
    p: TurbineParams,
    P_in: Any,
    h_in: Any,
    inlet_props: dict[str, Any],
    P_out: Any,
    lp_table: Any,
) -> TurbineResult:
    """Turbine from inlet state (P_in Pa, h_in J/kg, HP-table properties) to P_out [Pa]."""
    gamma = inlet_props["gamma"]
    # r <= 1 through a smooth positive part of 1 - r (no flow is forced at zero drop)
    r_upper = 1.0 - positive_part(1.0 - P_out / P_in, R_SOFT)
    r = smax(critical_ratio(gamma), r_upper, R_SOFT)
    C = nozzle_coefficient(gamma, r)
    m = C * P_in * p.A / ca.sqrt(inlet_props["Z"] * R_SPECIFIC * inlet_props["T"])
    h_is = lp_table.h_Ps(P_out, inlet_props["s"])
    h_out = h_in - p.eta * (h_in - h_is)
    return TurbineResult(m=m, h_out=h_out, W=m * (h_in - h_out), h_is=h_is, r=r)
