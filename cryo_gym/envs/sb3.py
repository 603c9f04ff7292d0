"""Stable-Baselines3 ``VecEnv`` over the native batched env (``envs/vector.py``).

SB3 has its own vector API (``reset() -> obs``, ``step_async``/``step_wait``, a list of
info dicts, reset in the same step with ``info["terminal_observation"]`` and
``info["TimeLimit.truncated"]``); ``CryoColdBoxSB3VecEnv`` gives the batched env that API,
with the same results as SB3's ``DummyVecEnv`` over single envs (tested)::

    from stable_baselines3 import PPO
    from cryo_gym.envs.sb3 import CryoColdBoxSB3VecEnv

    venv = CryoColdBoxSB3VecEnv(8, scenario="prbs", reward_scale=1e-3)
    PPO("MlpPolicy", venv).learn(10_000)

Stable-Baselines3 is imported when this module is.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from cryo_gym.envs.vector import CryoColdBoxNormalizedVectorEnv, CryoColdBoxVectorEnv
from cryo_gym.extras import require

VecEnv = require("stable_baselines3.common.vec_env.base_vec_env", "the SB3 adapter").VecEnv


def _info_list(infos: dict[str, Any], n: int) -> list[dict[str, Any]]:
    """Gymnasium's dict of arrays and masks as one dict per env."""
    out: list[dict[str, Any]] = [{} for _ in range(n)]
    for key, value in infos.items():
        if key.startswith("_"):
            continue
        mask = infos.get(f"_{key}")
        per_env = _info_list(value, n) if isinstance(value, dict) else value
        if mask is None or mask.all():  # the usual step: every env has the key
            for d, v in zip(out, per_env):
                d[key] = v
        else:
            for j in np.flatnonzero(mask):
                out[j][key] = per_env[j]
    return out


class CryoColdBoxSB3VecEnv(VecEnv):
    """K cold boxes as an SB3 VecEnv; the arguments are ``CryoColdBoxVectorEnv``'s (its
    autoreset is SAME_STEP, as SB3 expects). ``normalized=True``: the batched
    CryoColdBoxNormalized-v0 (``CryoColdBoxNormalizedVectorEnv``: actions in [-1, 1]^3,
    scaled observations, bounded rewards), the same episodes as SB3's ``DummyVecEnv`` of
    ``CryoColdBoxNormalizedEnv``; ``get_attr`` and ``env_method`` reach the physical
    single envs of its rows either way."""

    def __init__(self, num_envs: int = 1, normalized: bool = False, **kwargs: Any) -> None:
        kwargs.pop("autoreset_mode", None)
        cls = CryoColdBoxNormalizedVectorEnv if normalized else CryoColdBoxVectorEnv
        self.venv = cls(num_envs, autoreset_mode="SameStep", **kwargs)
        super().__init__(
            self.venv.num_envs, self.venv.single_observation_space, self.venv.single_action_space
        )
        self._actions: np.ndarray | None = None

    def reset(self) -> np.ndarray:
        options = [o or None for o in self._options]
        obs, infos = self.venv.reset(seed=list(self._seeds), options=options)
        self.reset_infos = _info_list(infos, self.num_envs)
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        obs, rewards, terms, truncs, infos = self.venv.step(self._actions)
        dones = terms | truncs
        step_infos = _info_list(infos, self.num_envs)
        final = _info_list(infos.get("final_info", {}), self.num_envs)
        for j in range(self.num_envs):
            if dones[j]:
                self.reset_infos[j] = {
                    k: v for k, v in step_infos[j].items() if k not in ("final_obs", "final_info")
                }
                step_infos[j] = dict(final[j])
                step_infos[j]["terminal_observation"] = infos["final_obs"][j]
            step_infos[j]["TimeLimit.truncated"] = bool(truncs[j] and not terms[j])
        return obs, rewards.astype(np.float32), dones, step_infos

    def close(self) -> None:
        self.venv.close()

    def _targets(self, indices: Any) -> list[Any]:
        envs = self.venv.unwrapped.envs
        return [envs[i] for i in self._get_indices(indices)]

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        return [getattr(e, attr_name) for e in self._targets(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        for e in self._targets(indices):
            setattr(e, attr_name, value)

    def env_method(
        self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any
    ) -> list[Any]:
        return [
            getattr(e, method_name)(*method_args, **method_kwargs) for e in self._targets(indices)
        ]

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [False for _ in self._targets(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None] * self.num_envs


__all__ = ["CryoColdBoxSB3VecEnv"]
