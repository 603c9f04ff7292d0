"""us per plant call of the env's plant functions mapped over n plants: CasADi's serial
map of the compiled function against ``numerics.simd_map``'s lane-parallel C, side by side
and checked bitwise (``python -m cryo_gym.evaluation.bench.simd [--n 64] [--runs 7]``)."""

from __future__ import annotations

import time
from statistics import median
from typing import Any

import numpy as np

from cryo_gym.envs.cold_box import CryoColdBoxEnv
from cryo_gym.numerics.buffers import Buffered
from cryo_gym.numerics.simd_map import simd_map


def bench_inputs(n: int, load: float) -> tuple[Any, dict[str, np.ndarray]]:
    """(env, inputs) for timing the plant functions over n plants: a reset CryoColdBox-v0
    (seed 0) and its starting steady state with the states perturbed by 1e-3 relative
    (seed 0), NCR22_w = ``load`` [W] and sub-steps of 1 s, as column-major (size, n)
    arrays "X", "U", "D", "H", "P" ([U; D]) and "W" (the fresh ROS2 step's W at them)."""
    env = CryoColdBoxEnv()
    env.reset(seed=0)
    snap = env.snapshot()
    plant, x0, u0 = env.plant, snap.x, snap.u
    rng = np.random.default_rng(0)
    X = x0[:, None] * (1.0 + 1e-3 * rng.standard_normal((x0.size, n)))
    U, D, H = np.tile(u0[:, None], (1, n)), np.full((1, n), float(load)), np.ones((1, n))
    P = np.vstack([U, D])
    W = np.asarray(plant.ros2_fresh().map(n, "serial")(X, P, H)[0])
    return env, {"X": X, "U": U, "D": D, "H": H, "P": P, "W": W}


def bench_functions(n: int = 64, runs: int = 7, calls: int = 20) -> dict[str, dict[str, float]]:
    """us per plant call of the env's four plant functions (ROS2 step with a fresh W,
    with a kept W, y, end-of-step outputs) mapped over n plants: the serial map of the
    compiled function against ``simd_map``, timed alternately (medians of ``runs`` runs
    of ``calls`` calls each), at the starting steady state of CryoColdBox-v0 with the
    states perturbed by 1e-3 relative. Also checks that the outputs are bitwise equal
    (``bitwise``)."""
    env, a = bench_inputs(n, 1.0)
    plant = env.plant
    X, U, D, H, P, W = (a[k] for k in ("X", "U", "D", "H", "P", "W"))
    fresh_sx, step_sx = plant.symbolic_steps()
    cases = {
        "fresh": (fresh_sx, plant.ros2_fresh(), [X, P, H]),
        "step_w": (step_sx, plant.ros2_step_w(), [X, P, W, H]),
        "y": (plant.y_function, plant.fast_y, [X, U, D]),
        "outputs": (plant.output_function, plant.fast_outputs, [X, U, D]),
    }
    result: dict[str, dict[str, float]] = {}
    for name, (sx, fast, args) in cases.items():
        maps = {"serial": fast.map(n, "serial"), "simd": simd_map(sx, n, fallback=fast)}
        flat = [np.asarray(a, dtype=float).ravel(order="F") for a in args]
        bufs = {kind: Buffered(g) for kind, g in maps.items()}
        for b in bufs.values():
            b(*flat)
        outs = {kind: b.res for kind, b in bufs.items()}
        times: dict[str, list[float]] = {"serial": [], "simd": []}
        for _ in range(runs):
            for kind in ("serial", "simd"):
                trigger = bufs[kind].trigger
                t0 = time.perf_counter()
                for _ in range(calls):
                    trigger()
                times[kind].append((time.perf_counter() - t0) / calls / n * 1e6)
        same = all(
            np.array_equal(a.view(np.int64), b.view(np.int64))
            for a, b in zip(outs["serial"], outs["simd"], strict=True)
        )
        s, v = median(times["serial"]), median(times["simd"])
        result[name] = {"serial_us": s, "simd_us": v, "speedup": s / v, "bitwise": same}
    return result


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description="us per plant call: serial map vs simd_map")
    ap.add_argument("--n", type=int, default=64, help="plants per mapped call [1, 100000]")
    ap.add_argument("--runs", type=int, default=7, help="timed runs per map [1, 1000]")
    a = ap.parse_args()
    if not 1 <= a.n <= 100_000 or not 1 <= a.runs <= 1000:
        raise SystemExit("--n must be in [1, 100000] and --runs in [1, 1000]")
    print(f"us per plant call, maps over n = {a.n} plants (medians of {a.runs} runs)")
    print(f"  {'function':9s} {'serial':>8s} {'simd':>8s} {'ratio':>6s}  bitwise")
    for fname, r in bench_functions(a.n, a.runs).items():
        print(f"  {fname:9s} {r['serial_us']:8.2f} {r['simd_us']:8.2f} "
              f"{r['speedup']:5.2f}x  {r['bitwise']}")  # fmt: skip
