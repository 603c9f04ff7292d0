"""Rigid single-phase volume (the buffer ahead of turbine T1).

Mass and energy balances of a fixed volume V with perfectly mixed content:

    V drho/dt = m_in - m_out
    d(rho V u)/dt = m_in h_in - m_out h        (outlet leaves at the content's state)

The reference writes them in (rho, u). Here the states are (P, h) -- the tables' own
coordinates, so no inverse property table is needed -- and the balances are transformed
exactly with rho(P, h) and its partial derivatives (u = h - P / rho):

    V (rho_P dP/dt + rho_h dh/dt) = m_in - m_out
    rho V dh/dt - V dP/dt        = m_in (h_in - h)
"""

from __future__ import annotations

from typing import Any

import casadi as ca

_DERIV_CACHE: dict[int, ca.Function] = {}


def density_derivatives(table: Any) -> ca.Function:
    """CasADi Function (P, h) -> (rho, drho/dP, drho/dh) of a stream table, cached."""
    key = id(table)
    if key not in _DERIV_CACHE:
        P, h = ca.SX.sym("P"), ca.SX.sym("h")
        rho = table.props(P, h)["rho"]
        _DERIV_CACHE[key] = ca.Function(
            f"rho_derivs_{table.name}",
            [P, h],
            [rho, ca.jacobian(rho, P), ca.jacobian(rho, h)],
            ["P", "h"],
            ["rho", "rho_P", "rho_h"],
        )
    return _DERIV_CACHE[key]


def volume_ph(
    V: float, P: Any, h: Any, m_in: Any, h_in: Any, m_out: Any, table: Any
) -> tuple[Any, Any, Any]:
    """State derivatives (dP/dt [Pa/s], dh/dt [J/kg/s]) and mass [kg] of a volume.

    V [m3]; P [Pa], h [J/kg] its state; m_in [kg/s] entering at h_in [J/kg]; m_out [kg/s]
    leaving at h; ``table`` the stream table of the content (HP or LP).
    """
    rho, rho_P, rho_h = density_derivatives(table)(P, h)
    hdot = (m_in - m_out + rho_P * m_in * (h_in - h)) / (V * (rho * rho_P + rho_h))
    Pdot = rho * hdot - m_in * (h_in - h) / V
    return Pdot, hdot, rho * V
