"""Built-in scenarios.

- ``nominal``: constant 407.39 W for 1500 s.
- ``paper-pulses``: the reference profile of plant-model.md section 6 (407.39 W baseline,
  -225 W over [180, 540) and [840, 1020) s, -50 W over [1200, 1380) s), 1500 s.
- ``load-step-up`` / ``load-step-down``: 407.39 W, then +/- 100 W from t = 120 s, 900 s.
- ``prbs``: the paper's data-generation recipe: PRBS of the load in [300, 420] W and of the
  set-points LTB131 in [55, 66] %, TTb108 in [5.0, 5.6] K and TTb130 in [9.5, 10.8] K, each
  level held 60-300 s (load) or 300-900 s (set-points), 3600 s; drawn from the episode seed.
"""

from __future__ import annotations

from cryo_gym.disturbance import BASELINE_LOAD, PAPER_PULSES
from cryo_gym.scenarios.base import PRBS, Scenario
from cryo_gym.scenarios.registry import mark_builtin, register_scenario

BUILTIN = [
    Scenario("nominal", 1500.0, BASELINE_LOAD, description="constant 407.39 W"),
    Scenario(
        "paper-pulses",
        1500.0,
        [(t, BASELINE_LOAD + y) for t, y in PAPER_PULSES],
        description="reference load profile of the 400 W cold-end model",
    ),
    Scenario(
        "load-step-up", 900.0, [(0.0, BASELINE_LOAD), (120.0, BASELINE_LOAD + 100.0)],
        description="+100 W load step at 120 s",
    ),
    Scenario(
        "load-step-down", 900.0, [(0.0, BASELINE_LOAD), (120.0, BASELINE_LOAD - 100.0)],
        description="-100 W load step at 120 s",
    ),
    Scenario(
        "prbs",
        3600.0,
        BASELINE_LOAD,
        prbs=(
            PRBS("load", 300.0, 420.0, 60.0, 300.0),
            PRBS("LTB131", 55.0, 66.0, 300.0, 900.0),
            PRBS("TTb108", 5.0, 5.6, 300.0, 900.0),
            PRBS("TTb130", 9.5, 10.8, 300.0, 900.0),
        ),
        description="PRBS of load and set-points (the paper's data-generation recipe)",
    ),
]  # fmt: skip

for _s in BUILTIN:
    register_scenario(_s.name, _s, overwrite=True)
mark_builtin()
