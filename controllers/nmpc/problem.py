"""The local NMPC problem of a controlled subsystem (S1 or S4), built once, solved often.

    min_{u in U}  J_loc(u) = sum_{i=0}^{N-1} || y_s(k+i+1) - r_s ||^2_Q      (R = 0)

The prediction is the subsystem's ``HorizonPrediction`` (``prediction.py``): its own model
(``Subsystem.function``, the plant's one set of equations) from its state x_s, its presumed
incoming coupling profile v_in and its disturbance profile d (the load for S1), each row held
over one move of ``step`` s integrated by ``n_sub`` ROS2 sub-steps with W^-1 frozen at the
first move. y_s(k+i+1) is row i of the prediction's outputs (the end of move i). The cost
and its gradient (reverse-mode AD of the whole prediction) are compiled to C together; the
outputs and outgoing coupling of a solution are read from the same prediction
(``predict``), so J_loc, y and v_out always agree.

Decision variables are scaled to [0, 1] by the actuator ranges (``cryo_gym.signals``): S1
(NCR22_a [0, 55] W, CV155 [45, 100] %), S4 (DeltaP156 [0, 12] bar); the box is the unit box.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from controllers.nmpc.prediction import HorizonPrediction, Prediction
from cryo_gym import costs
from cryo_gym.codegen import compiled
from cryo_gym.plant import ColdBoxPlant
from cryo_gym.signals import NMPC_INPUT_RANGES
from cryo_gym.simulator import Buffered

INPUT_RANGES = NMPC_INPUT_RANGES  # kept for callers of the old name
WEIGHTS = {"S1": [costs.Q1[0], costs.Q1[1]], "S4": [costs.Q4]}


@dataclass
class ProblemData:
    """One instance (x_s, r_s, v_in, d) of a local problem: x (n_x,), r (n_y,),
    v_in (N, n_v) presumed incoming profile (rows: moves), d (n_d,) held or (N, n_d)."""

    x: np.ndarray
    r: np.ndarray
    v_in: np.ndarray
    d: np.ndarray


class LocalProblem:
    """Local problem of subsystem ``name`` ("S1" or "S4") on ``plant`` (cv156_mode "pi").

    N moves of ``step`` s, ``n_sub`` ROS2 sub-steps per move. ``parameters(data, z)`` builds
    the parameter vector (with W^-1 from the prediction's ``winv_function``);
    ``cost_grad(z)`` calls the compiled cost-and-gradient function through a buffer for the
    parameters last set; ``predict(p, u)`` is the prediction behind the cost.
    ``input_ranges`` (name -> (lo, hi), plant units) overrides entries of
    ``NMPC_INPUT_RANGES`` (default: none, the ranges of the module docstring).
    ``input_weights`` (one per input, >= 0; default none: R = 0, the paper's setting) adds
    the paper's input term sum_i ||u_i||^2_R to J_loc, u scaled to [0, 1] by its range;
    ``input_reference`` (plant units) centres it: ||u_i - u_ref||^2_R (default: the range's
    lower end, the paper's ||u||^2 for DeltaP156 in [0, 12] bar).
    """

    def __init__(
        self,
        plant: ColdBoxPlant,
        name: str = "S1",
        N: int = 6,
        step: float = 10.0,
        n_sub: int = 1,
        jit: bool | None = None,
        steps: tuple[float, ...] | None = None,
        input_ranges: dict[str, tuple[float, float]] | None = None,
        input_weights: tuple[float, ...] | None = None,
        input_reference: tuple[float, ...] | None = None,
    ) -> None:
        if name not in WEIGHTS:
            raise ValueError(f"local NMPC exists for S1 and S4, not {name!r}")
        if N < 1 or not step > 0 or n_sub < 1:
            raise ValueError(f"N >= 1, step > 0 and n_sub >= 1 are required, got {N}, {step}, "
                             f"{n_sub}")  # fmt: skip
        self.name, self.n_sub = name, int(n_sub)
        self.sub = plant.subsystems[name]
        f = self.sub.function
        self.nx, self.nu, self.nv, self.nd = (f.size1_in(i) for i in range(4))
        self.ny = f.size1_out(1)
        self.input_names = list(self.sub.input_names)
        ranges = {**INPUT_RANGES, **(input_ranges or {})}
        self.lo = np.array([ranges[n][0] for n in self.input_names])
        self.hi = np.array([ranges[n][1] for n in self.input_names])
        if not np.all(self.hi > self.lo):
            raise ValueError(f"input_ranges: need lo < hi for {self.input_names}, got "
                             f"{list(zip(self.lo, self.hi))}")  # fmt: skip
        self.prediction = HorizonPrediction(self.sub, N, step, self.n_sub, jit, steps)
        self.N, self.step = self.prediction.N, self.prediction.step
        self.n_dec = self.N * self.nu

        z = ca.SX.sym("z", self.n_dec)
        x0 = ca.SX.sym("x0", self.nx)
        r = ca.SX.sym("r", self.ny)
        V = ca.SX.sym("V", self.nv, self.N)
        D = ca.SX.sym("D", self.nd, self.N)
        Wi = ca.SX.sym("W_inv", self.nx * self.nx * len(self.prediction.h_values))
        Q = ca.DM(WEIGHTS[name])
        U = ca.DM(self.lo) + ca.diag(ca.DM(self.hi - self.lo)) @ ca.reshape(z, self.nu, self.N)
        Y = self.prediction.symbolic(x0, U, V, D, Wi)[1]
        E = Y - ca.repmat(r, 1, self.N)
        J = ca.sum2(ca.sum1(ca.repmat(Q, 1, self.N) * E**2))
        R = np.zeros(self.nu) if input_weights is None else np.asarray(input_weights, float)
        if R.shape != (self.nu,) or not np.all(np.isfinite(R) & (R >= 0)):
            raise ValueError(f"input_weights: {self.nu} weights >= 0 for {self.input_names}, "
                             f"got {input_weights!r}")  # fmt: skip
        self.R = R
        ref = np.zeros(self.nu) if input_reference is None else np.asarray(input_reference)
        self.z_ref = (ref - self.lo) / (self.hi - self.lo) if input_reference is not None else ref
        if np.any(R > 0):  # the paper's ||u||_R^2, on the scaled inputs (0..1 per range)
            Z = ca.reshape(z, self.nu, self.N) - ca.repmat(ca.DM(self.z_ref), 1, self.N)
            J = J + ca.sum2(ca.sum1(ca.repmat(ca.DM(R), 1, self.N) * Z**2))
        args = [z, x0, r, ca.vec(V), ca.vec(D), Wi]
        self.J_expr, self.z, self.params = J, z, ca.vertcat(*args[1:])
        tag = self.prediction.function.name().replace("pred_", f"nmpc_{plant.cv156_mode}_")
        self.cost_grad_fn = compiled(
            ca.Function(f"{tag}_cg", [z, self.params], [J, ca.gradient(J, z)]), jit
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
        """The parameter vector (x, r, vec(V), vec(D), vec(W^-1)) with W^-1 at (x, u_0)."""
        pr = self.prediction
        V = pr.profile(data.v_in, self.nv, "v_in")
        D = pr.profile(data.d if self.nd else None, self.nd, "d")
        x = np.asarray(data.x, float).ravel()
        W = pr.w_inv(x, self.to_inputs(z_first)[0], V[0], D[0])
        return np.concatenate([x, np.asarray(data.r, float).ravel(), V.ravel(), D.ravel(), W])

    def predict(self, p: np.ndarray, u: np.ndarray) -> Prediction:
        """The prediction behind J_loc for the parameters ``p`` (from ``parameters``) and the
        input profile u (N, n_u), plant units: y, v_out and states, rows = ends of moves."""
        nx, ny, nv, nd, N = self.nx, self.ny, self.nv, self.nd, self.N
        i = nx + ny
        V = p[i : i + nv * N].reshape(N, nv)
        D = p[i + nv * N : i + (nv + nd) * N].reshape(N, nd)
        return self.prediction.predict(p[:nx], u, V, D, p[i + (nv + nd) * N :])

    def set_parameters(self, p: np.ndarray) -> None:
        self._p[:] = p

    def cost_grad(self, z: np.ndarray) -> tuple[float, np.ndarray]:
        """(J_loc, dJ/dz) at scaled z for the parameters last set."""
        J, g = self._cg_buf(z, self._p)
        return float(J[0]), g.copy()
