"""The solver comparison of the paper's Table 3: truncated fast gradient against IPOPT.

D_solver: realistic instances (x_s, r_s, v_in, d) taken from closed-loop runs of the PI
baseline on several scenarios (paper-pulses, load-step-up, load-step-down and prbs with
seeds 0 and 1), every k-th control step, with the coupling held over the horizon as the
decentralised NMPC presumes it. Every instance is solved from the same warm start (the
inputs applied at that step) by the fast gradient and by IPOPT(5); a subset of
``n_converged`` instances also by converged IPOPT (100 iterations, tol 1e-8), which costs
about a second each.

The paper's J_bar = mean_i J_grd^(i) / J_ipopt^(i) x 100 % (``J_bar_paper_percent``); beside
it the eps variant mean_i (J_grd^(i) + eps) / (J_ipopt^(i) + eps) x 100 %, eps = 1e-3 (cost
units, ``J_bar_eps_percent``; ``J_bar_percent`` is the same, the key of earlier releases), so
that instances already at their optimum (J near 0) do not dominate the mean.

Rows (each instance solved by all of them in turn, so the ratios come from one run): the
fast gradient as ``LocalNMPC`` runs it (compiled iteration, projected-gradient stopping rule),
the paper's truncated setting (always 50 iterations) compiled and, as the paper runs it, as a
Python loop over the compiled cost and gradient with unscaled decisions, IPOPT(5) and
converged IPOPT each on C code and in CasADi's virtual machine.

Timing: every timed solve runs with Python's cyclic garbage collector disabled (as
``timeit`` does; both solvers alike), re-enabled after each solve, so that a collection
triggered by earlier allocations runs between solves, not inside one (``gc.callbacks``
showed collections of 0.1-0.3 ms inside timed fast-gradient solves and up to 1.4 ms inside
IPOPT ones); a full collection runs
once before the timed loop. Before it, every row solves the first instance once, untimed
(``warm_up``): the first call of a compiled library binds its symbols and faults its code
pages in (the first solve of the S1 fast gradient took 2.1 against 1.8 ms for the next
slowest, the single-pass t_max of earlier runs). The converged rows run in a second pass
after the others (``converged_pass``): one of their solves evicts the caches of the next
call, which made the fast gradient's first ``n_converged`` solves its slowest.

Per timed solve, ``solve_events.EventProbe`` reads (outside the timed interval) the thread's
run delay, context switches, page faults and its CPU's steal and interrupt ticks; each row
reports ``t_max_undisturbed_s``, the maximum over the solves in which no other task or the
hypervisor took the core, beside the plain single-pass ``t_max_s`` (``timeit``'s view: the
undisturbed time is the machine's speed, the rest is other processes' interference).
"""

from __future__ import annotations

import gc
import math
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from statistics import median
from typing import Any

import casadi as ca
import gymnasium as gym
import numpy as np

from cryo_gym.controllers import DecentralizedPI
from cryo_gym.controllers.hierarchy.agents import AgentQuery
from cryo_gym.controllers.nmpc.local import SOLVERS, LocalNMPC
from cryo_gym.controllers.nmpc.problem import LocalProblem, ProblemData
from cryo_gym.evaluation.bench.solve_events import EventProbe, SolveEvents, clock_gaps
from cryo_gym.numerics.buffers import Buffered
from cryo_gym.numerics.codegen import compiled
from cryo_gym.parameters import PlantParams
from cryo_gym.plant import ColdBoxPlant, shared_plant
from cryo_gym.signals import action_to_plant, subsystem_inputs

