"""RLPolicy: a policy trained by ``cryo-gym rl train``, evaluated like every other controller.

``--controller rl:DIR`` (DIR: the ``--out`` folder of a training run) reads ``config.json``,
``policy.npz`` (the policy's weights and the arguments that rebuild it) and, when the run
normalised observations, ``vecnormalize.json`` (the statistics). None of these holds a
pickle: loading a folder runs no code from it. The runner builds its env with the run's
observation settings (``env_kwargs``: ``observe_load``) and passes it through
``wrap_env``, which applies the training wrappers with the saved statistics frozen
(actions in [-1, 1]^3 through gymnasium's ``RescaleAction``, observations normalised as
SB3's ``VecNormalize`` does). ``act`` is the deterministic policy. Loading sets torch to one
CPU thread (process-wide): the policy's small MLP runs about 6x faster that way on this
2-core machine (0.5 ms vs 3 ms per action).

The rule for pickles: a training run also writes SB3's own ``model.zip`` and
``vecnormalize.pkl`` (to continue training with SB3); both hold pickles (the data entry of
``model.zip`` is deserialised by cloudpickle in SB3's ``load``), and unpickling runs any
code planted in the file. They are never read unless asked: a folder with only those
(written before ``policy.npz`` existed) is refused, and loads with ``trust_pickle=True``
(``--trust-pickle`` on the command line) only. ``RLPolicy(DIR, trust_pickle=True)
.write_pickle_free()`` then adds the pickle-free files to a folder you trust.
"""

from __future__ import annotations

import importlib
import json
import math
import pickle
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from cryo_gym.controllers.base import Controller
from cryo_gym.extras import require
from cryo_gym.fileio import TextFileError, atomic_write, quote, read_text

MODEL_FILE = "model.zip"
NORMALIZATION_FILE = "vecnormalize.pkl"
POLICY_FILE = "policy.npz"
STATS_FILE = "vecnormalize.json"
CONFIG_FILE = "config.json"
POLICY_FORMAT = "cryo-gym-rl-policy/1"
STATS_FORMAT = "cryo-gym-obs-normalization/1"
ALGOS = ("ppo", "sac", "td3")
# Where the classes named in policy.npz may come from (each must be a torch module or
# optimiser class): importing these library modules runs no code from the folder.
_CLASS_MODULES = ("torch.nn", "torch.optim", "stable_baselines3")


class PolicyLoadError(ValueError):
    """A training folder that cannot be evaluated (the message names the file)."""


def _algo_class(algo: str) -> Any:
    sb3 = require("stable_baselines3", "an rl:DIR policy")

    classes = {"ppo": sb3.PPO, "sac": sb3.SAC, "td3": sb3.TD3}
    if algo not in classes:
        raise PolicyLoadError(
            f"unknown algorithm {quote(algo)} in {CONFIG_FILE}; use {list(classes)}"
        )
    return classes[algo]


