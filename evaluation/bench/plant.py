"""``cryo-gym bench-plant``: how fast the coupled plant runs, and where the time goes.

The plant (CV156 through its PI loop) starts at the reference steady state and follows the
reference load profile with constant inputs, in steps of dt simulated seconds, on one core,
through ``PlantSimulator`` (compiled ROS2, zero-copy calls). Reported: the real-time factor
(simulated s per wall s, median over runs) with W^-1 re-evaluated every step (the default)
and, side by side, every ``reuse`` steps, with the previous build (``derivatives="ad"``,
W^-1 and the step in two calls) and with the previous exchanger cell law
(``PREVIOUS_CELL_LAW``, from its own reference steady state); the cost of one step; the
step with a fresh W^-1 (one compiled call: Jacobian, W^-1 and both stages) and, measured
alone, the compiled ODE right-hand side and the W^-1 evaluation (Jacobian and inversion),
and the Python call overhead of a plain CasADi call that the buffers avoid. Also: the cost
of one helium property call (HP props, compiled) with each table kernel side by side, alone
and with its 6x2 Jacobian, and how many property calls one right-hand side and one Jacobian
make.
"""

from __future__ import annotations

import re
import time
from collections import Counter
from statistics import median
from typing import Any

import casadi as ca
import numpy as np

from cryo_gym.disturbance import paper_pulses_load
from cryo_gym.numerics.codegen import compiled, jit_enabled


def _per_call(f: Any, n: int, repeats: int = 5) -> float:
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            f()
        out.append((time.perf_counter() - t0) / n)
    return median(out)


def _timed_run(sim: Any, ss: Any, loads: np.ndarray, dt: float) -> tuple[float, np.ndarray]:
    """Step ``sim`` from the steady state ``ss`` through ``loads`` (one per step of ``dt``
    s); returns (simulated s per wall s, final state)."""
    sim.reset_jacobian()
    x = ss.x.copy()
    t0 = time.perf_counter()
    for load in loads:
        x = sim.step(x, ss.u, load)
    return len(loads) * dt / (time.perf_counter() - t0), x


def bench_cells(
    cells: list[int], seconds: float = 600.0, runs: int = 5, dt: float = 1.0
) -> list[dict[str, Any]]:
    """Cost of each exchanger cell count (every exchanger with N cells), side by side: the
    build and compile/load time, the compiled step (W^-1 every step, median real-time
    factor over ``runs`` runs of ``seconds`` simulated s of the reference load profile), and
    the reference point's Q_bath [W], TTb108 and TTb130 [K] at that count."""
    from dataclasses import replace

    from cryo_gym.parameters import PlantParams
    from cryo_gym.plant import ColdBoxPlant
    from cryo_gym.signals import NOMINAL_INPUTS, REFERENCE_LEVEL
    from cryo_gym.simulator import PlantSimulator
    from cryo_gym.steady_state import solve_steady_state

    base = PlantParams()
    n = max(1, int(round(seconds / dt)))
    loads = paper_pulses_load(np.arange(n) * dt)
    setups = []
    for N in cells:
        if not 1 <= int(N) <= 40:
            raise ValueError(f"cell counts must be in [1, 40], got {N}")
        params = base.with_(**{k: replace(getattr(base, k), N=int(N)) for k in EXCHANGERS})
        t0 = time.perf_counter()
        plant = ColdBoxPlant(params, cv156_mode="pi")
        t_build = time.perf_counter() - t0
        ss = solve_steady_state(plant, NOMINAL_INPUTS, level=REFERENCE_LEVEL)
        t0 = time.perf_counter()
        sim = PlantSimulator(plant, dt)
        sim.step(ss.x, ss.u, ss.d)
        setups.append((int(N), plant, ss, sim, t_build, time.perf_counter() - t0))
    # runs interleaved over the cell counts, so that a busy machine slows all alike
    rtf: list[list[float]] = [[] for _ in setups]
    finals: list[Any] = [None] * len(setups)
    for _ in range(runs):
        for k, (_N, _plant, ss, sim, _tb, _tc) in enumerate(setups):
            factor, finals[k] = _timed_run(sim, ss, loads, dt)
            rtf[k].append(factor)
    out = []
    for k, (N, plant, ss, _sim, t_build, t_compile) in enumerate(setups):
        tags = ss.outputs.tags
        out.append(
            {
                "cells": N,
                "n_states": len(plant.state_names),
                "real_time_factor": median(rtf[k]),
                "step_ms": dt / median(rtf[k]) * 1e3,
                "build_s": t_build,
                "compile_s": t_compile,
                "Q_bath": tags["Q_bath"],
                "TTb108": tags["TTb108"],
                "TTb130": tags["TTb130"],
                "finite": bool(np.all(np.isfinite(finals[k]))),
            }
        )
    return out


