"""LocalNMPC: the local controller of S1 or S4, built once, solved many times.

``solve(data, warm=None, solver="fast_gradient")`` returns a ``LocalSolution``: the input
profile (N, n_u) in plant units, J_loc, iterations, wall time and status. Solvers:

- ``"fast_gradient"``: Algorithm 1 (``fast_gradient.py``) with N_max = 50, n_rstr = 5,
  c = 0.5 by default, on the compiled cost-and-gradient function; always feasible;
- ``"ipopt"``: IPOPT through CasADi ``nlpsol`` in the paper's truncated setting (max_iter 5,
  tol 1e-1), L-BFGS Hessian, on the same cost compiled to C with its Jacobian;
- ``"ipopt_converged"``: the same with max_iter 100, tol 1e-8.

Failures are counted, never hidden: a non-converged IPOPT returns its last iterate with
status ``"ipopt:<return_status>"``; a non-finite cost gives status ``"nan"`` and the warm
start (projected), which is feasible.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from controllers.nmpc.fast_gradient import fast_gradient
from controllers.nmpc.prediction import Prediction
from controllers.nmpc.problem import WEIGHTS, LocalProblem, ProblemData
from cryo_gym.codegen import compiled_with_jacobian
from cryo_gym.plant import ColdBoxPlant

SOLVERS = ("fast_gradient", "ipopt", "ipopt_converged")
IPOPT_TRUNCATED = {"max_iter": 5, "tol": 1e-1}
IPOPT_CONVERGED = {"max_iter": 100, "tol": 1e-8}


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
        N_max: int = 50,
        n_rstr: int = 5,
        c: float = 0.5,
        steps: tuple[float, ...] | None = None,
        input_ranges: dict[str, tuple[float, float]] | None = None,
        input_weights: tuple[float, ...] | None = None,
        input_reference: tuple[float, ...] | None = None,
    ) -> None:
        self.problem = LocalProblem(plant, name, N, step, n_sub, steps=steps,
                                    input_ranges=input_ranges,
                                    input_weights=input_weights,
                                    input_reference=input_reference)  # fmt: skip
        self.N_max, self.n_rstr, self.c = N_max, n_rstr, c
        self._ipopt: dict[str, ca.Function] = {}
        self.failures = {s: 0 for s in SOLVERS}

    @property
    def name(self) -> str:
        return self.problem.name

    def _ipopt_solver(self, which: str) -> ca.Function:
        if which not in self._ipopt:
            opts = IPOPT_TRUNCATED if which == "ipopt" else IPOPT_CONVERGED
            pb = self.problem
            f = compiled_with_jacobian(pb.cost_function())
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

    def solve(
        self,
        data: ProblemData,
        warm: np.ndarray | None = None,
        solver: str = "fast_gradient",
        N_max: int | None = None,
    ) -> LocalSolution:
        """Solve the instance ``data`` from ``warm`` ((N, n_u) or (n_u,) plant units).

        ``N_max`` overrides the iteration budget of this solve (fast gradient iterations, or
        IPOPT's max_iter is kept: its solvers are built once)."""
        if solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
        pb = self.problem
        z0 = np.clip(pb.to_scaled(warm if warm is not None else 0.5 * (pb.lo + pb.hi)), 0, 1)
        if solver != "fast_gradient":
            self._ipopt_solver(solver)  # built once, outside the timing
        t0 = time.perf_counter()
        p = pb.parameters(data, z0)
        if solver == "fast_gradient":
            pb.set_parameters(p)
            res = fast_gradient(
                pb.cost_grad, z0, np.zeros(pb.n_dec), np.ones(pb.n_dec),
                N_max=self.N_max if N_max is None else N_max, n_rstr=self.n_rstr, c=self.c,
            )  # fmt: skip
            z, J, iters, status = res.u, res.J, res.iterations, res.status
        else:
            S = self._ipopt_solver(solver)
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
        pred = pb.predict(p, u)
        if not finite:
            J = float(np.sum(np.asarray(WEIGHTS[pb.name]) * (pred.y - data.r) ** 2))
        elapsed = time.perf_counter() - t0
        success = finite and status in ("ok", "max_iter")
        if not success:
            self.failures[solver] += 1
        return LocalSolution(u, z, float(J), iters, elapsed, status, success, pred)
