"""CryoColdBoxNormalized-v0: the cold box scaled for learning agents.

The physical ``CryoColdBox-v0`` wrapped in Gymnasium's own wrappers:

- actions in [-1, 1]^3, mapped affinely onto [0, 100] %, [0, 55] W, [0, 12] bar by
  ``gymnasium.wrappers.RescaleAction``;
- observations ``(obs - OBSERVATION_CENTER) / OBSERVATION_SCALE`` per name
  (``gymnasium.wrappers.TransformObservation``): the reference operating point maps near 0
  and a typical excursion under control to about 1;
- rewards ``-reward_scale * sum J_s`` with ``reward_scale = NORMALIZED_REWARD_SCALE``
  (2.5e-5) by default: the PI baseline on ``paper-pulses`` (J_c_cl about 2e4 on the 1 s grid)
  earns about -1 per 2 s step.

``CryoColdBoxNormalizedEnv`` is itself a ``gymnasium.Env`` (``env.unwrapped`` is this
class, so the checkers run on it without a "wrapped env" warning); ``env.unwrapped.physical``
is the physical env, whose ``info`` (tags, set-points, costs) is returned unchanged.
Keyword arguments are those of ``CryoColdBoxEnv``.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.wrappers import RescaleAction, TransformObservation

from cryo_gym.envs.cold_box import CryoColdBoxEnv

NORMALIZED_REWARD_SCALE = 2.5e-5
# Center (about the reference operating point) and scale (a typical excursion) per
# observation name, SI; set-points share their output's. Under the PI baseline on
# paper-pulses every scaled observation stays within 4 (tested).
OBSERVATION_CENTER = {
    "LTB131": 60.5, "TTb108": 5.15, "TTb130": 10.0, "M_out": 0.07, "PTb207": 1.52e6,
    "PTb218": 1.125e5, "TTb128": 20.5, "Feb150": 0.07, "NCR22_w": 400.0,
}  # fmt: skip
OBSERVATION_SCALE = {
    "LTB131": 5.0, "TTb108": 0.5, "TTb130": 2.0, "M_out": 0.01, "PTb207": 3.0e5,
    "PTb218": 5.0e3, "TTb128": 3.0, "Feb150": 0.01, "NCR22_w": 100.0,
}  # fmt: skip


def NormalizedActions(env: gym.Env) -> RescaleAction:
    """Actions in [-1, 1]^3 for ``env``: Gymnasium's ``RescaleAction(env, -1, 1)`` (kept
    under this name for existing code)."""
    n = env.action_space.shape[0]
    return RescaleAction(env, np.full(n, -1.0, np.float32), np.full(n, 1.0, np.float32))


def _scale(obs: np.ndarray, center: np.ndarray, scale: np.ndarray) -> np.ndarray:
    return ((obs - center) / scale).astype(np.float32)


class CryoColdBoxNormalizedEnv(gym.Env):
    """CryoColdBoxNormalized-v0; see the module docstring."""

    metadata = CryoColdBoxEnv.metadata

    def __init__(self, reward_scale: float = NORMALIZED_REWARD_SCALE, **kwargs: Any) -> None:
        self.physical = CryoColdBoxEnv(reward_scale=reward_scale, **kwargs)
        self.render_mode = self.physical.render_mode
        names = [n.removesuffix("_sp") for n in self.physical.observation_names]
        self.observation_center = np.array([OBSERVATION_CENTER[n] for n in names])
        self.observation_scale = np.array([OBSERVATION_SCALE[n] for n in names])
        self._wrap()

    def _wrap(self) -> None:
        space = self.physical.observation_space
        center, scale = self.observation_center, self.observation_scale
        self.observation_space = gym.spaces.Box(
            _scale(space.low, center, scale), _scale(space.high, center, scale), dtype=np.float32
        )
        env = NormalizedActions(self.physical)
        self._env = TransformObservation(
            env, partial(_scale, center=center, scale=scale), self.observation_space
        )
        self.action_space = self._env.action_space

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """As ``CryoColdBoxEnv.reset``; ``info["initial_action"]`` stays physical,
        ``info["initial_action_normalized"]`` is the same in [-1, 1]."""
        obs, info = self._env.reset(seed=seed, options=options)
        self._np_random = self.physical.np_random
        low, high = self.physical.action_space.low, self.physical.action_space.high
        a0 = 2.0 * (info["initial_action"] - low) / (high - low) - 1.0
        info["initial_action_normalized"] = a0.astype(np.float32)
        return obs, info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """As ``CryoColdBoxEnv.step`` with an action in [-1, 1]^3."""
        out = self._env.step(action)
        self._np_random = self.physical.np_random
        return out

    def render(self) -> np.ndarray | None:
        return self.physical.render()

    def close(self) -> None:
        self.physical.close()

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state.pop("_env", None)  # RescaleAction's mapping is a closure: rebuilt on restore
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._wrap()
