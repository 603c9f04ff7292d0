"""A controller and a scenario in their own package, reaching ``cryo-gym`` through entry
points (see this folder's pyproject.toml and README.md)::

    pip install ./examples/cryo-gym-example-plugin
    cryo-gym leaderboard --controllers pi level-p --scenarios evening-ramp --seeds 0
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cryo_gym.controllers import Controller
from cryo_gym.scenarios import Scenario
from cryo_gym.signals import INPUTS, REFERENCE_ACTION

EVENING_RAMP = Scenario(
    "evening-ramp",
    duration=900.0,
    load=[(0.0, 407.39), (300.0, 380.0), (600.0, 350.0)],
    description="the load falls in two steps of about 30 W",
)


class LevelP(Controller):
    """The bath level by a proportional heater, every other input held at the reference
    action: a minimal output-feedback controller (it reads the observation only)."""

    name = "level-p"

    def __init__(self, period: float = 2.0, gain: float = 20.0) -> None:
        self.period, self.gain = float(period), float(gain)

    def reset(self, obs: np.ndarray, info: dict[str, Any], env: Any = None) -> None:
        self.action = np.array(info["initial_action"], dtype=float)

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        level, level_sp = float(obs[0]), float(obs[8])  # LTB131 and its set-point, %
        lo, hi = INPUTS["NCR22_a"].lo, INPUTS["NCR22_a"].hi
        self.action[1] = np.clip(self.action[1] + self.gain * 0.01 * (level - level_sp), lo, hi)
        self.action[[0, 2]] = REFERENCE_ACTION[[0, 2]]
        return self.action.astype(np.float32)
