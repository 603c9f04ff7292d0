"""The local NMPC problem of a controlled subsystem (S1 or S4), built once, solved often.

    min_{u in U}  J_loc(u) = sum_{i=0}^{N-1} || y_s(k+i+1) - r_s ||^2_Q      (R = 0)

The prediction is the subsystem's ``HorizonPrediction`` (``prediction.py``): its own model
(``Subsystem.function``, the plant's one set of equations) from its state x_s, its presumed
incoming coupling profile v_in and its disturbance profile d (the load for S1), each row held
over one move of ``step`` s integrated by ``n_sub`` ROS2 sub-steps with W^-1 frozen at the
first move. y_s(k+i+1) is row i of the prediction's outputs (the end of move i). The cost
and its gradient (reverse-mode AD of the whole prediction, ``site_jacobian.site_gradient``)
are compiled to C together; the
outputs and outgoing coupling of a solution are read from the same prediction
(``predict``), so J_loc, y and v_out always agree.

Decision variables are scaled to [0, 1] by the actuator ranges (``cryo_gym.signals``): S1
(NCR22_a [0, 55] W, CV155 [45, 100] %), S4 (DeltaP156 [0, 12] bar); the box is the unit box.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Any

import casadi as ca
import numpy as np

from cryo_gym import costs
from cryo_gym.controllers.nmpc.compile import FLAGS, compiled_cost_with_gradient
from cryo_gym.controllers.nmpc.fast_gradient import CompiledFastGradient
from cryo_gym.controllers.nmpc.prediction import HorizonPrediction, Prediction, horizon_rhs, merged
from cryo_gym.controllers.nmpc.tail import BIAS, move_weights, tail_cost
from cryo_gym.disturbance import BASELINE_LOAD
from cryo_gym.numerics.buffers import Buffered
from cryo_gym.numerics.codegen import cached_transform, compiled, compiled_with_jacobian
from cryo_gym.numerics.integrators import ros2_stage
from cryo_gym.numerics.site_jacobian import REWRITE_VERSION, site_gradient
from cryo_gym.plant import ColdBoxPlant
from cryo_gym.properties.kernel_c import value_and_jacobian
from cryo_gym.signals import (
    NMPC_INPUT_RANGES,
    REFERENCE_CV155,
    REFERENCE_DP156,
    REFERENCE_LEVEL,
)

INPUT_RANGES = NMPC_INPUT_RANGES  # kept for callers of the old name
WEIGHTS = costs.TRACKING_WEIGHTS
# presumed values of a tail's other inputs when none are given: the reference point's
_PRESUMED_DEFAULT = {"CV155": REFERENCE_CV155, "NCR22_a": 0.0, "DeltaP156": REFERENCE_DP156,
                     "NCR22_w": BASELINE_LOAD, "end:rate": 0.0, "end:M_out": costs.M_OUT_MAX,
                     "end:P_bath": 1.126e5, "end:M_bath": 5.1}  # fmt: skip


def presumed_default(name: str) -> float:
    """A presumed value none was given for: the reference operating point's (inputs, the
    bath's state, a zero level rate and no map correction; outputs and set-points at the
    reference set-points)."""
    if name in _PRESUMED_DEFAULT:
        return _PRESUMED_DEFAULT[name]
    if name.startswith("bias:"):
        return 0.0
    key = name.split(":", 1)[-1]
    return {"LTB131": REFERENCE_LEVEL, "TTb108": 5.21, "TTb130": 9.93,
            "M_out": costs.M_OUT_MAX}[key]  # fmt: skip


@dataclass
class ProblemData:
    """One instance (x_s, r_s, v_in, d) of a local problem: x (n_x,), r (n_y,),
    v_in (N, n_v) presumed incoming profile (rows: moves), d (n_d,) held or (N, n_d);
    m_other (N,): the presumed flow [kg/s] that joins this subsystem's return into M_out
    (the other controlled branch's, per move; read only by a problem with ``m_out=True`` or a
    tail, None: zeros); presumed: the values of ``tail.PRESUMED`` the subsystem does not
    decide (read only by a problem with a tail; plant units)."""

    x: np.ndarray
    r: np.ndarray
    v_in: np.ndarray
    d: np.ndarray
    m_other: np.ndarray | None = None
    presumed: dict[str, float] | None = None


def m_out_columns(sub: Any) -> list[int]:
    """Columns of ``sub``'s outgoing profile that are part of M_out: the return flows it
    sends to the mixer (``M_C`` to S2). NEF2's cold side carries the mixer's outflow, the
    sum of the returns (S2: M_C[2->3] = M_C[1->2] + M_C[4->2]), and NEF34's cold outlet
    carries it on (S3: M_out = M_C[2->3]); the exchanger cells store no helium (the
    default plant), so M_out is that sum at every instant."""
    return [i for i, s in enumerate(sub.v_out_signals) if s.name == "M_C" and s.dst == "S2"]


class LocalProblem:
    """Local problem of subsystem ``name`` ("S1" or "S4") on ``plant`` (cv156_mode "pi").

    N moves of ``step`` s, ``n_sub`` ROS2 sub-steps per move. ``parameters(data, z)`` builds
    the parameter vector (with W^-1 from the prediction's ``winv_function``);
    ``cost_grad(z)`` calls the compiled cost-and-gradient function through a buffer for the
    parameters last set; ``predict(p, u)`` is the prediction behind the cost.
    ``horizon``: "unrolled" (default: the N moves in one SX graph, common subexpressions
    merged) or "mapaccum" (``Function.mapaccum`` over one move: a smaller graph that
    compiles faster, at a higher cost per call; same J and gradient to rounding).
    ``input_ranges`` (name -> (lo, hi), plant units) overrides entries of
    ``NMPC_INPUT_RANGES`` (default: none, the ranges of the module docstring).
    ``input_weights`` (one per input, >= 0; default none: R = 0, the paper's setting) adds
    the paper's input term sum_i ||u_i||^2_R to J_loc, u scaled to [0, 1] by its range;
    ``input_reference`` (plant units) centres it: ||u_i - u_ref||^2_R (default: the range's
    lower end, the paper's ||u||^2 for DeltaP156 in [0, 12] bar).
    ``m_out`` (default False) adds S3's constraint to the local problem, weighted as J_S3:
    sum_i Q3 max(M_own,i + M_other,i - 0.07 kg/s, 0)^2, M_own the subsystem's own return
    flow into the mixer (``m_out_columns`` of its predicted outgoing profile) and M_other
    the presumed flow of the other branch (``ProblemData.m_other``, a parameter).
    ``tail`` (a ``tail.Tail``, default None) adds the tail cost after the horizon from the
    plant's quasi-steady map at the last move's inputs (``tail.py``; S1: level, TTb108 and
    M_out, S4: TTb130 and M_out), the inputs it does not decide presumed
    (``ProblemData.presumed``).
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
        horizon: str = "unrolled",
        input_ranges: dict[str, tuple[float, float]] | None = None,
        input_weights: tuple[float, ...] | None = None,
        input_reference: tuple[float, ...] | None = None,
        m_out: bool = False,
        tail: Any = None,
    ) -> None:
        if horizon not in ("unrolled", "mapaccum"):
            raise ValueError(f"horizon must be 'unrolled' or 'mapaccum', got {horizon!r}")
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
        R = np.zeros(self.nu) if input_weights is None else np.asarray(input_weights, float)
        if R.shape != (self.nu,) or not np.all(np.isfinite(R) & (R >= 0)):
            raise ValueError(f"input_weights: {self.nu} weights >= 0 for {self.input_names}, "
                             f"got {input_weights!r}")  # fmt: skip
        self.R = R
        ref = np.zeros(self.nu) if input_reference is None else np.asarray(input_reference)
        self.z_ref = (ref - self.lo) / (self.hi - self.lo) if input_reference is not None else ref
        self.prediction = HorizonPrediction(self.sub, N, step, self.n_sub, jit, steps)
        self.N, self.step = self.prediction.N, self.prediction.step
        self.n_dec = self.N * self.nu
        self.horizon = horizon
        self.m_out = bool(m_out)
        self.m_out_cols = m_out_columns(self.sub)
        if self.m_out and (horizon != "unrolled" or not self.m_out_cols):
            raise ValueError(f"m_out needs the unrolled horizon and a return flow of "
                             f"{name} into the mixer")  # fmt: skip
        self.tail = tail
        if tail is not None and (horizon != "unrolled" or self.N < 2):
            raise ValueError("a tail needs the unrolled horizon and N >= 2 moves")
        self.presumed_names = [] if tail is None else tail.presumed(self.sub, name)
        self.n_flow = self.N if (self.m_out or tail is not None) else 0
        self.n_extra = self.n_flow + len(self.presumed_names)
        self._jit = jit
        self._cg: ca.Function | None = None
        self._cg_buf: Buffered | None = None
        self._fg: CompiledFastGradient | None = None
        self._sb: dict[bool, SolveBuffers] = {}
        tag = self.prediction.function.name().replace("pred_", f"nmpc_{plant.cv156_mode}_")
        tag += "_mo" if self.m_out else ""
        if tail is not None:
            tag += f"_tail{tail.key}_" + "".join(t[0] for t in tail.terms_of(name))
        if horizon == "mapaccum":
            self._build_mapaccum(tag)
        else:
            self._build_unrolled(tag)
        self._p = np.zeros(self.params.numel())

    def _build_unrolled(self, tag: str) -> None:
        """The horizon unrolled in one SX graph (the prediction's ``symbolic``)."""
        z = ca.SX.sym("z", self.n_dec)
        x0 = ca.SX.sym("x0", self.nx)
        r = ca.SX.sym("r", self.ny)
        V = ca.SX.sym("V", self.nv, self.N)
        D = ca.SX.sym("D", self.nd, self.N)
        Wi = ca.SX.sym("W_inv", self.nx * self.nx * len(self.prediction.h_values))
        U = ca.DM(self.lo) + ca.diag(ca.DM(self.hi - self.lo)) @ ca.reshape(z, self.nu, self.N)
        Xs, Y, Vo, _ = self.prediction.symbolic(x0, U, V, D, Wi)
        E = Y - ca.repmat(r, 1, self.N)
        J = costs.tracking_cost(E, WEIGHTS[self.name]) + self._input_term(z)
        extra = ca.SX.sym("extra", self.n_extra)
        m_out = ca.sum1(Vo[self.m_out_cols, :]) + extra[: self.n_flow].T if self.n_flow else None
        if self.m_out:  # S3's constraint seen from this branch (see the class docstring)
            J = J + ca.sum2(costs.J_S3(m_out))
        if self.tail is not None:
            J = J + self._tail_term(Xs, U, Y, D, r, m_out, extra[self.n_flow :])
        args = [z, x0, r, ca.vec(V), ca.vec(D), Wi, extra]
        self.z, self.params = z, ca.vertcat(*args[1:])
        # common subexpressions merged (cached per machine): the property calls at the end
        # of move i (y_i) and at the start of move i+1 (k1) share the state and become one
        # call; S1 253 instead of 288 forward calls, 3 % (S1) to 17 % (S4) less time per
        # cost-and-gradient (solver-benchmark)
        J_fn = merged(ca.Function(f"{tag}_J", [z, self.params], [J]))
        self.J_unmerged = J  # the same cost before the merge (benchmarks compare the two)
        self.J_expr = J = J_fn(z, self.params)
        # the gradient by CasADi's reverse mode with its kernel derivative wrappers made
        # Jacobian calls and merged (``site_jacobian.site_gradient``): CasADi's reverse mode
        # alone evaluates every kernel value again in the reverse sweep (S1 43 against 62 us
        # per cost and gradient, solver-benchmark); then each point's value and Jacobian
        # calls made one (``kernel_c.value_and_jacobian``; S1 33 -> 26 us, bitwise the
        # same); cached per machine like the merge
        self._J_fn, self._tag = J_fn, tag
        self.cost_grad_symbolic = self._site_gradient((0,), "cg", True)
        self.cost_grad_casadi_ad = ca.Function(
            f"{tag}_cgad", [z, self.params], [J, ca.gradient(J, z)], ["z", "p"], ["J", "grad"]
        )  # CasADi's own reverse mode, for the benchmark's comparison

    def _site_gradient(self, wrt: tuple[int, ...], suffix: str, combined: bool) -> ca.Function:
        """``site_gradient`` of the merged cost with respect to z (``wrt`` (0,)) or z and p
        ((0, 1)), named ``<tag>_<suffix>``; ``combined``: each point's kernel value and
        Jacobian in one call (``kernel_c.value_and_jacobian``). Cached per machine."""
        names = ("J", "grad", "grad_p")[: len(wrt) + 1]
        fn, vj = f"{self._tag}_{suffix}", value_and_jacobian if combined else None
        cache = {"cg": "sitegrad", "cgp": "sitegradp", "cgsep": "sitegradsep"}[suffix]
        return cached_transform(
            self._J_fn,
            lambda f: site_gradient(f, wrt, fn, ("z", "p"), names, vj),
            f"{cache}{REWRITE_VERSION}",
        )

    def _build_mapaccum(self, tag: str) -> None:
        """The horizon as ``Function.mapaccum`` over one move (ROS2 sub-steps and the move's
        cost term, common subexpressions merged): the graph holds one move instead of N, so
        it compiles several times faster, but the reverse sweep re-evaluates each move's
        forward pass (about 1.6x the unrolled graph's time per cost and gradient on S1)."""
        nx, nu, nv, nd, ny, N = self.nx, self.nu, self.nv, self.nd, self.ny, self.N
        pr, f = self.prediction, self.sub.function
        x, a = ca.SX.sym("x", nx), ca.SX.sym("a", nu + nv + nd)
        W, h, r = ca.SX.sym("W", nx, nx), ca.SX.sym("h"), ca.SX.sym("r", ny)
        u, v, d = a[:nu], a[nu : nu + nv], a[nu + nv :]
        xe = x
        rhs, solve = partial(horizon_rhs, f, u=u, v=v, d=d), partial(ca.mtimes, W)
        for _ in range(self.n_sub):
            xe = ros2_stage(rhs, xe, h, solve)
        Ji = costs.tracking_cost(f(xe, u, v, d)[1] - r, WEIGHTS[self.name])
        move = ca.Function(f"{tag}_move", [x, a, ca.vec(W), h, r], [xe, Ji])
        move = merged(move)
        z, p = ca.MX.sym("z", self.n_dec), ca.MX.sym("p", nx + ny + (nv + nd) * N +
                                                   nx * nx * len(pr.h_values))  # fmt: skip
        i = nx + ny
        V = ca.reshape(p[i : i + nv * N], nv, N)
        D = ca.reshape(p[i + nv * N : i + (nv + nd) * N], nd, N)
        Wi = p[i + (nv + nd) * N :]
        nW = nx * nx
        ks = [pr.h_values.index(s) for s in pr.steps]
        Ws = ca.horzcat(*[Wi[k * nW : (k + 1) * nW] for k in ks])
        hs = ca.DM(pr.steps / self.n_sub).T
        U = ca.DM(self.lo) + ca.diag(ca.DM(self.hi - self.lo)) @ ca.reshape(z, nu, N)
        acc = move.mapaccum(f"{tag}_acc", N, [0], [0])
        _, Js = acc(p[:nx], ca.vertcat(U, V, D), Ws, hs, ca.repmat(p[nx : nx + ny], 1, N))
        J = ca.sum2(Js) + self._input_term(z)
        self.z, self.params, self.J_expr, self.J_unmerged = z, p, J, J
        self.cost_grad_symbolic = ca.Function(
            f"{tag}_cgacc", [z, p], [J, ca.gradient(J, z)], ["z", "p"], ["J", "grad"]
        )
        self.cost_grad_casadi_ad = self.cost_grad_symbolic
        self._J_fn = None  # no instruction rewrite through a mapaccum (an MX graph)

    def _tail_term(self, Xs: ca.SX, U: ca.SX, Y: ca.SX, D: ca.SX, r: ca.SX, m_out: ca.SX,
                   presumed: ca.SX) -> ca.SX:  # fmt: skip
        """The tail cost (``tail.tail_cost``) of every move, as if its inputs were held from
        its end on, weighted by the move's share of the horizon (``tail.move_weights``): no
        move escapes its long-run consequences (a tail of the last move alone is gamed by
        moves before it, whose harm a local prediction cannot see). What the subsystem does
        not own (the other subsystem's inputs, and for a term of another subsystem's output
        its end value, the level's rate, the bath state and the set-point) is presumed
        (``presumed_names``)."""
        names, steps = self.sub.state_names, self.prediction.steps
        pres = dict(zip(self.presumed_names, ca.vertsplit(presumed)))
        terms = self.tail.terms_of(self.name)
        row_s = float(np.mean(steps))
        total: ca.SX = 0.0
        for i, w in enumerate(move_weights(steps, self.tail.settings.moves)):
            if w == 0.0:
                continue
            val = dict(pres)
            val |= dict(zip(self.input_names, ca.vertsplit(U[:, i])))
            val |= dict(zip(self.sub.disturbance_names, ca.vertsplit(D[:, i])))
            for n in ("P_bath", "M_bath"):
                if n in names:
                    val[f"end:{n}"] = Xs[names.index(n), i + 1]
            for k, n in enumerate(self.sub.output_names):
                val[f"end:{n}"], val[f"ref:{n}"] = Y[k, i], r[k]
            if "LTB131" in self.sub.output_names:
                k = self.sub.output_names.index("LTB131")
                j = max(i, 1)  # the first move's rate: that of the second
                val["end:rate"] = (Y[k, j] - Y[k, j - 1]) / float(steps[j])
            val["end:M_out"] = m_out[i]
            q = val["NCR22_w"] + val["NCR22_a"]
            bath = (val.get("end:P_bath", 1.0), val.get("end:M_bath", 1.0))
            bias = [val[b] for b in BIAS]
            steady = self.tail.steady(val["CV155"], val["DeltaP156"], q, *bath, bias)
            end = {k[4:]: v for k, v in val.items() if k.startswith("end:")}
            ref = {k[4:]: v for k, v in val.items() if k.startswith("ref:")}
            total = total + w * tail_cost(end, steady, ref, self.tail.settings, row_s, terms)
        return total

    def _input_term(self, z: ca.SX | ca.MX) -> ca.SX | ca.MX | float:
        """The paper's input term sum_i ||u_i - u_ref||^2_R on the scaled decisions z
        (0 when R = 0, the default)."""
        if not np.any(self.R > 0):
            return 0.0
        Z = ca.reshape(z, self.nu, self.N) - ca.repmat(ca.DM(self.z_ref), 1, self.N)
        return ca.sum2(ca.sum1(ca.repmat(ca.DM(self.R), 1, self.N) * Z**2))

    @property
    def cost_grad_fn(self) -> ca.Function:
        """(z, p) -> (J_loc, dJ/dz), compiled to C (on first use; the fast gradient has its
        own copy inside ``fast_gradient``)."""
        if self._cg is None:
            self._cg = compiled(self.cost_grad_symbolic, self._jit, flags=FLAGS)
        return self._cg

    @property
    def fast_gradient(self) -> CompiledFastGradient:
        """Algorithm 1 on the unit box compiled together with the cost and gradient (built,
        and compiled once per machine, on first use)."""
        if self._fg is None:
            n = self.n_dec
            self._fg = CompiledFastGradient(
                self.cost_grad_symbolic, np.zeros(n), np.ones(n), jit=self._jit
            )
        return self._fg

    def cost_grad_separate_calls(self) -> ca.Function | None:
        """``cost_grad_symbolic`` with a value call and a Jacobian call of the property
        kernel at each point instead of one combined call (the gradient before
        ``kernel_c.value_and_jacobian``; bitwise the same numbers), compiled like
        ``cost_grad_fn``, for the benchmark's comparison; None for the mapaccum horizon."""
        if self._J_fn is None:
            return None
        return compiled(self._site_gradient((0,), "cgsep", False), self._jit, flags=FLAGS)

    def cost_function(self) -> ca.Function:
        """(z, params) -> J_loc, uncompiled (for solvers that differentiate it themselves)."""
        return ca.Function(
            f"{self.cost_grad_fn.name()}_f", [self.z, self.params], [self.J_expr], ["z", "p"],
            ["J"],
        )  # fmt: skip

    def compiled_cost(self) -> ca.Function:
        """``cost_function`` compiled to C with a Jacobian CasADi's ``nlpsol`` uses (IPOPT):
        ``site_gradient``'s gradient with respect to z and p (``compile.py``) for the
        unrolled horizon, CasADi's own Jacobian (``codegen.compiled_with_jacobian``) for the
        mapaccum one."""
        f = self.cost_function()
        if self._J_fn is None:
            return compiled_with_jacobian(f, self._jit)
        return compiled_cost_with_gradient(f, self._site_gradient((0, 1), "cgp", True), self._jit)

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
        return np.concatenate([x, np.asarray(data.r, float).ravel(), V.ravel(), D.ravel(), W,
                               self.extra(data)])  # fmt: skip

    def extra(self, data: ProblemData) -> np.ndarray:
        """The parameters of the optional terms: with ``m_out`` or a tail the (N,) flow
        M_other [kg/s] (zeros when the data have none), with a tail the presumed values
        (``presumed_names``; missing ones: the reference operating point's inputs)."""
        if not self.n_extra:
            return np.zeros(0)
        m = np.zeros(self.n_flow)
        if data.m_other is not None:
            m = np.asarray(data.m_other, float).ravel()
            if m.shape != (self.N,):
                raise ValueError(f"m_other must have {self.N} entries (one per move), got "
                                 f"{m.shape}")  # fmt: skip
        given = data.presumed or {}
        pres = [float(given[n]) if n in given else presumed_default(n) for n in
                self.presumed_names]  # fmt: skip
        return np.concatenate([m, pres])

    def solve_buffers(self, fast_gradient: bool = True) -> SolveBuffers:
        """The buffers of ``LocalNMPC.solve`` (built on first use, see ``SolveBuffers``);
        ``fast_gradient``: the parameter vector is the compiled fast gradient's own input
        array (False: an array of its own, nothing compiled for the fast gradient)."""
        if fast_gradient not in self._sb:
            p = self.fast_gradient.parameter_buffer if fast_gradient else None
            self._sb[fast_gradient] = SolveBuffers(self, p)
        return self._sb[fast_gradient]

    def predict(self, p: np.ndarray, u: np.ndarray) -> Prediction:
        """The prediction behind J_loc for the parameters ``p`` (from ``parameters``) and the
        input profile u (N, n_u), plant units: y, v_out and states, rows = ends of moves."""
        x, _r, V, D, W, _e = self.split(p)
        return self.prediction.predict(x, u, V.reshape(self.N, self.nv),
                                       D.reshape(self.N, self.nd), W)  # fmt: skip

    def split(self, p: np.ndarray) -> tuple[np.ndarray, ...]:
        """Views (x, r, vec(V), vec(D), vec(W^-1), extra) of the parameter vector ``p`` (the
        layout of ``parameters``)."""
        i = self.nx + self.ny
        j, k = i + self.nv * self.N, i + (self.nv + self.nd) * self.N
        e = len(p) - self.n_extra
        return p[: self.nx], p[self.nx : i], p[i:j], p[j:k], p[k:e], p[e:]

    def set_parameters(self, p: np.ndarray) -> None:
        self._p[:] = p

    def cost_grad(self, z: np.ndarray) -> tuple[float, np.ndarray]:
        """(J_loc, dJ/dz) at scaled z for the parameters last set."""
        if self._cg_buf is None:
            self._cg_buf = Buffered(self.cost_grad_fn)
        J, g = self._cg_buf(z, self._p)
        return float(J[0]), g.copy()


class SolveBuffers:
    """The parameter vector of one solve written in place, shared by the compiled functions
    that read it: its W^-1 part is the output of the prediction's ``winv_function``
    (which reads x, v_in_0, d_0 from it), the compiled fast gradient's parameter input is
    this array, and the prediction of the result reads x, V, D and W^-1 from it (only u is
    copied in). Same functions and the same numbers as ``LocalProblem.parameters`` and
    ``predict``, without their per-call arrays and copies (about 15 us of the ~150 us
    around an S1 fast-gradient solve). Valid until the next ``fill`` or the next
    ``fast_gradient.solve`` with another parameter vector (which writes the same array)."""

    def __init__(self, pb: LocalProblem, p: np.ndarray | None = None) -> None:
        self.pb = pb
        pr = pb.prediction
        self.p: np.ndarray = np.zeros(pb.params.numel()) if p is None else p
        if self.p.shape != (pb.params.numel(),):
            raise ValueError(f"p must have {pb.params.numel()} entries, got {self.p.shape}")
        self._x, self._r, self._V, self._D, self._W, self._e = pb.split(self.p)
        # W^-1 (x, u_0, v_in_0, d_0): written straight into p
        self._winv = Buffered(pr.winv_function)
        for k, a in ((0, self._x), (2, self._V[: pb.nv]), (3, self._D[: pb.nd])):
            self._winv.bind_arg(k, a)
        self._winv.bind_res(0, self._W)
        # the prediction of a solution: x, V, D, W^-1 read from p, U written
        self._pred = Buffered(pr.function)
        for k, a in ((0, self._x), (2, self._V), (3, self._D), (4, self._W)):
            self._pred.bind_arg(k, a)
        self._U = self._pred.args[1]
        self._u0 = self._winv.args[1]

    def fill(self, data: ProblemData, z_first: np.ndarray) -> np.ndarray:
        """``LocalProblem.parameters(data, z_first)`` written into ``p``; returns ``p``."""
        pb, pr = self.pb, self.pb.prediction
        V = pr.profile(data.v_in, pb.nv, "v_in")
        D = pr.profile(data.d if pb.nd else None, pb.nd, "d")
        self._x[:] = np.asarray(data.x, float).ravel()
        self._r[:] = np.asarray(data.r, float).ravel()
        self._V[:] = V.ravel()
        self._D[:] = D.ravel()
        self._e[:] = pb.extra(data)
        self._u0[:] = pb.lo + z_first[: pb.nu] * (pb.hi - pb.lo)  # to_inputs(z_first)[0]
        self._winv.trigger()
        return self.p

    def predict(self, u: np.ndarray) -> Prediction:
        """``LocalProblem.predict(p, u)`` for the ``p`` of the last ``fill``."""
        self._U[:] = u.ravel()
        self._pred.trigger()
        return self.pb.prediction.result(*self._pred.res)