EPS = 1e-3
PAPER_N_MAX = 50
# rows of the table: key -> (LocalNMPC solver, pg_tol override, converged subset only,
# N_max override)
ROWS: dict[str, tuple[str, float | None, bool, int | None]] = {
    "fast_gradient": ("fast_gradient", None, False, None),
    "fast_gradient_truncated": ("fast_gradient", 0.0, False, PAPER_N_MAX),
    "fast_gradient_python": ("fast_gradient", 0.0, False, PAPER_N_MAX),
    "ipopt": ("ipopt", None, False, None),
    "ipopt_vm": ("ipopt_vm", None, False, None),
    "ipopt_converged": ("ipopt_converged", None, True, None),
    "ipopt_converged_vm": ("ipopt_converged_vm", None, True, None),
}
LABELS = {
    "fast_gradient": (
        "fast gradient, {scaling} scaling, stopping rule",
        "C, one call",
        "{n_max}",
        "pg <= {pg_tol:g} pg_0",
    ),
    "fast_gradient_truncated": (
        "truncated fast gradient (paper's N_max), {scaling} scaling",
        "C, one call",
        "50",
        "-",
    ),
    "fast_gradient_python": (
        "truncated fast gradient, unscaled (the paper's loop)",
        "Python loop + C",
        "50",
        "-",
    ),
    "ipopt": ("IPOPT", "C", "5", "tol 1e-1"),
    "ipopt_vm": ("IPOPT", "CasADi VM", "5", "tol 1e-1"),
    "ipopt_converged": ("IPOPT converged", "C", "100", "tol 1e-8"),
    "ipopt_converged_vm": ("IPOPT converged", "CasADi VM", "100", "tol 1e-8"),
}
N_SLOWEST, REPEATS = 10, 3  # t_max_best_of_3_s: the 10 slowest instances, best of 3
RUNS = [("paper-pulses", 0), ("load-step-up", 0), ("load-step-down", 0), ("prbs", 0), ("prbs", 1)]


