"""Accuracy of the plant's fixed-step ROS2 against CVODES, by W^-1 reuse (docs/plant.md).

600 s of random input steps every 20 s (CV155 35-75 %, heater NCR22_a 0-55 W, DeltaP156
0.2-4 bar; numpy seed 0) under the reference load profile, from the reference steady
state; ROS2 with 1 s steps through ``PlantSimulator`` (W^-1 every 1, 2, 5, 10 steps)
against CVODES (tolerance 1e-9) over the same 1 s intervals. Prints the largest error of
LTB131 [%], TTb108, TTb130, TTb106 [K] and PTb207 [bar] over the run, and the excursion of
each tag.

Usage::

    python scripts/plant_accuracy.py [--every 1,2,5,10] [--seconds 600]
"""

from __future__ import annotations

import argparse

import numpy as np

from cryo_gym.disturbance import paper_pulses_load
from cryo_gym.parameters import BAR
from cryo_gym.plant import ColdBoxPlant
from cryo_gym.signals import HEATER_RANGE, NOMINAL_INPUTS, REFERENCE_LEVEL
from cryo_gym.simulator import PlantSimulator
from cryo_gym.steady_state import solve_steady_state

TAGS = ("LTB131", "TTb108", "TTb130", "TTb106", "PTb207")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--every", default="1,2,5,10", help="W^-1 reuse counts, comma separated")
    ap.add_argument("--seconds", type=int, default=600, help="simulated s")
    args = ap.parse_args()
    every = [int(v) for v in args.every.split(",")]

    plant = ColdBoxPlant(cv156_mode="pi")
    ss = solve_steady_state(plant, NOMINAL_INPUTS, level=REFERENCE_LEVEL)
    rng = np.random.default_rng(0)
    n = args.seconds
    blocks = int(np.ceil(n / 20))
    u_blocks = np.column_stack(
        [rng.uniform(35.0, 75.0, blocks), rng.uniform(*HEATER_RANGE, blocks),
         rng.uniform(0.2, 4.0, blocks) * BAR]
    )  # fmt: skip
    u_steps = np.repeat(u_blocks, 20, axis=0)[:n]
    loads = paper_pulses_load(np.arange(n, dtype=float))

    ref = plant.step_function(1.0, method="cvodes")
    x = ss.x.copy()
    ref_tags = []
    for u, load in zip(u_steps, loads, strict=True):
        x = ref(x, np.concatenate([u, [load]])).full().ravel()
        t = plant.outputs(x, u, [load]).tags
        ref_tags.append([t[k] for k in TAGS])
    ref_tags = np.array(ref_tags)
    ref_tags[:, 4] /= BAR

    print(f"ROS2 (1 s) against CVODES (1e-9), {n} s, max error over the run")
    print("  W^-1 every  " + "  ".join(f"{k:>8s}" for k in TAGS))
    for k in every:
        sim = PlantSimulator(plant, 1.0, jacobian_every=k)
        x = ss.x.copy()
        tags = []
        for u, load in zip(u_steps, loads, strict=True):
            x = sim.step(x, u, [load])
            t = sim.outputs(x, u, [load]).tags
            tags.append([t[k2] for k2 in TAGS])
        tags = np.array(tags)
        tags[:, 4] /= BAR
        err = np.max(np.abs(tags - ref_tags), axis=0)
        print(f"  {k:10d}  " + "  ".join(f"{e:8.3g}" for e in err))
    span = ref_tags.max(axis=0) - ref_tags.min(axis=0)
    print("  excursion   " + "  ".join(f"{e:8.3g}" for e in span))


if __name__ == "__main__":
    main()
