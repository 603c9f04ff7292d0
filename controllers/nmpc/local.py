"""LocalNMPC: the local controller of S1 or S4, built once, solved many times.

``solve(data, warm=None, solver="fast_gradient")`` returns a ``LocalSolution``: the input
profile (N, n_u) in plant units, J_loc, iterations, wall time and status. Solvers:

- ``"fast_gradient"``: Algorithm 1 (``fast_gradient.py``) with N_max = ``N_MAX`` per
  subsystem (the paper's 50; S1 40), n_rstr = 5, c = 0.5 by default, the whole
  iteration compiled to C with the cost and gradient
  (``CompiledFastGradient``; ``compiled_iteration=False``: the Python loop of
  ``fast_gradient`` on the compiled cost and gradient, same iterates), with the
  projected-gradient stopping rule ``pg_tol`` (default ``PG_TOL`` per subsystem; 0: the
  paper's truncated setting, always N_max iterations) and a diagonal scaling of the
  decisions (``scaling``: "jacobi", ``jacobi_scale``, or "none"; default ``SCALING`` per
  subsystem); always feasible;
- ``"ipopt"``: IPOPT through CasADi ``nlpsol`` in the paper's truncated setting (max_iter 5,
  tol 1e-1), L-BFGS Hessian, on the same cost compiled to C with its Jacobian;
- ``"ipopt_converged"``: the same with max_iter 100, tol 1e-8;
- ``"ipopt_vm"``, ``"ipopt_converged_vm"``: the same two with the cost and its Jacobian
  evaluated in CasADi's virtual machine (no C code), for the comparison of Table 3.

Failures are counted, never hidden: a non-converged IPOPT returns its last iterate with
status ``"ipopt:<return_status>"``; a non-finite cost gives status ``"nan"`` and the warm
start (projected), which is feasible.
"""

from __future__ import annotations

import time
import weakref
from dataclasses import dataclass

import casadi as ca
import numpy as np

from cryo_gym import costs
from cryo_gym.controllers.nmpc.fast_gradient import FastGradientResult, fast_gradient
from cryo_gym.controllers.nmpc.prediction import Prediction
from cryo_gym.controllers.nmpc.problem import WEIGHTS, LocalProblem, ProblemData
from cryo_gym.plant import ColdBoxPlant
from cryo_gym.signals import NOMINAL_INPUTS, REFERENCE_LEVEL, subsystem_inputs
from cryo_gym.steady_state import SteadyStateError, solve_steady_state

SOLVERS = ("fast_gradient", "ipopt", "ipopt_converged", "ipopt_vm", "ipopt_converged_vm")
MAX_MOVES = 100
"""Largest N (moves per horizon) a controller option may ask for: the problems unroll the
horizon in one graph, whose compilation grows with N (minutes from about N = 100)."""
MAX_STEP = 600.0  # s, longest prediction move a controller option may ask for
IPOPT_TRUNCATED = {"max_iter": 5, "tol": 1e-1}
IPOPT_CONVERGED = {"max_iter": 100, "tol": 1e-8}
N_MAX = {"S1": 40, "S4": 50}
"""Default iteration budget of the fast gradient per subsystem (the paper's N_max is 50).
S1 uses 40: on the solver benchmark's instances the iterations beyond 40 change J by at
most 0.2 % while the worst-case solve is 20 % shorter (docs/nmpc.md, "Solvers",
says why); S4 keeps 50."""
PG_TOL = {"S1": 1e-3, "S4": 1e-5}
"""Default projected-gradient stopping tolerance (relative to the warm start's projected
gradient), chosen on 150 solver-benchmark instances: the largest value that left every
instance's J within 0.02 % (S1; S4 within 0.01 %) of the 50-iteration truncated solve."""
PG_ABS = {"S1": 0.0, "S4": 0.0}
"""Default absolute floor of the stopping rule (||pg||_inf in the iteration's variables, cost
units): for warm starts already near the optimum (pg_0 small, the relative rule out of
reach)."""
SCALING = {"S1": "jacobi", "S4": "none"}
"""Default scaling of the fast gradient's decisions (``jacobi_scale``): S1's two inputs
differ ~100x in curvature, and the Jacobi scaling cut its mean iterations from 18.9 to 13.4
with J 1 % lower on average (150 instances); S4 has one input, whose curvature varies by
20 % along the horizon: no gain, so none."""


@dataclass
class LocalSolution:
    """u: (N, n_u) plant units; z: scaled decisions; J: J_loc; iterations; time_s; status
    ("ok", "max_iter", "nan", "ipopt:<IPOPT return status>"); success (usable result);
    prediction: y, v_out and states of u from the same prediction as J (rows: ends of
    moves); time_s includes it."""

    u: np.ndarray
    z: np.ndarray
    J: float
    iterations: int
    time_s: float
    status: str
    success: bool
    prediction: Prediction | None = None


