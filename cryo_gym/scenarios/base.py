"""What a scenario is: a heat-load profile NCR22_w(t), set-point profiles and a duration.

A ``Scenario`` is a declarative definition; ``Scenario.instantiate(rng)`` draws its random
parts (if any) with a seeded ``numpy.random.Generator`` and returns a ``ScenarioInstance``
with concrete, piecewise-constant profiles. Profiles are lists of (t_start [s], value)
breakpoints, held until the next breakpoint.

Units: load in W (the absolute NCR22_w, not an offset), LTB131 in %, TTb108 and TTb130 in K,
times in s from the start of the episode. A set-point given as the string "reference" is
the value at the model's reference operating point (CV155 55 %, CV156 50 %, level held at
60.5 %), computed once per process.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cache
from typing import Any

import numpy as np

SETPOINT_NAMES = ("LTB131", "TTb108", "TTb130")
# Operating ranges used to validate definitions (and the PRBS recipe below).
SETPOINT_RANGES = {"LTB131": (5.0, 95.0), "TTb108": (4.4, 8.0), "TTb130": (6.0, 14.0)}
LOAD_RANGE = (0.0, 800.0)  # W
DEFAULT_LTB131 = 60.5  # %, the paper's usual set-point


class ScenarioError(ValueError):
    """An invalid scenario definition (the message says which field and why)."""


@cache
def reference_setpoints() -> dict[str, float]:
    """TTb108 and TTb130 [K] at the model's reference operating point, and LTB131 60.5 %."""
    from cryo_gym.plant import ColdBoxPlant
    from cryo_gym.steady_state import solve_steady_state

    ss = solve_steady_state(
        ColdBoxPlant(cv156_mode="direct"), {"CV155": 55.0, "CV156": 50.0}, level=DEFAULT_LTB131
    )
    t = ss.outputs.tags
    return {"LTB131": DEFAULT_LTB131, "TTb108": t["TTb108"], "TTb130": t["TTb130"]}


Profile = list[tuple[float, float]]


def _check_profile(name: str, profile: Any, lo: float, hi: float, duration: float) -> Profile:
    if isinstance(profile, (int, float)):
        profile = [(0.0, float(profile))]
    if not isinstance(profile, Sequence) or not profile:
        raise ScenarioError(f"{name}: expected a number or a list of [t_start, value] pairs")
    out: Profile = []
    for i, item in enumerate(profile):
        if not isinstance(item, Sequence) or len(item) != 2:
            raise ScenarioError(f"{name}[{i}]: expected [t_start, value], got {item!r}")
        t, v = item
        if not all(isinstance(a, (int, float)) and math.isfinite(a) for a in (t, v)):
            raise ScenarioError(f"{name}[{i}]: t_start and value must be finite numbers")
        if out and t <= out[-1][0]:
            raise ScenarioError(f"{name}[{i}]: t_start must increase ({t} after {out[-1][0]})")
        if not lo <= v <= hi:
            raise ScenarioError(f"{name}[{i}]: value {v} outside [{lo}, {hi}]")
        if not 0.0 <= t < duration:
            raise ScenarioError(f"{name}[{i}]: t_start {t} outside [0, duration={duration})")
        out.append((float(t), float(v)))
    if out[0][0] != 0.0:
        raise ScenarioError(f"{name}: the first breakpoint must be at t = 0")
    return out


@dataclass(frozen=True)
class PRBS:
    """Pseudo-random binary sequence of one signal (the paper's data-generation recipe):
    the signal switches between ``low`` and ``high`` and holds each level for a random time
    drawn uniformly in [min_hold, max_hold] s."""

    signal: str
    low: float
    high: float
    min_hold: float = 60.0
    max_hold: float = 300.0

    def draw(self, rng: np.random.Generator, duration: float) -> Profile:
        t, level = 0.0, bool(rng.integers(2))
        out: Profile = []
        while t < duration:
            out.append((t, self.high if level else self.low))
            t += float(rng.uniform(self.min_hold, self.max_hold))
            level = not level
        return out