@contextmanager
def gc_paused() -> Iterator[None]:
    """Python's cyclic garbage collector disabled inside (as ``timeit`` does), re-enabled
    after (if it was enabled), so that a pending collection runs after a timed call, not in
    it."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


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
    sub = env.plant.subsystems[name]
    data = AgentQuery.from_snapshot(env.snapshot(), sub, N).problem_data()
    warm = subsystem_inputs(action_to_plant(a), sub.input_names)  # the PI's action now
    return Instance(data, warm, env.scenario.name, env.t)


def run_solver_benchmark(
    name: str = "S1", n_data: int = 500, n_converged: int = 30, N: int = 6, step: float = 10.0,
    seed: int = 0, progress: bool = False, pg_tol: float | None = None,
    scaling: str | None = None, n_max: int | None = None, clock_probe_s: float = 5.0,
) -> dict[str, Any]:  # fmt: skip
    """The benchmark record (JSON keys in docs/nmpc.md); ``pg_tol``, ``scaling`` and
    ``n_max`` those of the first row's fast gradient (None: ``LocalNMPC``'s defaults);
    ``clock_probe_s`` (s, finite, >= 0; 0: none) the spin on the clock after everything
    timed (``solve_events.clock_gaps``, key ``clock_gaps``; last, so that every timing runs
    as without it)."""
    if not (math.isfinite(clock_probe_s) and clock_probe_s >= 0):
        raise ValueError(f"clock_probe_s must be finite and >= 0, got {clock_probe_s!r}")
    plant = shared_plant(PlantParams())
    nmpc = LocalNMPC(plant, name, N=N, step=step, pg_tol=pg_tol, scaling=scaling, N_max=n_max)
    # the paper's fast gradient: a Python loop, unscaled decisions
    python_loop = LocalNMPC(plant, name, N=N, step=step, compiled_iteration=False,
                            scaling="none")  # fmt: skip
    data = build_dataset(name, n_data, N, seed)
    for s in SOLVERS:
        if s != "fast_gradient":
            nmpc.ipopt_solver(s)  # built (and compiled) before any timing
    results: dict[str, list] = {s: [] for s in ROWS}
    cpu: dict[str, list[float]] = {s: [] for s in ROWS}  # thread CPU time of each solve
    events: dict[str, list[SolveEvents]] = {s: [] for s in ROWS}  # read outside the timing
    probe = EventProbe()
    for row, (solver, pg_tol, _c, n_max) in ROWS.items():  # warm-up: first calls, untimed
        m = python_loop if row == "fast_gradient_python" else nmpc
        m.solve(data[0].data, data[0].warm, solver, n_max, pg_tol)
    gc.collect()
    it: Any = range(len(data))
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc=f"solver benchmark {name}", unit="instance")
    # pass 1: every instance by the rows in turn; pass 2: the converged rows on the first
    # n_converged (a 0.1-0.25 s converged solve evicts the caches: the fast gradient solved
    # right after one took 0.3-0.5 ms longer, 1.8-2.3 against 1.5-1.6 ms, so in one pass
    # its first n_converged solves were its slowest)
    for converged_pass, instances in ((False, it), (True, range(min(n_converged, len(data))))):
        for i in instances:
            inst = data[i]
            for row, (solver, pg_tol, converged, n_max) in ROWS.items():
                if converged != converged_pass:
                    continue
                m = python_loop if row == "fast_gradient_python" else nmpc
                with gc_paused():
                    e0 = probe.read()
                    c0 = time.thread_time()
                    res = m.solve(inst.data, inst.warm, solver, n_max, pg_tol)
                    cpu[row].append(time.thread_time() - c0)
                    events[row].append(probe.delta(e0, probe.read()))
                results[row].append(res)
    # the slowest instances solved again: their best of REPEATS times (a load spike on a
    # shared machine inflates one measurement, not the instance's own cost)
    t_slow: dict[str, float] = {}
    ran = [row for row in ROWS if results[row]]  # the converged rows need n_converged >= 1
    for row, (solver, pg_tol, _c, n_max) in ROWS.items():
        if row not in ran:
            continue
        m = python_loop if row == "fast_gradient_python" else nmpc
        times = np.array([r.time_s for r in results[row]])
        best = times.copy()
        for i in np.argsort(times)[-N_SLOWEST:]:
            for _ in range(REPEATS - 1):
                with gc_paused():
                    t = m.solve(data[i].data, data[i].warm, solver, n_max, pg_tol).time_s
                best[i] = min(best[i], t)
        t_slow[row] = float(np.max(best))
    J = {s: np.array([r.J for r in results[s]]) for s in ROWS}
    nc = len(results["ipopt_converged"])
    fg, ip = J["fast_gradient"], J["ipopt"]
    solvers: dict[str, Any] = {s: None for s in ROWS}  # None: a row that solved no instance
    for s in ran:
        times = [r.time_s for r in results[s]]
        n = len(times)
        quiet = [t for t, e in zip(times, events[s]) if not e.disturbed]
        k = int(np.argmax(times))
        solvers[s] = {
            "t_max_s": float(max(times)),
            "t_median_s": float(median(times)),
            "t_p99_s": float(np.percentile(times, 99)),
            "t_max_best_of_3_s": t_slow[s],
            "t_max_instance": k,
            "t_cpu_max_s": float(max(cpu[s])),
            "t_cpu_median_s": float(median(cpu[s])),
            "t_max_events": events[s][k].as_dict(),
            "t_max_undisturbed_s": float(max(quiet)) if quiet else None,
            "t_max_undisturbed_instance": (
                int(np.argmax(np.where([e.disturbed for e in events[s]], -1.0, times)))
                if quiet
                else None
            ),
            "n_disturbed": int(n - len(quiet)),
            "disturbed_t_max_top10": int(
                sum(events[s][j].disturbed for j in np.argsort(times)[-N_SLOWEST:])
            ),
            "failures": int(sum(not r.success for r in results[s])),
            "n": n,
            "mean_J": float(np.mean(J[s])),
            "mean_iterations": float(np.mean([r.iterations for r in results[s]])),
            "J_bar_paper_percent": j_bar(J[s], ip[:n]),
            "J_bar_eps_percent": j_bar(J[s], ip[:n], EPS),
        }
    cg = cost_grad_timing(plant, nmpc, data[: min(len(data), 20)])
    # the machine's own stalls, on the same thread, after everything that is timed
    with gc_paused():
        gaps = clock_gaps(clock_probe_s)
    t_fg, t_ip = solvers["fast_gradient"], solvers["ipopt"]
    return {
        "subsystem": name,
        "n_data": len(data),
        "n_converged": nc,
        "eps": EPS,
        "J_bar_percent": j_bar(fg, ip, EPS),
        "J_bar_paper_percent": j_bar(fg, ip),
        "J_bar_eps_percent": j_bar(fg, ip, EPS),
        "J_bar_vs_converged_percent": j_bar(fg[:nc], J["ipopt_converged"], EPS),
        "J_bar_paper_vs_converged_percent": j_bar(fg[:nc], J["ipopt_converged"]),
        "J_ratio_median_percent": float(100.0 * np.median((fg + EPS) / (ip + EPS))),
        "J_ratio_vs_converged_median_percent": (
            float(100.0 * np.median((fg[:nc] + EPS) / (J["ipopt_converged"] + EPS))) if nc else None
        ),
        "n_ipopt_zero_cost": int(np.sum(ip <= 0.0)),
        **converged_breakdown(fg[:nc], J["ipopt_converged"]),
        "solvers": solvers,
        "t_max_ratio_ipopt_over_fg": t_ip["t_max_s"] / t_fg["t_max_s"],
        "t_median_ratio_ipopt_over_fg": t_ip["t_median_s"] / t_fg["t_median_s"],
        "t_max_ratio_ipopt_vm_over_fg": solvers["ipopt_vm"]["t_max_s"] / t_fg["t_max_s"],
        "t_max_best_of_3_ratio_ipopt_over_fg": t_ip["t_max_best_of_3_s"]
        / t_fg["t_max_best_of_3_s"],
        "t_max_undisturbed_ratio_ipopt_over_fg": (
            t_ip["t_max_undisturbed_s"] / t_fg["t_max_undisturbed_s"]
            if t_ip["t_max_undisturbed_s"] and t_fg["t_max_undisturbed_s"]
            else None
        ),
        "t_cpu_max_ratio_ipopt_over_fg": t_ip["t_cpu_max_s"] / t_fg["t_cpu_max_s"],
        "t_cpu_median_ratio_ipopt_over_fg": t_ip["t_cpu_median_s"] / t_fg["t_cpu_median_s"],
        "cost_grad_us_per_call": cg["merged"],
        "cost_grad_wall_us_per_call": cg["merged_wall"],
        "cost_grad_unmerged_us_per_call": cg["unmerged"],
        "cost_grad_mapaccum_us_per_call": cg["mapaccum"],
        "cost_grad_casadi_ad_us_per_call": cg["casadi_ad"],
        "cost_grad_separate_calls_us_per_call": cg.get("separate_calls"),
        "pg_tol": nmpc.pg_tol,
        "n_max": nmpc.N_max,
        "pg_abs": nmpc.pg_abs,
        "scaling": nmpc.scaling,
        "N": N,
        "step_s": step,
        "scenarios": sorted({d.scenario for d in data}),
        "gc_paused": True,
        "warm_up": True,
        "clock_gaps": gaps,
    }


def gaps_line(rec: dict[str, Any]) -> str:
    """The printed line of the record's ``clock_gaps``."""
    g = rec["clock_gaps"]
    if g["duration_s"] <= 0:
        return "clock-gap probe: not run (--clock-probe-s 0)"
    return (
        f"clock-gap probe (the thread spinning on the clock for {g['duration_s']:.1f} s after "
        f"the timed solves and calls): longest gap {g['max_gap_s'] * 1e3:.2f} ms; gaps over 0.5 / "
        f"1 / 2 ms: {g['n_gaps_over_0p5ms']} / {g['n_gaps_over_1ms']} / "
        f"{g['n_gaps_over_2ms']} (time the machine took from a running thread, unseen by the "
        "counters above)"
    )


