"""The tail of a prediction: what the cost would add after the horizon, from the plant's
quasi-steady map (``steady_map``).

A 60 s prediction ends while the exchangers are still moving; the quasi-steady map says
where they go if the last inputs are held. Over a tail of ``length`` seconds after the
horizon, each output relaxes from its value at the end of the horizon to its quasi-steady
value with the time constant ``tau``, a(t) = 1 - exp(-t / tau), and the bath level keeps
integrating its rate, which relaxes the same way from its rate at the end of the horizon
(rate_N) to the quasi-steady rate (rate_ss):

    y(t)   = y_N + (y_ss - y_N) a(t)                     (TTb108, TTb130, M_out)
    L(t)   = L_N + rate_ss t + (rate_N - rate_ss) tau a(t)
    V_tail = sum_j w_j / row_s [ Q1 (L(t_j) - r_L)^2 + Q1 (TTb108(t_j) - r_T108)^2
                                 + Q4 (TTb130(t_j) - r_T130)^2 + J_S3(M_out(t_j)) ]

the paper's stage costs at Gauss-Legendre nodes t_j in [0, length] (weights w_j, summing
to ``length``), divided by the length ``row_s`` of one row of the stage sum so that a
second of tail weighs what a second of horizon does. Each user keeps the terms of its own
outputs (``terms``): S1 the level, TTb108 and M_out, S4 TTb130 and M_out, the coordinator
all four. The default tail is one slow time constant of the plant long and relaxes with
it (``steady_map.slow_time_constant``: NEF34's mode, the slowest of the cold box).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from cryo_gym import costs

TERMS = ("LTB131", "TTb108", "TTb130", "M_out")
MOVES = ("every", "last")


@dataclass(frozen=True)
class TailSettings:
    """tau: relaxation time constant [s] (0: the quasi-steady values from the end of the
    horizon on); length: tail length [s] (0: no tail); nodes: Gauss-Legendre nodes of the
    tail integral; moves: "every" (every move's tail, ``move_weights``) or "last" (the last
    move's alone)."""

    tau: float
    length: float
    nodes: int = 5
    moves: str = "every"

    def __post_init__(self) -> None:
        if not (np.isfinite(self.tau) and self.tau >= 0):
            raise ValueError(f"tail_tau must be >= 0 s, got {self.tau!r}")
        if not (np.isfinite(self.length) and self.length >= 0):
            raise ValueError(f"tail_length must be >= 0 s, got {self.length!r}")
        if not (isinstance(self.nodes, int) and self.nodes >= 1):
            raise ValueError(f"tail nodes must be an integer >= 1, got {self.nodes!r}")
        if self.moves not in MOVES:
            raise ValueError(f"tail_moves must be one of {MOVES}, got {self.moves!r}")

    def quadrature(self) -> tuple[np.ndarray, np.ndarray]:
        """Nodes t_j [s] and weights w_j [s] on [0, length]."""
        x, w = np.polynomial.legendre.leggauss(self.nodes)
        return 0.5 * self.length * (x + 1.0), 0.5 * self.length * w


def tail_cost(
    end: dict[str, Any],
    steady: dict[str, Any],
    r: dict[str, Any],
    settings: TailSettings,
    row_s: float,
    terms: Sequence[str],
) -> Any:
    """V_tail (module docstring) for the outputs in ``terms``.

    end: values at the end of the horizon (LTB131 [%] and its rate ``rate`` [%/s], TTb108,
    TTb130 [K], M_out [kg/s]); steady: the quasi-steady values (``rate`` [%/s], TTb108,
    TTb130, M_out); r: set-points (LTB131, TTb108, TTb130). CasADi expressions or floats;
    only the entries of ``terms`` are read."""
    bad = set(terms) - set(TERMS)
    if bad:
        raise ValueError(f"tail terms: unknown {sorted(bad)}; use {TERMS}")
    if settings.length <= 0 or not terms:
        return 0.0
    tau = settings.tau
    total: Any = 0.0
    for t, w in zip(*settings.quadrature()):
        a = 1.0 - float(np.exp(-t / tau)) if tau > 0 else 1.0
        J: Any = 0.0
        if "LTB131" in terms:
            L = end["LTB131"] + steady["rate"] * t
            if tau > 0:
                L = L + (end["rate"] - steady["rate"]) * tau * a
            J = J + costs.Q1[0] * (L - r["LTB131"]) ** 2
        if "TTb108" in terms:
            T = end["TTb108"] + (steady["TTb108"] - end["TTb108"]) * a
            J = J + costs.Q1[1] * (T - r["TTb108"]) ** 2
        if "TTb130" in terms:
            T = end["TTb130"] + (steady["TTb130"] - end["TTb130"]) * a
            J = J + costs.Q4 * (T - r["TTb130"]) ** 2
        if "M_out" in terms:
            M = end["M_out"] + (steady["M_out"] - end["M_out"]) * a
            J = J + costs.Q3 * ca.fmax(M - costs.M_OUT_MAX, 0.0) ** 2
        total = total + (float(w) / row_s) * J
    return total


def move_weights(steps: Sequence[float], moves: str = "every") -> np.ndarray:
    """The weights of the per-move tails, summing to 1: each move's share of the horizon
    (its length over the horizon's), or with ``moves="last"`` the last move alone."""
    s = np.asarray(steps, float)
    if moves == "last":
        return np.eye(len(s))[-1]
    return s / s.sum()


PRESUMED = ("CV155", "NCR22_a", "DeltaP156", "NCR22_w")
"""The plant inputs and the load the quasi-steady map reads; a local problem takes those it
does not decide (or receive as its disturbance) as presumed values, parameters sent by the
coordinator: S1 the DeltaP156 of S4's plan, S4 the CV155 and heater of S1's plan and the
load."""

BIAS = ("bias:M_dot_bath", "bias:TTb108", "bias:TTb130", "bias:M_out")
"""The map's corrections at the operating point (``steady_map.MapAnchor``), presumed by
every local tail (zeros when none are sent)."""

SUBSYSTEM_TERMS = {"S1": ("LTB131", "TTb108", "M_out"), "S4": ("TTb130",)}
"""The default tail terms of each local problem: its own outputs, and for S1 S3's
constraint (``Tail.terms`` overrides them)."""


@dataclass(frozen=True)
class Tail:
    """What a local problem or the coordinator needs for the tail: the quasi-steady map
    (``QuasiSteadyMap.function()``: (CV155, DeltaP156 bar, q) -> 4 outputs), the settings
    and the bath volume (for the level rate); ``key`` names the map in compiled function
    names (its hash); ``terms``: the local problem's tail terms (None:
    ``SUBSYSTEM_TERMS``)."""

    map: ca.Function
    settings: TailSettings
    V_bath: float
    key: str
    terms: tuple[str, ...] | None = None

    def terms_of(self, name: str) -> tuple[str, ...]:
        """The tail terms of subsystem ``name``'s local problem."""
        return SUBSYSTEM_TERMS[name] if self.terms is None else self.terms

    def presumed(self, sub: Any, name: str) -> list[str]:
        """The presumed parameters of subsystem ``sub``'s tail (in this order): the map's
        inputs it does not decide or receive (``PRESUMED``), and for each term of an output
        it does not own: ``end:<output>`` and ``ref:<output>`` (for the level also
        ``end:rate``, ``end:P_bath`` and ``end:M_bath``, the bath it does not hold)."""
        own = set(sub.input_names) | set(sub.disturbance_names)
        out = [n for n in PRESUMED if n not in own] + list(BIAS)
        for t in self.terms_of(name):
            if t == "M_out" or t in sub.output_names:
                continue
            out += [f"end:{t}", f"ref:{t}"]
            if t == "LTB131":
                out += ["end:rate", "end:P_bath", "end:M_bath"]
        return out

    def steady(self, cv155: Any, dp156_pa: Any, q: Any, P_bath: Any, M_bath: Any,
               bias: Any = None) -> dict:  # fmt: skip
        """The quasi-steady values at (CV155 %, DeltaP156 Pa, q W), the level rate at the
        bath state (P_bath, M_bath); ``bias``: the four values' corrections
        (``steady_map.MapAnchor``; None: none)."""
        from cryo_gym.controllers.nmpc.steady_map import level_rate
        from cryo_gym.parameters import BAR

        y = self.map(ca.vertcat(cv155, dp156_pa / BAR, q))
        M_dot, T108, T130, M_out = (y[i] + (0.0 if bias is None else bias[i]) for i in range(4))
        return {"rate": level_rate(self.V_bath, P_bath, M_bath, M_dot), "TTb108": T108,
                "TTb130": T130, "M_out": M_out}  # fmt: skip