@dataclass
class ScenarioInstance:
    """Concrete profiles of one episode (no randomness left)."""

    name: str
    duration: float
    load: Profile
    setpoints: dict[str, Profile]

    def load_at(self, t: float) -> float:
        """NCR22_w [W] at time t [s]."""
        return _at(self.load, t)

    def setpoint_at(self, t: float) -> dict[str, float]:
        """Desired set-points {LTB131 %, TTb108 K, TTb130 K} at time t [s]."""
        return {k: _at(p, t) for k, p in self.setpoints.items()}


def _at(profile: Profile, t: float) -> float:
    value = profile[0][1]
    for t0, v in profile:
        if t0 > t:
            break
        value = v
    return value


@dataclass
class Scenario:
    """A scenario definition.

    name: registry id; duration [s] > 0; load: NCR22_w profile [W] (number or [[t, W], ...]);
    setpoints: per name in SETPOINT_NAMES a profile, or "reference" (default for TTb108 and
    TTb130; LTB131 defaults to 60.5 %); prbs: PRBS definitions drawn at each reset (their
    ``signal`` is "load" or a set-point name, replacing that profile); description: text.
    """

    name: str
    duration: float
    load: Any = 407.39
    setpoints: Mapping[str, Any] = field(default_factory=dict)
    prbs: Sequence[PRBS] = ()
    description: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ScenarioError("name: a non-empty string is required")
        if not isinstance(self.duration, (int, float)) or not 0 < self.duration <= 1e6:
            raise ScenarioError(f"duration: must be in (0, 1e6] s, got {self.duration!r}")
        self.duration = float(self.duration)
        self.load = _check_profile("load", self.load, *LOAD_RANGE, self.duration)
        unknown = set(self.setpoints) - set(SETPOINT_NAMES)
        if unknown:
            raise ScenarioError(f"setpoints: unknown names {sorted(unknown)}; use {SETPOINT_NAMES}")
        checked: dict[str, Any] = {}
        for k in SETPOINT_NAMES:
            v = self.setpoints.get(k, DEFAULT_LTB131 if k == "LTB131" else "reference")
            checked[k] = (
                "reference" if v == "reference"
                else _check_profile(f"setpoints.{k}", v, *SETPOINT_RANGES[k], self.duration)
            )  # fmt: skip
        self.setpoints = checked
        prbs = []
        for i, p in enumerate(self.prbs):
            p = PRBS(**p) if isinstance(p, Mapping) else p
            if p.signal not in ("load", *SETPOINT_NAMES):
                raise ScenarioError(f"prbs[{i}].signal: {p.signal!r} is not load or a set-point")
            lo, hi = LOAD_RANGE if p.signal == "load" else SETPOINT_RANGES[p.signal]
            if not lo <= p.low < p.high <= hi:
                raise ScenarioError(f"prbs[{i}]: need {lo} <= low < high <= {hi}")
            if not 0 < p.min_hold <= p.max_hold:
                raise ScenarioError(f"prbs[{i}]: need 0 < min_hold <= max_hold")
            prbs.append(p)
        self.prbs = tuple(prbs)

    @property
    def random(self) -> bool:
        """Whether instances differ from seed to seed."""
        return bool(self.prbs)

    def instantiate(self, rng: np.random.Generator | None = None) -> ScenarioInstance:
        """Draw the random parts with ``rng`` (required if the scenario is random)."""
        if self.random and rng is None:
            raise ValueError(f"scenario {self.name!r} is random: pass a seeded generator")
        ref = None
        setpoints: dict[str, Profile] = {}
        for k, v in self.setpoints.items():
            if v == "reference":
                ref = ref or reference_setpoints()
                setpoints[k] = [(0.0, ref[k])]
            else:
                setpoints[k] = list(v)
        load = list(self.load)
        for p in self.prbs:
            drawn = p.draw(rng, self.duration)
            if p.signal == "load":
                load = drawn
            else:
                setpoints[p.signal] = drawn
        return ScenarioInstance(self.name, self.duration, load, setpoints)