def j_bar(J: np.ndarray, J_ref: np.ndarray, eps: float = 0.0) -> float | None:
    """mean_i (J^(i) + eps) / (J_ref^(i) + eps) x 100 %; eps = 0 is the paper's J_bar (None
    when a reference cost is exactly 0 and the ratio has no value)."""
    num, den = np.asarray(J, float) + eps, np.asarray(J_ref, float) + eps
    if den.size == 0 or np.any(den <= 0.0):
        return None
    return float(100.0 * np.mean(num / den))


def converged_breakdown(J: np.ndarray, J_conv: np.ndarray) -> dict[str, Any]:
    """Why the paper's J_bar against converged IPOPT is huge: the mean of J / J_conv is
    carried by the instances whose converged optimum is J ~ 0 (exact tracking reachable),
    where any truncated solver's J / J_conv is 1e3-1e9. Counts the instances with
    J_conv < ``EPS`` (``n_converged_near_zero``), the largest single ratio
    (``J_ratio_vs_converged_max_percent``) and the paper's J_bar over the others
    (``J_bar_paper_vs_converged_above_eps_percent``; None when none is left)."""
    J, J_conv = np.asarray(J, float), np.asarray(J_conv, float)
    keep = J_conv >= EPS
    ratio = J / np.where(J_conv > 0, J_conv, np.nan)
    return {
        "n_converged_near_zero": int(np.sum(~keep)),
        "J_ratio_vs_converged_max_percent": (
            float(100.0 * np.nanmax(ratio)) if np.any(np.isfinite(ratio)) else None
        ),
        "J_bar_paper_vs_converged_above_eps_percent": (
            j_bar(J[keep], J_conv[keep]) if np.any(keep) else None
        ),
    }


