"""Fast numeric stepping of the coupled plant.

``PlantSimulator`` calls the compiled ROS2 halves and the output functions through CasADi
evaluation buffers (zero-copy, about 0.3 us per call instead of about 80 us for a normal
Python call). The step size is an input of the compiled functions, so any dt runs without
a new build. W = I - gamma h J, kept as its sparse QR factors (``W_qr``,
``integrators.w_qr_layout``; "W^-1" in the names below), can be reused for
``jacobian_every`` steps of the same size: ROS2 keeps its second order with any W (a
W-method); reuse only trades stability margin for speed, and the default
(``jacobian_every=1``) re-evaluates it at every step.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cryo_gym.components.bath import liquid_level
from cryo_gym.numerics.buffers import Buffered
from cryo_gym.plant import ColdBoxPlant, PlantOutputs, min_margin
from cryo_gym.properties import saturation

BATH_EMPTY = "bath_empty"
BATH_OVERFULL = "bath_overfull"
BATH_LIMIT_BISECTIONS = 30
JACOBIAN_EVERY = 1
"""Default W^-1 reuse: every step (docs/plant.md, "Integration", says why)."""


class PlantSimulator:
    """Steps ``plant`` with inputs held over each step; default step ``dt`` [s].

    ``jacobian_every``: re-evaluate W^-1 every so many steps of the same size (1: every
    step). ``fused``: a step that re-evaluates W^-1 is one call of ``plant.ros2_fresh``
    (default); False calls the two halves of ``plant.ros2_functions`` in turn (one
    right-hand side more, the same numbers; for comparison). Raises ValueError for a
    non-positive dt or jacobian_every.
    """

    def __init__(
        self,
        plant: ColdBoxPlant,
        dt: float = 1.0,
        jacobian_every: int = JACOBIAN_EVERY,
        fused: bool = True,
    ) -> None:
        if jacobian_every < 1:
            raise ValueError(f"jacobian_every must be >= 1, got {jacobian_every}")
        if not dt > 0:
            raise ValueError(f"dt must be > 0 s, got {dt}")
        self.plant = plant
        self.dt = float(dt)
        self.jacobian_every = int(jacobian_every)
        self._step = Buffered(plant.ros2_step_w())
        # a step with a fresh W^-1 (one call: its f(x0) shares the Jacobian's property
        # calls); W^-1 is written straight into the step's input buffer (no copy per
        # step) and the state into the step's output
        self.fused = bool(fused)
        self._fresh = Buffered(plant.ros2_fresh() if fused else plant.ros2_functions()[0])
        self._fresh.bind_res(0, self._step.args[2])
        if fused:
            self._fresh.bind_res(1, self._step.res[0])
        self._out = Buffered(plant.fast_outputs)
        self._y = Buffered(plant.fast_y)
        self._signal_names = [str(s) for s in plant.signals]
        self._nu = len(plant.input_names)
        self._p = np.zeros(self._nu + len(plant.disturbance_names))
        self._w_age = self.jacobian_every  # evaluate W at the first step
        self._w_h = float("nan")
        self._i_P = plant.state_names.index("P_bath")
        self._i_M = plant.state_names.index("M_bath")
        self._V_bath = plant.params.V_bath

    def calls(self) -> list[tuple[str, Buffered]]:
        """(name, buffer) of the compiled calls: the ROS2 step with a fresh W^-1 ("fresh")
        and with the kept one ("step"), the outputs ("out") and y ("y"), for timing them."""
        return [("fresh", self._fresh), ("step", self._step), ("out", self._out), ("y", self._y)]

    def reset_jacobian(self) -> None:
        """Force W^-1 to be re-evaluated at the next step (after a jump in state)."""
        self._w_age = self.jacobian_every

    def use_jacobian(self, w_inv: Any, h: float, age: int) -> None:
        """Take ``w_inv`` (packed QR factors of W, as ``plant.ros2_fresh`` returns them)
        as W for sub-steps of h [s], as if it had been evaluated
        ``age`` steps ago (for a caller that evaluates W^-1 itself, such as the batched
        env stepping many plants in one mapped call, ``cryo_gym.envs.vector``)."""
        self._step.args[2][:] = np.asarray(w_inv, dtype=float).reshape(-1, order="F")
        self._w_h, self._w_age = float(h), int(age)

    def step(self, x: Any, u: Any, d: Any, dt: float | None = None) -> np.ndarray:
        """State after dt [s] (default ``self.dt``) from x with inputs u and disturbance d
        held (a new array)."""
        h = self.dt if dt is None else float(dt)
        self._p[: self._nu] = u
        self._p[self._nu :] = d
        if self._w_age >= self.jacobian_every or h != self._w_h:
            f_args = self._fresh.args
            f_args[0][:] = x
            f_args[1][:] = self._p
            f_args[2][0] = h
            self._fresh.trigger()  # W^-1 into the step's args[2] (fused: xf into its res[0])
            self._w_age, self._w_h = 1, h
            if self.fused:
                return self._step.res[0].copy()
            self._w_age = 0
        args = self._step.args
        args[0][:] = x
        args[1][:] = self._p
        args[3][0] = h
        self._w_age += 1
        self._step.trigger()
        return self._step.res[0].copy()

    def level(self, x: Any) -> float:
        """LTB131 [%] of state x: the liquid share of the bath's helium mass, (1 - X) 100,
        outside [0, 100] when the state has left the two-phase bath."""
        P, M = float(x[self._i_P]), float(x[self._i_M])
        sat = saturation(P)
        return float(liquid_level(M, sat["rho_L"], sat["rho_V"], self._V_bath))

    def step_in_bath_range(
        self, x: Any, u: Any, d: Any, dt: float | None = None
    ) -> tuple[np.ndarray, float, str | None]:
        """One step like ``step``, stopped where the bath empties or fills.

        Returns (state, step taken [s], reason): reason is None for a full step that keeps
        0 <= LTB131 <= 100 %; otherwise ``"bath_empty"`` or ``"bath_overfull"``, and the step
        is shortened (bisection, ``BATH_LIMIT_BISECTIONS`` halvings) to the last state inside
        the range, within dt 2^-30 of the moment the level reaches it.
        """
        h = self.dt if dt is None else float(dt)
        x_new = self.step(x, u, d, h)
        level = self.level(x_new)
        if 0.0 <= level <= 100.0 or not np.isfinite(level):
            return x_new, h, None
        reason = BATH_EMPTY if level < 0.0 else BATH_OVERFULL
        lo, hi, x_lo = 0.0, h, np.asarray(x, dtype=float).copy()
        for _ in range(BATH_LIMIT_BISECTIONS):
            mid = 0.5 * (lo + hi)
            x_mid = self.step(x, u, d, mid)
            if 0.0 <= self.level(x_mid) <= 100.0:
                lo, x_lo = mid, x_mid
            else:
                hi = mid
        self.reset_jacobian()
        return x_lo, lo, reason

    def outputs(self, x: Any, u: Any, d: Any) -> PlantOutputs:
        """Same as ``ColdBoxPlant.outputs``, through the buffer."""
        tags, _y, v, xdot, margins, resid, energy = self._out(x, u, np.atleast_1d(d))
        p = self.plant
        return PlantOutputs(
            tags=dict(zip(p.tag_names, tags.tolist())),
            v=dict(zip(self._signal_names, v.tolist())),
            xdot=xdot.copy(),
            margin=min_margin(margins),
            coupling_residual=float(resid[0]),
            energy=dict(zip(p.energy_names, energy.tolist())),
        )

    def tags_array(self, x: Any, u: Any, d: Any) -> np.ndarray:
        """Tag values only, in ``plant.tag_names`` order (no dict building)."""
        return self._out(x, u, np.atleast_1d(d))[0].copy()

    def y(self, x: Any, u: Any, d: Any) -> np.ndarray:
        """Regulated outputs in ``plant.y_names`` order (LTB131, TTb108, M_out, TTb130)."""
        return self._y(x, u, np.atleast_1d(d))[0].copy()
