"""HorizonPrediction: one discretised prediction of a subsystem alone over N moves.

Every consumer of a subsystem's prediction (the local NMPC's cost and gradient, the local
agents' answers to the coordinator, the open-loop S2/S3 agents) calls this one function, so
the input profile, the outputs, the outgoing coupling and the costs always agree.

Discretisation (the same for all subsystems):

- move i (i = 0..N-1) lasts ``step`` seconds (or ``steps[i]``: moves may grow along the
  horizon), from t_k + t_i to t_k + t_{i+1}; the input u_i, the incoming coupling v_in_i and
  the disturbance d_i are held over it;
- it is integrated by ``n_sub`` ROS2 sub-steps with W^-1 = (I - gamma h J)^-1 evaluated
  once per prediction at (x_0, u_0, v_in_0, d_0) and frozen, one per distinct move length (a
  W-method: second order with any W; freezing W keeps the Jacobian out of the NMPC's
  gradient);
- **row i of every profile stands for the end of move i**, t_k + t_{i+1} (``row_times``): the
  state x_{i+1}, and y_i, v_out_i evaluated at (x_{i+1}, u_i, v_in_i, d_i). Row i of an outgoing
  profile is what the receiving subsystem holds over its move i (an implicit, end-of-move
  coupling; at a steady state every row equals the plant's current coupling).

``function``: (x0 (n_x,), U (n_u, N), V (n_vin, N), D (n_d, N), W_inv) -> (X (n_x, N+1),
Y (n_y, N), V_out (n_vout, N), margin (1, N)); ``winv_function``: (x, u, v_in, d) -> W_inv,
the stacked vec(W^-1), one per distinct move length. Both compiled to C when possible.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import casadi as ca
import numpy as np

from cryo_gym.controllers.nmpc.compile import FLAGS
from cryo_gym.numerics.buffers import Buffered
from cryo_gym.numerics.codegen import cached_transform, compiled
from cryo_gym.numerics.integrators import GAMMA, ros2_stage
from cryo_gym.subsystems.base import Subsystem


@dataclass
class Prediction:
    """Numeric result of ``HorizonPrediction.predict``, rows = ends of moves (see module).

    x: (N+1, n_x) with x[0] the initial state; y: (N, n_y); v_out: (N, n_vout);
    margin: (N,) min property-domain margin (< 0: outside the tables)."""

    x: np.ndarray
    y: np.ndarray
    v_out: np.ndarray
    margin: np.ndarray


def merged(f: ca.Function) -> ca.Function:
    """``f`` (an SX function) with its common subexpressions merged (``ca.cse``; cached per
    machine): the same operations, each evaluated once, so the same numbers bitwise."""
    return cached_transform(
        f,
        lambda g: ca.Function(g.name(), g.sx_in(), ca.cse(g.call(g.sx_in())), g.name_in(),
                              g.name_out()),
        "cse",
    )  # fmt: skip


def horizon_rhs(f: ca.Function, x: ca.SX, u: ca.SX, v: ca.SX, d: ca.SX) -> ca.SX:
    """xdot of the subsystem Function ``f`` (x, u, v_in, d) -> (xdot, ...) at x."""
    return f(x, u, v, d)[0]


class HorizonPrediction:
    """The prediction of ``sub`` over N moves of ``step`` s, ``n_sub`` ROS2 sub-steps each."""

    def __init__(
        self,
        sub: Subsystem,
        N: int,
        step: float,
        n_sub: int = 1,
        jit: bool | None = None,
        steps: tuple[float, ...] | None = None,
    ) -> None:
        steps = tuple(float(s) for s in steps) if steps else (float(step),) * int(N)
        if len(steps) < 1 or min(steps) <= 0 or n_sub < 1:
            raise ValueError(f"N >= 1, steps > 0 and n_sub >= 1 are required, got {N}, "
                             f"{steps}, {n_sub}")  # fmt: skip
        self.sub, self.N, self.n_sub = sub, len(steps), int(n_sub)
        self.steps = np.array(steps)
        self.step = float(steps[0])
        self.row_times = np.cumsum(self.steps)  # s after now: the end of each move
        f = sub.function
        self.nx, self.nu, self.nv, self.nd = (f.size1_in(i) for i in range(4))
        self.ny, self.nvo = f.size1_out(1), f.size1_out(2)
        self.h_values = sorted(set(steps))  # one frozen W per distinct move length
        x0 = ca.SX.sym("x0", self.nx)
        U = ca.SX.sym("U", self.nu, self.N)
        V = ca.SX.sym("V", self.nv, self.N)
        D = ca.SX.sym("D", self.nd, self.N)
        nW = self.nx * self.nx
        Wi = ca.SX.sym("W_inv", nW * len(self.h_values))
        x, xs, ys, vs, ms = x0, [x0], [], [], []
        for i in range(self.N):
            u, v, d = U[:, i], V[:, i], D[:, i]
            k = self.h_values.index(steps[i])
            W = ca.reshape(Wi[k * nW : (k + 1) * nW], self.nx, self.nx)
            h = steps[i] / self.n_sub
            rhs = partial(horizon_rhs, f, u=u, v=v, d=d)
            solve = partial(ca.mtimes, W)
            for _ in range(self.n_sub):
                x = ros2_stage(rhs, x, h, solve)
            out = f(x, u, v, d)
            xs.append(x)
            ys.append(out[1])
            vs.append(out[2])
            ms.append(out[4])
        mode = getattr(sub, "cv156_mode", "")
        tag = f"pred_{sub.name}{mode}_N{self.N}_s{'_'.join(f'{s:g}' for s in self.h_values)}"
        tag = f"{tag}_n{n_sub}".replace(".", "p")
        self.symbolic = ca.Function(
            tag,
            [x0, U, V, D, Wi],
            [ca.horzcat(*xs), ca.horzcat(*ys), ca.horzcat(*vs), ca.horzcat(*ms)],
            ["x0", "U", "V", "D", "W_inv"],
            ["X", "Y", "V_out", "margin"],
        )
        # compiled with common subexpressions merged (``merged``; bitwise the same numbers:
        # the same operations, each once) at the local problem's -O1 (``compile.FLAGS``):
        # S1's prediction 25 -> 22 us per call, W^-1 15 -> 8 us (S4 3.7 -> 2.2 us)
        self.function = compiled(merged(self.symbolic), jit, flags=FLAGS)
        xw, uw = ca.SX.sym("x", self.nx), ca.SX.sym("u", self.nu)
        vw, dw = ca.SX.sym("v", self.nv), ca.SX.sym("d", self.nd)
        jac = ca.jacobian(f(xw, uw, vw, dw)[0], xw)
        W_inv = [
            ca.vec(ca.solve(ca.SX.eye(self.nx) - GAMMA * (hv / self.n_sub) * jac,
                            ca.SX.eye(self.nx)))
            for hv in self.h_values
        ]  # fmt: skip
        self.winv_function = compiled(
            merged(ca.Function(f"{tag}_winv", [xw, uw, vw, dw], [ca.vertcat(*W_inv)])), jit,
            flags=FLAGS,
        )  # fmt: skip
        self._fn = Buffered(self.function)
        self._winv = Buffered(self.winv_function)

    # -- profile shapes -------------------------------------------------------------------
    def profile(self, a: np.ndarray | None, width: int, name: str) -> np.ndarray:
        """(N, width) profile from (N, width), (width,) (held) or None (zeros if width 0)."""
        if a is None:
            if width:
                raise ValueError(f"{name}: a profile of {width} columns is required")
            return np.zeros((self.N, 0))
        a = np.asarray(a, dtype=float)
        if a.ndim <= 1 and a.size == width:
            a = np.tile(a.reshape(1, width), (self.N, 1))
        if a.shape != (self.N, width):
            raise ValueError(f"{name} must have shape ({self.N}, {width}), got {a.shape}")
        return a

    def w_inv(self, x0: np.ndarray, u0: np.ndarray, v0: np.ndarray, d0: np.ndarray) -> np.ndarray:
        """vec(W^-1) at (x0, u0, v0, d0), the frozen matrix of a prediction."""
        return self._winv(x0, u0, v0, d0)[0].copy()

    def predict(
        self,
        x0: np.ndarray,
        u: np.ndarray | None,
        v_in: np.ndarray,
        d: np.ndarray | None = None,
        w_inv: np.ndarray | None = None,
    ) -> Prediction:
        """Predict from x0 with input profile u (N, n_u), incoming profile v_in (N, n_vin) and
        disturbance d (N, n_d) or (n_d,), all plant units; ``w_inv`` the frozen W^-1 (default:
        at the first move)."""
        U = self.profile(u, self.nu, "u")
        V = self.profile(v_in, self.nv, "v_in")
        D = self.profile(d, self.nd, "d")
        x0 = np.asarray(x0, dtype=float).ravel()
        if x0.shape != (self.nx,):
            raise ValueError(f"x0 must have {self.nx} entries, got {x0.shape}")
        if w_inv is None:
            w_inv = self.w_inv(x0, U[0], V[0], D[0])
        # column-major (n, N) buffers: move after move, i.e. the (N, n) profile row-major
        return self.result(*self._fn(x0, U.ravel(), V.ravel(), D.ravel(), w_inv))

    def result(self, X: np.ndarray, Y: np.ndarray, Vo: np.ndarray, M: np.ndarray) -> Prediction:
        """The ``Prediction`` (copies) of ``function``'s output buffers X, Y, V_out, margin."""
        n = self.N
        return Prediction(
            x=X.reshape(n + 1, self.nx).copy(),
            y=Y.reshape(n, self.ny).copy(),
            v_out=Vo.reshape(n, self.nvo).copy(),
            margin=M.copy(),
        )
