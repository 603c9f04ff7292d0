"""The profiles of K scenario instances looked up at K times at once (the batched env).

``InstanceBatch`` holds one ``ScenarioInstance`` per env and answers ``load_at(t)`` and
``setpoints_at(t)`` for a vector t (one time per env) with the values
``ScenarioInstance.load_at`` / ``setpoint_at`` give (the same ``disturbance.lookup``):
each env keeps the interval [start, next start) of its current breakpoint, and only the
envs whose t has left it are looked up again (an episode's time only grows, so that is
about once per breakpoint).
"""

from __future__ import annotations

import numpy as np

from cryo_gym.disturbance import lookup
from cryo_gym.scenarios.base import SETPOINT_NAMES, ScenarioInstance

_SIGNALS = ("load", *SETPOINT_NAMES)


class InstanceBatch:
    """NCR22_w [W] and the set-points (LTB131 %, TTb108 K, TTb130 K) of n instances."""

    def __init__(self, n: int) -> None:
        self.n = n
        m = len(_SIGNALS)
        self._profiles: list[list[tuple]] = [[((0.0,), (0.0,))] * m for _ in range(n)]
        self._lo = np.full((n, m), np.inf)  # current interval [lo, hi) of each signal
        self._hi = np.full((n, m), -np.inf)
        self._value = np.zeros((n, m))

    def set(self, j: int, instance: ScenarioInstance) -> None:
        """Env j's instance (after its reset)."""
        self._profiles[j] = [instance._load, *(instance._sp[k] for k in SETPOINT_NAMES)]
        self._lo[j], self._hi[j] = np.inf, -np.inf  # looked up at the next call

    def values_at(self, t: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """(n, 4) columns load, LTB131, TTb108, TTb130 at t (n,) [s]; only the rows
        ``rows`` (indices, default all) are brought up to date, the others are stale."""
        tt = t[:, None]
        stale = (tt < self._lo) | (tt >= self._hi)
        if rows is not None:
            keep = np.zeros(self.n, dtype=bool)
            keep[rows] = True
            stale &= keep[:, None]
        for j, i in zip(*np.nonzero(stale)):
            starts, values = self._profiles[j][i]
            tj = float(t[j])
            v = lookup(starts, values, tj)
            k = max(int(np.searchsorted(starts, tj, side="right")) - 1, 0)
            self._value[j, i] = v
            self._lo[j, i] = starts[k] if k > 0 else -np.inf
            self._hi[j, i] = starts[k + 1] if k + 1 < len(starts) else np.inf
        return self._value

    def load_at(self, t: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """(n,) NCR22_w [W] at t (n,) [s] (valid in ``rows``)."""
        return self.values_at(t, rows)[:, 0]

    def setpoints_at(self, t: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """(n, 3) set-points in ``SETPOINT_NAMES`` order at t (n,) [s] (valid in ``rows``)."""
        return self.values_at(t, rows)[:, 1:]


__all__ = ["InstanceBatch"]
