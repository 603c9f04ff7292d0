"""The solver comparison of the paper's Table 3: truncated fast gradient against IPOPT.

D_solver: realistic instances (x_s, r_s, v_in, d) taken from closed-loop runs of the PI
baseline on several scenarios (paper-pulses, load-step-up, load-step-down and prbs with
seeds 0 and 1), every k-th control step, with the coupling held over the horizon as the
decentralised NMPC presumes it. Every instance is solved from the same warm start (the
inputs applied at that step) by the fast gradient and by IPOPT(5); a subset of
``n_converged`` instances also by converged IPOPT (100 iterations, tol 1e-8), which costs
about a second each.

J_bar = mean_i (J_grd^(i) + eps) / (J_ipopt^(i) + eps) x 100 %, eps = 1e-3 (cost units),
so that instances already at their optimum (J near 0) do not dominate the mean.
"""

from __future__ import annotations

from dataclasses import dataclass
from statistics import median
from typing import Any

import gymnasium as gym
import numpy as np

from controllers import DecentralizedPI
from controllers.nmpc.local import SOLVERS, LocalNMPC
from controllers.nmpc.problem import ProblemData
from cryo_gym.envs.cold_box import _plant
from cryo_gym.parameters import PlantParams
from cryo_gym.signals import action_to_plant, subsystem_inputs

EPS = 1e-3
RUNS = [("paper-pulses", 0), ("load-step-up", 0), ("load-step-down", 0), ("prbs", 0), ("prbs", 1)]


@dataclass
class Instance:
    data: ProblemData
    warm: np.ndarray
    scenario: str
    t: float


def build_dataset(name: str, n_data: int, N: int, seed: int = 0) -> list[Instance]:
    """n_data instances for subsystem ``name`` from PI closed-loop runs (see module doc)."""
    steps_per_run = {"paper-pulses": 750, "load-step-up": 450, "load-step-down": 450,
                     "prbs": 1800}  # fmt: skip
    total = sum(steps_per_run[s] for s, _ in RUNS)
    every = max(1, total // max(n_data, 1))
    out: list[Instance] = []
    for scenario, run_seed in RUNS:
        env = gym.make("CryoColdBox-v0", scenario=scenario, dt=2.0).unwrapped
        obs, info = env.reset(seed=seed + run_seed)
        ctrl = DecentralizedPI()
        ctrl.reset(obs, info, env)
        k = 0
        while len(out) < n_data:
            a = ctrl.act(obs, info)
            if k % every == 0:
                out.append(_instance(env, name, obs, info, a, N))
            obs, _r, term, trunc, info = env.step(a)
            k += 1
            if term or trunc:
                break
        env.close()
        if len(out) >= n_data:
            break
    return out[:n_data]


def _instance(env: Any, name: str, obs: np.ndarray, info: dict, a: np.ndarray, N: int) -> Instance:
    snap = env.snapshot()
    sub = env.plant.subsystems[name]
    v = np.tile([snap.coupling[str(s)] for s in sub.v_in_signals], (N, 1))
    r = np.array([snap.setpoints[o] for o in sub.output_names])
    d = np.array([snap.load if n == "NCR22_w" else 0.0 for n in sub.disturbance_names])
    data = ProblemData(snap.x_sub[name], r, v, d)
    warm = subsystem_inputs(action_to_plant(a), sub.input_names)  # the PI's action now
    return Instance(data, warm, env.scenario.name, env.t)


def run_solver_benchmark(
    name: str = "S1", n_data: int = 500, n_converged: int = 30, N: int = 6, step: float = 10.0,
    seed: int = 0, progress: bool = False,
) -> dict[str, Any]:  # fmt: skip
    """The benchmark record (JSON keys in docs/nmpc.md)."""
    plant = _plant(PlantParams())
    nmpc = LocalNMPC(plant, name, N=N, step=step)
    data = build_dataset(name, n_data, N, seed)
    results: dict[str, list] = {s: [] for s in SOLVERS}
    it = range(len(data))
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc=f"solver benchmark {name}", unit="instance")
    for i in it:
        inst = data[i]
        for s in SOLVERS:
            if s == "ipopt_converged" and i >= n_converged:
                continue
            results[s].append(nmpc.solve(inst.data, inst.warm, s))
    J = {s: np.array([r.J for r in results[s]]) for s in SOLVERS}
    ratio = (J["fast_gradient"] + EPS) / (J["ipopt"] + EPS)
    nc = len(results["ipopt_converged"])
    ratio_c = (J["fast_gradient"][:nc] + EPS) / (J["ipopt_converged"] + EPS)
    solvers = {}
    for s in SOLVERS:
        times = [r.time_s for r in results[s]]
        solvers[s] = {
            "t_max_s": float(max(times)),
            "t_median_s": float(median(times)),
            "failures": int(sum(not r.success for r in results[s])),
            "n": len(times),
            "mean_J": float(np.mean(J[s])),
            "mean_iterations": float(np.mean([r.iterations for r in results[s]])),
        }
    fg, ip = solvers["fast_gradient"], solvers["ipopt"]
    return {
        "subsystem": name,
        "n_data": len(data),
        "n_converged": nc,
        "J_bar_percent": float(100.0 * np.mean(ratio)),
        "J_bar_vs_converged_percent": float(100.0 * np.mean(ratio_c)),
        "J_ratio_median_percent": float(100.0 * np.median(ratio)),
        "J_ratio_vs_converged_median_percent": float(100.0 * np.median(ratio_c)),
        "solvers": solvers,
        "t_max_ratio_ipopt_over_fg": ip["t_max_s"] / fg["t_max_s"],
        "t_median_ratio_ipopt_over_fg": ip["t_median_s"] / fg["t_median_s"],
        "N": N,
        "step_s": step,
        "scenarios": sorted({d.scenario for d in data}),
    }