EXCHANGERS = ("NEF1", "NEF2", "NEF34")
PREVIOUS_CELL_LAW = "eps_ntu"  # timed beside the default cell law (docs/plant.md)


def kernel_cost(points: int = 1000, runs: int = 7) -> dict[str, dict[str, float]]:
    """Cost [ns] of one HP props call ``hp().props(P, h)`` in generated C, per table kernel
    ("c", "cell", "bspline"; see ``cryo_gym.properties.helium.kernel``): the six values
    alone (``value_ns``) and with their 6x2 Jacobian in (P, h) (``jacobian_ns``, CasADi's
    SX Jacobian). For "c" also the Jacobian as the NMPC's gradient evaluates it: a value
    and a Jacobian call of the kernel at each point (``jacobian_sites_ns``,
    ``site_jacobian.forward_calls_to_jacobians``) and one combined call there
    (``jacobian_combined_ns``, ``merge_value_jacobian_calls``). Medians over ``runs``
    interleaved runs of a compiled map over ``points`` random states at 14.5-16 bar and
    4.5-25 K (the HP stream's cold end in the plant)."""
    from cryo_gym.numerics.buffers import Buffered
    from cryo_gym.numerics.site_jacobian import (
        forward_calls_to_jacobians,
        merge_value_jacobian_calls,
    )
    from cryo_gym.properties import helium, kernel_c

    rng = np.random.default_rng(0)
    P = np.exp(rng.uniform(np.log(14.5e5), np.log(16e5), points))
    hows = [h for h in helium.KERNELS if h != "c" or helium._c_library() is not None]
    h = np.asarray(helium.hp("bspline").h_PT(P, rng.uniform(4.5, 25.0, points)))
    Ps, hs = ca.SX.sym("P"), ca.SX.sym("h")
    fns = {}
    for how in hows:
        y = helium.hp(how).functions["props"](Ps, hs)
        J = ca.jacobian(y, ca.vertcat(Ps, hs))
        fns[(how, "value_ns")] = ca.Function(f"bench_kernel_{how}_val", [Ps, hs], [y])
        fns[(how, "jacobian_ns")] = ca.Function(f"bench_kernel_{how}_jac", [Ps, hs], [J])
        if how == "c":
            g = forward_calls_to_jacobians(ca.Function("bench_kernel_c_sit", [Ps, hs], [y, J]))
            g = ca.Function(g.name(), g.sx_in(), ca.cse(g.call(g.sx_in())))
            fns[(how, "jacobian_sites_ns")] = g
            fns[(how, "jacobian_combined_ns")] = ca.Function(
                "bench_kernel_c_com", g.sx_in(),
                merge_value_jacobian_calls(g, kernel_c.value_and_jacobian).call(g.sx_in()),
            )  # fmt: skip
    bufs = {}
    for k, f in fns.items():
        b = Buffered(compiled(f.map(points)))
        b(P, h)
        bufs[k] = b
    times: dict[tuple[str, str], list[float]] = {k: [] for k in bufs}
    for _ in range(runs):
        for k, b in bufs.items():
            times[k].append(_per_call(b.trigger, 10, repeats=1) / points * 1e9)
    out: dict[str, dict[str, float]] = {how: {} for how in hows}
    for (how, what), t in times.items():
        out[how][what] = median(t)
    return out


