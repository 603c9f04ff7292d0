"""Evaluation wrappers of policies trained on CryoColdBox-v0 by earlier cryo-gym versions.

Those runs trained on the physical env with gymnasium's ``RescaleAction`` to [-1, 1]^3 and
SB3's ``VecNormalize`` of the observations; ``evaluation_wrappers`` rebuilds both on the
runner's env with the saved statistics frozen (``FrozenObsNormalization``). Runs of
``CryoColdBoxNormalized-v0`` (the current ``rl train``, ``cryo_gym.controllers.rl.vec``) use the
normalised env's maps instead (``cryo_gym.controllers.rl.policy.normalized_env_maps``).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np


class FrozenObsNormalization(gym.ObservationWrapper):
    """Observations normalised with a saved ``VecNormalize``'s statistics, not updated."""

    def __init__(self, env: gym.Env, vec_normalize: Any) -> None:
        super().__init__(env)
        self.vec_normalize = vec_normalize
        clip = np.full(env.observation_space.shape, vec_normalize.clip_obs, np.float32)
        self.observation_space = gym.spaces.Box(-clip, clip, dtype=np.float32)

    def observation(self, observation: Any) -> np.ndarray:
        out = self.vec_normalize.normalize_obs(np.asarray(observation, dtype=np.float32))
        return np.asarray(out, dtype=np.float32)


def rescale_actions(env: gym.Env) -> gym.Env:
    """Gymnasium's ``RescaleAction``: the agent acts in [-1, 1]^3."""
    n = env.action_space.shape
    low, high = np.full(n, -1.0, np.float32), np.full(n, 1.0, np.float32)
    return gym.wrappers.RescaleAction(env, min_action=low, max_action=high)


def evaluation_wrappers(env: gym.Env, vec_normalize: Any | None) -> gym.Env:
    """The training wrappers that shape what the agent sees, for evaluating it on ``env``."""
    env = rescale_actions(env)
    if vec_normalize is not None and vec_normalize.norm_obs:
        env = FrozenObsNormalization(env, vec_normalize)
    return env


__all__ = [
    "FrozenObsNormalization",
    "evaluation_wrappers",
    "rescale_actions",
]
