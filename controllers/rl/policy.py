"""RLPolicy: a policy trained by ``cryo-gym rl train``, evaluated like every other controller.

``--controller rl:DIR`` (DIR: the ``--out`` folder of a training run) loads ``model.zip``,
``vecnormalize.pkl`` (when the run normalised observations) and ``config.json``. The runner
builds its env with the run's observation settings (``env_kwargs``: ``observe_load``) and
passes it through ``wrap_env``, which applies the training wrappers with the saved
statistics frozen (actions in [-1, 1]^3 through gymnasium's ``RescaleAction``, observations
through the saved ``VecNormalize``). ``act`` is the deterministic policy. Loading sets torch
to one CPU thread (process-wide): the policy's small MLP runs about 6x faster that way on
this 2-core machine (0.5 ms vs 3 ms per action).
"""

from __future__ import annotations

import json
import pickle
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from controllers.base import Controller

MODEL_FILE = "model.zip"
NORMALIZATION_FILE = "vecnormalize.pkl"
CONFIG_FILE = "config.json"


class PolicyLoadError(ValueError):
    """A training folder that cannot be evaluated (the message names the file)."""


def _algo_class(algo: str) -> Any:
    import stable_baselines3 as sb3

    classes = {"ppo": sb3.PPO, "sac": sb3.SAC, "td3": sb3.TD3}
    if algo not in classes:
        raise PolicyLoadError(f"unknown algorithm {algo!r} in {CONFIG_FILE}; use {list(classes)}")
    return classes[algo]


class RLPolicy(Controller):
    """A saved SB3 policy (see the module docstring). ``period`` must be the training dt."""

    def __init__(self, path: str | Path, period: float | None = None) -> None:
        folder = Path(path)
        if not folder.is_dir():
            raise PolicyLoadError(f"rl:{path}: no such folder (give the --out of rl train)")
        for required in (CONFIG_FILE, MODEL_FILE):
            if not (folder / required).is_file():
                raise PolicyLoadError(f"rl:{path}: missing {required} in {folder}")
        try:
            record = json.loads((folder / CONFIG_FILE).read_text())
        except json.JSONDecodeError as err:
            raise PolicyLoadError(f"rl:{path}: {CONFIG_FILE} is not valid JSON: {err}") from err
        import torch

        # One thread: a small MLP evaluates several times faster than on two busy cores.
        torch.set_num_threads(1)
        model = _algo_class(record.get("algo", "?")).load(folder / MODEL_FILE, device="cpu")
        vec_normalize = None
        if record.get("normalize") is not None:
            stats = folder / NORMALIZATION_FILE
            if not stats.is_file():
                raise PolicyLoadError(f"rl:{path}: missing {NORMALIZATION_FILE} in {folder}")
            with stats.open("rb") as f:
                vec_normalize = pickle.load(f)  # VecNormalize without its venv
        self._setup(f"rl:{path}", model, vec_normalize, record, period)

    @classmethod
    def from_parts(
        cls, name: str, model: Any, vec_normalize: Any, record: dict[str, Any]
    ) -> RLPolicy:
        """A policy from objects in memory (e.g. evaluating during training)."""
        self = cls.__new__(cls)
        self._setup(name, model, vec_normalize, record, None)
        return self

    def _setup(
        self, name: str, model: Any, vec_normalize: Any, record: dict[str, Any], period: Any
    ) -> None:
        self.name = name
        self.model = model
        self.vec_normalize = vec_normalize
        self.record = record
        env_kwargs = record.get("env_kwargs", {})
        self.trained_dt = float(env_kwargs.get("dt", 2.0))
        self.period = self.trained_dt if period is None else float(period)
        if abs(self.period - self.trained_dt) > 1e-9:
            raise ValueError(
                f"{name} was trained at dt = {self.trained_dt:g} s; it cannot run at "
                f"dt = {self.period:g} s"
            )
        self.env_kwargs = {"observe_load": bool(env_kwargs.get("observe_load", False))}
        self.oracles = {
            "state": "measured",
            "load": "true" if self.env_kwargs["observe_load"] else "none",
        }

    def wrap_env(self, env: gym.Env) -> gym.Env:
        """``env`` (a CryoColdBox-v0) with the training wrappers and frozen statistics."""
        from controllers.rl.wrappers import evaluation_wrappers

        base = env.unwrapped
        if abs(base.dt - self.trained_dt) > 1e-9:
            raise ValueError(
                f"{self.name} was trained at dt = {self.trained_dt:g} s; it cannot run at "
                f"dt = {base.dt:g} s"
            )
        want = tuple(self.model.observation_space.shape)
        got = tuple(env.observation_space.shape)
        if want != got:
            raise ValueError(
                f"{self.name}: the model takes observations of shape {want}, the env gives "
                f"{got} (trained with observe_load={self.env_kwargs['observe_load']})"
            )
        return evaluation_wrappers(env, self.vec_normalize)

    def reset(self, obs: np.ndarray, info: dict[str, Any], env: Any = None) -> None:
        if abs(self.period - self.trained_dt) > 1e-9:
            raise ValueError(
                f"{self.name} was trained at dt = {self.trained_dt:g} s, asked to run at "
                f"{self.period:g} s"
            )

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        """The deterministic action in [-1, 1]^3 (``wrap_env`` rescales it)."""
        action, _ = self.model.predict(np.asarray(obs, dtype=np.float32), deterministic=True)
        return np.asarray(action, dtype=np.float32)


__all__ = ["PolicyLoadError", "RLPolicy"]
