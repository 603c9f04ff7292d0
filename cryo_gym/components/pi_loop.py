"""The CV156 PI loop tracking the pressure drop DeltaP156 across CV156.

Continuous-time PI with back-calculation anti-windup; its integral state is part of the
plant ODE, so it runs at the integrator's own (fine) step:

    e        = (DeltaP_meas - DeltaP_sp) / 1 bar          (too large a drop -> open)
    o_raw    = Kp e + I                                    [%]
    o        = clip(o_raw, o_min, o_max)                   (CV156 opening, %)
    dI/dt    = (Kp / Ti) e + (o - o_raw) / T_aw            [%/s]
"""

from __future__ import annotations

from typing import Any

from cryo_gym.components.smooth import smax, smin
from cryo_gym.parameters import BAR, PIParams

_OPEN_SOFT = 0.5  # %, width of the smoothed saturation


def pi_opening(p: PIParams, I: Any, dp_measured: Any, dp_setpoint: Any) -> tuple[Any, Any]:
    """CV156 opening [%] and dI/dt [%/s] from the integral state I [%] and the measured and
    desired drops [Pa]."""
    e = (dp_measured - dp_setpoint) / BAR
    o_raw = p.Kp * e + I
    o = smin(smax(o_raw, p.opening_min, _OPEN_SOFT), p.opening_max, _OPEN_SOFT)
    return o, p.Kp / p.Ti * e + (o - o_raw) / p.T_aw
