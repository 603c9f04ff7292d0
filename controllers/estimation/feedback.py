"""Feedback: where a model-based controller reads the plant, and which model it predicts with.

One interface for every model-based controller (``nmpc-fg``, ``nmpc-ipopt``, ``hier-fg``,
``hier-ipopt``, ``hier-dnn``):

- ``model(env)``: the controller's model plant: the env's own, or with ``mismatch`` one
  built from the env's parameters with relative errors (``parameters.scaled_params``);
- ``reset(obs, info, env)`` at the start of an episode and ``snapshot(obs, info)`` at
  every control update: a ``PlantSnapshot``. With ``observer="none"`` it is
  ``env.snapshot()`` (the true state, the true coupling values, the current load: the
  oracles ``TRUE_ORACLES``); with ``observer="ekf"`` an ``EstimatedSnapshot`` from the
  extended Kalman filter (``cryo_gym.controllers.estimation.ekf``) on the observation, the applied
  action and the time alone (``ESTIMATED_ORACLES``); the env is then only asked for its
  parameters;
- ``statistics()``: the observer, the mismatch and the estimator's accounting.

Controller options (``--option KEY=VALUE``): ``observer`` ("none" or "ekf"), ``mismatch``
(a relative error for all of UA, eta, Cv, e.g. 0.03, or named ones, e.g.
"UA:0.03,eta:-0.02,Cv:0.03", each in ``MISMATCH_RANGE``) and the filter's tuning
``ekf_q_load``, ``ekf_q_state``, ``ekf_r``, ``ekf_p0_load``, ``ekf_p0_state``,
``ekf_h_max``, ``ekf_inflation`` (``EKFSettings``; with ``observer=ekf`` only).
"""

from __future__ import annotations

import os
import sys
from typing import Any

from cryo_gym.controllers.estimation.ekf import EKFSettings, ExtendedKalmanFilter
from cryo_gym.envs.snapshot import PlantSnapshot
from cryo_gym.parameters import MISMATCH_NAMES, MISMATCH_RANGE, PlantParams, scaled_params
from cryo_gym.plant import ColdBoxPlant, shared_plant

OBSERVERS = ("none", "ekf")
TRUE_ORACLES = {"state": "true", "load": "measured", "coupling": "true"}
ESTIMATED_ORACLES = {"state": "estimated", "load": "estimated", "coupling": "estimated"}
_ANNOUNCED: set[PlantParams] = set()


def parse_mismatch(spec: Any) -> dict[str, float]:
    """The relative errors of a ``mismatch`` option: None, 0 or "" -> {} (the plant's
    model); a number e -> e for each of ``MISMATCH_NAMES``; "UA:0.03,eta:-0.02" -> the
    named ones. ValueError naming the option and the range otherwise."""
    lo, hi = MISMATCH_RANGE
    if spec is None or (isinstance(spec, str) and not spec.strip()):
        return {}
    if isinstance(spec, bool):
        raise ValueError(f"mismatch must be a number or NAME:VALUE pairs, got {spec!r}")
    if isinstance(spec, (int, float)):
        errors = {n: float(spec) for n in MISMATCH_NAMES}
    elif isinstance(spec, str):
        errors = {}
        for item in spec.split(","):
            name, sep, value = item.strip().partition(":")
            try:
                errors[name.strip()] = float(value)
            except ValueError:
                sep = ""
            if not sep:
                raise ValueError(
                    f"mismatch: expected a number in [{lo:g}, {hi:g}] or NAME:VALUE pairs "
                    f"(NAME in {MISMATCH_NAMES}), e.g. UA:0.03,eta:-0.03; got {spec!r}"
                )
    elif isinstance(spec, dict):
        errors = {str(k): v for k, v in spec.items()}
    else:
        raise ValueError(f"mismatch must be a number or NAME:VALUE pairs, got {spec!r}")
    scaled_params(PlantParams(), errors)  # checks names and ranges
    return {k: float(v) for k, v in errors.items() if float(v) != 0.0}


def describe_mismatch(errors: dict[str, float]) -> str:
    """E.g. "UA +3 %, eta +3 %, Cv +3 %" ("none" for no errors)."""
    return ", ".join(f"{k} {100 * v:+g} %" for k, v in errors.items()) or "none"