def property_calls(f: ca.Function) -> dict[str, int]:
    """Helium property calls (CasADi call nodes of he_* Functions and their derivatives)
    that one evaluation of the SX Function ``f`` makes, by called Function."""
    names = re.findall(r"= (\w+)\(", f.str(True))
    return dict(Counter(n for n in names if "he_" in n))


def bench_plant(
    seconds: float = 600.0,
    runs: int = 5,
    dt: float = 1.0,
    reuse: int = 5,
    cells: list[int] | None = None,
) -> dict[str, Any]:
    """Benchmark record; keys documented in docs/plant.md. ``cells``: also measure these
    exchanger cell counts side by side (key ``cells``, see ``bench_cells``)."""
    from cryo_gym.numerics.buffers import Buffered
    from cryo_gym.parameters import PlantParams
    from cryo_gym.plant import ColdBoxPlant
    from cryo_gym.properties.helium import kernel
    from cryo_gym.signals import NOMINAL_INPUTS, REFERENCE_LEVEL
    from cryo_gym.simulator import JACOBIAN_EVERY, PlantSimulator
    from cryo_gym.steady_state import solve_steady_state

    t0 = time.perf_counter()
    plant = ColdBoxPlant(cv156_mode="pi")
    t_build = time.perf_counter() - t0
    ss = solve_steady_state(plant, NOMINAL_INPUTS, level=REFERENCE_LEVEL)
    t0 = time.perf_counter()
    sims: dict[Any, Any] = {
        1: PlantSimulator(plant, dt),
        reuse: PlantSimulator(plant, dt, jacobian_every=reuse),
    }
    t_compile = time.perf_counter() - t0
    # the previous build side by side: CasADi AD of every property call, W^-1 and the
    # step in two calls
    previous = ColdBoxPlant(cv156_mode="pi", derivatives="ad")
    sims["previous"] = PlantSimulator(previous, dt, fused=False)
    # the previous exchanger cell law side by side, from its own reference steady state
    starts = dict.fromkeys(sims, ss)
    previous_law = ColdBoxPlant(PlantParams(cell_law=PREVIOUS_CELL_LAW), cv156_mode="pi")
    sims["previous_law"] = PlantSimulator(previous_law, dt)
    starts["previous_law"] = solve_steady_state(previous_law, NOMINAL_INPUTS, level=REFERENCE_LEVEL)
    if kernel() != "bspline":  # the same plant on CasADi's B-splines, side by side
        import os

        from cryo_gym.properties.helium import KERNEL_ENV

        before = os.environ.get(KERNEL_ENV)
        os.environ[KERNEL_ENV] = "bspline"
        try:
            sims["bspline"] = PlantSimulator(ColdBoxPlant(cv156_mode="pi"), dt)
            starts["bspline"] = ss
        finally:
            if before is None:
                del os.environ[KERNEL_ENV]
            else:
                os.environ[KERNEL_ENV] = before
    n = max(1, int(round(seconds / dt)))
    loads = paper_pulses_load(np.arange(n) * dt)
    rtf: dict[Any, list[float]] = {k: [] for k in sims}
    final: dict[Any, np.ndarray] = {}
    for _ in range(runs):
        for k, sim in sims.items():
            factor, final[k] = _timed_run(sim, starts[k], loads, dt)
            rtf[k].append(factor)
    level = {k: sims[1].outputs(final[k], ss.u, loads[-1]).tags["LTB131"] for k in sims}
    level["previous_law"] = (
        sims["previous_law"].outputs(final["previous_law"], ss.u, loads[-1]).tags["LTB131"]
    )

    # where the time goes: each compiled part alone, through its buffer
    p = np.concatenate([ss.u, ss.d])
    winv, _ = plant.ros2_functions()
    fresh = Buffered(plant.ros2_fresh())
    fresh(ss.x, p, dt)
    xs, ps = ca.SX.sym("x", len(plant.state_names)), ca.SX.sym("p", p.size)
    nu = len(plant.input_names)
    rhs = Buffered(compiled(ca.Function("bench_rhs", [xs, ps], [plant.ode(xs, ps[:nu], ps[nu:])])))
    rhs(ss.x, p)
    bw = Buffered(winv)
    bw(ss.x, p, dt)
    plain = compiled(ca.Function("bench_nop", [xs, ps], [xs]))
    t_rhs = _per_call(rhs.trigger, 300)
    t_winv = _per_call(bw.trigger, 100)
    t_fresh = _per_call(fresh.trigger, 100)
    t_plain = _per_call(lambda: plain(ss.x, p), 300)
    t_step = dt / median(rtf[1])
    calls_rhs, calls_jac = property_calls(plant.ode), property_calls(plant.ode_jacobian)
    calls_prev = (property_calls(previous.ode), property_calls(previous.ode_jacobian))
    old = "bspline" in sims
    return {
        "real_time_factor": median(rtf[1]),
        "real_time_factor_runs": rtf[1],
        f"real_time_factor_jacobian_every_{reuse}": median(rtf[reuse]),
        "jacobian_reuse_level_difference": abs(level[1] - level[reuse]),
        "step_ms": t_step * 1e3,
        "dt_s": dt,
        "simulated_s_per_run": n * dt,
        "runs": runs,
        "rhs_us": t_rhs * 1e6,
        "rhs_evaluations_per_step": 2,
        "jacobian_and_inverse_us": t_winv * 1e6,
        "fresh_step_us": t_fresh * 1e6,
        "other_us": max(t_step - t_fresh, 0.0) * 1e6,
        "plain_python_call_us": t_plain * 1e6,
        "build_s": t_build,
        "compile_s": t_compile,
        "compiled": jit_enabled(),
        "finite": bool(np.all(np.isfinite(final[1]))),
        "n_states": len(plant.state_names),
        "reuse": reuse,
        "cells": bench_cells(cells, seconds, runs, dt) if cells else [],
        "property_kernel": kernel(),
        "kernel_cost": kernel_cost(),
        "property_calls_per_rhs": sum(calls_rhs.values()),
        "property_calls_per_jacobian": sum(calls_jac.values()),
        "property_calls_per_rhs_by_function": calls_rhs,
        "jacobian_every_default": JACOBIAN_EVERY,
        "real_time_factor_bspline": median(rtf["bspline"]) if old else None,
        "bspline_level_difference": abs(level["bspline"] - level[1]) if old else None,
        "real_time_factor_previous": median(rtf["previous"]),
        "previous_level_difference": abs(level["previous"] - level[1]),
        "property_calls_per_rhs_previous": sum(calls_prev[0].values()),
        "property_calls_per_jacobian_previous": sum(calls_prev[1].values()),
        "previous_cell_law": PREVIOUS_CELL_LAW,
        "real_time_factor_previous_cell_law": median(rtf["previous_law"]),
        "previous_cell_law_level_difference": abs(level["previous_law"] - level[1]),
    }


