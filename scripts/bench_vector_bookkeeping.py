"""The batched env's bookkeeping alone: ``CryoColdBoxVectorEnv.step`` with its compiled
plant calls replaced by no-ops, us per batch step, for each K side by side.

    python scripts/bench_vector_bookkeeping.py [--n-envs 8,64,256] [--steps 100] [--runs 7]
        [--touch-mb 0] [--gc default|freeze|off] [--json]

After a few real steps (the buffers then hold states of the plant), every mapped and
single-plant call of the batch (``BatchPlant``: fresh, step, y, out, sat, fresh1, step1,
y1) is replaced by a function that does nothing, or reads ``--touch-mb`` MB of memory to
evict the caches as the plant calls do (about 8 MB gives the cold-cache cost that
``cryo-gym bench-env``'s split measures with the real calls). The trajectories are then
meaningless (the buffers keep their last results); what is timed is the Python/numpy
bookkeeping of each batch step, "minimal" infos, NEXT_STEP autoreset, dt 2 s, the action
that holds the starting steady state, in three situations:

- ``lockstep``: every env at one time (reset together),
- ``staggered``: every other env reset once, so the envs' times differ (every env steps),
- ``after_reset``: the step after env 0's episode ended (env 0 runs a scenario of 8 s, so
  it is reset in every fourth step and the others step; the other steps not counted).

The loop keeps each step's results until the next (as a training loop does), so the
infos' ``cost_grid`` lists live through the cyclic garbage collector's passes; ``--gc``
``freeze`` calls ``gc.freeze()`` after building the envs, ``off`` ``gc.disable()`` (this
script's own process), to show that share. Printed: medians over ``--runs`` runs of
``--steps`` batch steps, with the machine's load average before and after (other jobs on
the cores inflate the figures).
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import time
from statistics import median
from typing import Any

import numpy as np

CALLS = ("fresh", "step", "y", "out", "sat", "fresh1", "step1", "y1")


def _env(k: int, scenario: Any = "paper-pulses") -> Any:
    from cryo_gym.envs.vector import CryoColdBoxVectorEnv

    return CryoColdBoxVectorEnv(k, scenario=scenario, dt=2.0)


def _no_plant(v: Any, touch_mb: float) -> list[float]:
    """Replace the batch's compiled calls by no-ops (or reads of ``touch_mb`` MB, their
    time added up in the returned one-element list, to be left out)."""
    big = np.ones(max(1, int(touch_mb * 1e6 / 8)))
    inside = [0.0]

    def touch() -> None:
        t0 = time.perf_counter()
        big.sum()
        inside[0] += time.perf_counter() - t0

    def nothing() -> None:
        return None

    for name in CALLS:
        getattr(v.kernel.batch, name).trigger = touch if touch_mb > 0 else nothing
    return inside


def _timed(
    v: Any, actions: np.ndarray, steps: int, inside: list[float], only_after_reset: bool
) -> float:
    """us per batch step outside the replaced calls (of the steps after env 0's episode
    ended, if asked)."""
    spent, counted, ended = 0.0, 0, False
    for _ in range(steps * (4 if only_after_reset else 1)):
        before = inside[0]
        t0 = time.perf_counter()
        _o, _r, term, trunc, _i = v.step(actions)
        dt = time.perf_counter() - t0 - (inside[0] - before)
        if not only_after_reset or ended:
            spent, counted = spent + dt, counted + 1
        ended = bool(term[0] or trunc[0])
    return spent / max(counted, 1) * 1e6


def bench(k: int, steps: int, runs: int, touch_mb: float, gc_mode: str) -> dict[str, float]:
    from cryo_gym.scenarios import Scenario

    out: dict[str, float] = {}
    short = Scenario("short", duration=8.0, load=407.39)
    for case in ("lockstep", "staggered", "after_reset"):
        v = _env(
            k, [short] + ["paper-pulses"] * (k - 1) if case == "after_reset" else "paper-pulses"
        )
        _obs, info = v.reset(seed=0)
        actions = np.tile(info["initial_action"][0], (k, 1))
        for _ in range(3):
            v.step(actions)
        if case == "staggered":
            mask = np.zeros(k, dtype=bool)
            mask[::2] = True
            v.reset(options={"reset_mask": mask})
            v.step(actions)
        inside = _no_plant(v, touch_mb)
        if gc_mode == "freeze":
            gc.freeze()
        elif gc_mode == "off":
            gc.disable()
        after_reset = case == "after_reset"
        out[case] = median(_timed(v, actions, steps, inside, after_reset) for _ in range(runs))
        gc.enable()
        gc.unfreeze()
        v.close()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n-envs", default="8,64,256")
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--runs", type=int, default=7)
    ap.add_argument("--touch-mb", type=float, default=0.0)
    ap.add_argument("--gc", choices=("default", "freeze", "off"), default="default")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    np.seterr(all="ignore")  # the meaningless states of no-op'd calls may divide by zero
    sizes = [int(s) for s in args.n_envs.split(",")]
    load = [os.getloadavg()[0]]
    rec = {k: bench(k, args.steps, args.runs, args.touch_mb, args.gc) for k in sizes}
    load.append(os.getloadavg()[0])
    if args.json:
        print(json.dumps({"touch_mb": args.touch_mb, "gc": args.gc, "load": load,
                          "us_per_batch_step": rec}))  # fmt: skip
        return
    print(f"batched env bookkeeping alone (plant calls no-op'd, {args.touch_mb:g} MB touched per "
          f"call, gc {args.gc}), us per batch step, medians of {args.runs} x {args.steps} "
          f"steps; load {load[0]:.2f} -> {load[1]:.2f}")  # fmt: skip
    print("      K   lockstep  staggered  after a reset   (us per env step, lockstep)")
    for k, r in rec.items():
        print(
            f"  {k:5d}  {r['lockstep']:9.0f}  {r['staggered']:9.0f}  {r['after_reset']:13.0f}"
            f"   ({r['lockstep'] / k:.2f})"
        )


if __name__ == "__main__":
    main()
