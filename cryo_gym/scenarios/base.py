"""What a scenario is: a heat-load profile NCR22_w(t), set-point profiles and a duration.

A ``Scenario`` is a declarative definition; ``Scenario.instantiate(rng)`` draws its random
parts (if any) with a seeded ``numpy.random.Generator`` and returns a ``ScenarioInstance``
with concrete, piecewise-constant profiles. Profiles are lists of (t_start [s], value)
breakpoints, held until the next breakpoint.

Units: load in W (the absolute NCR22_w, not an offset), LTB131 in %, TTb108 and TTb130 in K,
times in s from the start of the episode. A set-point given as the string "reference" is
the value at the reference operating point (CV155 55 %, CV156 50 %, level held at 60.5 %) of
the env's own plant (its ``params``), computed once per parameter set.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cache
from typing import Any

import numpy as np

from cryo_gym.disturbance import lookup, profile_arrays
from cryo_gym.fileio import quote, quote_names
from cryo_gym.parameters import PlantParams
from cryo_gym.signals import (
    LOAD_RANGE,
    REFERENCE_CV155,
    REFERENCE_CV156,
    REFERENCE_LEVEL,
    SETPOINT_NAMES,
    SETPOINT_RANGES,
    SETPOINT_UNITS,
    unit_word,
)
from cryo_gym.validation import is_real

# message units of the set-points ("percent" for %: see cryo_gym.signals.unit_word)
_UNIT_WORDS = {k: unit_word(u) for k, u in SETPOINT_UNITS.items()}
DEFAULT_LTB131 = REFERENCE_LEVEL  # %, the paper's usual set-point
MIN_HOLD = 1.0  # s, shortest PRBS hold: the 1 s cost grid (costs.COST_GRID_DT)
MAX_BREAKPOINTS = 100_000  # cap on duration / min_hold of a PRBS
PRBS_FIELDS = ("signal", "low", "high", "min_hold", "max_hold")


class ScenarioError(ValueError):
    """An invalid scenario definition (the message says which field and why)."""


@cache
def reference_setpoints(params: PlantParams | None = None) -> dict[str, float]:
    """TTb108 and TTb130 [K] at the reference operating point (CV155 55 %, CV156 50 %, level
    held at 60.5 %) of the plant with ``params`` (default parameters if None), and LTB131
    60.5 %. Cached per parameter set."""
    from cryo_gym.plant import ColdBoxPlant
    from cryo_gym.steady_state import solve_steady_state

    plant = ColdBoxPlant(params or PlantParams(), cv156_mode="direct")
    inputs = {"CV155": REFERENCE_CV155, "CV156": REFERENCE_CV156}
    ss = solve_steady_state(plant, inputs, level=DEFAULT_LTB131)
    t = ss.outputs.tags
    return {"LTB131": DEFAULT_LTB131, "TTb108": t["TTb108"], "TTb130": t["TTb130"]}


Profile = list[tuple[float, float]]


def _check_profile(
    name: str, profile: Any, lo: float, hi: float, duration: float, unit: str
) -> Profile:
    if is_real(profile):
        profile = [(0.0, profile)]
    if isinstance(profile, str) or not isinstance(profile, Sequence) or not profile:
        raise ScenarioError(
            f"{name}: expected a number in [{lo:g}, {hi:g}] {unit} or a list of "
            f"[t_start s, value] pairs, got {quote(profile)}"
        )
    out: Profile = []
    for i, item in enumerate(profile):
        if isinstance(item, str) or not isinstance(item, Sequence) or len(item) != 2:
            raise ScenarioError(f"{name}[{i}]: expected [t_start s, value], got {quote(item)}")
        t, v = item
        if not all(is_real(a) and math.isfinite(a) for a in (t, v)):
            raise ScenarioError(
                f"{name}[{i}]: t_start and value must be finite real numbers, got {quote(item)}"
            )
        t, v = float(t), float(v)
        if out and t <= out[-1][0]:
            raise ScenarioError(f"{name}[{i}]: t_start must increase ({t:g} after {out[-1][0]:g})")
        if not lo <= v <= hi:
            raise ScenarioError(f"{name}[{i}]: value {v:g} outside [{lo:g}, {hi:g}] {unit}")
        if not 0.0 <= t < duration:
            raise ScenarioError(f"{name}[{i}]: t_start {t:g} outside [0, duration={duration:g}) s")
        out.append((t, v))
    if out[0][0] != 0.0:
        raise ScenarioError(f"{name}: the first breakpoint must be at t = 0")
    return out


def check_setpoint(name: str, value: Any, duration: float) -> Profile | str:
    """One set-point definition checked against SETPOINT_RANGES: "reference", a number or a
    profile. Used by scenario definitions and by the env's ``setpoints`` overrides."""
    if name not in SETPOINT_NAMES:
        raise ScenarioError(f"setpoints: unknown name {quote(name)}; use {SETPOINT_NAMES}")
    if isinstance(value, str):
        if value == "reference":
            return "reference"
        raise ScenarioError(
            f"setpoints.{name}: expected 'reference', a number in "
            f"[{SETPOINT_RANGES[name][0]:g}, {SETPOINT_RANGES[name][1]:g}] "
            f"{_UNIT_WORDS[name]} or a list of [t_start s, value] pairs, got {quote(value)}"
        )
    return _check_profile(
        f"setpoints.{name}", value, *SETPOINT_RANGES[name], duration, _UNIT_WORDS[name]
    )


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


