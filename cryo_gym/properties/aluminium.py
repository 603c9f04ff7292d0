"""Specific heat of the aluminium exchanger metal (NIST cryogenic correlation, Al 6061-T6).

``log10(cp) = sum_i a_i (log10 T)^i`` (NIST Cryogenic Materials Properties database, valid
4-300 K). Against the reference values used for the cold box (0.3 J/kg/K at 4.5 K, 1.7 at 10,
8.5 at 20, 77 at 40, 359 at 80 K) it agrees within +13 % / -7.5 %.

Outside 4-300 K the polynomial diverges, so it is continued as a power law
``cp = cp(T_b) (T / T_b)^n`` with the log-log slope n of the polynomial at the bound T_b
(C1-continuous; below 4 K n = 0.79, close to the electronic cp ~ T of a metal).
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

__all__ = ["AL6061_COEFFS", "T_MAX_AL", "T_MIN_AL", "cp_aluminium"]

AL6061_COEFFS: tuple[float, ...] = (
    46.6467,
    -314.292,
    866.662,
    -1298.3,
    1162.27,
    -637.795,
    210.351,
    -38.3094,
    2.96344,
)
T_MIN_AL: float = 4.0  # K, lower validity bound of the correlation
T_MAX_AL: float = 300.0  # K, upper validity bound of the correlation


def _poly(x: Any) -> Any:
    out = AL6061_COEFFS[-1]
    for a in reversed(AL6061_COEFFS[:-1]):
        out = out * x + a
    return out


def _dpoly(x: float) -> float:
    return sum(i * a * x ** (i - 1) for i, a in enumerate(AL6061_COEFFS) if i > 0)


_X_MIN = float(np.log10(T_MIN_AL))
_X_MAX = float(np.log10(T_MAX_AL))
_N_MIN = _dpoly(_X_MIN)
_N_MAX = _dpoly(_X_MAX)


def cp_aluminium(T: Any) -> Any:
    """Specific heat capacity of Al 6061-T6 (J/kg/K) at temperature T (K).

    Accepts floats (returns float), numpy arrays (returns array) and CasADi SX/MX/DM
    (returns an expression of the same type). Power-law continuation outside 4-300 K.
    """
    if isinstance(T, (ca.SX, ca.MX, ca.DM)):
        x = ca.log10(T)
        xc = ca.fmin(ca.fmax(x, _X_MIN), _X_MAX)
        log_cp = _poly(xc) + _N_MIN * ca.fmin(x - _X_MIN, 0) + _N_MAX * ca.fmax(x - _X_MAX, 0)
        return 10**log_cp
    x = np.log10(np.asarray(T, dtype=float))
    xc = np.clip(x, _X_MIN, _X_MAX)
    log_cp = _poly(xc) + _N_MIN * np.minimum(x - _X_MIN, 0) + _N_MAX * np.maximum(x - _X_MAX, 0)
    cp = np.power(10.0, log_cp)
    return float(cp) if cp.ndim == 0 else cp
