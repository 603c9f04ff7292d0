"""Linear pressure drops of lines and exchanger streams: P_out = P_in - K m."""

from __future__ import annotations

from typing import Any


def outlet_pressure(P_in: Any, K: float, m: Any) -> Any:
    """Outlet pressure [Pa] of a drop with coefficient K [Pa s/kg] at flow m [kg/s]."""
    return P_in - K * m


def inlet_pressure(P_out: Any, K: float, m: Any) -> Any:
    """Inlet pressure [Pa] that drives m [kg/s] to outlet pressure P_out [Pa]."""
    return P_out + K * m


def flow(P_in: Any, P_out: Any, K: float) -> Any:
    """Flow [kg/s] through a linear drop K [Pa s/kg] between P_in and P_out [Pa]."""
    return (P_in - P_out) / K