def _check_prbs(i: int, p: Any, duration: float) -> PRBS:
    """A PRBS entry (a PRBS or a mapping of its fields) checked against the episode."""
    where = f"prbs[{i}]"
    form = "{signal: load|LTB131|TTb108|TTb130, low, high, min_hold s, max_hold s}"
    if isinstance(p, PRBS):
        p = {f: getattr(p, f) for f in PRBS_FIELDS}
    if not isinstance(p, Mapping):
        raise ScenarioError(f"{where}: expected a mapping {form}, got {quote(p)}")
    unknown = set(p) - set(PRBS_FIELDS)
    missing = {"signal", "low", "high"} - set(p)
    if unknown or missing:
        what = f"unknown fields {quote_names(unknown)}" if unknown else f"missing {sorted(missing)}"
        raise ScenarioError(f"{where}: {what}; expected {form}")
    sig = p["signal"]
    if sig not in ("load", *SETPOINT_NAMES):
        raise ScenarioError(
            f"{where}.signal: {quote(sig)} is not load or a set-point {SETPOINT_NAMES}"
        )
    vals = {"min_hold": 60.0, "max_hold": 300.0, **{k: v for k, v in p.items() if k != "signal"}}
    for k, v in vals.items():
        if not (is_real(v) and math.isfinite(v)):
            raise ScenarioError(f"{where}.{k}: expected a finite real number, got {quote(v)}")
    lo, hi = LOAD_RANGE if sig == "load" else SETPOINT_RANGES[sig]
    unit = "W" if sig == "load" else _UNIT_WORDS[sig]
    if not lo <= vals["low"] < vals["high"] <= hi:
        raise ScenarioError(
            f"{where}: need {lo:g} <= low < high <= {hi:g} {unit}, "
            f"got low {vals['low']:g}, high {vals['high']:g}"
        )
    hold_lo = max(MIN_HOLD, duration / MAX_BREAKPOINTS)
    if not hold_lo <= vals["min_hold"] <= vals["max_hold"]:
        raise ScenarioError(
            f"{where}: need {hold_lo:g} <= min_hold <= max_hold s (at least the 1 s cost grid, "
            f"and at most {MAX_BREAKPOINTS} holds over duration {duration:g} s), got "
            f"min_hold {vals['min_hold']:g}, max_hold {vals['max_hold']:g}"
        )
    return PRBS(sig, *(float(vals[k]) for k in PRBS_FIELDS[1:]))


