"""State and heat-load estimation: the plant from the observation alone.

- ``ekf``: ``ExtendedKalmanFilter`` on the compiled plant model, the load an augmented
  random-walk state (``EKFSettings``: the tuning);
- ``snapshot``: ``EstimatedSnapshot``, the ``PlantSnapshot`` a controller reads, at the
  estimate, with its covariance;
- ``feedback``: ``Feedback``, the one interface of the model-based controllers (the env's
  snapshot or the estimate; the model plant, with an optional parameter mismatch);
- ``beside``: ``WithObserver``, any controller with the estimator running beside it.

docs/observer.md describes the model, the tuning and the measured figures.
"""

from cryo_gym.controllers.estimation.beside import WithObserver
from cryo_gym.controllers.estimation.ekf import EKFSettings, ExtendedKalmanFilter
from cryo_gym.controllers.estimation.feedback import (
    ESTIMATED_ORACLES,
    OBSERVERS,
    TRUE_ORACLES,
    Feedback,
    attach_feedback,
    parse_mismatch,
)
from cryo_gym.controllers.estimation.snapshot import EstimatedSnapshot

__all__ = [
    "ESTIMATED_ORACLES",
    "OBSERVERS",
    "TRUE_ORACLES",
    "EKFSettings",
    "EstimatedSnapshot",
    "ExtendedKalmanFilter",
    "Feedback",
    "WithObserver",
    "attach_feedback",
    "parse_mismatch",
]