class Feedback:
    """The plant as a model-based controller reads it (module docstring)."""

    def __init__(self, observer: str = "none", mismatch: Any = 0.0, **options: Any) -> None:
        if observer not in OBSERVERS:
            raise ValueError(f"observer must be one of {OBSERVERS}, got {observer!r}")
        self.observer = observer
        self.mismatch = parse_mismatch(mismatch)
        if options and observer != "ekf":
            raise ValueError(
                f"unknown option(s) {sorted(options)}"
                + (" (the ekf_ options need observer=ekf)" if any(
                    k.startswith("ekf_") for k in options) else "")
            )  # fmt: skip
        self.settings = EKFSettings.from_options(options) if observer == "ekf" else None
        self.estimator: ExtendedKalmanFilter | None = None
        self.env: Any = None

    @property
    def estimated(self) -> bool:
        """Whether the controller reads an estimate (no oracle)."""
        return self.observer != "none"

    def oracles(self, declared: dict[str, str]) -> dict[str, str]:
        """The controller's oracles: ``declared`` (its own) or ``ESTIMATED_ORACLES``."""
        return dict(ESTIMATED_ORACLES if self.estimated else declared)

    def label(self, name: str) -> str:
        """The controller's name with the observer: e.g. "hier-fg+ekf"."""
        return f"{name}+{self.observer}" if self.estimated else name

    def model(self, env: Any) -> ColdBoxPlant:
        """The controller's model plant: the env's (``env.plant``), or with a mismatch the
        plant of the env's parameters with the relative errors (built once per process and
        parameter set; a new parameter set compiles its functions first, which takes
        minutes: said on stderr)."""
        if not self.mismatch:
            return env.plant if not self.estimated else shared_plant(env.params)
        params = scaled_params(env.params, self.mismatch)
        if params not in _ANNOUNCED:
            _ANNOUNCED.add(params)
            cache = os.environ.get("CRYO_GYM_CACHE") or "~/.cache/cryo-gym"
            print(
                f"mismatch: the model has {describe_mismatch(self.mismatch)} against the "
                "plant; a new parameter set compiles its own plant functions (and a "
                "model-based controller's local problems) first: minutes, once per "
                f"parameter set (cached in {cache})",
                file=sys.stderr,
                flush=True,
            )
        return shared_plant(params)

    def reset(self, obs: Any, info: dict[str, Any], env: Any) -> PlantSnapshot:
        """The plant at the start of an episode."""
        if not self.estimated:
            self.env = env
            return env.snapshot()
        plant = self.model(env)
        if self.estimator is None or self.estimator.plant is not plant:
            self.estimator = ExtendedKalmanFilter(plant, self.settings)
        return self.estimator.reset(obs, info)

    def snapshot(self, obs: Any, info: dict[str, Any]) -> PlantSnapshot:
        """The plant now: ``env.snapshot()``, or the estimate corrected with ``obs``."""
        if not self.estimated:
            return self.env.snapshot()
        if self.estimator is None:
            raise RuntimeError("call reset() first")
        return self.estimator.update(obs, info)

    def statistics(self) -> dict[str, Any]:
        """{} for the plain oracle; else ``observer``, ``mismatch`` (name -> relative
        error) and the estimator's ``ExtendedKalmanFilter.statistics``."""
        if not self.estimated and not self.mismatch:
            return {}
        stats: dict[str, Any] = {"observer": self.observer, "mismatch": dict(self.mismatch)}
        if self.estimator is not None:
            stats |= self.estimator.statistics()
        return stats


def attach_feedback(controller: Any, observer: str, mismatch: Any, options: dict[str, Any]) -> None:
    """Give ``controller`` its ``feedback`` (a ``Feedback``), its oracles and its name
    (e.g. "hier-fg+ekf"): the one line a model-based controller's constructor adds."""
    controller.feedback = Feedback(observer, mismatch, **options)
    controller.oracles = controller.feedback.oracles(type(controller).oracles)
    controller.name = controller.feedback.label(controller.name)


__all__ = [
    "ESTIMATED_ORACLES", "OBSERVERS", "TRUE_ORACLES", "Feedback", "attach_feedback",
    "describe_mismatch", "parse_mismatch",
]  # fmt: skip
