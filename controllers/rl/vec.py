"""The training vector env of ``cryo-gym rl train``: CryoColdBoxNormalized-v0 for SB3.

From the plants out:

1. the base, ``vec_env``: ``batched`` (the default: the native batched env in one process,
   ``CryoColdBoxSB3VecEnv(normalized=True)``, i.e. SB3's API over
   ``CryoColdBoxNormalizedVectorEnv``), ``dummy`` (SB3's ``DummyVecEnv`` of
   ``CryoColdBoxNormalizedEnv``) or ``subproc`` (SB3's ``SubprocVecEnv`` of the same, one
   process per env). Env i runs training scenario ``i mod len(scenarios)`` (so with n_envs
   a multiple of the scenarios each gets the same share of envs), each episode's random
   draws (PRBS profiles) from its env's seeded generator; all three give the same episodes;
2. ``VecEpisodes``: the termination penalty (a step that leaves the domain is also charged
   ``termination_penalty`` per control step not survived, at most ``termination_horizon``
   steps: with the bounded rewards in (-1, 0] and a horizon of ``1 / (1 - gamma)`` steps,
   leaving the domain is never cheaper than staying at the worst cost) and, at an episode's
   end, its J_c_cl over the time survived, the time survived, whether it left the domain
   and its scenario in the info (for the monitor and TensorBoard);
3. optionally ``VecResidualPI`` (``cryo_gym.controllers.rl.residual``): residual actions around
   a PI, the PI's action appended to the observation;
4. SB3's ``VecMonitor`` (``monitor/vec.monitor.csv``) and, with ``normalize``,
   ``VecNormalize`` (observations).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from cryo_gym import costs
from cryo_gym.controllers.rl.residual import ResidualPI

VEC_ENVS = ("batched", "dummy", "subproc")
MONITOR_KEYS = ("J_c_cl", "survived_s", "terminated_early", "scenario")


def _wrapper_base() -> Any:
    from stable_baselines3.common.vec_env import VecEnvWrapper

    return VecEnvWrapper


def _base_env(vec_env: str, scenarios: Sequence[str], env_kwargs: dict[str, Any]) -> Any:
    n = len(scenarios)
    if vec_env == "batched":
        from cryo_gym.envs.sb3 import CryoColdBoxSB3VecEnv

        return CryoColdBoxSB3VecEnv(n, normalized=True, scenario=list(scenarios), **env_kwargs)
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    from cryo_gym.envs.wrappers import CryoColdBoxNormalizedEnv

    def factory(s: str) -> Any:
        return lambda: CryoColdBoxNormalizedEnv(scenario=s, **env_kwargs)

    fns = [factory(s) for s in scenarios]
    if vec_env == "dummy":
        return DummyVecEnv(fns)
    if vec_env == "subproc":
        return SubprocVecEnv(fns)
    raise ValueError(f"vec_env must be one of {list(VEC_ENVS)}, got {vec_env!r}")


def make_vec_episodes(venv: Any, lengths: dict[str, float], dt: float, penalty: float,
                      horizon: float) -> Any:  # fmt: skip
    """``VecEpisodes`` over ``venv`` (module docstring, step 2); ``lengths``: episode
    length [s] per scenario name."""
    base = _wrapper_base()

    class VecEpisodes(base):
        def __init__(self) -> None:
            super().__init__(venv)
            self.grids: list[list[list[float]]] = [[] for _ in range(venv.num_envs)]
            self.scenarios = [""] * venv.num_envs

        def _started(self, j: int) -> None:
            self.grids[j] = []
            self.scenarios[j] = str(self.venv.reset_infos[j].get("scenario", ""))

        def reset(self) -> np.ndarray:
            obs = self.venv.reset()
            for j in range(self.num_envs):
                self._started(j)
            return obs

        def step_wait(self) -> tuple:
            obs, rewards, dones, infos = self.venv.step_wait()
            rewards = np.asarray(rewards, dtype=np.float32).copy()
            for j in range(self.num_envs):
                info = infos[j]
                self.grids[j].extend(info.get("cost_grid", ()))
                if not dones[j]:
                    continue
                terminated = not info.get("TimeLimit.truncated", False)
                if terminated:
                    left = max(lengths.get(self.scenarios[j], 0.0) - float(info["time"]), 0.0)
                    p = penalty * min(left / dt, horizon)
                    rewards[j] -= p
                    info["termination_penalty"] = p
                grid = np.asarray(self.grids[j], dtype=float).reshape(-1, 5)
                info["J_c_cl"] = costs.J_c_cl(grid[:, 1:])["total"] if len(grid) else 0.0
                info["survived_s"] = float(info["time"])
                info["terminated_early"] = bool(terminated)
                info["scenario"] = self.scenarios[j]
                self._started(j)
            return obs, rewards, dones, infos

    return VecEpisodes()


def make_vec_residual(venv: Any, residual: ResidualPI) -> Any:
    """``VecResidualPI`` over ``venv``: the policy's actions are residuals around
    ``residual``'s PIs, whose actions it observes (``cryo_gym.controllers.rl.residual``)."""
    base = _wrapper_base()
    space = venv.observation_space
    low = np.concatenate([space.low, -np.ones(3, np.float32)])
    high = np.concatenate([space.high, np.ones(3, np.float32)])
    obs_space = gym.spaces.Box(low, high, dtype=np.float32)

    class VecResidualPI(base):
        def __init__(self) -> None:
            super().__init__(venv, observation_space=obs_space)
            self.residual = residual

        def reset(self) -> np.ndarray:
            obs = self.venv.reset()
            for j in range(self.num_envs):
                self.residual.reset(j, obs[j], self.venv.reset_infos[j])
            return self.residual.observation(obs)

        def step_async(self, actions: np.ndarray) -> None:
            self.venv.step_async(self.residual.compose(actions))

        def step_wait(self) -> tuple:
            obs, rewards, dones, infos = self.venv.step_wait()
            going = ~np.asarray(dones, dtype=bool)
            if going.any():  # the PIs of the envs that go on, in one batch
                self.residual.update_rows(going, obs[going])
            for j in np.flatnonzero(~going):
                final = infos[j].get("terminal_observation")
                if final is not None:  # with the PI action of the step that ended it
                    infos[j]["terminal_observation"] = self.residual.observation(
                        np.asarray(final)[None], [j]
                    )[0]
                self.residual.reset(j, obs[j], self.venv.reset_infos[j])
            return self.residual.observation(obs), rewards, dones, infos

    return VecResidualPI()