def print_bench(rec: dict[str, Any]) -> None:
    """Readable report of a bench record."""
    r = rec["reuse"]
    print(
        f"coupled plant, dt = {rec['dt_s']:g} s, {rec['runs']} runs of "
        f"{rec['simulated_s_per_run']:g} simulated s, one core (medians)"
    )
    print(f"  real-time factor, W^-1 every step      {rec['real_time_factor']:10.0f} x")
    print(
        f"  real-time factor, W^-1 every {r} steps   "
        f"{rec[f'real_time_factor_jacobian_every_{r}']:10.0f} x"
        f"  (level differs by {rec['jacobian_reuse_level_difference']:.2e} % at the end)"
    )
    if rec.get("real_time_factor_previous"):
        print(
            f"  same, previous build (AD per direction) {rec['real_time_factor_previous']:9.0f} x"
            f"  (level differs by {rec['previous_level_difference']:.1e} % at the end)"
        )
    if rec.get("real_time_factor_previous_cell_law"):
        law, rtf_law = rec["previous_cell_law"], rec["real_time_factor_previous_cell_law"]
        print(
            f"  same, previous cell law ({law}){rtf_law:{23 - len(law)}.0f} x"
            f"  (default law {rec['real_time_factor'] / rtf_law:.2f}x its speed; level "
            f"differs by {rec['previous_cell_law_level_difference']:.2f} % at the end)"
        )
    if rec.get("real_time_factor_bspline"):
        print(
            f"  same, on the old B-spline kernel       {rec['real_time_factor_bspline']:10.0f} x"
            f"  (level differs by {rec['bspline_level_difference']:.1e} % at the end)"
        )
    print(f"  one step                               {rec['step_ms']:10.3f} ms")
    print("  where the time goes in one step (W^-1 every step: one compiled call):")
    print(f"    the step with a fresh W^-1       {rec['fresh_step_us']:8.1f} us")
    print(f"    the rest (Python)                {rec['other_us']:8.1f} us")
    print("  its parts alone, for comparison:")
    print(f"    ODE right-hand side              {rec['rhs_us']:8.1f} us")
    print(f"    Jacobian + W^-1                  {rec['jacobian_and_inverse_us']:8.1f} us")
    print(
        f"  (a plain CasADi call from Python costs {rec['plain_python_call_us']:.0f} us; "
        "the simulator's buffers avoid it)"
    )
    print(
        f"  build {rec['build_s']:.1f} s, compile/load {rec['compile_s']:.1f} s, "
        f"compiled: {rec['compiled']}"
    )
    if rec.get("kernel_cost"):
        kc = rec["kernel_cost"]
        print(f"  helium property kernel in use: {rec['property_kernel']}")
        print("  one HP props call (6 values), generated C, ns:   value   with 6x2 Jacobian")
        old = kc.get("bspline")
        for how, c in kc.items():
            ratio = (
                f"   ({old['value_ns'] / c['value_ns']:.1f}x / "
                f"{old['jacobian_ns'] / c['jacobian_ns']:.1f}x faster than bspline)"
                if old and how != "bspline"
                else ""
            )
            print(f"    {how:8s} {c['value_ns']:34.0f} {c['jacobian_ns']:10.0f}{ratio}")
        c = kc.get("c", {})
        if "jacobian_combined_ns" in c:
            print(
                f"    c, value and Jacobian as the NMPC's gradient calls them: two calls per "
                f"point {c['jacobian_sites_ns']:.0f}, one combined call "
                f"{c['jacobian_combined_ns']:.0f}"
            )
        print(
            f"  property calls: {rec['property_calls_per_rhs']} per right-hand side, "
            f"{rec['property_calls_per_jacobian']} per Jacobian (previous build: "
            f"{rec.get('property_calls_per_rhs_previous')}, "
            f"{rec.get('property_calls_per_jacobian_previous')})"
        )
    if rec.get("cells"):
        print("  cost per exchanger cell count (every exchanger N cells; reference point):")
        print("    N  states  real-time  step ms  build s  compile s  Q_bath W  TTb108 K  TTb130 K")
        for c in rec["cells"]:
            print(
                f"  {c['cells']:3d}  {c['n_states']:6d}  {c['real_time_factor']:8.0f}x"
                f"  {c['step_ms']:7.3f}  {c['build_s']:7.1f}  {c['compile_s']:9.1f}"
                f"  {c['Q_bath']:8.2f}  {c['TTb108']:8.4f}  {c['TTb130']:8.4f}"
            )


