"""Recompute the golden data of tests/test_golden.py (tests/data/golden/*.json).

    python scripts/update_golden.py            # rewrite every golden file
    python scripts/update_golden.py --check    # recompute and compare, write nothing

Golden files pin the published figures so that a regression fails a test:

- ``reference_operating_point.json``: the steady state at CV155 55 %, CV156 50 %, level held
  at 60.5 % (the flat SI record of ``cryo-gym steady-state --json``);
- ``reference_trajectory.json``: 300 s of the plant from the starting steady state of the
  env (407.39 W, heater holding 60.5 %), inputs held, under the first 300 s of the
  ``paper-pulses`` load (its -225 W pulse at 180 s), ROS2 steps of 1 s, tags every 10 s;
- ``pi_paper_pulses.json``: the PI baseline on ``paper-pulses`` (dt 2 s, seed 0): J_c_cl,
  J_s, the largest errors, and the env's starting heater power.

Re-run it after an intended model change, then update the figures in README.md and docs/
(tests/test_golden.py checks that the PI figure there matches).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from cryo_gym import jsonio

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "tests" / "data" / "golden"
TRAJECTORY_TAGS = ("LTB131", "TTb108", "TTb130", "M_out", "PTb207", "PTb218", "TTb128", "Feb150")


def reference_operating_point() -> dict[str, Any]:
    """The reference operating point as the CLI's flat SI record (floats only)."""
    from cryo_gym.plant import ColdBoxPlant
    from cryo_gym.signals import REFERENCE_CV155, REFERENCE_CV156, REFERENCE_LEVEL
    from cryo_gym.steady_state import solve_steady_state, steady_state_record

    ss = solve_steady_state(
        ColdBoxPlant(cv156_mode="direct"),
        {"CV155": REFERENCE_CV155, "CV156": REFERENCE_CV156},
        level=REFERENCE_LEVEL,
    )
    rec = steady_state_record(ss)
    return {k: v for k, v in rec.items() if isinstance(v, float) and k != "residual"}


def reference_trajectory() -> dict[str, Any]:
    """300 s of the plant with the inputs held, under the paper-pulses load."""
    from cryo_gym.disturbance import paper_pulses_load
    from cryo_gym.parameters import PlantParams
    from cryo_gym.plant import shared_plant
    from cryo_gym.simulator import PlantSimulator
    from cryo_gym.steady_state import initial_steady_state

    plant = shared_plant(PlantParams())
    x, u, _ = initial_steady_state(plant, 407.39, 60.5)
    sim = PlantSimulator(plant, 1.0)
    rows = {k: [] for k in ("t", *TRAJECTORY_TAGS)}
    for k in range(301):
        t = float(k)
        if k % 10 == 0:
            tags = sim.outputs(x, u, paper_pulses_load(t)).tags
            rows["t"].append(t)
            for name in TRAJECTORY_TAGS:
                rows[name].append(float(tags[name]))
        if k < 300:
            x = sim.step(x, u, paper_pulses_load(t))
    return {"inputs": [float(v) for v in u], "rows": rows}


def pi_paper_pulses() -> dict[str, Any]:
    """The PI baseline's scores on paper-pulses (dt 2 s, seed 0)."""
    from cryo_gym.controllers import DecentralizedPI
    from cryo_gym.evaluation import run_episode

    res = run_episode(DecentralizedPI(), "paper-pulses", dt=2.0, seed=0)
    s = res.summary()
    return {
        "J_c_cl": s["J_c_cl"],
        "J_s": s["J_s"],
        "max_abs_error": s["max_abs_error"],
        "M_out_max": s["M_out_max"],
        "terminated": s["terminated"],
        "initial_heater_W": _initial_heater(),
    }


def _initial_heater() -> float:
    """NCR22_a [W] of the env's starting steady state on paper-pulses (407.39 W)."""
    import gymnasium as gym

    import cryo_gym  # noqa: F401

    _, info = gym.make("CryoColdBox-v0", scenario="paper-pulses").reset(seed=0)
    return float(info["initial_action"][1])


COMPUTE = {
    "reference_operating_point.json": reference_operating_point,
    "reference_trajectory.json": reference_trajectory,
    "pi_paper_pulses.json": pi_paper_pulses,
}


def _max_rel_diff(a: Any, b: Any) -> float:
    if isinstance(a, dict):
        return max(_max_rel_diff(a[k], b[k]) for k in a)
    if isinstance(a, list):
        x, y = np.asarray(a, float), np.asarray(b, float)
        return float(np.max(np.abs(x - y) / np.maximum(np.abs(y), 1e-12)))
    if isinstance(a, bool) or a is None:
        return 0.0 if a == b else float("inf")
    return abs(a - b) / max(abs(b), 1e-12)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--check", action="store_true", help="compare only, write nothing")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    GOLDEN.mkdir(parents=True, exist_ok=True)
    for name, compute in COMPUTE.items():
        data = compute()
        path = GOLDEN / name
        if args.check:
            old = json.loads(path.read_text())
            print(f"{name}: largest relative change {_max_rel_diff(data, old):.3g}")
        else:
            jsonio.write(path, data, indent=1, sort_keys=True)
            print(f"wrote {path.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