def cost_grad_timing(
    plant: ColdBoxPlant, nmpc: LocalNMPC, data: list[Instance], calls: int = 500
) -> dict[str, float]:
    """Median time of one compiled cost-and-gradient call [us] over ``data`` (each instance
    ``calls`` calls through the buffer at its warm start, the variants in turn), as the
    calling thread's CPU time (key) and as wall time (key + "_wall"): "merged" (common
    subexpressions merged, gradient by ``site_jacobian.site_gradient``: the cost the solvers
    use), "casadi_ad" (the same merged cost, gradient by CasADi's own reverse mode, which
    evaluates the property kernel again in the reverse sweep), "unmerged" (the graph before
    the merge, CasADi's reverse mode) and "mapaccum" (the horizon as ``Function.mapaccum``
    over one move, ``LocalProblem(horizon="mapaccum")``) and "separate_calls" (the solvers'
    gradient with a value and a Jacobian call of the kernel at each point instead of one
    combined call, ``LocalProblem.cost_grad_separate_calls``; absent for mapaccum)."""
    pb = nmpc.problem
    unmerged = compiled(ca.Function(f"{pb.cost_grad_symbolic.name()}_unmerged",
                                    [pb.z, pb.params],
                                    [pb.J_unmerged, ca.gradient(pb.J_unmerged, pb.z)]))  # fmt: skip
    acc = LocalProblem(plant, pb.name, pb.N, pb.step, pb.n_sub, horizon="mapaccum")
    bufs = {"merged": Buffered(pb.cost_grad_fn), "unmerged": Buffered(unmerged),
            "mapaccum": Buffered(acc.cost_grad_fn),
            "casadi_ad": Buffered(compiled(pb.cost_grad_casadi_ad))}  # fmt: skip
    separate = pb.cost_grad_separate_calls()
    if separate is not None:
        bufs["separate_calls"] = Buffered(separate)
    times: dict[str, list[float]] = {k: [] for k in [*bufs, *(f"{b}_wall" for b in bufs)]}
    for inst in data:
        z = np.clip(pb.to_scaled(inst.warm), 0.0, 1.0)
        p = pb.parameters(inst.data, z)
        for key, buf in bufs.items():
            buf(z, p)
            with gc_paused():
                t0, c0 = time.perf_counter(), time.thread_time()
                for _ in range(calls):
                    buf.trigger()
                times[key].append((time.thread_time() - c0) / calls)
                times[f"{key}_wall"].append((time.perf_counter() - t0) / calls)
    return {k: 1e6 * float(median(v)) for k, v in times.items()}


