"""CryoColdBoxNormalized-v0: the cold box scaled for learning agents.

The physical ``CryoColdBox-v0`` wrapped in Gymnasium's own wrappers:

- actions in [-1, 1]^3, mapped affinely onto [0, 100] %, [0, 55] W, [0, 12] bar by
  ``gymnasium.wrappers.RescaleAction``;
- observations ``(obs - OBSERVATION_CENTER) / OBSERVATION_SCALE`` per name
  (``gymnasium.wrappers.TransformObservation``): the reference operating point maps near 0
  and a typical excursion under control to about 1;
- rewards of order one: by default the bounded ``-x / (1 + x)`` of the scaled step cost
  ``x = reward_scale * sum J_s`` (``reward_transform="bounded"``,
  ``control_step.bounded_reward``) with ``reward_scale = NORMALIZED_REWARD_SCALE`` (2.5e-5):
  the PI baseline on ``paper-pulses`` (J_c_cl about 2e4 on the 1 s grid, x about 1 per 2 s
  step) earns about -0.5 per step, a policy far from the set-points (x of 100 and more,
  e.g. random actions) close to -1, never below. ``reward_transform="linear"`` gives
  ``-x`` itself, as ``CryoColdBox-v0``. J_c_cl is the cost grid's, under either.

``CryoColdBoxNormalizedEnv`` is itself a ``gymnasium.Env`` (``env.unwrapped`` is this
class, so the checkers run on it without a "wrapped env" warning); ``env.unwrapped.physical``
is the physical env, whose ``info`` (tags, set-points, costs) is returned unchanged.
Keyword arguments are those of ``CryoColdBoxEnv``.

The batched variant (``envs/vector.py``, ``CryoColdBoxNormalizedVectorEnv``) is the batched
env in the vector forms of the same maps (``normalized_vector_env``): Gymnasium's
``gymnasium.wrappers.vector.TransformAction`` with ``RescaleAction``'s map, and
``NormalizedObservations``.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import VectorEnv, VectorWrapper
from gymnasium.vector.utils import batch_space
from gymnasium.wrappers import RescaleAction, TransformObservation
from gymnasium.wrappers.utils import rescale_box
from gymnasium.wrappers.vector import TransformAction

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


def observation_scaling(observation_names: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """(center, scale) of the observations ``observation_names`` (a set-point ``X_sp``
    shares its output X's)."""
    names = [n.removesuffix("_sp") for n in observation_names]
    center = np.array([OBSERVATION_CENTER[n] for n in names])
    return center, np.array([OBSERVATION_SCALE[n] for n in names])


def scale_observation(obs: np.ndarray, center: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """(obs - center) / scale as float32 (one observation or a batch of them)."""
    return ((obs - center) / scale).astype(np.float32)


def scaled_box(space: gym.spaces.Box, center: np.ndarray, scale: np.ndarray) -> gym.spaces.Box:
    """The observation Box of ``space`` scaled by ``scale_observation``."""
    low, high = (
        scale_observation(space.low, center, scale),
        scale_observation(space.high, center, scale),
    )
    return gym.spaces.Box(low, high, dtype=np.float32)


def normalized_action(a: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Physical action(s) a in [low, high] mapped onto [-1, 1] (float32): the inverse of
    ``RescaleAction``'s map (``info["initial_action_normalized"]``)."""
    return (2.0 * (a - low) / (high - low) - 1.0).astype(np.float32)


class NormalizedObservations(VectorWrapper):
    """A vector env's observations scaled by ``scale_observation`` (``center``, ``scale``),
    also those of ``infos["final_obs"]`` (``SAME_STEP`` autoreset): Gymnasium's vector
    ``TransformObservation`` with this map, for every autoreset mode (Gymnasium's wrapper
    refuses ``SAME_STEP``, whose final observations it would leave unscaled)."""

    def __init__(self, env: VectorEnv, center: np.ndarray, scale: np.ndarray) -> None:
        super().__init__(env)
        self.center, self.scale = center, scale
        self.single_observation_space = scaled_box(env.single_observation_space, center, scale)
        self.observation_space = batch_space(self.single_observation_space, env.num_envs)

    def reset(self, *, seed: Any = None, options: Any = None) -> tuple[np.ndarray, dict[str, Any]]:
        obs, infos = self.env.reset(seed=seed, options=options)
        return scale_observation(obs, self.center, self.scale), infos

    def step(self, actions: Any) -> tuple[np.ndarray, Any, Any, Any, dict[str, Any]]:
        obs, rewards, terms, truncs, infos = self.env.step(actions)
        if "final_obs" in infos:
            for j in np.flatnonzero(infos["_final_obs"]):
                infos["final_obs"][j] = scale_observation(
                    infos["final_obs"][j], self.center, self.scale
                )
        return scale_observation(obs, self.center, self.scale), rewards, terms, truncs, infos


def normalized_vector_env(env: VectorEnv) -> VectorEnv:
    """The batched physical env ``env`` with actions in [-1, 1]^3 (Gymnasium's vector
    ``TransformAction`` with ``RescaleAction``'s map, ``rescale_box``, applied to the
    (K, 3) actions; their dtype kept, as the single env's ``RescaleAction`` keeps it) and
    scaled observations (``NormalizedObservations``)."""
    n, physical = env.num_envs, env.single_action_space
    m = physical.shape[0]
    single, _, to_physical = rescale_box(
        physical, np.full(m, -1.0, np.float32), np.full(m, 1.0, np.float32)
    )

    def actions(a: Any) -> np.ndarray:
        a = np.asarray(a)
        if a.ndim != 2 or a.shape[0] != n:
            raise ValueError(f"actions must have shape ({n}, {m}), got {a.shape}")
        return to_physical(a)  # row by row the single map's numbers

    env = TransformAction(env, actions, batch_space(single, n), single)
    center, scale = observation_scaling(env.unwrapped.observation_names)
    return NormalizedObservations(env, center, scale)


class CryoColdBoxNormalizedEnv(gym.Env):
    """CryoColdBoxNormalized-v0; see the module docstring."""

    metadata = CryoColdBoxEnv.metadata

    def __init__(
        self,
        reward_scale: float = NORMALIZED_REWARD_SCALE,
        reward_transform: str = "bounded",
        **kwargs: Any,
    ) -> None:
        self.physical = CryoColdBoxEnv(
            reward_scale=reward_scale, reward_transform=reward_transform, **kwargs
        )
        self.render_mode = self.physical.render_mode
        self.observation_center, self.observation_scale = observation_scaling(
            self.physical.observation_names
        )
        self._wrap()

    def _wrap(self) -> None:
        center, scale = self.observation_center, self.observation_scale
        self.observation_space = scaled_box(self.physical.observation_space, center, scale)
        env = NormalizedActions(self.physical)
        self._env = TransformObservation(
            env, partial(scale_observation, center=center, scale=scale), self.observation_space
        )
        self.action_space = self._env.action_space

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """As ``CryoColdBoxEnv.reset``; ``info["initial_action"]`` stays physical,
        ``info["initial_action_normalized"]`` is the same in [-1, 1]."""
        obs, info = self._env.reset(seed=seed, options=options)
        self._np_random = self.physical.np_random
        space = self.physical.action_space
        info["initial_action_normalized"] = normalized_action(
            info["initial_action"], space.low, space.high
        )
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