class LocalNMPC:
    """Local NMPC of subsystem ``name`` ("S1" or "S4"); see the module docstring."""

    def __init__(
        self,
        plant: ColdBoxPlant,
        name: str = "S1",
        N: int = 6,
        step: float = 10.0,
        n_sub: int = 1,
        N_max: int | None = None,
        n_rstr: int = 5,
        c: float = 0.5,
        steps: tuple[float, ...] | None = None,
        pg_tol: float | None = None,
        compiled_iteration: bool = True,
        scaling: str | None = None,
        horizon: str = "unrolled",
        pg_abs: float | None = None,
        input_ranges: dict[str, tuple[float, float]] | None = None,
        input_weights: tuple[float, ...] | None = None,
        input_reference: tuple[float, ...] | None = None,
        m_out: bool = False,
        tail: object = None,
    ) -> None:
        self.problem = LocalProblem(plant, name, N, step, n_sub, steps=steps, horizon=horizon,
                                    input_ranges=input_ranges,
                                    input_weights=input_weights,
                                    input_reference=input_reference, m_out=m_out,
                                    tail=tail)  # fmt: skip
        self.N_max = N_MAX[name] if N_max is None else int(N_max)
        self.n_rstr, self.c = n_rstr, c
        self.pg_tol = PG_TOL[name] if pg_tol is None else float(pg_tol)
        self.pg_abs = PG_ABS[name] if pg_abs is None else float(pg_abs)
        if not (self.pg_tol >= 0 and self.pg_abs >= 0):
            raise ValueError(f"pg_tol and pg_abs must be >= 0, got {pg_tol}, {pg_abs}")
        self.compiled_iteration = bool(compiled_iteration)
        scaling = SCALING[name] if scaling is None else scaling
        if scaling not in ("jacobi", "none"):
            raise ValueError(f"scaling must be 'jacobi' or 'none', got {scaling!r}")
        self.scaling = scaling
        n = self.problem.n_dec
        self.scale = jacobi_scale(plant, self.problem) if scaling == "jacobi" else np.ones(n)
        # built and compiled here (once per machine), outside any timing
        _ = self.problem.fast_gradient if compiled_iteration else self.problem.cost_grad_fn
        self._ipopt: dict[str, ca.Function] = {}
        self.failures = {s: 0 for s in SOLVERS}

    @property
    def name(self) -> str:
        return self.problem.name

    def ipopt_solver(self, which: str) -> ca.Function:
        """The IPOPT solver ``which`` ("ipopt", "ipopt_vm", "ipopt_converged", ...) of this
        problem, built (and compiled) on first use, so callers can build it before timing."""
        if which not in self._ipopt:
            opts = IPOPT_TRUNCATED if which in ("ipopt", "ipopt_vm") else IPOPT_CONVERGED
            pb = self.problem
            f = pb.cost_function() if which.endswith("_vm") else pb.compiled_cost()
            z, p = ca.MX.sym("z", pb.n_dec), ca.MX.sym("p", pb.params.numel())
            self._ipopt[which] = ca.nlpsol(
                f"{pb.name}_{which}",
                "ipopt",
                {"x": z, "p": p, "f": f(z, p)},
                {
                    "ipopt": {
                        **opts,
                        "hessian_approximation": "limited-memory",
                        "print_level": 0,
                        "sb": "yes",
                        "acceptable_tol": opts["tol"],
                    },
                    "print_time": False,
                    "error_on_fail": False,
                },
            )
        return self._ipopt[which]

    def _fast_gradient(
        self, z0: np.ndarray, p: np.ndarray, N_max: int, pg_tol: float
    ) -> FastGradientResult:
        pb = self.problem
        pg_abs = self.pg_abs if pg_tol > 0 else 0.0  # pg_tol 0: no stopping rule at all
        if self.compiled_iteration:
            return pb.fast_gradient.solve(
                z0, p, N_max=N_max, n_rstr=self.n_rstr, c=self.c, pg_tol=pg_tol,
                scale=self.scale, pg_abs=pg_abs,
            )  # fmt: skip
        pb.set_parameters(p)
        sc = self.scale

        def cost_grad(w: np.ndarray) -> tuple[float, np.ndarray]:  # in w = z / scale
            J, g = pb.cost_grad(sc * w)
            return J, sc * g

        res = fast_gradient(cost_grad, z0 / sc, np.zeros(pb.n_dec), 1.0 / sc, N_max=N_max,
                            n_rstr=self.n_rstr, c=self.c, pg_tol=pg_tol, pg_abs=pg_abs)  # fmt: skip
        res.u = sc * res.u
        return res

    def solve(
        self,
        data: ProblemData,
        warm: np.ndarray | None = None,
        solver: str = "fast_gradient",
        N_max: int | None = None,
        pg_tol: float | None = None,
    ) -> LocalSolution:
        """Solve the instance ``data`` from ``warm`` ((N, n_u) or (n_u,) plant units).

        ``N_max`` overrides the iteration budget of this solve (fast gradient iterations, or
        IPOPT's max_iter is kept: its solvers are built once); ``pg_tol`` the fast
        gradient's stopping tolerance (0: always N_max iterations)."""
        if solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
        pb = self.problem
        z0 = np.clip(pb.to_scaled(warm if warm is not None else 0.5 * (pb.lo + pb.hi)), 0, 1)
        if solver != "fast_gradient":
            self.ipopt_solver(solver)  # built once, outside the timing
        fg_c = solver == "fast_gradient" and self.compiled_iteration
        buffers = pb.solve_buffers(fg_c)  # p written in place (the compiled FG's own input)
        t0 = time.perf_counter()
        p = buffers.fill(data, z0)
        if solver == "fast_gradient":
            res = self._fast_gradient(z0, p, self.N_max if N_max is None else N_max,
                                      self.pg_tol if pg_tol is None else pg_tol)  # fmt: skip
            z, J, iters, status = res.u, res.J, res.iterations, res.status
        else:
            S = self.ipopt_solver(solver)
            out = S(x0=z0, p=p, lbx=0.0, ubx=1.0)
            st = S.stats()
            z = np.clip(np.asarray(out["x"]).ravel(), 0.0, 1.0)
            J = float(out["f"])
            iters = int(st.get("iter_count", -1))
            ok = bool(st.get("success", False))
            status = "ok" if ok else f"ipopt:{st.get('return_status', 'unknown')}"
            if ok is False and st.get("return_status") == "Maximum_Iterations_Exceeded":
                status = "max_iter"  # the truncated setting's normal end
        finite = bool(np.isfinite(J) and np.all(np.isfinite(z)))
        if not finite:
            z, status = z0, "nan"
        u = pb.to_inputs(z)
        pred = buffers.predict(u)
        if not finite:
            J = float(costs.tracking_cost(pred.y - data.r, WEIGHTS[pb.name]))
        elapsed = time.perf_counter() - t0
        success = finite and status in ("ok", "max_iter")
        if not success:
            self.failures[solver] += 1
        return LocalSolution(u, z, float(J), iters, elapsed, status, success, pred)


