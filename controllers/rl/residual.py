"""Residual actions around a PI: the policy adds a bounded correction to the PI's action.

On the scale of ``CryoColdBoxNormalized-v0`` (actions in [-1, 1]^3, observations
``(obs - center) / scale``), for each of K envs:

- the PI (``cryo_gym.controllers.pi.DecentralizedPI``, ``pi`` mid-range or ``pi-classic``) reads the
  physical observation (``center + scale * obs``) exactly as it does as a controller, and
  gives its action ``a_pi`` (mapped onto [-1, 1]^3);
- the policy observes the env's observation with ``a_pi`` appended (3 more entries in
  [-1, 1]): the PI's integrators are part of what it sees;
- the env gets ``clip(a_pi + residual_scale * r, -1, 1)`` for the policy's output r in
  [-1, 1]^3, so a residual of zero is the PI itself and the policy can move each input by at
  most ``residual_scale`` (of the half range) away from it.

Oracles: those of the PI, i.e. none beyond the observation (``{"state": "measured",
"load": "none"}``, or ``"true"`` load with ``observe_load``).

``ResidualPI`` holds the K PIs (one ``PIBank``, stepped together); ``VecResidualPI``
(``cryo_gym.controllers.rl.vec``) applies it to an SB3 vector env in training and
``RLPolicy`` (``cryo_gym.controllers.rl.policy``) to the runner's env in evaluation: the
same numbers in both.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from cryo_gym.controllers.pi import DecentralizedPI, PIBank
from cryo_gym.envs.control_step import ACTION_HIGH, ACTION_LOW

RESIDUAL_BASES = {"pi": "mid-range", "pi-classic": "classic"}
DEFAULT_RESIDUAL_SCALE = (0.1, 0.2, 0.5)
N_BASE_OBS = 11  # the PI reads the measured tags and set-points (MEASURED_TAGS + set-points)


def check_residual(base: Any, scale: Any, source: str = "residual") -> tuple[str, list[float]]:
    """(base, scale) checked: base one of ``RESIDUAL_BASES``, scale 3 numbers in (0, 2]."""
    if base not in RESIDUAL_BASES:
        raise ValueError(f"{source}: residual must be one of {list(RESIDUAL_BASES)}, got {base!r}")
    try:
        s = [float(v) for v in (scale if isinstance(scale, Sequence) else [scale] * 3)]
    except (TypeError, ValueError):
        raise ValueError(f"{source}: residual_scale must be 3 numbers, got {scale!r}") from None
    if len(s) != 3 or not all(0.0 < v <= 2.0 for v in s):
        raise ValueError(f"{source}: residual_scale must be 3 numbers in (0, 2], got {scale!r}")
    return str(base), s


class ResidualPI:
    """K PIs and the residual composition (module docstring). ``center``/``obs_scale``:
    the normalised env's observation map (``observation_scaling``)."""

    def __init__(
        self,
        n: int,
        base: str,
        scale: Sequence[float],
        dt: float,
        center: np.ndarray,
        obs_scale: np.ndarray,
    ) -> None:
        base, s = check_residual(base, scale)
        self.base, self.n = base, int(n)
        self.scale = np.asarray(s, dtype=np.float64)
        self.pis = PIBank(DecentralizedPI(period=dt, pairing=RESIDUAL_BASES[base]), self.n)
        self.center = np.asarray(center, dtype=np.float64)[:N_BASE_OBS]
        self.obs_scale = np.asarray(obs_scale, dtype=np.float64)[:N_BASE_OBS]
        self.pi_action = np.zeros((n, 3), dtype=np.float32)  # on [-1, 1]

    def _physical(self, obs: np.ndarray) -> np.ndarray:
        """(..., 11) physical measurements and set-points of (..., n_obs) observations."""
        return self.center + self.obs_scale * np.asarray(obs, dtype=np.float64)[..., :N_BASE_OBS]

    def _normalized(self, a: np.ndarray) -> np.ndarray:
        return (2.0 * (np.asarray(a, np.float64) - ACTION_LOW) / (ACTION_HIGH - ACTION_LOW)
                - 1.0).astype(np.float32)  # fmt: skip

    def reset(self, j: int, obs: np.ndarray, info: Mapping[str, Any]) -> None:
        """Env j starts an episode at ``obs`` (normalised) with ``info`` (its reset info:
        ``initial_action``): PI j is reset and gives its first action."""
        self.pis.reset(j, dict(info))
        self.pi_action[j] = self._normalized(self.pis.act(self._physical(obs)[None], [j])[0])

    def update(self, j: int, obs: np.ndarray) -> None:
        """PI j's action for the next step, from env j's new observation (normalised)."""
        self.update_rows([j], np.asarray(obs)[None])

    def update_rows(self, rows: Any, obs: np.ndarray) -> None:
        """The PIs of ``rows`` (indices, or a boolean mask) step on their envs' new (m, n_obs)
        observations (normalised), in one batch."""
        self.pi_action[rows] = self._normalized(self.pis.act(self._physical(obs), rows))

    def observation(self, obs: np.ndarray, rows: Any = slice(None)) -> np.ndarray:
        """(m, n_obs + 3) observations (m, n_obs) with the PI actions of ``rows`` appended."""
        obs = np.asarray(obs, dtype=np.float32)
        return np.concatenate([obs, self.pi_action[rows]], axis=1)

    def compose(self, residual: np.ndarray) -> np.ndarray:
        """(K, 3) env actions: clip(a_pi + scale * clip(residual, -1, 1), -1, 1)."""
        r = np.clip(np.asarray(residual, dtype=np.float64), -1.0, 1.0)
        return np.clip(self.pi_action + self.scale * r, -1.0, 1.0).astype(np.float32)


__all__ = ["DEFAULT_RESIDUAL_SCALE", "N_BASE_OBS", "RESIDUAL_BASES", "ResidualPI", "check_residual"]