def bench_env(
    steps: int = 300,
    runs: int = 5,
    n_envs: int | list[int] | None = None,
    dt: float = 2.0,
    sync_envs: int = 4,
    parallel: str = "simd",
    jacobian_across_steps: int | None = None,
) -> dict[str, Any]:
    """Env steps per second, medians of ``runs`` runs interleaved (so that a busy machine
    slows all alike): the single env, ``gymnasium.make_vec`` sync with ``sync_envs`` envs
    and, for each K in ``n_envs``, the native batched env (``vectorization_mode=
    "vector_entry_point"``, ``parallel`` "serial", "thread" or "simd"), each run at least
    ``steps`` env steps.

    The action is the one that holds the starting steady state (the cost of the plant, not
    of a controller, is measured); episodes that end are reset (the batched env by its own
    autoreset, inside the timing). ``jacobian_across_steps`` k: the batched envs with that
    opt-in (W^-1 every k sub-steps across control steps; not the single env's trajectory).
    Each batched run is followed by a run with the batched
    env's compiled calls timed (``batched_time_split``): the medians of the us per env
    step in the plant's compiled calls and in the rest (the bookkeeping), and the calls per
    batch step.
    """
    import gymnasium as gym

    import cryo_gym  # noqa: F401

    if n_envs is None:
        n_envs = []
    elif isinstance(n_envs, int):
        n_envs = [n_envs]
    env = gym.make("CryoColdBox-v0", scenario="paper-pulses", dt=dt)
    _obs, info = env.reset(seed=0)
    a = info["initial_action"]
    venv = gym.make_vec(
        "CryoColdBox-v0", num_envs=sync_envs, vectorization_mode="sync",
        scenario="paper-pulses", dt=dt,
    )  # fmt: skip
    venv.reset(seed=0)
    opt_in = {}
    if jacobian_across_steps is not None:
        opt_in = {"jacobian_across_steps": True, "jacobian_every": jacobian_across_steps}
    batched = {
        K: gym.make_vec(
            "CryoColdBox-v0", num_envs=K, vectorization_mode="vector_entry_point",
            scenario="paper-pulses", dt=dt, parallel=parallel, **opt_in,
        )
        for K in n_envs
    }  # fmt: skip
    for benv in batched.values():
        benv.reset(seed=0)

    def run_single() -> float:
        env.reset(seed=0)
        t0 = time.perf_counter()
        for _ in range(steps):
            _o, _r, term, trunc, _i = env.step(a)
            if term or trunc:
                env.reset(seed=0)
        return steps / (time.perf_counter() - t0)

    def run_vector(v: Any, k: int, batch_steps: int) -> float:
        v.reset(seed=0)
        actions = np.tile(a, (k, 1))
        t0 = time.perf_counter()
        for _ in range(batch_steps):
            v.step(actions)
        return batch_steps * k / (time.perf_counter() - t0)

    single: list[float] = []
    vec: list[float] = []
    bat: dict[int, list[float]] = {K: [] for K in batched}
    splits: dict[int, list[dict[str, Any]]] = {K: [] for K in batched}
    for _ in range(runs):
        single.append(run_single())
        vec.append(run_vector(venv, sync_envs, max(1, steps // sync_envs)))
        for K, benv in batched.items():
            bat[K].append(run_vector(benv, K, max(2, -(-steps // K))))
            splits[K].append(batched_time_split(benv, K, max(2, -(-steps // K)), a))
    split = {
        K: {
            "plant_us_per_env_step": median(r["plant_us_per_env_step"] for r in rs),
            "bookkeeping_us_per_env_step": median(r["bookkeeping_us_per_env_step"] for r in rs),
            "plant_calls_per_batch_step": rs[-1]["plant_calls_per_batch_step"],
        }
        for K, rs in splits.items()
    }
    env.close()
    venv.close()
    for benv in batched.values():
        benv.close()
    sps = median(single)
    return {
        "steps_per_s": sps,
        "vector_steps_per_s": median(vec),
        "real_time_factor": sps * dt,
        "n_envs": sync_envs,
        "dt": dt,
        "steps": steps,
        "runs": runs,
        "steps_per_s_runs": single,
        "parallel": parallel,
        "jacobian_across_steps": jacobian_across_steps,
        "batched": [
            {
                "n_envs": K,
                "env_steps_per_s": median(bat[K]),
                "env_steps_per_s_per_env": median(bat[K]) / K,
                "speedup_over_single": median(bat[K]) / sps,
                "env_steps_per_s_runs": bat[K],
                **split[K],
            }
            for K in batched
        ],
    }


def batched_time_split(v: Any, k: int, batch_steps: int, a: np.ndarray) -> dict[str, Any]:
    """A run of the batched env with its compiled calls (the mapped and single-plant
    ROS2 steps with a fresh W^-1 ("fresh") and with a kept one ("step"), y, outputs and
    saturation properties) timed: us per env step in them ("plant") and in everything
    else ("bookkeeping"), and the calls per batch step."""
    spent = [0.0]
    calls: Counter = Counter()
    names = ("fresh", "step", "y", "out", "fresh1", "step1", "y1", "sat")
    buffers = v.unwrapped.kernel.calls()  # the batch's, and the bath-limit bisection's

    def timed(name: str, trigger: Any) -> Any:
        def run() -> None:
            t0 = time.perf_counter()
            trigger()
            spent[0] += time.perf_counter() - t0
            calls[name] += 1

        return run

    originals = [buf.trigger for _, buf in buffers]
    for (n, buf), trigger in zip(buffers, originals):
        buf.trigger = timed(n, trigger)
    try:
        v.reset(seed=0)
        spent[0] = 0.0
        calls.clear()
        actions = np.tile(a, (k, 1))
        t0 = time.perf_counter()
        for _ in range(batch_steps):
            v.step(actions)
        total = time.perf_counter() - t0
    finally:
        for (_, buf), trigger in zip(buffers, originals):
            buf.trigger = trigger
    per = 1e6 / (batch_steps * k)
    return {
        "plant_us_per_env_step": spent[0] * per,
        "bookkeeping_us_per_env_step": (total - spent[0]) * per,
        "plant_calls_per_batch_step": {n: calls[n] / batch_steps for n in names if calls[n]},
    }


def print_bench_env(rec: dict[str, Any]) -> None:
    """Readable report of a bench-env record."""
    print(f"CryoColdBox-v0, dt = {rec['dt']:g} s, {rec['runs']} runs of {rec['steps']} steps "
          "(medians, one process)")  # fmt: skip
    print(f"  single env        {rec['steps_per_s']:10.0f} steps/s")
    print(f"  make_vec sync x{rec['n_envs']:<2d} {rec['vector_steps_per_s']:10.0f} env steps/s")
    print(f"  real-time factor  {rec['real_time_factor']:10.0f} x")
    if rec.get("batched"):
        opt = rec.get("jacobian_across_steps")
        opt_text = f", opt-in W^-1 every {opt} sub-steps across steps" if opt else ""
        print(f"  native batched env (vector_entry_point, {rec['parallel']} map{opt_text}):")
        print("        K   env steps/s summed   per env   x single   us/env step: plant  rest")
        for b in rec["batched"]:
            print(
                f"    {b['n_envs']:5d}   {b['env_steps_per_s']:18.0f}   "
                f"{b['env_steps_per_s_per_env']:7.0f}   {b['speedup_over_single']:8.2f}   "
                f"{b['plant_us_per_env_step']:17.1f}  {b['bookkeeping_us_per_env_step']:4.1f}"
            )
        calls = rec["batched"][-1]["plant_calls_per_batch_step"]
        print("    compiled calls per batch step (largest K): "
              + ", ".join(f"{n} {c:g}" for n, c in calls.items()))  # fmt: skip
