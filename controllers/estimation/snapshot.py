"""EstimatedSnapshot: a ``PlantSnapshot`` built from an estimate instead of the true plant.

Model-based controllers read the plant through one type (``cryo_gym.envs.snapshot``); an
estimator (``cryo_gym.controllers.estimation.ekf``) hands them this subclass, so that a controller
cannot tell which it got except by ``estimated`` and the extra fields.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cryo_gym.envs.snapshot import PlantSnapshot


@dataclass(frozen=True)
class EstimatedSnapshot(PlantSnapshot):
    """The plant at time ``t`` [s] as an estimator sees it.

    The ``PlantSnapshot`` fields at the estimate: x and x_sub the estimated state; u the
    input applied over the last control step (the controller's own, as the env applied it);
    load the estimated NCR22_w [W]; coupling and tags the model's values at (x, u, load);
    setpoints those of the observation. Beyond them: covariance ((n_x + 1, n_x + 1), plant
    units, the state in ``state_names`` order then the load [W]); load_std [W]; measured
    (measured tag -> the observation's value, SI); innovation (measured tag -> measured
    minus predicted before the correction, SI; empty before the first correction);
    estimator (its name, e.g. "ekf").
    """

    covariance: np.ndarray
    load_std: float
    measured: dict[str, float]
    innovation: dict[str, float]
    estimator: str
    estimated: bool = True
