"""The reference heat-load profile of the 400 W cold-end model (plant-model.md section 6).

NCR22_w(t) = 407.39 W + y(t), t in s from the start of the episode (the reference model's
t0, the end of its settling phase):

    [0, 180) 0 | [180, 540) -225 | [540, 840) 0 | [840, 1020) -225 | [1020, 1200) 0 |
    [1200, 1380) -50 | >= 1380: 0      (W)
"""

from __future__ import annotations

import numpy as np

BASELINE_LOAD = 407.39  # W
PAPER_PULSES = [  # (start s, offset W)
    (0.0, 0.0), (180.0, -225.0), (540.0, 0.0), (840.0, -225.0),
    (1020.0, 0.0), (1200.0, -50.0), (1380.0, 0.0),
]  # fmt: skip


def paper_pulses_load(t: float | np.ndarray) -> float | np.ndarray:
    """Heat load NCR22_w [W] of the reference profile at time(s) t [s] (t < 0: baseline)."""
    t_arr = np.asarray(t, dtype=float)
    starts = np.array([s for s, _ in PAPER_PULSES])
    offsets = np.array([o for _, o in PAPER_PULSES])
    idx = np.searchsorted(starts, t_arr, side="right") - 1
    y = np.where(idx >= 0, offsets[np.clip(idx, 0, None)], 0.0)
    out = BASELINE_LOAD + y
    return float(out) if np.ndim(out) == 0 else out
