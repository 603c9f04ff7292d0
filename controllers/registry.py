"""Controllers by name, for the command line and the sweeps.

A name is resolved, in order, as: a registered name (the built-ins, and whatever
``register_controller`` added in this process); ``rl:DIR``, a policy saved by ``cryo-gym rl
train``; a plugin's entry point of the group ``cryo_gym.controllers`` (an installed package
declares ``[project.entry-points."cryo_gym.controllers"] my-name = "my_pkg.module:factory"``);
``module:attr``, a Controller subclass or a factory importable from ``module``. A factory
takes the controller's keyword options (``period`` among them) and returns a Controller.
``runtime_registrations()`` gives what ``register_controller`` added beyond the built-ins,
which the sweeps ship to their workers.

Each model-based controller also has a built-in output-feedback variant, ``NAME+ekf``: the
same controller with ``observer="ekf"`` (``cryo_gym.controllers.estimation``; oracles "estimated"),
so that the leaderboard lists it as its own row."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from cryo_gym.controllers.base import Controller
from cryo_gym.controllers.pi import DecentralizedPI
from cryo_gym.fileio import quote
from cryo_gym.plugins import entry_point_names, plugin_object
from cryo_gym.validation import is_real


def _nmpc(solver: str) -> Callable[..., Controller]:
    def make(**kw: Any) -> Controller:
        from cryo_gym.controllers.nmpc_decentralized import DecentralizedNMPC

        kw.setdefault("solver", solver)  # --option solver=ipopt_converged overrides it
        return DecentralizedNMPC(**kw)

    return make


def _hier(solver: str) -> Callable[..., Controller]:
    def make(**kw: Any) -> Controller:
        from cryo_gym.controllers.hierarchy import HierarchicalController

        kw.setdefault("solver", solver)  # --option solver=ipopt_converged overrides it
        return HierarchicalController(**kw)

    return make


def _hier_dnn(**kw: Any) -> Controller:
    from cryo_gym.controllers.dnn.controller import HierarchicalDNN

    return HierarchicalDNN(**kw)


def _with_ekf(factory: Callable[..., Controller]) -> Callable[..., Controller]:
    """``factory`` with ``observer="ekf"`` (an ``observer`` option overrides it)."""

    def make(**kw: Any) -> Controller:
        kw.setdefault("observer", "ekf")
        return factory(**kw)

    return make


CONTROLLERS: dict[str, Callable[..., Controller]] = {
    "pi": DecentralizedPI,
    "pi-classic": lambda **kw: DecentralizedPI(pairing="classic", **kw),
    "nmpc-fg": _nmpc("fast_gradient"),
    "nmpc-ipopt": _nmpc("ipopt"),
    "hier-fg": _hier("fast_gradient"),
    "hier-ipopt": _hier("ipopt"),
    "hier-dnn": _hier_dnn,
}
MODEL_BASED = ("nmpc-fg", "nmpc-ipopt", "hier-fg", "hier-ipopt", "hier-dnn")
"""The controllers that read the plant through ``cryo_gym.controllers.estimation.Feedback``."""
for _name in MODEL_BASED:
    CONTROLLERS[f"{_name}+ekf"] = _with_ekf(CONTROLLERS[_name])


BUILTIN = tuple(CONTROLLERS)
ENTRY_POINT_GROUP = "cryo_gym.controllers"


def register_controller(name: str, factory: Callable[..., Controller]) -> None:
    """Make ``factory(period=...)`` available as ``--controller name`` (in this process and,
    through ``runtime_registrations``, in the workers of a sweep started from it)."""
    if not isinstance(name, str) or not name or name.startswith("rl:"):
        raise ValueError(
            f"a controller name must be a non-empty string not starting with rl:, got {quote(name)}"
        )
    if not callable(factory):
        raise ValueError(f"register_controller({quote(name)}): the factory must be callable")
    CONTROLLERS[name] = factory


def runtime_registrations() -> dict[str, Callable[..., Controller]]:
    """The controllers registered in this process beyond the built-ins (name -> factory)."""
    return {k: v for k, v in CONTROLLERS.items() if k not in BUILTIN}


def resolve_factory(name: str) -> Callable[..., Controller] | None:
    """The factory of ``name`` (module docstring: registered, entry point, ``module:attr``),
    registered under ``name`` when found by a plugin; None for an unknown name. An import
    error of a plugin raises ValueError naming it."""
    if name in CONTROLLERS:
        return CONTROLLERS[name]
    factory = plugin_object(ENTRY_POINT_GROUP, name)
    if factory is not None:
        CONTROLLERS[name] = factory
    return factory


def make_controller(name: str, **kwargs: Any) -> Controller:
    """A controller by name (module docstring), or ``rl:DIR`` (a saved RL policy,
    cryo_gym.controllers.rl.policy); ValueError lists the known names, and names ``period`` when it
    is not a finite number of seconds > 0."""
    if not isinstance(name, str):
        raise ValueError(f"controller name must be a string, got {quote(name)}")
    if "period" in kwargs and kwargs["period"] is not None:
        p = kwargs["period"]
        if not (is_real(p) and 0 < p < math.inf):
            raise ValueError(f"period must be a finite number of seconds > 0, got {quote(p)}")
    if name.startswith("rl:"):
        from cryo_gym.controllers.rl.policy import RLPolicy

        return RLPolicy(name[3:], **kwargs)
    factory = resolve_factory(name)
    if factory is None:
        raise ValueError(
            f"unknown controller {quote(name)}; known: {sorted(CONTROLLERS)}, installed plugins "
            f"{sorted(entry_point_names(ENTRY_POINT_GROUP))}, or module:Class"
        )
    controller = factory(**kwargs)
    if not isinstance(controller, Controller):
        raise ValueError(
            f"controller {quote(name)}: the factory returned a {type(controller).__name__}, "
            "not a Controller"
        )
    return controller