_REFERENCE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # plant -> point


_SHARED: dict[tuple, LocalNMPC] = {}


def local_nmpc(
    plant: ColdBoxPlant, name: str, N: int, step: float, steps: tuple[float, ...] | None = None
) -> LocalNMPC:
    """A LocalNMPC per (plant, subsystem, N, step or steps), built once per process."""
    key = (id(plant), name, N, step, steps)
    if key not in _SHARED:
        _SHARED[key] = LocalNMPC(plant, name, N=N, step=step, steps=steps)
    return _SHARED[key]


def jacobi_scale(plant: ColdBoxPlant, pb: LocalProblem, h: float = 1e-4) -> np.ndarray:
    """Diagonal scaling of the fast gradient's decisions: 1 / sqrt(d2J/dz_j2) at the
    reference operating point (CV155 55 %, DeltaP156 0.72 bar, level 60.5 %, its steady
    load; set-points = its outputs, so J = 0 there and the Hessian is the Gauss-Newton one),
    normalised to max 1. Second derivatives by central differences of the gradient in the
    CasADi virtual machine (no compilation; a few ms). The curvature of CV155 is about 100x
    that of NCR22_a and falls along the horizon (later moves act on fewer outputs): one BB
    step for all decisions needs this scaling to fit both. Falls back to ones when the
    reference point cannot be found or a curvature is not finite and positive."""
    n = pb.n_dec
    try:
        if plant not in _REFERENCE:
            ss = solve_steady_state(plant, NOMINAL_INPUTS, level=REFERENCE_LEVEL)
            _REFERENCE[plant] = (ss.x, ss.u, ss.d, plant.outputs(ss.x, ss.u, ss.d))
    except (SteadyStateError, ValueError, KeyError):  # e.g. a plant without DeltaP156
        return np.ones(n)
    x, u, d, out = _REFERENCE[plant]
    sub = pb.sub
    v = np.tile([out.v[str(sig)] for sig in sub.v_in_signals], (pb.N, 1))
    dist = np.array([float(d[0]) if m == "NCR22_w" else 0.0 for m in sub.disturbance_names])
    data = ProblemData(
        plant.subsystem_states(x)[sub.name], np.array([out.tags[o] for o in sub.output_names]),
        v, dist,
    )  # fmt: skip
    z = np.clip(pb.to_scaled(subsystem_inputs(u, pb.input_names)), 2 * h, 1 - 2 * h)
    p = pb.parameters(data, z)
    f = pb.cost_grad_symbolic
    H = np.empty(n)
    for j in range(n):
        e = np.zeros(n)
        e[j] = h
        H[j] = (float(f(z + e, p)[1][j]) - float(f(z - e, p)[1][j])) / (2 * h)
    if not np.all(np.isfinite(H) & (H > 0)):
        return np.ones(n)
    sc = 1.0 / np.sqrt(H)
    return sc / np.max(sc)
