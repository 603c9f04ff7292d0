"""Controllers by name, for the command line (``cryo-gym run --controller NAME``, or
``rl:DIR`` for a policy saved by ``cryo-gym rl train``).

Each model-based controller also has an output-feedback variant, ``NAME+ekf``: the same
controller with ``observer="ekf"`` (``controllers.estimation``; oracles "estimated"), so
that the leaderboard lists it as its own row."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from controllers.base import Controller
from controllers.pi import DecentralizedPI


def _nmpc(solver: str) -> Callable[..., Controller]:
    def make(**kw: Any) -> Controller:
        from controllers.nmpc_decentralized import DecentralizedNMPC

        kw.setdefault("solver", solver)  # --option solver=ipopt_converged overrides it
        return DecentralizedNMPC(**kw)

    return make


def _hier(solver: str) -> Callable[..., Controller]:
    def make(**kw: Any) -> Controller:
        from controllers.hierarchy import HierarchicalController

        kw.setdefault("solver", solver)  # --option solver=ipopt_converged overrides it
        return HierarchicalController(**kw)

    return make


def _hier_dnn(**kw: Any) -> Controller:
    from controllers.dnn.controller import HierarchicalDNN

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
"""The controllers that read the plant through ``controllers.estimation.Feedback``."""
for _name in MODEL_BASED:
    CONTROLLERS[f"{_name}+ekf"] = _with_ekf(CONTROLLERS[_name])


def register_controller(name: str, factory: Callable[..., Controller]) -> None:
    """Make ``factory(period=...)`` available as ``--controller name``."""
    CONTROLLERS[name] = factory


def make_controller(name: str, **kwargs: Any) -> Controller:
    """A controller by name, or ``rl:DIR`` (a saved RL policy, controllers.rl.policy);
    ValueError lists the known names."""
    if name.startswith("rl:"):
        from controllers.rl.policy import RLPolicy

        return RLPolicy(name[3:], **kwargs)
    if name not in CONTROLLERS:
        raise ValueError(f"unknown controller {name!r}; known: {sorted(CONTROLLERS)}")
    return CONTROLLERS[name](**kwargs)
