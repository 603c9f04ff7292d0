"""us per plant call of what the batched env's array step computes at the end of a control
step and at the grid instants inside it, the full functions side by side with the reduced
ones the array step ("minimal" infos) calls:

- ``outputs``: ``ColdBoxPlant.output_function`` (tags, y, v, xdot, margins, coupling
  residual, energy) against ``step_output_function(STEP_TAGS)`` (the tags the step reads,
  y, xdot, margins);
- ``fresh``/``step``: the ROS2 steps (fresh W^-1, kept W^-1) against the same steps that
  also give y at their start state and LTB131 at their end state
  (``symbolic_batch_steps``), with ``y`` (the cost-grid call they replace) and ``sat``
  (the bath's saturation lookup for LTB131 after each sub-step, ``BatchPlant.sat``, the
  other call they replace) beside them.

    python scripts/bench_step_outputs.py [--n 64] [--runs 9] [--map simd|serial]

Maps over n plants at the starting steady state of CryoColdBox-v0, the states perturbed by
1e-3 relative; every pair timed alternately (medians of ``--runs`` runs of 20 calls), the
outputs the reduced function shares with the full one compared bitwise. Prints the machine's
load average before and after (other jobs on the cores inflate the figures).
"""

from __future__ import annotations

import argparse
import os
import time
from statistics import median
from typing import Any

import casadi as ca
import numpy as np

from cryo_gym.envs.batch_plant import STEP_TAGS
from cryo_gym.evaluation.bench.simd import bench_inputs
from cryo_gym.numerics.buffers import Buffered
from cryo_gym.numerics.simd_map import simd_map
from cryo_gym.properties.helium import saturation_function


def _timer(g: ca.Function, args: list[np.ndarray]) -> tuple[Any, list[np.ndarray]]:
    """A function timing 20 calls of ``g`` on preallocated buffers (us per plant call)."""
    buffered = Buffered(g)
    buffered(*[np.asarray(a, dtype=float).ravel(order="F") for a in args])
    n = g.size2_in(0)

    def run() -> float:
        trigger = buffered.trigger  # the closure keeps the buffers alive
        t0 = time.perf_counter()
        for _ in range(20):
            trigger()
        return (time.perf_counter() - t0) / 20 / n * 1e6

    return run, buffered.res


def _bits(a: np.ndarray) -> np.ndarray:
    return np.asarray(a, dtype=float).view(np.int64)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=64, help="plants per mapped call [1, 100000]")
    ap.add_argument("--runs", type=int, default=9, help="timed runs [1, 1000]")
    ap.add_argument("--map", choices=("simd", "serial"), default="simd")
    a = ap.parse_args()
    if not 1 <= a.n <= 100_000 or not 1 <= a.runs <= 1000:
        raise SystemExit("--n must be in [1, 100000] and --runs in [1, 1000]")
    load0 = os.getloadavg()
    n = a.n
    env, inputs = bench_inputs(n, 400.0)
    plant = env.plant
    X, U, D, H, P, W = (inputs[k] for k in ("X", "U", "D", "H", "P", "W"))

    def mapped(sx: ca.Function, fast: ca.Function) -> ca.Function:
        return simd_map(sx, n, fallback=fast) if a.map == "simd" else fast.map(n, "serial")

    (fresh_sx, step_sx), (fresh_y_sx, step_y_sx) = (
        plant.symbolic_steps(),
        plant.symbolic_batch_steps(),
    )
    fresh_y_fast, step_y_fast = plant.fast_batch_steps()
    sat = saturation_function()
    cases = {
        "outputs": (plant.output_function, plant.fast_outputs, [X, U, D]),
        "step_outputs": (
            plant.step_output_function(STEP_TAGS),
            plant.fast_step_outputs(STEP_TAGS),
            [X, U, D],
        ),
        "fresh": (fresh_sx, plant.ros2_fresh(), [X, P, H]),
        "fresh_batch": (fresh_y_sx, fresh_y_fast, [X, P, H]),
        "step": (step_sx, plant.ros2_step_w(), [X, P, W, H]),
        "step_batch": (step_y_sx, step_y_fast, [X, P, W, H]),
        "y": (plant.y_function, plant.fast_y, [X, U, D]),
        "sat": (sat, sat, [X[[env.sim._i_P], :]]),
    }
    timers, outs = {}, {}
    for name, (sx, fast, args) in cases.items():
        timers[name], outs[name] = _timer(mapped(sx, fast), args)
    times: dict[str, list[float]] = {k: [] for k in cases}
    for _ in range(a.runs):
        for k, run in timers.items():
            times[k].append(run())
    rows = [plant.tag_names.index(k) for k in STEP_TAGS]
    full, red = outs["outputs"], outs["step_outputs"]
    nt = len(plant.tag_names)
    same_out = np.array_equal(
        _bits(red[0]).reshape(n, -1), _bits(full[0]).reshape(n, nt)[:, rows]
    ) and all(np.array_equal(_bits(red[i]), _bits(full[j])) for i, j in ((1, 1), (2, 3), (3, 4)))
    y = outs["y"][0]
    sim = env.sim
    levels = [  # the simulator's own level lookup at each end state
        np.array([sim.level(c) for c in np.asarray(outs[k][i]).reshape(n, -1)])
        for k, i in (("fresh", 1), ("step", 0))
    ]
    same_steps = all(
        np.array_equal(_bits(a_), _bits(b_))
        for a_, b_ in (
            (outs["fresh_batch"][0], outs["fresh"][0]),
            (outs["fresh_batch"][1], outs["fresh"][1]),
            (outs["fresh_batch"][2], y),
            (outs["step_batch"][0], outs["step"][0]),
            (outs["step_batch"][1], y),
            (outs["fresh_batch"][3], levels[0]),
            (outs["step_batch"][2], levels[1]),
        )
    )
    med = {k: median(v) for k, v in times.items()}
    print(f"us per plant call, {a.map} map over n = {n} plants (medians of {a.runs} runs)")
    print(f"  outputs (full)          {med['outputs']:7.2f}")
    print(f"  step_outputs            {med['step_outputs']:7.2f}   bitwise {same_out}")
    print(f"  fresh                   {med['fresh']:7.2f}")
    print(f"  fresh + y0, LTB131_f    {med['fresh_batch']:7.2f}   bitwise {same_steps}")
    print(f"  step (kept W^-1)        {med['step']:7.2f}")
    print(f"  step + y0, LTB131_f     {med['step_batch']:7.2f}")
    print(f"  y                       {med['y']:7.2f}")
    print(f"  sat                     {med['sat']:7.2f}")
    load1 = os.getloadavg()
    print(f"  load average before {load0[0]:.2f}, after {load1[0]:.2f}")


if __name__ == "__main__":
    main()
