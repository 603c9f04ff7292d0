"""Local agents: the lower layer's answer to the coordinator, one interface per subsystem.

The coordinator asks every agent the same question (an ``AgentQuery``): from the subsystem
state x_s, a set-point r_s (controlled subsystems only), a presumed incoming coupling
profile v_in_s (N, n_vin_s), one row per move, and the disturbance profile d_s, what would
you do? The ``AgentAnswer`` holds the input profile u_s, the outputs y_s, the outgoing
coupling v_out_s, the local cost J_loc against r_s and J_s against the *desired* set-point
r_s^d (the central cost's term), plus status, iterations and wall time. All of them come
from one ``HorizonPrediction`` of the subsystem (``cryo_gym.controllers.nmpc.prediction``): row i of
u, y and v_out is move i, y and v_out read at the end of the move.

Implementations:

- ``NMPCAgent``: S1 or S4 with its ``LocalNMPC`` (solver "fast_gradient", "ipopt" or
  "ipopt_converged"), warm-started from the query's ``warm`` profile;
- ``OpenLoopAgent``: S2 or S3 (no input): one compiled horizon simulation, no Python loop
  over moves.

A learned agent (a DNN in place of S1's NMPC) implements ``LocalAgent.answer`` the same way
and plugs into the coordinator unchanged.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from cryo_gym import costs
from cryo_gym.controllers.nmpc.local import SOLVERS, LocalNMPC
from cryo_gym.controllers.nmpc.prediction import HorizonPrediction
from cryo_gym.controllers.nmpc.problem import ProblemData
from cryo_gym.envs.snapshot import PlantSnapshot
from cryo_gym.subsystems.base import Subsystem


@dataclass
class AgentQuery:
    """x: (n_x,) subsystem state; r: (n_y,) set-point sent by the coordinator (None for an
    uncontrolled subsystem); r_desired: (n_y,) the desired set-point r^d; v_in: (N, n_vin)
    presumed incoming profile; d: (N, n_d) disturbance profile; warm: (N, n_u) warm start of
    the inputs (None: the agent's own); m_other: (N,) the presumed return flow of the other
    branch into M_out (for agents whose local problem holds S3's constraint; None: not
    sent); presumed: the last-move inputs of the other controlled subsystems and the load
    (names of ``tail.PRESUMED``; for agents whose local problem has a tail; None: not
    sent), all plant units."""

    x: np.ndarray
    r: np.ndarray | None
    r_desired: np.ndarray | None
    v_in: np.ndarray
    d: np.ndarray
    warm: np.ndarray | None = None
    m_other: np.ndarray | None = None
    presumed: dict[str, float] | None = None

    @classmethod
    def from_snapshot(
        cls, snap: PlantSnapshot, sub: Subsystem, N: int, warm: np.ndarray | None = None
    ) -> AgentQuery:
        """The question to ``sub``'s agent at the plant now (``env.snapshot()``): its state,
        its desired set-points as both r and r^d (None for an uncontrolled subsystem), the
        coupling values now held over the N moves, the load held."""
        r = np.array([snap.setpoints[o] for o in sub.output_names]) if sub.input_names else None
        v_in = np.tile([snap.coupling[str(s)] for s in sub.v_in_signals], (N, 1))
        d = np.tile([snap.load if n == "NCR22_w" else 0.0 for n in sub.disturbance_names], (N, 1))
        return cls(snap.x_sub[sub.name].copy(), r, None if r is None else r.copy(), v_in, d, warm)

    def problem_data(self) -> ProblemData:
        """The local NMPC's instance (x, r, v_in, d, m_other, presumed) of this query."""
        return ProblemData(self.x, self.r, self.v_in, self.d, self.m_other, self.presumed)


@dataclass
class AgentAnswer:
    """u: (N, n_u); y: (N, n_y); v_out: (N, n_vout), rows = moves (y, v_out at their end);
    J_s: central-cost term (against r^d; the M_out violation for S3; 0 for S2); J_loc: the
    local NMPC's cost against r (= J_s for uncontrolled agents); status (the solver's:
    "ok", "max_iter", "nan", "ipopt:..."); success (the profiles are finite and usable, even
    when the solver failed and returned its warm start: the status then says so),
    iterations, time_s (wall time of the answer); margin: min property margin of the
    prediction (< 0: it left the tables); x_end: (n_x,) the predicted state at the end of
    the horizon (None if unknown); label: the answer a recorder records in its place (DAgger:
    the teacher's answer to the same query, ``DNNAgent(teacher=...)``), None for this one."""

    u: np.ndarray
    y: np.ndarray
    v_out: np.ndarray
    J_s: float
    J_loc: float
    status: str
    success: bool
    iterations: int
    time_s: float
    margin: float
    x_end: np.ndarray | None = None
    label: AgentAnswer | None = None


class LocalAgent(Protocol):
    """What the coordinator needs from a subsystem's lower layer."""

    name: str
    controlled: bool
    sub: Subsystem
    N: int
    prediction: HorizonPrediction  # its discretisation (row_times) for the coordinator

    def answer(self, query: AgentQuery) -> AgentAnswer:
        """Answer one query (see the module docstring)."""
        ...


stage_cost = costs.horizon_cost  # J_s of a subsystem summed over a horizon (cryo_gym.costs)


class NMPCAgent:
    """S1 or S4 answered by its local NMPC (``solver``, optional FG budget ``N_max``)."""

    controlled = True

    def __init__(self, nmpc: LocalNMPC, solver: str = "fast_gradient", N_max: int | None = None):
        if solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
        if N_max is not None and N_max < 1:
            raise ValueError(f"N_max must be >= 1, got {N_max}")
        self.nmpc, self.solver, self.N_max = nmpc, solver, N_max
        self.name, self.sub, self.N = nmpc.name, nmpc.problem.sub, nmpc.problem.N
        self.prediction = nmpc.problem.prediction
        if solver != "fast_gradient":
            nmpc.ipopt_solver(solver)  # build once, outside any timing
        elif N_max is not None and nmpc.compiled_iteration:
            nmpc.problem.fast_gradient.prepare(N_max)  # the same: a budget beyond one chunk

    def answer(self, query: AgentQuery) -> AgentAnswer:
        data = query.problem_data()
        sol = self.nmpc.solve(data, query.warm, self.solver, self.N_max)
        pred = sol.prediction
        J_s = stage_cost(self.name, pred.y, query.r_desired)
        # a failed solve still answers with the prediction of the inputs it returns (its
        # projected warm start): usable when finite; the status says the solve failed
        usable = bool(np.all(np.isfinite(pred.v_out)) and np.all(np.isfinite(pred.y)))
        J_loc = sol.J if np.isfinite(sol.J) else stage_cost(self.name, pred.y, query.r)
        return AgentAnswer(
            u=sol.u, y=pred.y, v_out=pred.v_out, J_s=J_s, J_loc=J_loc, status=sol.status,
            success=usable,
            iterations=sol.iterations, time_s=sol.time_s, margin=float(np.min(pred.margin)),
            x_end=pred.x[-1],
        )  # fmt: skip


class OpenLoopAgent:
    """S2 or S3 (no input): the compiled horizon prediction alone."""

    controlled = False

    def __init__(
        self,
        sub: Subsystem,
        N: int,
        step: float,
        n_sub: int = 1,
        steps: tuple[float, ...] | None = None,
    ) -> None:
        if len(sub.input_names):
            raise ValueError(f"{sub.name} has inputs; use an NMPCAgent")
        self.prediction = HorizonPrediction(sub, N, step, n_sub, steps=steps)
        self.name, self.sub, self.N = sub.name, sub, self.prediction.N

    def answer(self, query: AgentQuery) -> AgentAnswer:
        t0 = time.perf_counter()
        d = query.d if self.prediction.nd else None
        pred = self.prediction.predict(query.x, None, query.v_in, d)
        J = stage_cost(self.name, pred.y, None)
        ok = bool(np.all(np.isfinite(pred.v_out)) and np.all(np.isfinite(pred.y)))
        return AgentAnswer(
            u=np.zeros((self.N, 0)), y=pred.y, v_out=pred.v_out, J_s=J, J_loc=J,
            status="ok" if ok else "nan", success=ok, iterations=1,
            time_s=time.perf_counter() - t0, margin=float(np.min(pred.margin)),
            x_end=pred.x[-1],
        )  # fmt: skip
