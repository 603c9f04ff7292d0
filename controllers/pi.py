"""DecentralizedPI: the baseline that hierarchical NMPC is compared with.

Three discrete PI loops in velocity form, which makes anti-windup inherent: the output is
clipped to its range and the next increment starts from the clipped value, so nothing
winds up while an actuator is saturated.

Pairing (``pairing="mid-range"``, the default), and why:
- NCR22_a (heater) on LTB131: the fastest, most direct level actuator;
- DeltaP156 mid-ranges the heater: a slow loop moves DeltaP156 so that the heater returns to
  the middle of its range. The heater alone has 55 W of authority against the 225 W load
  pulses; a larger DeltaP156 lowers the turbine flow and with it the refrigeration (about
  -30 W of held load per bar near the reference point), which is what absorbs large load
  changes;
- CV155 on TTb108: the JT inlet temperature answers CV155 within seconds (+0.12 K per %).
TTb130 is not paired: near the reference point DeltaP156 moves it little and with sign
changes (its steady gain is ~0.1 K/bar), so a TTb130 loop on DeltaP156 lets the level go.

``pairing="classic"`` (``pi-classic``) is the textbook alternative (heater on LTB131,
CV155 on TTb108, DeltaP156 on TTb130); the robustness suite scores both on every built-in
scenario (README, "How the hierarchy scores").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from cryo_gym.controllers.base import Controller
from cryo_gym.fileio import quote
from cryo_gym.signals import HEATER_RANGE, MEASURED_TAGS, REFERENCE_ACTION, SETPOINT_ORDER

# Observation indices by name, from the env's documented observation order.
OBS = {n: i for i, n in enumerate([*MEASURED_TAGS, *(f"{k}_sp" for k in SETPOINT_ORDER)])}


@dataclass
class PILoop:
    """u_k = clip(u_{k-1} + sign (Kp (e_k - e_{k-1}) + Kp dt / Ti e_k), lo, hi), e = y - r.

    sign = +1: the input rises when the measurement is above its target.
    """

    Kp: float
    Ti: float
    lo: float
    hi: float
    sign: float = 1.0
    u: float = 0.0
    e_prev: float | None = None

    def reset(self, u0: float) -> None:
        self.u, self.e_prev = float(np.clip(u0, self.lo, self.hi)), None

    def law(self, u: Any, e: Any, de: Any, dt: float) -> Any:
        """The step of the class docstring on floats or arrays: the new u from the last u,
        the error e and its increment de."""
        return np.clip(u + self.sign * self.Kp * (de + dt / self.Ti * e), self.lo, self.hi)

    def update(self, e: float, dt: float) -> float:
        de = 0.0 if self.e_prev is None else e - self.e_prev
        self.e_prev = e
        self.u = float(self.law(self.u, e, de, dt))
        return self.u


class DecentralizedPI(Controller):
    """Three PI loops (see the module docstring); ``period`` [s] the control period."""

    name = "pi"
    oracles: dict[str, str] = {}  # output feedback: the observation only

    def __init__(self, period: float = 2.0, pairing: str = "mid-range") -> None:
        if pairing not in ("mid-range", "classic"):
            raise ValueError(f"pairing must be 'mid-range' or 'classic', got {quote(pairing)}")
        if not period > 0:
            raise ValueError(f"period must be > 0 s, got {period}")
        self.period = float(period)
        self.pairing = pairing
        self.name = "pi" if pairing == "mid-range" else "pi-classic"
        self.heater_mid = 27.5  # W, the heater's target in mid-range pairing
        # Gains: W/%, %/K, bar/W (mid-range) or bar/K (classic); integral times in s. Chosen
        # by a grid search of J_c_cl on paper-pulses at dt = 2 s (docs/controllers.md).
        self.level = PILoop(Kp=40.0, Ti=120.0, lo=HEATER_RANGE[0], hi=HEATER_RANGE[1], sign=+1.0)
        self.jt = PILoop(Kp=1.0, Ti=100.0, lo=0.0, hi=100.0, sign=-1.0)
        if pairing == "mid-range":
            self.brayton = PILoop(Kp=0.3, Ti=30.0, lo=0.0, hi=12.0, sign=+1.0)
        else:
            self.brayton = PILoop(Kp=0.5, Ti=60.0, lo=0.0, hi=12.0, sign=-1.0)

    @staticmethod
    def initial_action(info: dict[str, Any]) -> np.ndarray:
        """(3,) the action the loops start from: the reset info's ``initial_action``."""
        return np.asarray(info.get("initial_action", REFERENCE_ACTION), dtype=float)

    def reset(self, obs: np.ndarray, info: dict[str, Any], env: Any = None) -> None:
        a0 = self.initial_action(info)
        self.jt.reset(a0[0])
        self.level.reset(a0[1])
        self.brayton.reset(a0[2])

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        o = np.asarray(obs, dtype=float)
        dt = self.period
        heater = self.level.update(o[OBS["LTB131"]] - o[OBS["LTB131_sp"]], dt)
        cv155 = self.jt.update(o[OBS["TTb108"]] - o[OBS["TTb108_sp"]], dt)
        if self.pairing == "mid-range":
            dp = self.brayton.update(heater - self.heater_mid, dt)
        else:
            dp = self.brayton.update(o[OBS["TTb130"]] - o[OBS["TTb130_sp"]], dt)
        return np.array([cv155, heater, dp], dtype=np.float32)


