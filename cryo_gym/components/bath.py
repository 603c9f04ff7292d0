"""Helium bath NS1: a rigid vessel whose whole content is in two-phase equilibrium.

Balances of the content (total mass M, internal energy U) in the fixed volume V:

    dM/dt = m_in - m_gas
    dU/dt = m_in h_in - m_gas h_V(P) + Q_heat,   Q_heat = NCR22_w + NCR22_a

The reference writes them in (rho, u); here the states are (P, M), which makes the
saturation state explicit: with v = V / M, the vapour mass fraction is
X = (v - v_L(P)) / (v_V(P) - v_L(P)) and U(P, M) = M (u_L + X (u_V - u_L)). Then
dP/dt = (dU/dt - U_M dM/dt) / U_P with U_P, U_M the partial derivatives of U (CasADi AD
of the saturation splines).

Level LTB131 (reference model): (1 - X) * 100 %, the liquid share of the bath's helium mass,
not a geometric height. The geometric level (liquid volume / vessel volume) * 100 % is
exposed as ``level_geometric``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import casadi as ca

from cryo_gym.properties import saturation
from cryo_gym.properties.helium import kernel

_U_FUNCTION: dict[tuple[float, str], ca.Function] = {}


@dataclass
class BathResult:
    """Pdot [Pa/s], Mdot [kg/s], X [-] vapour fraction, LTB131 [%], level_geometric [%],
    sat (saturation properties at P), U [J], E_rate [W] = dU/dt."""

    Pdot: Any
    Mdot: Any
    X: Any
    LTB131: Any
    level_geometric: Any
    sat: dict[str, Any]
    U: Any
    E_rate: Any


def _energy_function(V: float) -> ca.Function:
    key = (V, kernel())  # one per property kernel, so that a switch of kernel is seen
    if key not in _U_FUNCTION:
        P, M = ca.SX.sym("P"), ca.SX.sym("M")
        sat = saturation(P)
        X = (V / M - 1.0 / sat["rho_L"]) / (1.0 / sat["rho_V"] - 1.0 / sat["rho_L"])
        U = M * (sat["u_L"] + X * (sat["u_V"] - sat["u_L"]))
        _U_FUNCTION[key] = ca.Function(
            "bath_energy",
            [P, M],
            [U, ca.jacobian(U, P), ca.jacobian(U, M), X],
            ["P", "M"],
            ["U", "U_P", "U_M", "X"],
        )
    return _U_FUNCTION[key]


def vapour_fraction(V: float, P: Any, M: Any) -> Any:
    """Vapour mass fraction X [-] of M [kg] of helium at P [Pa] in V [m3]."""
    return _energy_function(V)(P, M)[3]


def liquid_level(M: Any, rho_L: Any, rho_V: Any, V_bath: float) -> Any:
    """LTB131 [%] of a bath of volume V_bath [m3] holding M [kg] of helium with saturated
    densities rho_L, rho_V [kg/m3]: the liquid share of the mass, (1 - X) 100 (floats,
    arrays or CasADi expressions; the simulator's level check and the batched env's steps
    use this arithmetic)."""
    v_L, v_V = 1.0 / rho_L, 1.0 / rho_V
    return (1.0 - (V_bath / M - v_L) / (v_V - v_L)) * 100.0


def mass_from_level(V: float, P: Any, LTB131: Any) -> Any:
    """Bath helium mass [kg] at pressure P [Pa] and level LTB131 [%] (liquid mass share)."""
    sat = saturation(P)
    X = 1.0 - LTB131 / 100.0
    return V / (X / sat["rho_V"] + (1.0 - X) / sat["rho_L"])


def bath(V: float, P: Any, M: Any, m_in: Any, h_in: Any, m_gas: Any, Q_heat: Any) -> BathResult:
    """Bath of volume V [m3] at state (P [Pa], M [kg]).

    m_in [kg/s] enters at h_in [J/kg] (JT valve outlet, two-phase); m_gas [kg/s] leaves as
    saturated vapour; Q_heat [W] is the total heat (load plus heater).
    """
    U, U_P, U_M, X = _energy_function(V)(P, M)
    sat = saturation(P)
    Mdot = m_in - m_gas
    Udot = m_in * h_in - m_gas * sat["h_V"] + Q_heat
    Pdot = (Udot - U_M * Mdot) / U_P
    liquid_volume = (1.0 - X) * M / sat["rho_L"]
    return BathResult(
        Pdot=Pdot,
        Mdot=Mdot,
        X=X,
        LTB131=(1.0 - X) * 100.0,
        level_geometric=liquid_volume / V * 100.0,
        sat=sat,
        U=U,
        E_rate=Udot,
    )
