"""DecentralizedNMPC: the S1 and S4 local NMPCs side by side, without a coordinator.

At each control update, with full-state feedback (the plant state ``env.state``, the
coupling signals the plant computes there, and the current heat load NCR22_w, all held over
the horizon):

- S1 solves for (NCR22_a, CV155) against the desired (LTB131, TTb108);
- S4 solves for DeltaP156 against the desired TTb130;

each with its own ``LocalNMPC`` (fast gradient by default, or IPOPT), warm-started from its
previous solution shifted by one move. The first move of each is applied.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from controllers.base import Controller
from controllers.nmpc.local import LocalNMPC
from controllers.nmpc.problem import ProblemData
from cryo_gym.parameters import BAR

_CACHE: dict[tuple, LocalNMPC] = {}


def local_nmpc(plant: Any, name: str, N: int, step: float) -> LocalNMPC:
    """A LocalNMPC per (plant, subsystem, N, step), built once per process."""
    key = (id(plant), name, N, step)
    if key not in _CACHE:
        _CACHE[key] = LocalNMPC(plant, name, N=N, step=step)
    return _CACHE[key]


class DecentralizedNMPC(Controller):
    """S1 and S4 local NMPCs with ``solver`` "fast_gradient" or "ipopt" (see module doc).

    N: moves per horizon (6); step: prediction step [s] (10); period: control period [s].
    """

    def __init__(
        self, period: float = 2.0, solver: str = "fast_gradient", N: int = 6, step: float = 10.0
    ) -> None:
        self.period = float(period)
        self.solver = solver
        self.N, self.step = int(N), float(step)
        self.name = "nmpc-fg" if solver == "fast_gradient" else f"nmpc-{solver}"
        self.stats: dict[str, Any] = {}

    def reset(self, obs: np.ndarray, info: dict[str, Any], env: Any = None) -> None:
        if env is None:
            raise ValueError("DecentralizedNMPC needs the env (full-state feedback)")
        self.env = env
        plant = env.plant
        self.s1 = local_nmpc(plant, "S1", self.N, self.step)
        self.s4 = local_nmpc(plant, "S4", self.N, self.step)
        if self.solver != "fast_gradient":  # build IPOPT now, not in the first update
            self.s1._ipopt_solver(self.solver)
            self.s4._ipopt_solver(self.solver)
        a0 = np.asarray(info["initial_action"], dtype=float)
        self.warm1 = np.tile([a0[1], a0[0]], (self.N, 1))
        self.warm4 = np.tile([a0[2] * BAR], (self.N, 1))
        self.stats = {"time_S1": [], "time_S4": [], "status_S1": [], "status_S4": []}

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        env = self.env
        x = env.state
        u = env._u
        load = float(info["load"])
        out = env.sim.outputs(x, u, load)
        xs = env.plant.subsystem_states(x)
        o = np.asarray(obs, dtype=float)
        r1 = np.array([o[8], o[9]])
        r4 = np.array([o[10]])

        def v_in(sub: Any) -> np.ndarray:
            return np.tile([out.v[str(s)] for s in sub.problem.sub.v_in_signals], (self.N, 1))

        t0 = time.perf_counter()
        sol1 = self.s1.solve(ProblemData(xs["S1"], r1, v_in(self.s1), np.array([load])),
                             self.warm1, self.solver)  # fmt: skip
        t1 = time.perf_counter()
        sol4 = self.s4.solve(ProblemData(xs["S4"], r4, v_in(self.s4), np.zeros(0)),
                             self.warm4, self.solver)  # fmt: skip
        t2 = time.perf_counter()
        self.stats["time_S1"].append(t1 - t0)
        self.stats["time_S4"].append(t2 - t1)
        self.stats["status_S1"].append(sol1.status)
        self.stats["status_S4"].append(sol4.status)
        self.warm1 = np.vstack([sol1.u[1:], sol1.u[-1:]])
        self.warm4 = np.vstack([sol4.u[1:], sol4.u[-1:]])
        return np.array([sol1.u[0, 1], sol1.u[0, 0], sol4.u[0, 0] / BAR], dtype=np.float32)
