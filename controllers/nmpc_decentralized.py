"""DecentralizedNMPC: the S1 and S4 local NMPCs side by side, without a coordinator.

At each control update, with full-state feedback read from the env's public snapshot
(``env.snapshot()``: the plant state, the coupling signals the plant computes there, and the
current heat load NCR22_w, all held over the horizon):

- S1 solves for (NCR22_a, CV155) against the desired (LTB131, TTb108);
- S4 solves for DeltaP156 against the desired TTb130;

each with its own ``LocalNMPC`` (fast gradient by default, or IPOPT), warm-started from its
previous solution shifted by one move. The first move of each is applied.

With ``observer="ekf"`` the snapshot is the estimate of an extended Kalman filter on the
observation instead (``cryo_gym.controllers.estimation``: output feedback, no oracle); ``mismatch``
gives the controller's model parameter errors; the ``ekf_*`` options tune the filter.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from cryo_gym.controllers.base import Controller
from cryo_gym.controllers.estimation import attach_feedback
from cryo_gym.controllers.hierarchy.agents import AgentQuery
from cryo_gym.controllers.nmpc.local import MAX_MOVES, MAX_STEP, SOLVERS, local_nmpc
from cryo_gym.fileio import quote
from cryo_gym.signals import CONTROL_PERIOD_RANGE, plant_from_subsystems, plant_to_action
from cryo_gym.validation import integer, real


class DecentralizedNMPC(Controller):
    """S1 and S4 local NMPCs with ``solver`` "fast_gradient" or "ipopt" (see module doc).

    N: moves per horizon (6); step: prediction step [s] (10); period: control period [s];
    observer ("none" or "ekf"), mismatch and the ``ekf_*`` options: how the plant is read
    (``cryo_gym.controllers.estimation.Feedback``).
    """

    oracles = {"state": "true", "load": "measured", "coupling": "true"}

    def __init__(
        self, period: float = 2.0, solver: str = "fast_gradient", N: int = 6, step: float = 10.0,
        observer: str = "none", mismatch: Any = 0.0, **observer_options: Any,
    ) -> None:  # fmt: skip
        if solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {quote(solver)}")
        self.period = real("period", period, *CONTROL_PERIOD_RANGE, "s", example=2.0)
        self.solver = solver
        self.N = integer("N (moves per horizon)", N, 1, MAX_MOVES)
        self.step = real("step (prediction move)", step, 0.0, MAX_STEP, "s", lo_open=True,
                         example=10.0)  # fmt: skip
        self.name = "nmpc-fg" if solver == "fast_gradient" else f"nmpc-{solver}"
        attach_feedback(self, observer, mismatch, observer_options)
        self.stats: dict[str, Any] = {}
        self.failures = 0

    def reset(self, obs: np.ndarray, info: dict[str, Any], env: Any = None) -> None:
        if env is None:
            raise ValueError("DecentralizedNMPC needs the env (its snapshot or its model)")
        self.env = env
        plant = self.feedback.model(env)
        self.s1 = local_nmpc(plant, "S1", self.N, self.step)
        self.s4 = local_nmpc(plant, "S4", self.N, self.step)
        if self.solver != "fast_gradient":  # build IPOPT now, not in the first update
            self.s1.ipopt_solver(self.solver)
            self.s4.ipopt_solver(self.solver)
        snap = self.feedback.reset(obs, info, env)
        self.warm = {
            n: np.tile([snap.u[plant.input_names.index(i)] for i in s.problem.input_names],
                       (self.N, 1))
            for n, s in (("S1", self.s1), ("S4", self.s4))
        }  # fmt: skip
        self.stats = {"time_S1": [], "time_S4": [], "status_S1": [], "status_S4": []}
        self.failures = 0

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        snap = self.feedback.snapshot(obs, info)
        parts: dict[str, float] = {}
        failed = False
        for name, nmpc in (("S1", self.s1), ("S4", self.s4)):
            sub = nmpc.problem.sub
            query = AgentQuery.from_snapshot(snap, sub, self.N)
            t0 = time.perf_counter()
            sol = nmpc.solve(query.problem_data(), self.warm[name], self.solver)
            self.stats[f"time_{name}"].append(time.perf_counter() - t0)
            self.stats[f"status_{name}"].append(sol.status)
            failed = failed or not sol.success
            self.warm[name] = np.vstack([sol.u[1:], sol.u[-1:]])
            parts |= dict(zip(sub.input_names, sol.u[0]))
        # a failed solve returns its warm start: the plan shifted from the last update
        self.failures += int(failed)
        return plant_to_action(plant_from_subsystems(parts)).astype(np.float32)

    def statistics(self) -> dict[str, Any]:
        """``updates`` and ``failed_updates`` (an update in which a local solve failed: a
        non-finite prediction or a solver error; the update applies the shifted last plan),
        and per subsystem the solves' status counts."""
        n = len(self.stats.get("time_S1", []))
        status = {
            name: {s: self.stats[f"status_{name}"].count(s)
                   for s in sorted(set(self.stats[f"status_{name}"]))}
            for name in ("S1", "S4") if f"status_{name}" in self.stats
        }  # fmt: skip
        return {"updates": n, "failed_updates": int(self.failures), "status": status}