def markdown_table(rec: dict[str, Any]) -> str:
    """The record as a table like the paper's Table 3."""
    s = rec["solvers"]
    rows = [
        f"Solver comparison, {rec['subsystem']}, {rec['n_data']} instances "
        f"({rec['n_converged']} with converged IPOPT), N = {rec['N']}, step {rec['step_s']:g} s",
        "",
        "| | N_max | tol | J_bar | t_max | t_median | failures |",
        "|---|---|---|---|---|---|---|",
        f"| truncated fast gradient | 50 | - | {rec['J_bar_percent']:.2f} % | "
        f"{s['fast_gradient']['t_max_s'] * 1e3:.1f} ms | "
        f"{s['fast_gradient']['t_median_s'] * 1e3:.1f} ms | {s['fast_gradient']['failures']} |",
        f"| IPOPT | 5 | 1e-1 | 100 % | {s['ipopt']['t_max_s'] * 1e3:.1f} ms | "
        f"{s['ipopt']['t_median_s'] * 1e3:.1f} ms | {s['ipopt']['failures']} |",
        f"| IPOPT converged | 100 | 1e-8 | (FG: {rec['J_bar_vs_converged_percent']:.2f} %) | "
        f"{s['ipopt_converged']['t_max_s'] * 1e3:.0f} ms | "
        f"{s['ipopt_converged']['t_median_s'] * 1e3:.0f} ms | "
        f"{s['ipopt_converged']['failures']} |",
        "",
        f"t_max ratio IPOPT(5) / FG: {rec['t_max_ratio_ipopt_over_fg']:.1f}x; "
        f"t_median ratio: {rec['t_median_ratio_ipopt_over_fg']:.1f}x; median J ratio "
        f"FG / IPOPT(5) {rec['J_ratio_median_percent']:.2f} %, FG / converged "
        f"{rec['J_ratio_vs_converged_median_percent']:.2f} %",
    ]
    return "\n".join(rows)
