"""Argument checks shared by the env and the scenario layer.

Real numbers of any numeric type (Python int/float, numpy scalars) are accepted; booleans,
strings and None are rejected. Errors are ``ValueError`` naming the argument, its range and
an in-range example. Messages avoid the percent sign: Gymnasium's logger %-formats the
tracebacks of vector-env workers.
"""

from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np

from cryo_gym.fileio import quote


def _describe(value: Any) -> str:
    """The value as quoted in a message: its repr, bounded (``fileio.quote``), and type."""
    return f"{quote(value)} ({type(value).__name__})"


def is_real(value: Any) -> bool:
    """True for a real number (int, float, numpy scalar), False for bool, str, None..."""
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def real(
    name: str,
    value: Any,
    lo: float,
    hi: float,
    unit: str = "",
    *,
    lo_open: bool = False,
    example: float | None = None,
) -> float:
    """``value`` as a float, checked to be finite and in [lo, hi] (or (lo, hi] with lo_open);
    ``example`` is the in-range value the message shows (default: the middle)."""
    left = "(" if lo_open else "["
    span = f"{left}{lo:g}, {hi:g}]" + (f" {unit}" if unit else "")
    if example is None:
        example = 0.5 * (lo + hi) if math.isfinite(lo) and math.isfinite(hi) else lo
    if not is_real(value):
        raise ValueError(
            f"{name} must be a real number in {span} (e.g. {example:.4g}), got {_describe(value)}"
        )
    v = float(value)
    ok = math.isfinite(v) and (lo < v if lo_open else lo <= v) and v <= hi
    if not ok:
        raise ValueError(f"{name} must be in {span} (e.g. {example:.4g}), got {v:g}")
    return v


def integer(name: str, value: Any, lo: int, hi: int) -> int:
    """``value`` as an int (any integral type, not bool), checked to be in [lo, hi]."""
    if not (isinstance(value, numbers.Integral) and is_real(value)):
        raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {_describe(value)}")
    v = int(value)
    if not lo <= v <= hi:
        raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {v}")
    return v


def flag(name: str, value: Any) -> bool:
    """``value`` as a bool: only True/False (or numpy booleans) are accepted."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be True or False, got {_describe(value)}")
    return bool(value)
