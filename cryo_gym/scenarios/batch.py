"""The profiles of K scenario instances looked up at K times at once (the batched env).

``InstanceBatch`` holds one ``ScenarioInstance`` per env and answers ``load_at(t)`` and
``setpoints_at(t)`` for a vector t (one time per env) with the values
``ScenarioInstance.load_at`` / ``setpoint_at`` give (``disturbance.lookup``'s rule: the
value of the last breakpoint at or before t, found by the same bisection): each env keeps
the interval [start, next start) of its current breakpoint for each signal, and the
intersection of those intervals; a call whose times all lie inside their env's
intersection costs three numpy operations on (K,) arrays whatever the number of signals
(none for one time common to all envs), and only the envs whose t has left it are looked up
again (an episode's time only grows, so that is about once per breakpoint). ``version``
counts the changes of the values, so that a caller can tell whether they are new.
"""

from __future__ import annotations

import numpy as np

from cryo_gym.disturbance import breakpoint_index, profile_arrays
from cryo_gym.scenarios.base import SETPOINT_NAMES, ScenarioInstance

_SIGNALS = ("load", *SETPOINT_NAMES)


class InstanceBatch:
    """NCR22_w [W] and the set-points (LTB131 %, TTb108 K, TTb130 K) of n instances."""

    def __init__(self, n: int) -> None:
        self.n = n
        m = len(_SIGNALS)
        self._profiles: list[list[tuple]] = [[((0.0,), (0.0,))] * m for _ in range(n)]
        # each env's current interval [lo, hi) of each signal (floats), and of all signals
        self._bounds: list[list[tuple[float, float]]] = [[(np.inf, -np.inf)] * m for _ in range(n)]
        self._lo = np.full(n, np.inf)  # the intersection, one per env
        self._hi = np.full(n, -np.inf)
        self._value = np.zeros((n, m))
        self._common: tuple[float, float] | None = None  # (max lo, min hi) over the envs
        self.version = 0

    def set(self, j: int, instance: ScenarioInstance, t: float | None = None) -> None:
        """Env j's instance (after its reset), looked up at t [s] now if given (else at
        the next call)."""
        profiles = (instance.load, *(instance.setpoints[k] for k in SETPOINT_NAMES))
        self._profiles[j] = [profile_arrays(p) for p in profiles]  # as the instance's lookups
        self._bounds[j] = [(np.inf, -np.inf)] * len(_SIGNALS)
        self._lo[j], self._hi[j] = np.inf, -np.inf
        self._common = None
        self.version += 1
        if t is not None:
            self._look_up(j, float(t))

    def values_at(self, t: np.ndarray | float, rows: np.ndarray | None = None) -> np.ndarray:
        """(n, 4) columns load, LTB131, TTb108, TTb130 at t (n,) [s] (or one time t for
        every env); only the rows ``rows`` (indices, default all) are brought up to date,
        the others are stale. The array is the batch's own (overwritten by the next
        call): copy what you keep."""
        if not isinstance(t, np.ndarray):
            if rows is None:
                if self._common is None:
                    self._common = (float(self._lo.max()), float(self._hi.min()))
                lo, hi = self._common
                if lo <= t < hi:
                    return self._value
            t = np.full(self.n, float(t))
        stale = (t < self._lo) | (t >= self._hi)
        if rows is not None:
            keep = np.zeros(self.n, dtype=bool)
            keep[rows] = True
            stale &= keep
        if stale.any():
            for j in np.flatnonzero(stale).tolist():
                self._look_up(j, float(t[j]))
        return self._value

    def _look_up(self, j: int, t: float) -> None:
        """Env j's values at t [s]: the signals whose interval t has left, by bisection."""
        bounds = list(self._bounds[j])
        for i, (starts, values) in enumerate(self._profiles[j]):
            lo, hi = bounds[i]
            if lo <= t < hi:
                continue
            k = breakpoint_index(starts, t)  # as disturbance.lookup
            self._value[j, i] = values[k]
            bounds[i] = (
                starts[k] if k > 0 else -np.inf,
                starts[k + 1] if k + 1 < len(starts) else np.inf,
            )
        self._bounds[j] = bounds
        self._common = None
        self.version += 1
        self._lo[j] = max(b[0] for b in bounds)
        self._hi[j] = min(b[1] for b in bounds)

    def load_at(self, t: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """(n,) NCR22_w [W] at t (n,) [s] (valid in ``rows``)."""
        return self.values_at(t, rows)[:, 0]

    def setpoints_at(self, t: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """(n, 3) set-points in ``SETPOINT_NAMES`` order at t (n,) [s] (valid in ``rows``)."""
        return self.values_at(t, rows)[:, 1:]


__all__ = ["InstanceBatch"]
