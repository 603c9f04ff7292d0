"""The RL training and validation scenarios, registered when ``cryo_gym.controllers.rl`` is
imported.

Scoring scenarios (``paper-pulses``, ``prbs`` seeds 0-2, ``load-step-up``,
``load-step-down``: the leaderboard's) never select a policy. The best-policy checkpoint of
``cryo-gym rl train`` is chosen on the validation scenarios below, which no scoring run
uses:

- ``rl-validation-pulses`` (1500 s): 407.39 W with -150 W over [150, 450) s, -225 W over
  [700, 850) s and +40 W over [1050, 1250) s: pulses of other depths, lengths and signs
  than ``paper-pulses``';
- ``rl-validation-prbs`` (1800 s): the PRBS recipe of ``prbs`` over other ranges (load
  [290, 430] W; LTB131 [56, 65] %, TTb108 [5.05, 5.55] K, TTb130 [9.6, 10.7] K), so its
  draws differ from ``prbs``' for every seed; scored at seeds 0, 1 and 2.

A validation episode is ``NAME`` (seed 0) or ``NAME@SEED`` (``VALIDATION_SCENARIOS``, the
default of ``rl train --eval-scenario``).

Training scenario besides ``prbs`` (drawn at fresh seeds per episode):

- ``rl-training-load`` (1800 s): a PRBS of the load alone in [180, 420] W (levels held
  60-400 s), whose drops are as deep as ``paper-pulses``'.
"""

from __future__ import annotations

from cryo_gym.disturbance import BASELINE_LOAD
from cryo_gym.scenarios import PRBS, Scenario, list_scenarios, register_scenario

VALIDATION_SCENARIOS = (
    "rl-validation-pulses", "rl-validation-prbs@0", "rl-validation-prbs@1", "rl-validation-prbs@2",
)  # fmt: skip
TRAINING_SCENARIOS = ("prbs", "rl-training-load")
SCORING_SCENARIOS = ("paper-pulses", "prbs", "load-step-up", "load-step-down")

_B = BASELINE_LOAD
RL_SCENARIOS = [
    Scenario(
        "rl-validation-pulses", 1500.0,
        [(0.0, _B), (150.0, _B - 150.0), (450.0, _B), (700.0, _B - 225.0), (850.0, _B),
         (1050.0, _B + 40.0), (1250.0, _B)],
        description="RL validation: load pulses unlike paper-pulses'",
    ),
    Scenario(
        "rl-validation-prbs", 1800.0, _B,
        prbs=(
            PRBS("load", 290.0, 430.0, 60.0, 300.0),
            PRBS("LTB131", 56.0, 65.0, 300.0, 900.0),
            PRBS("TTb108", 5.05, 5.55, 300.0, 900.0),
            PRBS("TTb130", 9.6, 10.7, 300.0, 900.0),
        ),
        description="RL validation: PRBS of load and set-points over other ranges than prbs",
    ),
    Scenario(
        "rl-training-load", 1800.0, _B, prbs=(PRBS("load", 180.0, 420.0, 60.0, 400.0),),
        description="RL training: deep PRBS of the load",
    ),
]  # fmt: skip


def parse_episode(spec: str) -> tuple[str, int]:
    """``NAME`` or ``NAME@SEED`` as (name, seed); ValueError for a bad seed."""
    name, sep, seed = str(spec).rpartition("@")
    if not sep:
        return str(spec), 0
    try:
        value = int(seed)
    except ValueError:
        raise ValueError(f"eval scenario {spec!r}: the seed after @ must be an integer") from None
    if value < 0:
        raise ValueError(f"eval scenario {spec!r}: the seed must be >= 0")
    return name, value


def register_rl_scenarios() -> None:
    """Register the scenarios above (once; a name already taken is left as it is)."""
    have = set(list_scenarios())
    for s in RL_SCENARIOS:
        if s.name not in have:
            register_scenario(s.name, s)


register_rl_scenarios()

__all__ = [
    "RL_SCENARIOS",
    "SCORING_SCENARIOS",
    "TRAINING_SCENARIOS",
    "VALIDATION_SCENARIOS",
    "parse_episode",
    "register_rl_scenarios",
]
