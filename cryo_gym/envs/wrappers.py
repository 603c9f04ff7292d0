"""Wrappers for learning agents."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np


class NormalizedActions(gym.ActionWrapper):
    """Actions in [-1, 1]^3 mapped affinely to the physical ranges of the wrapped env
    ([0, 100] %, [0, 55] W, [0, 12] bar)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        space = env.action_space
        self._low = space.low.astype(np.float64)
        self._high = space.high.astype(np.float64)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=space.shape, dtype=np.float32)

    def action(self, action: Any) -> np.ndarray:
        a = np.asarray(action, dtype=np.float64)
        return (self._low + 0.5 * (a + 1.0) * (self._high - self._low)).astype(np.float32)

    def reverse_action(self, action: Any) -> np.ndarray:
        a = np.asarray(action, dtype=np.float64)
        return (2.0 * (a - self._low) / (self._high - self._low) - 1.0).astype(np.float32)
