"""PlantSnapshot: the public, documented view of the env that model-based controllers read.

``CryoColdBoxEnv.snapshot()`` returns one at the current time, in plant units (SI; openings
and level in %): model-based controllers (NMPC, the hierarchical coordinator) take the
state, the applied input, the coupling signals and the load from it instead of reading the
env's private attributes. Using it is an *oracle* (full-state feedback, known load): each
controller declares which oracles it uses in its ``oracles`` attribute, recorded in the run's
JSON, so that an estimator can later be compared fairly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PlantSnapshot:
    """The plant at time ``t`` [s].

    x: (n_x,) full state, ``state_names`` order; x_sub: subsystem name -> its state vector;
    u: (3,) applied plant input (CV155 %, NCR22_a W, DeltaP156 Pa); load: NCR22_w [W] now;
    coupling: signal name (e.g. ``"T_H[2->1]"``) -> value [K, Pa, kg/s] of the coupled
    plant at (x, u, load); tags: every plant tag (SI); setpoints: the desired set-points
    (LTB131 %, TTb108 K, TTb130 K) now.
    """

    t: float
    x: np.ndarray
    x_sub: dict[str, np.ndarray]
    state_names: tuple[str, ...]
    u: np.ndarray
    load: float
    coupling: dict[str, float]
    tags: dict[str, float]
    setpoints: dict[str, float]
