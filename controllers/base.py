"""What a controller is: a policy with a control period, reset per episode.

Every cryo-gym controller (PI, NMPC, coordinator, DNN, RL) implements this interface so
that one runner (``cryo_gym.evaluation.runner``) scores them all:

- ``period`` [s]: the control period it is designed for (the runner's default env dt);
- ``reset(obs, info, env)``: start of an episode (``info["initial_action"]`` is the input
  that holds the starting steady state; ``env`` the unwrapped env, for controllers that
  need the model or full-state feedback);
- ``act(obs, info) -> action``: the action [CV155 %, NCR22_a W, DeltaP156 bar] for the next
  period, from the observation vector and the info of the last step;
- ``oracles``: what the controller takes from the simulator beyond the observation, e.g.
  ``{"state": "true", "load": "measured", "coupling": "true"}`` (full-state feedback
  through ``env.snapshot()``, the current load, the coupled plant's coupling values);
  ``{}`` for output feedback. The runner records it in the run's JSON (``oracles``), so
  that a controller with an estimator can later be compared fairly;
- ``env_kwargs``: ``gym.make`` keywords the controller needs from its env (e.g. an RL
  policy trained with ``observe_load=True``); the runner builds the env with them;
- ``wrap_env(env) -> env``: the wrappers the controller's policy expects (an RL policy's
  action rescaling and observation normalisation); the identity by default;
- ``statistics() -> dict``: the episode's accounting of the controller, recorded in the
  run's JSON under ``statistics_key`` ("statistics"; the hierarchies' real-time accounting
  under "hierarchy"); with ``updates`` and ``failed_updates`` (updates that gave no usable
  answer) the runner flags a run whose controller failed (``controller_failed``); {} by
  default;
- ``observer_statistics() -> dict``: with an estimator in place of the oracles
  (``cryo_gym.controllers.estimation``: the controller's ``feedback``), the estimator's accounting,
  recorded in the run's JSON under "observer"; {} otherwise.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np


class Controller(ABC):
    """Base class of cryo-gym controllers."""

    name: str = "controller"
    period: float = 2.0
    oracles: dict[str, str] = {}
    env_kwargs: dict[str, Any] = {}
    statistics_key: str = "statistics"

    @abstractmethod
    def reset(self, obs: np.ndarray, info: dict[str, Any], env: Any = None) -> None:
        """Prepare for an episode starting at ``obs``/``info``."""

    @abstractmethod
    def act(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        """Action [CV155 %, NCR22_a W, DeltaP156 bar] for the next control period."""

    def wrap_env(self, env: Any) -> Any:
        """The env the controller's ``act`` talks to, built on the plant env ``env``
        (default: ``env`` itself)."""
        return env

    def statistics(self) -> dict[str, Any]:
        """The episode's accounting of the controller (default: none)."""
        return {}

    def observer_statistics(self) -> dict[str, Any]:
        """The estimator's accounting (``feedback.statistics()``, see
        ``cryo_gym.controllers.estimation.Feedback``) when the controller has a ``feedback``; {}
        otherwise."""
        feedback = getattr(self, "feedback", None)
        return feedback.statistics() if feedback is not None else {}