def markdown_table(rec: dict[str, Any]) -> str:
    """The record as a table like the paper's Table 3 (J_bar against IPOPT(5), the paper's
    definition and the eps variant beside it)."""
    s = rec["solvers"]
    pct = lambda v: "-" if v is None else f"{v:.2f} %"  # noqa: E731
    ms = lambda v: "-" if v is None else f"{v * 1e3:.2f} ms"  # noqa: E731
    rows = [
        f"Solver comparison, {rec['subsystem']}, {rec['n_data']} instances "
        f"({rec['n_converged']} with converged IPOPT), N = {rec['N']}, step {rec['step_s']:g} s",
        "",
        "| solver | code | N_max | stop | J_bar (paper) | J_bar (eps 1e-3) | t_max | t_max best "
        "of 3 | t_median | CPU t_max | CPU t_median | mean iter. | failures |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row, (label, code, nmax, stop) in LABELS.items():
        r = s[row]
        if r is None:  # no instance (converged rows with --n-converged 0)
            rows.append(
                f"| {label.format(scaling=rec['scaling'])} | {code} | not run |" + " |" * 10
            )
            continue
        stop = stop.format(pg_tol=rec["pg_tol"])
        nmax = nmax.format(n_max=rec.get("n_max", PAPER_N_MAX))
        label = label.format(scaling=rec["scaling"])
        rows.append(
            f"| {label} | {code} | {nmax} | {stop} | {pct(r['J_bar_paper_percent'])} | "
            f"{pct(r['J_bar_eps_percent'])} | {r['t_max_s'] * 1e3:.2f} ms | "
            f"{r['t_max_best_of_3_s'] * 1e3:.2f} ms | "
            f"{r['t_median_s'] * 1e3:.2f} ms | {r['t_cpu_max_s'] * 1e3:.2f} ms | "
            f"{r['t_cpu_median_s'] * 1e3:.2f} ms | {r['mean_iterations']:.1f} | {r['failures']} |"
        )
    rows += [
        "",
        f"J_bar: mean over the instances of J / J_IPOPT(5) x 100 % (converged rows: on their "
        f"{rec['n_converged']} instances); FG against converged IPOPT: "
        f"{pct(rec['J_bar_paper_vs_converged_percent'])} (paper), "
        f"{pct(rec['J_bar_vs_converged_percent'])} (eps); the paper's mean is carried by the "
        f"{rec['n_converged_near_zero']} instances where converged IPOPT reaches J < {EPS:g} "
        f"(largest single ratio {pct(rec['J_ratio_vs_converged_max_percent'])}; over the "
        f"others {pct(rec['J_bar_paper_vs_converged_above_eps_percent'])}); median J ratio "
        "FG / IPOPT(5) "
        f"{rec['J_ratio_median_percent']:.2f} %",
        f"t_max ratio IPOPT(5) / FG: {rec['t_max_ratio_ipopt_over_fg']:.2f}x (best of 3: "
        f"{rec['t_max_best_of_3_ratio_ipopt_over_fg']:.2f}x; IPOPT(5) in the "
        f"virtual machine / FG: {rec['t_max_ratio_ipopt_vm_over_fg']:.2f}x); t_median ratio "
        f"{rec['t_median_ratio_ipopt_over_fg']:.2f}x; on CPU time (the solving thread's, blind "
        f"to other jobs): t_max {rec['t_cpu_max_ratio_ipopt_over_fg']:.2f}x, t_median "
        f"{rec['t_cpu_median_ratio_ipopt_over_fg']:.2f}x",
        "t_max over the undisturbed solves (no run delay, involuntary switch, steal or "
        "interrupt tick on their CPU; `evaluation/solve_events.py`): "
        + "; ".join(
            f"{row} {ms(s[row]['t_max_undisturbed_s'])} ({s[row]['n_disturbed']} of "
            f"{s[row]['n']} disturbed, {s[row]['disturbed_t_max_top10']} of the 10 slowest)"
            for row in ("fast_gradient", "fast_gradient_truncated", "ipopt")
        )
        + f"; slowest FG solve: {s['fast_gradient']['t_max_events']}",
        gaps_line(rec),
        f"{rec['subsystem']} cost+gradient: {rec['cost_grad_us_per_call']:.1f} us per call "
        f"(compiled, CPU time; wall {rec['cost_grad_wall_us_per_call']:.1f} us; "
        f"{rec['cost_grad_casadi_ad_us_per_call']:.1f} us with CasADi's own reverse mode, "
        + (
            f"{rec['cost_grad_separate_calls_us_per_call']:.1f} us with a value and a Jacobian "
            "call of the kernel at each point, "
            if rec.get("cost_grad_separate_calls_us_per_call") is not None
            else ""
        )
        + f"{rec['cost_grad_unmerged_us_per_call']:.1f} us without the merge of "
        f"common subexpressions, {rec['cost_grad_mapaccum_us_per_call']:.1f} us with the "
        "horizon as mapaccum over one move)",
    ]
    return "\n".join(rows)
