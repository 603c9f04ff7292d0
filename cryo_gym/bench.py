"""``cryo-gym bench-plant``: how fast the coupled plant runs, and where the time goes.

The plant (CV156 through its PI loop) starts at the reference steady state and follows the
reference load profile with constant inputs, in steps of dt simulated seconds, on one core.
Reported: the real-time factor (simulated s per wall s, median over runs) and the median
cost of one step split into the compiled ODE right-hand side, its Jacobian and the Python
call overhead.
"""

from __future__ import annotations

import os
import time
from statistics import median
from typing import Any

import casadi as ca
import numpy as np

from cryo_gym.codegen import compiled, jit_enabled
from cryo_gym.disturbance import paper_pulses_load


def _time_calls(f: ca.Function, args: list[Any], n: int) -> float:
    t0 = time.perf_counter()
    for _ in range(n):
        f(*args)
    return (time.perf_counter() - t0) / n


def bench_plant(seconds: float = 600.0, runs: int = 5, dt: float = 1.0) -> dict[str, Any]:
    """Benchmark record (JSON keys documented in docs/plant.md)."""
    from cryo_gym.plant import ColdBoxPlant
    from cryo_gym.steady_state import solve_steady_state

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    t0 = time.perf_counter()
    plant = ColdBoxPlant(cv156_mode="pi")
    t_build = time.perf_counter() - t0
    ss = solve_steady_state(plant, {"CV155": 55.0, "DeltaP156": 0.72e5}, level=60.5)
    t0 = time.perf_counter()
    step = plant.step_function(dt)
    t_compile = time.perf_counter() - t0
    n = max(1, int(round(seconds / dt)))
    loads = paper_pulses_load(np.arange(n) * dt)
    rtf = []
    finite = True
    for _ in range(runs):
        x = ss.x.copy()
        p = np.concatenate([ss.u, [0.0]])
        t0 = time.perf_counter()
        for k in range(n):
            p[-1] = loads[k]
            x = step(x, p).full().ravel()
        rtf.append(n * dt / (time.perf_counter() - t0))
        finite &= bool(np.all(np.isfinite(x)))
    # where the time goes
    xs, us, ds = ca.SX.sym("x", len(plant.state_names)), ca.SX.sym("u", 3), ca.SX.sym("d")
    rhs = compiled(ca.Function("bench_rhs", [xs, us, ds], [plant.ode(xs, us, ds)]))
    jac = compiled(ca.Function("bench_jac", [xs, us, ds], [plant.ode_jacobian(xs, us, ds)]))
    nop = compiled(ca.Function("bench_nop", [xs, us, ds], [xs]))
    args = [ss.x, ss.u, ss.d]
    reps = 300
    t_rhs = median(_time_calls(rhs, args, reps) for _ in range(3))
    t_jac = median(_time_calls(jac, args, reps) for _ in range(3))
    t_nop = median(_time_calls(nop, args, reps) for _ in range(3))
    t_step = dt / median(rtf)
    return {
        "real_time_factor": median(rtf),
        "real_time_factor_runs": rtf,
        "step_ms": t_step * 1e3,
        "dt_s": dt,
        "simulated_s_per_run": n * dt,
        "runs": runs,
        "rhs_us": (t_rhs - t_nop) * 1e6,
        "jacobian_us": (t_jac - t_nop) * 1e6,
        "python_call_overhead_us": t_nop * 1e6,
        "rhs_evaluations_per_step": 2,
        "jacobian_evaluations_per_step": 1,
        "build_s": t_build,
        "compile_s": t_compile,
        "compiled": jit_enabled(),
        "finite": finite,
        "n_states": len(plant.state_names),
    }


def print_bench(rec: dict[str, Any]) -> None:
    """Readable report of a bench record."""
    print(
        f"coupled plant, dt = {rec['dt_s']:g} s, {rec['runs']} runs of "
        f"{rec['simulated_s_per_run']:g} simulated s, one core"
    )
    print(f"  real-time factor (median)   {rec['real_time_factor']:10.0f} x")
    print(f"  one step                    {rec['step_ms']:10.3f} ms")
    print("  where the time goes (per call):")
    print(f"    ODE right-hand side x2    {rec['rhs_us']:10.1f} us")
    print(f"    ODE Jacobian x1           {rec['jacobian_us']:10.1f} us")
    print(f"    Python call overhead      {rec['python_call_overhead_us']:10.1f} us")
    print(
        f"  build {rec['build_s']:.1f} s, compile/load step {rec['compile_s']:.1f} s, "
        f"compiled: {rec['compiled']}"
    )