@dataclass
class ScenarioInstance:
    """Concrete profiles of one episode (no randomness left)."""

    name: str
    duration: float
    load: Profile
    setpoints: dict[str, Profile]

    def __post_init__(self) -> None:
        self._load = profile_arrays(self.load)
        self._sp = {k: profile_arrays(p) for k, p in self.setpoints.items()}

    def load_at(self, t: float) -> float:
        """NCR22_w [W] at time t [s]."""
        return lookup(*self._load, t)

    def setpoint_at(self, t: float) -> dict[str, float]:
        """Desired set-points {LTB131 %, TTb108 K, TTb130 K} at time t [s]."""
        return {k: lookup(*a, t) for k, a in self._sp.items()}


@dataclass
class Scenario:
    """A scenario definition.

    name: registry id; duration [s] in (0, 1e6]; load: NCR22_w profile [W] (number or
    [[t, W], ...]); setpoints: per name in SETPOINT_NAMES a profile, or "reference" (default
    for TTb108 and TTb130; LTB131 defaults to 60.5 %); prbs: PRBS definitions (PRBS or
    mappings of its fields) drawn at each reset (their ``signal`` is "load" or a set-point
    name, replacing that profile); description: text. Every field is checked here, so a bad
    definition raises ScenarioError before any episode runs.
    """

    name: str
    duration: float
    load: Any = 407.39
    setpoints: Mapping[str, Any] = field(default_factory=dict)
    prbs: Sequence[Any] = ()
    description: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ScenarioError(f"name: a non-empty string is required, got {quote(self.name)}")
        if not (is_real(self.duration) and 0 < self.duration <= 1e6):
            raise ScenarioError(
                f"duration: must be a number in (0, 1e6] s, got {quote(self.duration)}"
            )
        self.duration = float(self.duration)
        self.load = _check_profile("load", self.load, *LOAD_RANGE, self.duration, "W")
        if not isinstance(self.setpoints, Mapping):
            raise ScenarioError(f"setpoints: expected a mapping, got {quote(self.setpoints)}")
        unknown = set(self.setpoints) - set(SETPOINT_NAMES)
        if unknown:
            raise ScenarioError(
                f"setpoints: unknown names {quote_names(unknown)}; use {SETPOINT_NAMES}"
            )
        self.setpoints = {
            k: check_setpoint(
                k, self.setpoints.get(k, DEFAULT_LTB131 if k == "LTB131" else "reference"),
                self.duration,
            )
            for k in SETPOINT_NAMES
        }  # fmt: skip
        if isinstance(self.prbs, (str, Mapping)) or not isinstance(self.prbs, Sequence):
            raise ScenarioError(f"prbs: expected a list of PRBS entries, got {quote(self.prbs)}")
        self.prbs = tuple(_check_prbs(i, p, self.duration) for i, p in enumerate(self.prbs))
        if not isinstance(self.description, str):
            raise ScenarioError(f"description: expected a string, got {quote(self.description)}")

    @property
    def random(self) -> bool:
        """Whether instances differ from seed to seed."""
        return bool(self.prbs)

    def with_setpoints(self, overrides: Mapping[str, Any]) -> Scenario:
        """A copy with the set-points in ``overrides`` replaced (each checked like a
        definition's: "reference", a number or a profile); a PRBS of an overridden
        set-point is dropped."""
        if not isinstance(overrides, Mapping):
            raise ScenarioError(f"setpoints: expected a mapping, got {quote(overrides)}")
        if not overrides:
            return self
        return Scenario(
            name=self.name, duration=self.duration, load=self.load,
            setpoints={**self.setpoints, **overrides},
            prbs=tuple(p for p in self.prbs if p.signal not in overrides),
            description=self.description,
        )  # fmt: skip

    def instantiate(
        self, rng: np.random.Generator | None = None, params: PlantParams | None = None
    ) -> ScenarioInstance:
        """Draw the random parts with ``rng`` (required if the scenario is random);
        "reference" set-points are those of the plant with ``params`` (default if None)."""
        if self.random and rng is None:
            raise ValueError(f"scenario {quote(self.name)} is random: pass a seeded generator")
        setpoints: dict[str, Profile] = {}
        for k, v in self.setpoints.items():
            if v == "reference":
                setpoints[k] = [(0.0, reference_setpoints(params)[k])]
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
