"""Control valve (CV155, CV156): equal-percentage-like characteristic, IEC 60534 gas sizing.

    Cv = Cv_max / Rv * (exp(x ln Rv) - (1 - x)),   x = opening / 100
    X  = (P_in - P_out) / P_in,  Xc = gamma Xt / 1.4
    subsonic (X <= Xc): Y = 1 - X / (3 Xc);   choked: X = Xc, Y = 2/3
    m  = 2.4e-5 sqrt(1e5) Cv Y sqrt(rho_in X P_in[bar])        [kg/s]

The valve is isenthalpic (h_out = h_in). For gradients the X >= 0 clip is a smooth positive
part of width ``X_SOFT`` (X = 5e-6 at zero drop: CV156 then passes about 1 % of its flow at
its nominal X = 0.045; with reverse pressure the flow falls as 1/sqrt|X| towards 0) and
the choke switch a C1 quadratic blend on |X - Xc| < ``CHOKE_SOFT`` * Xc (exact outside).
Because d(Y sqrt X)/dX = 0 at X = Xc, the blend changes the flow by less than 1e-4 relative.
"""

from __future__ import annotations

from typing import Any

import casadi as ca

from cryo_gym.components.smooth import clip, positive_part, smin_c1
from cryo_gym.parameters import ValveParams

SIZING_CONSTANT = 2.4e-5 * 1e5**0.5  # kg/s per (Cv sqrt(kg/m3 bar)), about 7.59e-3
X_SOFT = 1e-5
CHOKE_SOFT = 0.02


def flow_coefficient(p: ValveParams, opening: Any) -> Any:
    """Cv [-] of valve ``p`` at ``opening`` [%] (clipped to 0..100)."""
    x = clip(opening, 0.0, 100.0) / 100.0
    return p.Cv_max / p.Rv * (ca.exp(x * ca.log(p.Rv)) - (1.0 - x))


def valve_flow(
    p: ValveParams, opening: Any, P_in: Any, P_out: Any, rho_in: Any, gamma_in: Any
) -> Any:
    """Mass flow [kg/s] through valve ``p``.

    opening [%], P_in/P_out [Pa], rho_in [kg/m3] and gamma_in = cp/cv [-] at the inlet.
    Zero (to a leak of about 1e-6 of the nominal flow) for reverse pressure.
    """
    X = positive_part((P_in - P_out) / P_in, X_SOFT)
    Xc = gamma_in * p.Xt / 1.4
    Xe = smin_c1(X, Xc, CHOKE_SOFT * Xc)
    Y = 1.0 - Xe / (3.0 * Xc)
    return SIZING_CONSTANT * flow_coefficient(p, opening) * Y * ca.sqrt(rho_in * Xe * P_in / 1e5)
