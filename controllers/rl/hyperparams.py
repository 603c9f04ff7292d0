"""Hyperparameter files in the rl-zoo3 format: one YAML section per env id.

The shipped files (``configs/{ppo,sac,td3}.yml``) load in rl-zoo3 unchanged: a section
``CryoColdBoxNormalized-v0`` (what ``cryo-gym rl train`` reads) and one for
``CryoColdBox-v0`` (rl-zoo3 only), each of rl-zoo3's keys alone, and a section
``cryo-gym`` with cryo-gym's extensions, which rl-zoo3 never reads (it reads the section of
the env id it trains). A file with one env section is used whatever its id. The rl-zoo3
keys understood here:

- ``n_envs``, ``n_timesteps``, ``policy``;
- ``normalize``: ``true`` / ``false`` or a string/mapping of ``VecNormalize`` keywords,
  e.g. ``"{'norm_obs': True, 'norm_reward': False}"``;
- ``env_kwargs``: keywords of the env (``dt``, ``reward_scale``, ``reward_transform``,
  ``observe_load``, ``observation_noise``, ...), rl-zoo3's key for them too;
- ``policy_kwargs``: a mapping or rl-zoo3's string ``"dict(net_arch=[64, 64],
  activation_fn=nn.Tanh)"``, read without ``eval`` (literals, ``dict(...)`` and the names
  ``nn.<Module>`` / ``th.nn.<Module>`` only);
- ``learning_rate``, ``clip_range``: a number or ``"lin_<value>"`` (linear decay to 0);
- ``noise_type`` (``normal`` | ``ornstein-uhlenbeck``) and ``noise_std`` for TD3/SAC.

Every other key of the env section is passed to the SB3 algorithm's constructor as it is;
SB3 rejects unknown ones. The ``cryo-gym`` section (all optional):

- ``residual``: ``pi`` or ``pi-classic``: the policy's actions are residuals around that PI
  (``cryo_gym.controllers.rl.residual``), ``none`` (default): the policy acts alone;
- ``residual_scale``: the residual's bound per input on the [-1, 1] scale (3 numbers or
  one; default 0.1, 0.2, 0.5);
- ``termination_penalty``: reward charged per control step not survived when the plant
  leaves its domain (default 1.0, the bound of the bounded reward), for at most
  ``termination_horizon`` steps (default ``1 / (1 - gamma)``);
- ``init_action``: ``steady`` (default without residual: the untrained policy's mean action
  is the starting steady-state input), ``zero`` (SB3's initialisation; with a residual the
  default, and then the untrained mean residual is 0: the PI itself).
"""

from __future__ import annotations

import ast
import copy
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from cryo_gym.fileio import TextFileError, load_yaml, quote, quote_names, read_text

ALGOS = ("ppo", "sac", "td3")
ENV_ID = "CryoColdBoxNormalized-v0"
EXTENSIONS = "cryo-gym"
_UNSUPPORTED = ("env_wrapper", "frame_stack", "callback", "vec_env_wrapper")


class HyperparameterError(ValueError):
    """A hyperparameter file that cannot be used (the message names the file and key)."""


@dataclass
class Hyperparameters:
    """One algorithm's settings, split into what cryo-gym uses and what goes to SB3."""

    algo: str
    source: str
    raw: dict[str, Any]
    n_envs: int = 1
    n_timesteps: int = 100_000
    policy: str = "MlpPolicy"
    normalize: dict[str, Any] | None = None
    noise_type: str | None = None
    noise_std: float = 0.1
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    termination_penalty: float = 1.0
    termination_horizon: float | None = None
    residual: str | None = None
    residual_scale: list[float] = field(default_factory=lambda: [0.1, 0.2, 0.5])
    init_action: str = "steady"
    extensions: dict[str, Any] = field(default_factory=dict)
    algo_kwargs: dict[str, Any] = field(default_factory=dict)


def default_file(algo: str) -> Path:
    """The hyperparameter file shipped with cryo-gym for ``algo``."""
    check_algo(algo)
    return Path(str(resources.files("cryo_gym.controllers.rl") / "configs" / f"{algo}.yml"))


def check_algo(algo: str) -> str:
    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {list(ALGOS)}, got {algo!r}")
    return algo