class PIBank:
    """K copies of one ``DecentralizedPI``'s loops, stepped together on (K, 11) observations
    (the residual policies' K PIs, ``cryo_gym.controllers.rl.residual``). Each row gives the
    numbers a ``DecentralizedPI`` of the same gains gives on its own, to the bit; ``u`` and
    ``e_prev`` are (K, 3) in the action order (CV155 [%], NCR22_a [W], DeltaP156 [bar]),
    NaN ``e_prev`` where a loop has no previous error yet."""

    def __init__(self, pi: DecentralizedPI, n: int) -> None:
        if n < 1:
            raise ValueError(f"n must be >= 1 PI, got {n}")
        self.pi = pi
        self.loops = (pi.jt, pi.level, pi.brayton)  # the action order
        self.u = np.zeros((n, 3))
        self.e_prev = np.full((n, 3), np.nan)

    def reset(self, j: int, info: dict[str, Any]) -> None:
        """Row j starts again from its reset info's ``initial_action``."""
        a0 = self.pi.initial_action(info)
        self.u[j] = [float(np.clip(a0[k], lp.lo, lp.hi)) for k, lp in enumerate(self.loops)]
        self.e_prev[j] = np.nan

    def act(self, obs: np.ndarray, rows: Any = slice(None)) -> np.ndarray:
        """(m, 3) float32 actions of ``rows`` from their (m, 11) physical observations."""
        o = np.asarray(obs, dtype=float)
        pi, dt = self.pi, self.pi.period
        u, prev = self.u[rows], self.e_prev[rows]
        e = np.empty_like(u)
        e[:, 1] = o[:, OBS["LTB131"]] - o[:, OBS["LTB131_sp"]]
        e[:, 0] = o[:, OBS["TTb108"]] - o[:, OBS["TTb108_sp"]]
        out = np.empty_like(u)
        for k in (1, 0, 2):  # the heater first: the mid-range loop's error is the heater's
            if k == 2:
                e[:, 2] = (out[:, 1] - pi.heater_mid if pi.pairing == "mid-range"
                           else o[:, OBS["TTb130"]] - o[:, OBS["TTb130_sp"]])  # fmt: skip
            de = np.where(np.isnan(prev[:, k]), 0.0, e[:, k] - prev[:, k])
            out[:, k] = self.loops[k].law(u[:, k], e[:, k], de, dt)
        self.u[rows], self.e_prev[rows] = out, e
        return out.astype(np.float32)