def observation_names(env_kwargs: dict[str, Any]) -> list[str]:
    """The env's observation names with these keywords (``observe_load``)."""
    from cryo_gym.scenarios import SETPOINT_NAMES
    from cryo_gym.signals import MEASURED_TAGS

    load = ["NCR22_w"] if env_kwargs.get("observe_load", False) else []
    return [*MEASURED_TAGS, *(f"{k}_sp" for k in SETPOINT_NAMES), *load]


def make_training_venv(
    vec_env: str,
    scenarios: Sequence[str],
    n_envs: int,
    env_kwargs: dict[str, Any],
    lengths: dict[str, float],
    termination_penalty: float,
    termination_horizon: float,
    residual: dict[str, Any] | None,
    monitor_dir: Path | None,
) -> tuple[Any, ResidualPI | None]:
    """Steps 1 to 4 of the module docstring but VecNormalize; (venv, its ResidualPI)."""
    from stable_baselines3.common.vec_env import VecMonitor

    from cryo_gym.envs.wrappers import observation_scaling

    names = [scenarios[i % len(scenarios)] for i in range(n_envs)]
    kwargs = {"info_level": "minimal", **env_kwargs}
    venv = _base_env(vec_env, names, kwargs)
    dt = float(env_kwargs.get("dt", 2.0))
    venv = make_vec_episodes(venv, lengths, dt, termination_penalty, termination_horizon)
    res = None
    if residual is not None:
        center, scale = observation_scaling(observation_names(env_kwargs))
        res = ResidualPI(n_envs, residual["base"], residual["scale"], dt, center, scale)
        venv = make_vec_residual(venv, res)
    filename = None if monitor_dir is None else str(monitor_dir / "vec")
    return VecMonitor(venv, filename=filename, info_keywords=MONITOR_KEYS), res


__all__ = [
    "MONITOR_KEYS",
    "VEC_ENVS",
    "make_training_venv",
    "make_vec_episodes",
    "make_vec_residual",
    "observation_names",
]