@dataclass
class ObsNormalization:
    """Frozen observation statistics, applied as SB3's ``VecNormalize.normalize_obs``:
    ``clip((obs - mean) / sqrt(var + epsilon), -clip_obs, clip_obs)`` as float32."""

    mean: np.ndarray
    var: np.ndarray
    epsilon: float = 1e-8
    clip_obs: float = 10.0
    norm_obs: bool = True
    count: float = 0.0

    def normalize_obs(self, obs: np.ndarray) -> np.ndarray:
        if not self.norm_obs:
            return obs
        out = np.clip((obs - self.mean) / np.sqrt(self.var + self.epsilon), -self.clip_obs,
                      self.clip_obs)  # fmt: skip
        return out.astype(np.float32)

    @classmethod
    def from_vec_normalize(cls, vec_normalize: Any) -> ObsNormalization:
        """The statistics of an SB3 ``VecNormalize`` (with array observations)."""
        rms = vec_normalize.obs_rms
        return cls(np.array(rms.mean, np.float64), np.array(rms.var, np.float64),
                   float(vec_normalize.epsilon), float(vec_normalize.clip_obs),
                   bool(vec_normalize.norm_obs), float(rms.count))  # fmt: skip

    def to_json(self) -> dict[str, Any]:
        return {"format": STATS_FORMAT, "mean": self.mean.tolist(), "var": self.var.tolist(),
                "epsilon": self.epsilon, "clip_obs": self.clip_obs,
                "norm_obs": self.norm_obs, "count": self.count}  # fmt: skip

    @classmethod
    def load(cls, path: Path) -> ObsNormalization:
        """Read ``vecnormalize.json``; PolicyLoadError naming the file and the field."""
        try:
            data = json.loads(read_text(path, "statistics file"))
        except (TextFileError, json.JSONDecodeError) as err:
            raise PolicyLoadError(f"{path}: not a readable statistics file: {err}") from None
        if not isinstance(data, dict) or data.get("format") != STATS_FORMAT:
            raise PolicyLoadError(f"{path}: not a {STATS_FORMAT} file")
        try:
            mean = np.asarray(data["mean"], np.float64)
            var = np.asarray(data["var"], np.float64)
            scalars = {k: float(data[k]) for k in ("epsilon", "clip_obs", "count")}
        except (KeyError, TypeError, ValueError) as err:
            raise PolicyLoadError(f"{path}: missing or malformed field {err}") from None
        if mean.ndim != 1 or mean.shape != var.shape or not np.all(np.isfinite(mean)):
            raise PolicyLoadError(f"{path}: mean and var must be finite lists of one length")
        if not (np.all(np.isfinite(var)) and np.all(var >= 0)):
            raise PolicyLoadError(f"{path}: var must be finite and >= 0")
        if not all(math.isfinite(v) for v in scalars.values()) or scalars["clip_obs"] <= 0:
            raise PolicyLoadError(f"{path}: epsilon, clip_obs and count must be finite")
        return cls(mean, var, scalars["epsilon"], scalars["clip_obs"],
                   bool(data.get("norm_obs", True)), scalars["count"])  # fmt: skip