def load_hyperparameters(algo: str, path: str | Path | None = None) -> Hyperparameters:
    """Read the ``algo`` settings from ``path`` (default: the shipped file)."""
    check_algo(algo)
    path = Path(path) if path is not None else default_file(algo)
    try:
        data = load_yaml(read_text(path, "hyperparameter file"), str(path)) or {}
    except TextFileError as err:
        raise HyperparameterError(str(err)) from None
    if not isinstance(data, dict) or not data:
        raise HyperparameterError(f"{path}: expected a mapping of env id -> hyperparameters")
    extensions = data.get(EXTENSIONS, {}) or {}
    envs = {k: v for k, v in data.items() if k != EXTENSIONS}
    if ENV_ID in envs:
        section = envs[ENV_ID]
    elif len(envs) == 1 and next(iter(envs)) in ALGOS:
        raise HyperparameterError(
            f"{path}: a section named after an algorithm ({quote(next(iter(envs)))}) is not an "
            f"env id: the file holds one section per env id, e.g. {ENV_ID!r}, for {algo}"
        )
    elif len(envs) == 1:
        section = next(iter(envs.values()))
    else:
        raise HyperparameterError(f"{path}: no section {ENV_ID!r} (found {quote_names(data)})")
    if not isinstance(section, dict):
        raise HyperparameterError(f"{path}: the section must be a mapping of keys")
    if not isinstance(extensions, dict):
        raise HyperparameterError(f"{path}: the section {EXTENSIONS!r} must be a mapping")
    hp = parse_section(algo, section, str(path))
    parse_extensions(hp, extensions, str(path))
    return hp


def parse_extensions(hp: Hyperparameters, ext: dict[str, Any], source: str) -> None:
    """The ``cryo-gym`` section into ``hp`` (module docstring)."""
    from cryo_gym.controllers.rl.residual import check_residual

    unknown = set(ext) - {"residual", "residual_scale", "termination_penalty",
                          "termination_horizon", "init_action"}  # fmt: skip
    if unknown:
        raise HyperparameterError(f"{source}: {EXTENSIONS}: unknown keys {sorted(unknown)}")
    hp.extensions = copy.deepcopy(ext)
    residual = ext.get("residual", "none")
    if residual not in (None, "none"):
        try:
            hp.residual, hp.residual_scale = check_residual(
                residual, ext.get("residual_scale", hp.residual_scale), source
            )
        except ValueError as err:
            raise HyperparameterError(str(err)) from None
        hp.init_action = "zero"
    hp.termination_penalty = _float(
        source, "termination_penalty", ext.get("termination_penalty", hp.termination_penalty)
    )
    if not hp.termination_penalty >= 0:
        raise HyperparameterError(f"{source}: termination_penalty must be >= 0")
    if ext.get("termination_horizon") is not None:
        hp.termination_horizon = _float(source, "termination_horizon",
                                        ext["termination_horizon"])  # fmt: skip
        if not hp.termination_horizon >= 0:
            raise HyperparameterError(f"{source}: termination_horizon must be >= 0 steps")
    hp.init_action = str(ext.get("init_action", hp.init_action))
    if hp.init_action not in ("steady", "zero"):
        raise HyperparameterError(f"{source}: init_action must be 'steady' or 'zero'")


_POSITIVE_COUNTS = ("n_steps", "batch_size", "n_epochs", "buffer_size")
"""Algorithm keys that count steps or samples: integers >= 1 (SB3 asserts on them)."""


def parse_section(algo: str, section: dict[str, Any], source: str = "<dict>") -> Hyperparameters:
    """Hyperparameters from one rl-zoo3 section (a dict as read from the YAML)."""
    for key in _UNSUPPORTED:
        if key in section:
            raise HyperparameterError(f"{source}: key {key!r} is not supported by cryo-gym")
    hp = Hyperparameters(algo=algo, source=source, raw=copy.deepcopy(section))
    rest = dict(section)
    if "n_envs" in rest:
        hp.n_envs = _int(source, "n_envs", rest.pop("n_envs"), 1, 64)
    if "n_timesteps" in rest:
        hp.n_timesteps = _int(source, "n_timesteps", rest.pop("n_timesteps"), 1, 10**9)
    hp.policy = str(rest.pop("policy", hp.policy))
    hp.normalize = _normalize(source, rest.pop("normalize", False))
    if "noise_type" in rest:
        hp.noise_type = str(rest.pop("noise_type"))
        if hp.noise_type not in ("normal", "ornstein-uhlenbeck"):
            raise HyperparameterError(
                f"{source}: noise_type must be 'normal' or 'ornstein-uhlenbeck', "
                f"got {quote(hp.noise_type)}"
            )
    hp.noise_std = _float(source, "noise_std", rest.pop("noise_std", hp.noise_std))
    env_kwargs = rest.pop("env_kwargs", None) or {}
    if not isinstance(env_kwargs, dict):
        raise HyperparameterError(
            f"{source}: env_kwargs must be a mapping, got {quote(env_kwargs)}"
        )
    hp.env_kwargs = dict(env_kwargs)
    for key in ("termination_cost", "termination_penalty", "init_action", "residual"):
        if key in rest:
            raise HyperparameterError(
                f"{source}: {key!r} is a cryo-gym extension: it goes into the section "
                f"{EXTENSIONS!r} (rl-zoo3 would pass it to the algorithm)"
            )
    if "policy_kwargs" in rest:
        rest["policy_kwargs"] = parse_policy_kwargs(source, rest["policy_kwargs"])
    for key in ("learning_rate", "clip_range"):
        if key in rest:
            rest[key] = _schedule(source, key, rest[key])
            if isinstance(rest[key], float) and not (math.isfinite(rest[key]) and rest[key] > 0):
                raise HyperparameterError(f"{source}: {key} must be a number > 0 or "
                                          f"'lin_<number>', got {rest[key]}")  # fmt: skip
    for key, value in rest.items():
        if isinstance(value, float) and not math.isfinite(value):
            raise HyperparameterError(f"{source}: {key} must be finite, got {value}")
    for key in _POSITIVE_COUNTS:
        if key in rest:
            rest[key] = _int(source, key, rest[key], 1, 10**9)
    hp.algo_kwargs = rest
    return hp


