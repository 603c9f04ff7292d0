"""What a subsystem is: named states, inputs u_s, outputs y_s and coupling signals.

A subsystem S_s owns its states x_s, its inputs u_s, its regulated outputs y_s, its
disturbances d_s and two sets of coupling signals (paper, section 2 and Table 1):

- ``v_in``: the signals v_{s'->s} it receives, one list of names per neighbour s';
- ``v_out``: the signals v_{s->s'} it sends, one list of names per neighbour s'.

A signal is identified by ``Signal(src, dst, name)`` and printed as ``T_H[2->1]``.
Concrete subsystems implement ``equations`` once, as CasADi expressions; from it the base
class builds

- ``function``: CasADi Function (x, u, v_in, d) -> (xdot, y, v_out, tags, margin), flat
  vectors in the documented orders (``state_names``, ``input_names``, ``v_in_signals`` ...);
- ``simulate``: the subsystem alone over a horizon, from its state, its input profile and a
  presumed incoming coupling profile (zero-order hold over each step), returning its
  outgoing profile, outputs and states. This is the interface the coordinator and the local
  NMPCs use.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, NamedTuple

import casadi as ca
import numpy as np

from cryo_gym.components.stream import DomainChecks
from cryo_gym.parameters import DEFAULT_PARAMS, PlantParams


class Signal(NamedTuple):
    """A coupling signal v_{src->dst}: ``name`` is the paper's T_H, P_H, P_C, M_H, M_C, T_C."""

    src: str
    dst: str
    name: str

    def __str__(self) -> str:
        return f"{self.name}[{self.src[1:]}->{self.dst[1:]}]"

    @property
    def unit(self) -> str:
        return {"T": "K", "P": "Pa", "M": "kg/s"}[self.name[0]]


@dataclass
class SubsystemEquations:
    """Expressions returned by ``Subsystem.equations``, all keyed by name.

    xdot: state derivatives; y: regulated outputs; v_out: outgoing signals keyed by Signal;
    tags: every plant tag and diagnostic this subsystem computes; energy: energy-storage
    rates and boundary terms [W] for balance checks.
    """

    xdot: dict[str, Any]
    y: dict[str, Any]
    v_out: dict[Signal, Any]
    tags: dict[str, Any]
    energy: dict[str, Any] = field(default_factory=dict)


