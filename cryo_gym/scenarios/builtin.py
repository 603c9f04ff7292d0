"""Built-in scenarios.

- ``nominal``: constant 407.39 W for 1500 s.
- ``paper-pulses``: the reference profile of plant-model.md section 6 (407.39 W baseline,
  -225 W over [180, 540) and [840, 1020) s, -50 W over [1200, 1380) s), 1500 s.
- ``load-step-up`` / ``load-step-down``: 407.39 W, then +/- 100 W from t = 120 s, 900 s.
- ``prbs``: the paper's data-generation recipe: PRBS of the load in [300, 420] W and of the
  set-points LTB131 in [55, 66] %, TTb108 in [5.0, 5.6] K and TTb130 in [9.5, 10.8] K, each
  level held 60-300 s (load) or 300-900 s (set-points), 3600 s; drawn from the episode seed.
- ``setpoint-programme``: a constant 380 W (below the capacity, the heater holds the
  surplus) and an operator's programme moving the level and the JT-inlet set-points in
  turn every 8 minutes: LTB131 60.5 -> 66 % at 300 s, 57 % at 1260 s, 62 % at 2220 s;
  TTb108 5.2 -> 5.5 K at 780 s, 4.95 K at 1740 s, 5.2 K at 2640 s; 3000 s.
- ``capacity-ramp``: 380 W for 300 s, a slow ramp of 0.1 W/s (1 W every 10 s) through the
  plant's capacity (about 420-430 W) up to 450 W, held 300 s, the same ramp back down to
  380 W, held to the end; 2400 s.
- ``capacity-pulses``: load pulses that reach the capacity: a PRBS of the load between
  350 W and 425 W, each level held 120-360 s, 1800 s; drawn from the episode seed.
"""

from __future__ import annotations

from cryo_gym.disturbance import BASELINE_LOAD, PAPER_PULSES
from cryo_gym.scenarios.base import PRBS, Scenario
from cryo_gym.scenarios.registry import mark_builtin, register_scenario


def _ramp(t0: float, w0: float, t1: float, w1: float, every: float = 10.0) -> list:
    """Breakpoints of a ramp from w0 at t0 to w1 at t1 [s, W], one step every ``every`` s."""
    n = int(round((t1 - t0) / every))
    return [(t0 + k * every, w0 + (w1 - w0) * k / n) for k in range(n + 1)]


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
    Scenario(
        "setpoint-programme",
        3000.0,
        380.0,
        setpoints={
            "LTB131": [(0.0, 60.5), (300.0, 66.0), (1260.0, 57.0), (2220.0, 62.0)],
            "TTb108": [(0.0, 5.2), (780.0, 5.5), (1740.0, 4.95), (2640.0, 5.2)],
        },
        description="constant 380 W; level and JT-inlet set-points moved in turn every 8 min",
    ),
    Scenario(
        "capacity-ramp",
        2400.0,
        [(0.0, 380.0), *_ramp(300.0, 380.0, 1000.0, 450.0)[1:],
         *_ramp(1300.0, 450.0, 2000.0, 380.0)[1:]],
        description="0.1 W/s ramp 380 -> 450 W through the capacity edge, held, and back",
    ),
    Scenario(
        "capacity-pulses",
        1800.0,
        380.0,
        prbs=(PRBS("load", 350.0, 425.0, 120.0, 360.0),),
        description="PRBS load pulses 350-425 W reaching the capacity, held 120-360 s",
    ),
]  # fmt: skip

for _s in BUILTIN:
    register_scenario(_s.name, _s, overwrite=True)
mark_builtin()
