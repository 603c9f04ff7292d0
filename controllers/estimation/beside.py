"""WithObserver: any controller as it is, with the estimator running beside it.

The actions are the controller's own; the estimator (``Feedback`` with ``observer="ekf"``)
reads the same observation, applied action and time after every step, and ``history``
records its estimate (``cryo-gym observe`` draws it against the true load and level).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cryo_gym.controllers.base import Controller
from cryo_gym.controllers.estimation.feedback import Feedback
from cryo_gym.controllers.estimation.snapshot import EstimatedSnapshot

HISTORY_FIELDS = ("t", "load", "load_std", "LTB131", "LTB131_measured")
"""What ``WithObserver.history`` holds per observation: time [s], the estimated load and
its standard deviation [W], the estimated and the measured level [%]."""


class WithObserver(Controller):
    """``controller`` with an EKF beside it (``mismatch`` and ``ekf_*`` options as
    ``Feedback``'s). Its period, oracles, env keywords, wrappers and statistics are the
    controller's; ``observer_statistics()`` the estimator's."""

    def __init__(self, controller: Controller, mismatch: Any = 0.0, **options: Any) -> None:
        self.inner = controller
        self.feedback = Feedback("ekf", mismatch, **options)
        self.name = controller.name
        self.oracles = dict(controller.oracles)
        self.env_kwargs = dict(controller.env_kwargs)
        self.statistics_key = controller.statistics_key
        self.history: dict[str, list[float]] = {k: [] for k in HISTORY_FIELDS}
        self._names: list[str] | None = None

    @property  # type: ignore[override]
    def period(self) -> float:
        return self.inner.period

    @period.setter
    def period(self, value: float) -> None:
        self.inner.period = value

    def wrap_env(self, env: Any) -> Any:
        return self.inner.wrap_env(env)

    def _raw(self, obs: Any, info: dict[str, Any]) -> np.ndarray:
        """The env's own observation (``info["observation"]`` when the controller's
        wrappers transform ``obs``)."""
        named = info.get("observation")
        if named is not None and self._names is not None:
            return np.array([named[n] for n in self._names], dtype=float)
        return np.asarray(obs, dtype=float)

    def _record(self, snap: EstimatedSnapshot) -> None:
        h = self.history
        h["t"].append(snap.t)
        h["load"].append(snap.load)
        h["load_std"].append(snap.load_std)
        h["LTB131"].append(snap.tags["LTB131"])
        h["LTB131_measured"].append(snap.measured["LTB131"])

    def reset(self, obs: np.ndarray, info: dict[str, Any], env: Any = None) -> None:
        if env is None:
            raise ValueError("WithObserver needs the env (its parameters: the model)")
        self.inner.reset(obs, info, env)
        self._names = list(getattr(env, "observation_names", [])) or None
        self.history = {k: [] for k in HISTORY_FIELDS}
        self._record(self.feedback.reset(self._raw(obs, info), info, env))

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        action = self.inner.act(obs, info)
        if "applied_action" in info:
            self._record(self.feedback.snapshot(self._raw(obs, info), info))
        return action

    def statistics(self) -> dict[str, Any]:
        return self.inner.statistics()

    def observer_statistics(self) -> dict[str, Any]:
        return self.feedback.statistics()