@dataclass
class SubsystemTrajectory:
    """Result of ``Subsystem.simulate`` over n steps of dt seconds.

    t: (n+1,) s; x: (n+1, n_x) states; y: (n, n_y) outputs at the start of each step;
    v_out: (n, n_vout) outgoing signals at the start of each step; margin: (n,) min domain
    margin; names of the columns in ``state_names``, ``output_names``, ``v_out_names``.
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    v_out: np.ndarray
    margin: np.ndarray
    state_names: list[str]
    output_names: list[str]
    v_out_names: list[str]


class Subsystem:
    """Base class of S1..S4. Subclasses set the class attributes and ``equations``."""

    name: str = ""
    description: str = ""
    state_names: list[str] = []
    input_names: list[str] = []
    output_names: list[str] = []
    disturbance_names: list[str] = []
    v_in_spec: dict[str, list[str]] = {}
    v_out_spec: dict[str, list[str]] = {}
    units: dict[str, str] = {}

    def __init__(self, params: PlantParams = DEFAULT_PARAMS) -> None:
        self.params = params
        self._function: ca.Function | None = None
        self._integrators: dict[tuple[float, int], ca.Function] = {}

    # -- signal bookkeeping -------------------------------------------------------------
    @property
    def v_in_signals(self) -> list[Signal]:
        return [Signal(src, self.name, n) for src, names in self.v_in_spec.items() for n in names]

    @property
    def v_out_signals(self) -> list[Signal]:
        return [Signal(self.name, dst, n) for dst, names in self.v_out_spec.items() for n in names]

    @property
    def tag_names(self) -> list[str]:
        self.function  # noqa: B018 - builds the tags list
        return self._tag_names

    # -- the model ----------------------------------------------------------------------
    def equations(
        self,
        x: dict[str, Any],
        u: dict[str, Any],
        v_in: dict[Signal, Any],
        d: dict[str, Any],
        checks: DomainChecks,
    ) -> SubsystemEquations:
        raise NotImplementedError

    def symbolic(
        self, sym: type = ca.SX
    ) -> tuple[dict[str, Any], dict[str, Any], dict[Signal, Any], dict[str, Any]]:
        """Fresh symbols (x, u, v_in, d) as dicts keyed like ``equations`` expects."""
        x = {n: sym.sym(f"{self.name}.{n}") for n in self.state_names}
        u = {n: sym.sym(f"{self.name}.{n}") for n in self.input_names}
        v = {s: sym.sym(str(s)) for s in self.v_in_signals}
        d = {n: sym.sym(f"{self.name}.{n}") for n in self.disturbance_names}
        return x, u, v, d

    @property
    def function(self) -> ca.Function:
        """(x, u, v_in, d) -> (xdot, y, v_out, tags, margin) as flat vectors."""
        if self._function is None:
            x, u, v, d = self.symbolic()
            checks = DomainChecks()
            eq = self.equations(x, u, v, d, checks)
            self._tag_names = list(eq.tags)
            margins = checks.margins()
            self._function = ca.Function(
                self.name,
                [_vec(x.values()), _vec(u.values()), _vec(v.values()), _vec(d.values())],
                [
                    _vec(eq.xdot[n] for n in self.state_names),
                    _vec(eq.y[n] for n in self.output_names),
                    _vec(eq.v_out[s] for s in self.v_out_signals),
                    _vec(eq.tags.values()),
                    ca.mmin(_vec(margins)) if margins else ca.SX(1.0),
                ],
                ["x", "u", "v_in", "d"],
                ["xdot", "y", "v_out", "tags", "margin"],
            )
        return self._function

    def evaluate(self, x: Any, u: Any, v_in: Any, d: Any = ()) -> dict[str, np.ndarray]:
        """Numeric evaluation at one point; returns xdot, y, v_out, tags, margin arrays."""
        out = self.function(x, u, v_in, list(d) if len(d) else np.zeros(0))
        return {k: np.asarray(out[i]).ravel() for i, k in enumerate(self.function.name_out())}

    # -- simulation alone -----------------------------------------------------------------
    def step_function(self, dt: float, n_sub: int = 1) -> ca.Function:
        """One step of dt seconds (n_sub ROS2 sub-steps) with u, v_in, d held constant."""
        from cryo_gym.numerics.integrators import ros2_step

        key = (float(dt), int(n_sub))
        if key not in self._integrators:
            f = self.function
            nx, nu, nv, nd = (f.size1_in(i) for i in range(4))
            x = ca.SX.sym("x", nx)
            p = ca.SX.sym("p", nu + nv + nd)
            rhs = f(x, p[:nu], p[nu : nu + nv], p[nu + nv :])[0]
            self._integrators[key] = ros2_step(
                ca.Function(f"{self.name}_ode", [x, p], [rhs]), dt, n_sub, f"{self.name}_step"
            )
        return self._integrators[key]

    def simulate(
        self,
        x0: Any,
        u_profile: Any,
        v_in_profile: Any,
        dt: float,
        d_profile: Any | None = None,
        n_sub: int = 1,
    ) -> SubsystemTrajectory:
        """Simulate this subsystem alone.

        x0: (n_x,) initial state; u_profile: (n, n_u); v_in_profile: (n, n_vin) presumed
        incoming signals (columns in ``v_in_signals`` order, SI units); d_profile: (n, n_d);
        dt [s] the step, each profile held constant over its step. Returns the outgoing
        profile, outputs and states (see ``SubsystemTrajectory``).
        """
        v_in_profile = np.atleast_2d(np.asarray(v_in_profile, dtype=float))
        n = v_in_profile.shape[0]
        f = self.function
        nu, nv, nd = f.size1_in(1), f.size1_in(2), f.size1_in(3)
        u_profile = _profile(u_profile, n, nu, "u_profile")
        d_profile = _profile(
            d_profile if d_profile is not None else np.zeros((n, nd)), n, nd, "d_profile"
        )
        if v_in_profile.shape[1] != nv:
            raise ValueError(f"v_in_profile must have {nv} columns ({self.v_in_signals})")
        step = self.step_function(dt, n_sub)
        xs = np.empty((n + 1, f.size1_in(0)))
        xs[0] = np.asarray(x0, dtype=float).ravel()
        ys, vs, ms = [], [], []
        for k in range(n):
            out = f(xs[k], u_profile[k], v_in_profile[k], d_profile[k])
            ys.append(np.asarray(out[1]).ravel())
            vs.append(np.asarray(out[2]).ravel())
            ms.append(float(out[4]))
            p = np.concatenate([u_profile[k], v_in_profile[k], d_profile[k]])
            xs[k + 1] = np.asarray(step(xs[k], p)).ravel()
        return SubsystemTrajectory(
            t=np.arange(n + 1) * dt,
            x=xs,
            y=np.array(ys).reshape(n, -1),
            v_out=np.array(vs).reshape(n, -1),
            margin=np.array(ms),
            state_names=list(self.state_names),
            output_names=list(self.output_names),
            v_out_names=[str(s) for s in self.v_out_signals],
        )


def cell_states(exchanger: str, n: int) -> list[str]:
    """State names of an exchanger's cells: h_<name>_hot_0.., h_<name>_cold_0.. (J/kg)."""
    return [f"h_{exchanger}_{side}_{i}" for side in ("hot", "cold") for i in range(n)]


def _vec(items: Any) -> Any:
    items = [i if isinstance(i, ca.SX) else ca.SX(i) for i in items]
    return ca.vertcat(*items) if items else ca.SX(0, 1)


def _profile(a: Any, n: int, width: int, name: str) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    if a.ndim == 1 and width and a.shape[0] == width:
        a = np.tile(a, (n, 1))
    a = a.reshape(n, width) if a.size == n * width else a
    if a.shape != (n, width):
        raise ValueError(f"{name} must have shape ({n}, {width}), got {a.shape}")
    return a
