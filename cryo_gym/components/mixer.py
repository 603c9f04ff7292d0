"""Adiabatic mixer (no volume): outlet enthalpy is the flow-weighted inlet enthalpy."""

from __future__ import annotations

from typing import Any

from cryo_gym.components.smooth import positive_part

_M_EPS = 1e-6  # kg/s, keeps the weighted mean defined when both flows vanish


def mix(m_a: Any, h_a: Any, m_b: Any, h_b: Any) -> tuple[Any, Any]:
    """Mix two streams: (m [kg/s], h [J/kg]) of the outlet. Energy is conserved exactly
    (m h = m_a h_a + m_b h_b) to 1e-10 relative whenever m_a + m_b > 1e-2 kg/s."""
    m = m_a + m_b
    return m, (m_a * h_a + m_b * h_b) / positive_part(m, _M_EPS)