def _float(source: str, key: str, value: Any) -> float:
    if isinstance(value, bool):
        raise HyperparameterError(f"{source}: {key} must be a number, got {quote(value)}")
    try:
        return float(value)
    except (TypeError, ValueError, OverflowError):
        raise HyperparameterError(f"{source}: {key} must be a number, got {quote(value)}") from None


def _int(source: str, key: str, value: Any, lo: int, hi: int) -> int:
    try:
        v = int(float(value))
    except (TypeError, ValueError, OverflowError) as err:
        raise HyperparameterError(
            f"{source}: {key} must be an integer, got {quote(value)}"
        ) from err
    if not lo <= v <= hi:
        raise HyperparameterError(f"{source}: {key} must be in [{lo}, {hi}], got {v}")
    return v


def _normalize(source: str, value: Any) -> dict[str, Any] | None:
    if isinstance(value, str):
        value = _literal(source, "normalize", value)
    if value is True:
        return {}
    if value in (False, None):
        return None
    if isinstance(value, dict):
        return dict(value)
    raise HyperparameterError(
        f"{source}: normalize must be a bool or a mapping, got {quote(value)}"
    )


def _schedule(source: str, key: str, value: Any) -> Any:
    if isinstance(value, str) and value.startswith("lin_"):
        try:
            start = float(value[4:])
        except ValueError:
            raise HyperparameterError(
                f"{source}: {key} must be a number or 'lin_<number>', got {quote(value)}"
            ) from None

        def linear(progress_remaining: float) -> float:
            return progress_remaining * start

        return linear
    if isinstance(value, bool):
        raise HyperparameterError(f"{source}: {key} must be a number or 'lin_<number>'")
    try:
        return float(value)
    except (TypeError, ValueError) as err:
        raise HyperparameterError(
            f"{source}: {key} must be a number or 'lin_<number>', got {quote(value)}"
        ) from err


def parse_policy_kwargs(source: str, value: Any) -> dict[str, Any]:
    """``policy_kwargs`` as a dict: a mapping, or rl-zoo3's ``"dict(...)"`` string."""
    if isinstance(value, dict):
        out = dict(value)
    elif isinstance(value, str):
        out = _literal(source, "policy_kwargs", value)
        if not isinstance(out, dict):
            raise HyperparameterError(f"{source}: policy_kwargs must be a dict, got {quote(value)}")
    else:
        raise HyperparameterError(f"{source}: policy_kwargs must be a mapping or a string")
    if isinstance(out.get("activation_fn"), str):
        out["activation_fn"] = _torch_module(source, out["activation_fn"])
    return out


def _literal(source: str, key: str, text: str) -> Any:
    try:
        tree = ast.parse(text.strip(), mode="eval")
        return _eval_node(tree.body)
    except (SyntaxError, ValueError) as err:
        raise HyperparameterError(f"{source}: cannot read {key} {quote(text)}: {err}") from err


def _eval_node(node: ast.AST) -> Any:
    """Literals, lists/tuples/dicts, dict(k=v), and nn.<Module> names (nothing else)."""
    if isinstance(node, ast.Call):
        if not (isinstance(node.func, ast.Name) and node.func.id == "dict") or node.args:
            raise ValueError("only dict(key=value, ...) calls are allowed")
        return {kw.arg: _eval_node(kw.value) for kw in node.keywords}
    if isinstance(node, ast.Dict):
        return {_eval_node(k): _eval_node(v) for k, v in zip(node.keys, node.values)}
    if isinstance(node, (ast.List, ast.Tuple)):
        items = [_eval_node(e) for e in node.elts]
        return items if isinstance(node, ast.List) else tuple(items)
    if isinstance(node, ast.Attribute):
        return _torch_module("", ast.unparse(node))
    if isinstance(node, ast.Name) and node.id in ("True", "False", "None"):
        return {"True": True, "False": False, "None": None}[node.id]
    return ast.literal_eval(node)


def _torch_module(source: str, name: str) -> Any:
    import torch.nn as nn

    short = name.removeprefix("th.").removeprefix("torch.").removeprefix("nn.")
    module = getattr(nn, short, None)
    if module is None or not isinstance(module, type) or not issubclass(module, nn.Module):
        raise ValueError(f"{quote(name)} is not a torch.nn module")
    return module


__all__ = [
    "ALGOS",
    "HyperparameterError",
    "Hyperparameters",
    "check_algo",
    "default_file",
    "load_hyperparameters",
    "parse_extensions",
    "parse_policy_kwargs",
    "parse_section",
]
