"""Smooth replacements for max/min/clip, so that NMPC gradients exist everywhere.

All functions work on floats and CasADi SX/MX. ``eps`` is the width of the smoothed corner,
in the units of the arguments.
"""

from __future__ import annotations

from typing import Any

import casadi as ca


def smax(a: Any, b: Any, eps: float) -> Any:
    """Smooth max(a, b): 0.5 (a + b + sqrt((a - b)^2 + eps^2)); error at most eps/2."""
    return 0.5 * (a + b + ca.sqrt((a - b) ** 2 + eps**2))


def smin(a: Any, b: Any, eps: float) -> Any:
    """Smooth min(a, b): 0.5 (a + b - sqrt((a - b)^2 + eps^2)); error at most eps/2."""
    return 0.5 * (a + b - ca.sqrt((a - b) ** 2 + eps**2))


def smin_c1(a: Any, b: Any, eps: float) -> Any:
    """min(a, b), exact for |a - b| >= eps and a C1 quadratic blend in between.

    Unlike ``smin`` it leaves the function untouched away from the corner, which matters
    where the corner is far from the operating point but the exact value is (valve choke).
    """
    d = a - b
    blend = -((d - eps) ** 2) / (4.0 * eps)
    return b + ca.if_else(d <= -eps, d, ca.if_else(d >= eps, 0.0, blend))


def positive_part(x: Any, w: float) -> Any:
    """Smooth max(x, 0) = (x + sqrt(x^2 + w^2)) / 2, evaluated without cancellation.

    Strictly positive (about w^2 / (4 |x|) for x << -w, never an underflow to 0), so that
    sqrt(positive_part(x)) keeps a finite derivative everywhere. Equals w/2 at x = 0.
    """
    xn = ca.fmin(x, 0.0)  # both branches stay finite (if_else evaluates both)
    negative = 0.5 * w**2 / (ca.sqrt(xn**2 + w**2) - xn)
    return ca.if_else(x > 0, 0.5 * (x + ca.sqrt(x**2 + w**2)), negative)


def clip(x: Any, lo: float, hi: float) -> Any:
    """Hard clip to [lo, hi] (used where the bound is an actuator range, not a physics law)."""
    return ca.fmin(ca.fmax(x, lo), hi)