# -- policy.npz: the weights and the constructor arguments, as arrays and JSON -------------
def _encode(value: Any, arrays: dict[str, np.ndarray], where: str) -> Any:
    """``value`` as JSON: classes by name, Box spaces as references to arrays."""
    if value is None or isinstance(value, (bool, int, str)):
        return value
    if isinstance(value, float):
        if not math.isfinite(value):
            raise TypeError(f"{where}: a non-finite float")
        return value
    if isinstance(value, (list, tuple)):
        return [_encode(v, arrays, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, dict):
        if not all(isinstance(k, str) and not k.startswith("__") for k in value):
            raise TypeError(f"{where}: keys must be plain strings")
        return {k: _encode(v, arrays, f"{where}.{k}") for k, v in value.items()}
    if isinstance(value, type):
        return {"__class__": f"{value.__module__}:{value.__qualname__}"}
    if isinstance(value, gym.spaces.Box):
        arrays[f"space:{where}:low"] = np.asarray(value.low)
        arrays[f"space:{where}:high"] = np.asarray(value.high)
        return {"__box__": where, "dtype": str(value.dtype)}
    raise TypeError(f"{where}: cannot store a {type(value).__name__}")


def _resolve_class(name: Any, where: str) -> type:
    import torch

    if not isinstance(name, str) or name.count(":") != 1:
        raise PolicyLoadError(f"{where}: a class must be 'module:name', got {quote(name)}")
    module, qualname = name.split(":")
    if not any(module == m or module.startswith(m + ".") for m in _CLASS_MODULES):
        raise PolicyLoadError(
            f"{where}: class {quote(name)} is not from {', '.join(_CLASS_MODULES)}"
        )
    try:
        obj: Any = importlib.import_module(module)
        for part in qualname.split("."):
            obj = getattr(obj, part)
    except (ImportError, AttributeError):
        raise PolicyLoadError(f"{where}: no class {quote(name)} here") from None
    if not (isinstance(obj, type) and issubclass(obj, (torch.nn.Module, torch.optim.Optimizer))):
        raise PolicyLoadError(f"{where}: {quote(name)} is not a torch module or optimiser")
    return obj


def _decode(value: Any, arrays: Any, where: str) -> Any:
    if isinstance(value, list):
        return [_decode(v, arrays, f"{where}[{i}]") for i, v in enumerate(value)]
    if not isinstance(value, dict):
        return value
    if "__class__" in value:
        return _resolve_class(value["__class__"], where)
    if "__box__" in value:
        key = value["__box__"]
        try:
            low, high = arrays[f"space:{key}:low"], arrays[f"space:{key}:high"]
            return gym.spaces.Box(low, high, dtype=np.dtype(value["dtype"]))
        except (KeyError, TypeError, ValueError) as err:
            raise PolicyLoadError(f"{where}: a malformed Box space ({err})") from None
    return {k: _decode(v, arrays, f"{where}.{k}") for k, v in value.items()}


def save_pickle_free(folder: str | Path, policy: Any, stats: Any = None) -> list[Path]:
    """Write ``policy.npz`` (the weights of the SB3 ``policy``, e.g. ``model.policy``, and
    the arguments of its constructor) and, with ``stats`` (a ``VecNormalize`` or an
    ``ObsNormalization``), ``vecnormalize.json`` to ``folder``, each atomically; returns the
    paths. TypeError if the policy's arguments hold a value with no pickle-free form (JSON
    values, classes and Box spaces have one)."""
    import stable_baselines3

    folder = Path(folder)
    params = dict(policy._get_constructor_parameters())  # noqa: SLF001  (SB3's save data)
    params.pop("lr_schedule", None)  # only builds the optimiser; a constant one at load
    arrays: dict[str, np.ndarray] = {}
    kwargs = _encode(params, arrays, "kwargs")
    for key, tensor in policy.state_dict().items():
        arrays[f"state:{key}"] = tensor.detach().cpu().numpy()
    meta = {
        "format": POLICY_FORMAT,
        "policy_class": f"{type(policy).__module__}:{type(policy).__qualname__}",
        "kwargs": kwargs,
        "stable_baselines3": stable_baselines3.__version__,
    }
    arrays["meta"] = np.array(json.dumps(meta, allow_nan=False))
    paths = [atomic_write(folder / POLICY_FILE, lambda fh: np.savez(fh, **arrays))]
    if stats is not None:
        if not isinstance(stats, ObsNormalization):
            stats = ObsNormalization.from_vec_normalize(stats)
        text = json.dumps(stats.to_json(), allow_nan=False, indent=1)
        paths.append(atomic_write(folder / STATS_FILE, lambda fh: fh.write(text), mode="w"))
    return paths


def load_pickle_free(path: Path) -> Any:
    """The SB3 policy in ``policy.npz`` (eval mode, on the CPU), rebuilt from its class and
    arguments and given its weights; PolicyLoadError naming the file otherwise."""
    import torch
    from stable_baselines3.common.policies import BasePolicy

    try:
        with np.load(path, allow_pickle=False) as f:
            arrays = {k: f[k] for k in f.files}
        meta = json.loads(str(arrays.pop("meta")))
    except Exception as err:  # noqa: BLE001  (zip, npy and JSON errors of a damaged file)
        raise PolicyLoadError(f"{path}: not a readable policy file ({err})") from None
    if not isinstance(meta, dict) or meta.get("format") != POLICY_FORMAT:
        raise PolicyLoadError(f"{path}: not a {POLICY_FORMAT} file")
    cls = _resolve_class(meta.get("policy_class"), f"{path}: policy_class")
    if not issubclass(cls, BasePolicy):
        raise PolicyLoadError(f"{path}: {cls.__name__} is not an SB3 policy")
    kwargs = _decode(meta.get("kwargs"), arrays, f"{path}: kwargs")
    if not isinstance(kwargs, dict):
        raise PolicyLoadError(f"{path}: kwargs must be a mapping")
    try:
        policy = cls(lr_schedule=lambda _: 0.0, **kwargs)
        state = {k[6:]: torch.from_numpy(v) for k, v in arrays.items() if k.startswith("state:")}
        policy.load_state_dict(state, strict=True)
    except (TypeError, ValueError, RuntimeError, KeyError) as err:
        raise PolicyLoadError(f"{path}: the policy cannot be rebuilt: {err}") from None
    policy.set_training_mode(False)
    return policy.to("cpu")


def _read_config(folder: Path, name: str) -> dict[str, Any]:
    """config.json as a mapping with checked ``algo``, ``env_kwargs`` and ``normalize``."""
    path = folder / CONFIG_FILE
    try:
        record = json.loads(read_text(path, CONFIG_FILE))
    except TextFileError as err:
        raise PolicyLoadError(f"{name}: {err}") from None
    except json.JSONDecodeError as err:
        raise PolicyLoadError(f"{name}: {path} is not valid JSON: {err}") from None
    if not isinstance(record, dict):
        raise PolicyLoadError(f"{name}: {path} must hold a JSON object, got {quote(record)}")
    if record.get("algo") not in ALGOS:
        raise PolicyLoadError(
            f"{name}: {path}: algo must be one of {list(ALGOS)}, got {quote(record.get('algo'))}"
        )
    env_kwargs = record.get("env_kwargs", {})
    if not isinstance(env_kwargs, dict):
        raise PolicyLoadError(f"{name}: {path}: env_kwargs must be an object")
    dt = env_kwargs.get("dt", 2.0)
    if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not 0 < dt < math.inf:
        raise PolicyLoadError(f"{name}: {path}: env_kwargs.dt must be a number > 0 s, got "
                              f"{quote(dt)}")  # fmt: skip
    if not isinstance(env_kwargs.get("observe_load", False), bool):
        raise PolicyLoadError(f"{name}: {path}: env_kwargs.observe_load must be true or false")
    if record.get("normalize") is not None and not isinstance(record["normalize"], dict):
        raise PolicyLoadError(f"{name}: {path}: normalize must be an object or null")
    return record


SHIPPED_POLICIES = ("ppo",)
"""Policies shipped with cryo-gym (package data ``controllers/rl/policies/NAME``), loadable
as ``rl:NAME`` without training; docs/rl.md gives the command that rebuilds each."""


def shipped_folder(name: str) -> Path | None:
    """The package folder of the shipped policy ``name`` (``SHIPPED_POLICIES``), or None
    (then ``rl:NAME`` is a folder path)."""
    if name not in SHIPPED_POLICIES:
        return None
    from importlib import resources

    folder = Path(str(resources.files("cryo_gym.controllers.rl") / "policies" / name))
    return folder if folder.is_dir() else None


class RLPolicy(Controller):
    """A saved SB3 policy (see the module docstring). ``period`` must be the training dt;
    ``trust_pickle``: read SB3's pickles (``model.zip``, ``vecnormalize.pkl``) of a folder
    that has no pickle-free files (only for folders from someone you trust)."""

    def __init__(
        self, path: str | Path, period: float | None = None, trust_pickle: bool = False
    ) -> None:
        name = f"rl:{path}"
        folder = shipped_folder(str(path)) or Path(path)
        if not folder.is_dir():
            raise PolicyLoadError(f"{name}: no such folder (give the --out of rl train)")
        if not (folder / CONFIG_FILE).is_file():
            raise PolicyLoadError(f"{name}: missing {CONFIG_FILE} in {folder}")
        record = _read_config(folder, name)
        normalized = record.get("normalize") is not None
        safe_policy = (folder / POLICY_FILE).is_file()
        safe_stats = not normalized or (folder / STATS_FILE).is_file()
        # Every file is chosen before any is read: no pickle is opened unless trusted.
        if not safe_policy and not (folder / MODEL_FILE).is_file():
            raise PolicyLoadError(f"{name}: missing {POLICY_FILE} (and {MODEL_FILE}) in {folder}")
        if normalized and not safe_stats and not (folder / NORMALIZATION_FILE).is_file():
            raise PolicyLoadError(f"{name}: missing {STATS_FILE} (and {NORMALIZATION_FILE}) in "
                                  f"{folder}")  # fmt: skip
        if not (safe_policy and safe_stats) and not trust_pickle:
            pickles = ([] if safe_policy else [MODEL_FILE]) + (
                [] if safe_stats else [NORMALIZATION_FILE]
            )
            raise PolicyLoadError(
                f"{name}: {folder} has no {POLICY_FILE}/{STATS_FILE}, only SB3's "
                f"{' and '.join(pickles)}, which hold pickles: reading them runs any code "
                "planted in them. If you trust whoever wrote the folder, load it with "
                "--trust-pickle (trust_pickle=True in Python); docs/rl.md"
            )
        import torch

        # One thread: a small MLP evaluates several times faster than on two busy cores.
        torch.set_num_threads(1)
        if safe_policy:
            model = load_pickle_free(folder / POLICY_FILE)
        else:
            model = self._load_sb3(folder / MODEL_FILE, record["algo"], name)
        vec_normalize: Any = None
        if normalized:
            if safe_stats:
                vec_normalize = ObsNormalization.load(folder / STATS_FILE)
            else:
                vec_normalize = self._load_pickle(folder / NORMALIZATION_FILE, name)
        self.folder = folder
        self._setup(name, model, vec_normalize, record, period)

    @staticmethod
    def _load_sb3(path: Path, algo: str, name: str) -> Any:
        try:
            return _algo_class(algo).load(path, device="cpu")
        except Exception as err:  # noqa: BLE001  (a damaged zip fails in many ways)
            why = f"{type(err).__name__}: {quote(str(err), 200)}"
            raise PolicyLoadError(f"{name}: {path} is not a readable SB3 model: {why}") from None

    @staticmethod
    def _load_pickle(path: Path, name: str) -> Any:
        try:
            with path.open("rb") as f:
                vec_normalize = pickle.load(f)  # noqa: S301  (trusted by the caller)
        except Exception as err:  # noqa: BLE001  (a damaged pickle fails in many ways)
            why = f"{type(err).__name__}: {quote(str(err), 200)}"
            raise PolicyLoadError(f"{name}: {path} is not a readable VecNormalize: {why}") from None
        if not all(hasattr(vec_normalize, a) for a in ("normalize_obs", "norm_obs", "clip_obs")):
            raise PolicyLoadError(f"{name}: {path} does not hold a VecNormalize")
        return vec_normalize

    def write_pickle_free(self, folder: str | Path | None = None) -> list[Path]:
        """Write this policy's ``policy.npz`` (and ``vecnormalize.json``) to ``folder``
        (default: the folder it was read from), e.g. for a folder loaded with
        ``trust_pickle=True``; returns the paths."""
        policy = getattr(self.model, "policy", self.model)  # an SB3 algorithm or its policy
        target = Path(folder) if folder is not None else self.folder
        return save_pickle_free(target, policy, self.vec_normalize)

    @classmethod
    def from_parts(
        cls, name: str, model: Any, vec_normalize: Any, record: dict[str, Any]
    ) -> RLPolicy:
        """A policy from objects in memory (e.g. evaluating during training)."""
        self = cls.__new__(cls)
        self.folder = None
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
        # runs of CryoColdBoxNormalized-v0 (the normalised env's maps, then the statistics
        # and, with a residual, the PI: cryo_gym.controllers.rl.residual); older runs trained on
        # CryoColdBox-v0 with RescaleAction and VecNormalize only
        self.normalized_env = record.get("env_id") == "CryoColdBoxNormalized-v0"
        residual = record.get("residual")
        if residual is not None and not (
            isinstance(residual, dict) and {"base", "scale"} <= set(residual)
        ):
            raise PolicyLoadError(f"{name}: {CONFIG_FILE}: residual must be an object with "
                                  "base and scale")  # fmt: skip
        self.residual_spec = residual
        self.residual: Any = None
        self._fresh = False

    def wrap_env(self, env: gym.Env) -> gym.Env:
        """``env`` (a CryoColdBox-v0) with the training wrappers and frozen statistics."""
        from cryo_gym.controllers.rl.wrappers import evaluation_wrappers

        base = env.unwrapped
        if abs(base.dt - self.trained_dt) > 1e-9:
            raise ValueError(
                f"{self.name} was trained at dt = {self.trained_dt:g} s; it cannot run at "
                f"dt = {base.dt:g} s"
            )
        want = tuple(self.model.observation_space.shape)
        got = tuple(env.observation_space.shape)
        if self.residual_spec is not None:
            got = (got[0] + 3,)  # the PI's action appended
        if want != got:
            raise ValueError(
                f"{self.name}: the model takes observations of shape {want}, the env gives "
                f"{got} (trained with observe_load={self.env_kwargs['observe_load']})"
            )
        stats_shape = getattr(getattr(self.vec_normalize, "mean", None), "shape", got)
        if stats_shape != got:
            raise ValueError(f"{self.name}: {STATS_FILE} has statistics of shape "
                             f"{stats_shape}, the env gives {got}")  # fmt: skip
        if not self.normalized_env:
            return evaluation_wrappers(env, self.vec_normalize)
        return normalized_env_maps(env)

    def reset(self, obs: np.ndarray, info: dict[str, Any], env: Any = None) -> None:
        if abs(self.period - self.trained_dt) > 1e-9:
            raise ValueError(
                f"{self.name} was trained at dt = {self.trained_dt:g} s, asked to run at "
                f"{self.period:g} s"
            )
        if self.residual_spec is not None:
            from cryo_gym.controllers.rl.residual import ResidualPI
            from cryo_gym.controllers.rl.vec import observation_names
            from cryo_gym.envs.wrappers import observation_scaling

            center, scale = observation_scaling(observation_names(self.env_kwargs))
            spec = self.residual_spec
            self.residual = ResidualPI(1, spec["base"], spec["scale"], self.period, center, scale)
            self.residual.reset(0, obs, info)
            self._fresh = True

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        """The deterministic action in [-1, 1]^3 (``wrap_env`` rescales it)."""
        o = np.asarray(obs, dtype=np.float32)
        if self.residual is not None:
            if not self._fresh:  # the PI's action for this step (reset gave the first)
                self.residual.update(0, o)
            self._fresh = False
            o = self.residual.observation(o[None])[0]
        if self.normalized_env and self.vec_normalize is not None:
            o = np.asarray(self.vec_normalize.normalize_obs(o), dtype=np.float32)
        action, _ = self.model.predict(o, deterministic=True)
        action = np.asarray(action, dtype=np.float32).reshape(3)
        if self.residual is not None:
            action = self.residual.compose(action[None])[0]
        return action


def normalized_env_maps(env: gym.Env) -> gym.Env:
    """The runner's CryoColdBox-v0 ``env`` with CryoColdBoxNormalized-v0's maps: actions in
    [-1, 1]^3 (``RescaleAction``) and scaled observations, the numbers of the normalised env
    the policy was trained on."""
    from functools import partial

    from cryo_gym.envs.wrappers import (
        NormalizedActions,
        observation_scaling,
        scale_observation,
        scaled_box,
    )

    center, scale = observation_scaling(list(env.unwrapped.observation_names))
    space = scaled_box(env.observation_space, center, scale)
    return gym.wrappers.TransformObservation(
        NormalizedActions(env), partial(scale_observation, center=center, scale=scale), space
    )


__all__ = [
    "SHIPPED_POLICIES",
    "ObsNormalization",
    "PolicyLoadError",
    "RLPolicy",
    "load_pickle_free",
    "normalized_env_maps",
    "save_pickle_free",
    "shipped_folder",
]
