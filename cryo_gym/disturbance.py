"""Piecewise-constant profiles, and the reference heat-load profile of the 400 W cold-end
model (plant-model.md section 6).

A profile is a list of (t_start [s], value) breakpoints, each value held until the next
breakpoint; ``profile_at`` is the one lookup used by the scenarios and the benchmarks.

NCR22_w(t) = 407.39 W + y(t), t in s from the start of the episode (the reference model's
t0, the end of its settling phase):

    [0, 180) 0 | [180, 540) -225 | [540, 840) 0 | [840, 1020) -225 | [1020, 1200) 0 |
    [1200, 1380) -50 | >= 1380: 0      (W)
"""

from __future__ import annotations

import bisect
from collections.abc import Sequence

import numpy as np

BASELINE_LOAD = 407.39  # W
PAPER_PULSES = [  # (start s, offset W)
    (0.0, 0.0), (180.0, -225.0), (540.0, 0.0), (840.0, -225.0),
    (1020.0, 0.0), (1200.0, -50.0), (1380.0, 0.0),
]  # fmt: skip


def profile_arrays(
    profile: Sequence[tuple[float, float]],
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(starts [s], values) of a profile, for repeated lookups with ``lookup``."""
    return tuple(float(s) for s, _ in profile), tuple(float(v) for _, v in profile)


def breakpoint_index(starts: Sequence[float], t: float) -> int:
    """Index of the last breakpoint at or before ``t`` [s] in ``starts`` (sorted), by
    bisection; 0 before the first one."""
    return max(bisect.bisect_right(starts, t) - 1, 0)


def lookup(
    starts: Sequence[float], values: Sequence[float], t: float | np.ndarray
) -> float | np.ndarray:
    """Value at time(s) ``t`` [s] of the profile (starts, values): the value of the last
    breakpoint at or before t; before the first breakpoint, the first value. A scalar t
    is looked up by bisection (about 0.3 us), an array at once."""
    if not isinstance(t, (np.ndarray, list, tuple)) or np.ndim(t) == 0:
        return values[breakpoint_index(starts, float(t))]
    idx = np.searchsorted(np.asarray(starts), np.asarray(t, dtype=float), side="right") - 1
    return np.asarray(values)[np.clip(idx, 0, None)]


def profile_at(profile: Sequence[tuple[float, float]], t: float | np.ndarray) -> float | np.ndarray:
    """Value of the piecewise-constant ``profile`` at time(s) ``t`` [s]."""
    return lookup(*profile_arrays(profile), t)


PAPER_PULSES_LOAD = [(t, BASELINE_LOAD + y) for t, y in PAPER_PULSES]  # (start s, NCR22_w W)


def paper_pulses_load(t: float | np.ndarray) -> float | np.ndarray:
    """Heat load NCR22_w [W] of the reference profile at time(s) t [s] (t < 0: baseline)."""
    return profile_at(PAPER_PULSES_LOAD, t)
