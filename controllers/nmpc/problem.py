"""The local NMPC problem of a controlled subsystem (S1 or S4), built once, solved often.

    min_{u in U}  J_loc(u) = sum_{i=0}^{N-1} || y_s(k+i+1) - r_s ||^2_Q      (R = 0)

Prediction with the subsystem's own model (``Subsystem.function``, the plant's one set of
equations) from its state x_s, its presumed incoming coupling profile v_in (one column per
move) and its disturbance d (the load for S1), held over each move. Each move lasts
``step`` seconds and is integrated by ``n_sub`` ROS2 sub-steps with W^-1 = (I - gamma h
J)^-1 evaluated once per solve at the current state (a W-method: second order with any W,
L-stable with the exact one). Freezing W keeps the Jacobian out of the gradient, which CasADi
takes by reverse-mode AD of the whole prediction. y is read at the end of each move
(y(k) does not depend on u).

Decision variables are scaled to [0, 1] by the actuator ranges: S1 (NCR22_a [0, 55] W,
CV155 [0, 100] %), S4 (DeltaP156 [0, 12] bar); the box is the unit box.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from cryo_gym import costs
from cryo_gym.codegen import compiled
from cryo_gym.integrators import GAMMA
from cryo_gym.parameters import BAR
from cryo_gym.plant import ColdBoxPlant
from cryo_gym.simulator import Buffered

# Actuator ranges of the paper, except CV155's lower bound: below about 45 % the JT stream
# leaves NEF1 colder than the bath and the return gas turns wet beyond what the LP tables
# cover (docs/plant.md), so the local problems keep CV155 >= 45 % (an operating constraint
# of the controller, documented in docs/nmpc.md; the environment itself accepts 0-100 %).
INPUT_RANGES = {"NCR22_a": (0.0, 55.0), "CV155": (45.0, 100.0), "DeltaP156": (0.0, 12.0 * BAR)}
WEIGHTS = {"S1": [costs.Q1[0], costs.Q1[1]], "S4": [costs.Q4]}


@dataclass
class ProblemData:
    """One instance (x_s, r_s, v_in, d) of a local problem: x (n_x,), r (n_y,),
    v_in (N, n_v) presumed incoming profile, d (n_d,)."""

    x: np.ndarray
    r: np.ndarray
    v_in: np.ndarray
    d: np.ndarray


class LocalProblem:
    """Local problem of subsystem ``name`` ("S1" or "S4") on ``plant`` (cv156_mode "pi").

    N moves of ``step`` s, ``n_sub`` ROS2 sub-steps per move. ``parameters(data, z)`` builds
    the parameter vector (with W^-1 from the compiled ``winv_fn``); ``cost_grad(z)`` calls the
    compiled cost-and-gradient function through a buffer for the parameters last set.
    """

    def __init__(
        self,
        plant: ColdBoxPlant,
        name: str = "S1",
        N: int = 6,
        step: float = 10.0,
        n_sub: int = 1,
        jit: bool | None = None,
    ) -> None:
        if name not in WEIGHTS:
            raise ValueError(f"local NMPC exists for S1 and S4, not {name!r}")
        if N < 1 or not step > 0 or n_sub < 1:
            raise ValueError("N >= 1, step > 0 and n_sub >= 1 are required")
        self.name, self.N, self.step, self.n_sub = name, int(N), float(step), int(n_sub)
        self.sub = plant.subsystems[name]
        f = self.sub.function
        self.nx, self.nu, self.nv, self.nd = (f.size1_in(i) for i in range(4))
        self.ny = f.size1_out(1)
        self.input_names = list(self.sub.input_names)
        self.lo = np.array([INPUT_RANGES[n][0] for n in self.input_names])
        self.hi = np.array([INPUT_RANGES[n][1] for n in self.input_names])
        self.n_dec = self.N * self.nu
        h = self.step / self.n_sub

        z = ca.SX.sym("z", self.n_dec)
        x0 = ca.SX.sym("x0", self.nx)
        r = ca.SX.sym("r", self.ny)
        V = ca.SX.sym("V", self.nv, self.N)
        d = ca.SX.sym("d", self.nd)
        Wi = ca.SX.sym("W_inv", self.nx, self.nx)
        Q = ca.DM(WEIGHTS[name])
        span = ca.DM(self.hi - self.lo)
        x, J = x0, 0
        for i in range(self.N):
            u = ca.DM(self.lo) + z[i * self.nu : (i + 1) * self.nu] * span
            for _ in range(self.n_sub):
                k1 = ca.mtimes(Wi, f(x, u, V[:, i], d)[0])
                k2 = ca.mtimes(Wi, f(x + h * k1, u, V[:, i], d)[0] - 2.0 * k1)
                x = x + h * (1.5 * k1 + 0.5 * k2)
            e = f(x, u, V[:, i], d)[1] - r
            J = J + ca.sum1(Q * e**2)
        args = [z, x0, r, ca.vec(V), d, ca.vec(Wi)]
        self.J_expr, self.z, self.params = J, z, ca.vertcat(*args[1:])
        tag = f"nmpc_{name}_{plant.cv156_mode}_N{self.N}_s{self.step:g}_{self.n_sub}"
        self.cost_grad_fn = compiled(
            ca.Function(f"{tag}_cg", [z, self.params], [J, ca.gradient(J, z)]), jit
        )
        xs, us = ca.SX.sym("x", self.nx), ca.SX.sym("u", self.nu)
        jac = ca.jacobian(f(xs, us, V[:, 0], d)[0], xs)
        W_inv = ca.solve(ca.SX.eye(self.nx) - GAMMA * h * jac, ca.SX.eye(self.nx))
        self.winv_fn = compiled(
            ca.Function(f"{tag}_winv", [xs, us, ca.vec(V[:, 0]), d], [ca.vec(W_inv)]), jit
        )
        self._cg_buf = Buffered(self.cost_grad_fn)
        self._p = np.zeros(self.params.numel())

    def cost_function(self) -> ca.Function:
        """(z, params) -> J_loc, uncompiled (for solvers that differentiate it themselves)."""
        return ca.Function(
            f"{self.cost_grad_fn.name()}_f", [self.z, self.params], [self.J_expr], ["z", "p"],
            ["J"],
        )  # fmt: skip

    # -- scaling --------------------------------------------------------------------------
    def to_inputs(self, z: np.ndarray) -> np.ndarray:
        """(N, n_u) physical inputs (plant units) from scaled decisions z."""
        return self.lo + np.asarray(z, float).reshape(self.N, self.nu) * (self.hi - self.lo)

    def to_scaled(self, u: np.ndarray) -> np.ndarray:
        """Scaled decisions from (N, n_u) or (n_u,) physical inputs (repeated over N)."""
        u = np.broadcast_to(np.asarray(u, float), (self.N, self.nu))
        return ((u - self.lo) / (self.hi - self.lo)).ravel()

    # -- evaluation -----------------------------------------------------------------------
    def parameters(self, data: ProblemData, z_first: np.ndarray) -> np.ndarray:
        """The parameter vector (x, r, vec(V), d, vec(W^-1)) with W^-1 at (x, u_0)."""
        V = np.asarray(data.v_in, float).reshape(self.N, self.nv).T
        u0 = self.to_inputs(z_first)[0]
        W = np.asarray(self.winv_fn(data.x, u0, V[:, 0], data.d)).ravel()
        return np.concatenate([data.x, data.r, V.ravel(order="F"), np.atleast_1d(data.d), W])

    def set_parameters(self, p: np.ndarray) -> None:
        self._p[:] = p

    def cost_grad(self, z: np.ndarray) -> tuple[float, np.ndarray]:
        """(J_loc, dJ/dz) at scaled z for the parameters last set."""
        J, g = self._cg_buf(z, self._p)
        return float(J[0]), g.copy()
