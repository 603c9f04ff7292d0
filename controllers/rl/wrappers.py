"""The wrappers between CryoColdBox-v0 and an SB3 agent, for training and for evaluation.

Training stack of one vectorised sub-env (inside out):

1. ``CryoColdBoxEnv`` per scenario, reward ``-reward_scale * sum of J_s`` (its docstring);
2. ``TerminationPenalty``: when the plant leaves its domain, the step's reward also gets
   ``-reward_scale * termination_cost * (episode_length - t)``: the time not survived is
   charged at ``termination_cost`` (J per s), so ending an episode early pays only when the
   running cost is above that;
3. ``EpisodeScore``: at the episode's end ``info`` gets ``J_c_cl`` over the time survived,
   ``survived_s``, ``terminated_early`` and ``scenario`` (for the Monitor's CSV);
4. ``ScenarioCycle``: several scenarios behind one env; each reset takes the next one;
5. gymnasium's ``RescaleAction`` to [-1, 1]^3, then SB3's ``Monitor``;

then SB3's ``VecNormalize`` (observations) over the vector env.

For evaluation (``rl:DIR``) ``evaluation_wrappers`` rebuilds steps 5 and the normalisation on
the runner's env with the saved statistics frozen (``FrozenObsNormalization``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from cryo_gym import costs


class TerminationPenalty(gym.Wrapper):
    """Charge the time not survived at ``termination_cost`` [J/s] when ``terminated``."""

    def __init__(self, env: gym.Env, termination_cost: float) -> None:
        super().__init__(env)
        if not termination_cost >= 0:
            raise ValueError(f"termination_cost must be >= 0 J/s, got {termination_cost}")
        self.termination_cost = float(termination_cost)

    def step(self, action: Any) -> tuple:
        obs, reward, terminated, truncated, info = self.env.step(action)
        if terminated:
            base = self.env.unwrapped
            remaining = max(base.episode_length - info["time"], 0.0)
            penalty = base.reward_scale * self.termination_cost * remaining
            reward = float(reward) - penalty
            info["termination_penalty"] = penalty
        return obs, reward, terminated, truncated, info


class EpisodeScore(gym.Wrapper):
    """Put the episode's J_c_cl (over the time survived) into ``info`` at its end."""

    def reset(self, **kwargs: Any) -> tuple:
        self._grid: list[list[float]] = []
        return self.env.reset(**kwargs)

    def step(self, action: Any) -> tuple:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._grid.extend(info["cost_grid"])
        if terminated or truncated:
            grid = np.array(self._grid, dtype=float).reshape(-1, 5)
            info["J_c_cl"] = costs.J_c_cl(grid[:, 1:])["total"] if len(grid) else float("nan")
            info["survived_s"] = float(info["time"])
            info["terminated_early"] = bool(terminated)
            info["scenario"] = self.env.unwrapped.scenario.name
        return obs, reward, terminated, truncated, info


class ScenarioCycle(gym.Env):
    """Several envs with the same spaces (one per scenario) behind one env.

    Reset ``k`` (counting from 0) runs ``envs[(offset + k) % len(envs)]``, seeded from this
    env's generator, so a seeded vector of cycles is deterministic and every scenario gets
    the same share of episodes.
    """

    metadata = {"render_modes": []}

    def __init__(self, envs: Sequence[gym.Env], offset: int = 0) -> None:
        if not envs:
            raise ValueError("ScenarioCycle needs at least one env")
        shapes = {e.observation_space.shape for e in envs}
        if len(shapes) != 1:
            raise ValueError(f"ScenarioCycle: observation shapes differ: {sorted(shapes)}")
        self.envs = list(envs)
        self.observation_space = self.envs[0].observation_space
        self.action_space = self.envs[0].action_space
        self._count = int(offset)
        self.active = self.envs[self._count % len(self.envs)]

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple:
        super().reset(seed=seed)
        self.active = self.envs[self._count % len(self.envs)]
        self._count += 1
        inner_seed = int(self.np_random.integers(2**31 - 1))
        return self.active.reset(seed=inner_seed, options=options)

    def step(self, action: Any) -> tuple:
        return self.active.step(action)

    def close(self) -> None:
        for e in self.envs:
            e.close()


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
    "EpisodeScore",
    "FrozenObsNormalization",
    "ScenarioCycle",
    "TerminationPenalty",
    "evaluation_wrappers",
    "rescale_actions",
]
