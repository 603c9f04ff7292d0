"""CryoColdBox-v0: the 4.5 K cold box of a 400 W helium refrigerator as a Gymnasium env.

## Description
The cold end of the refrigerator (Joule-Thomson cycle: JT valve CV155, helium bath with
level LTB131 and heater NCR22; Brayton cycle: NEF2, NEF34, turbine T1, valve CV156 driven
through its pressure drop DeltaP156 by an inner PI loop), simulated by the coupled plant of
``cryo_gym.plant`` with real helium properties. A heat load NCR22_w(t) from the scenario
disturbs the bath; the agent holds LTB131, TTb108 and TTb130 at their set-points and keeps
the return flow M_out under 0.07 kg/s. The control period is ``dt``; inside ``step`` the
plant integrates in sub-steps of at most ``sim_dt`` that also stop at every instant of the
1 s cost grid.

## Action Space
``Box(3,)`` float32, physical units:

| index | input | unit | range |
|---|---|---|---|
| 0 | CV155 JT valve opening | % | [0, 100] |
| 1 | NCR22_a heater power | W | [0, 55] |
| 2 | DeltaP156 set-point of the CV156 PI loop | bar | [0, 12] |

A NaN or infinite entry raises ValueError naming it; an out-of-range action is clipped and
``info["action_clipped"]`` is True. ``CryoColdBoxNormalized-v0`` (``envs/wrappers.py``)
takes actions in [-1, 1]^3 through Gymnasium's ``RescaleAction``.

## Observation Space
``Box(11,)`` (or 12 with ``observe_load=True``) float32, SI units, in ``env.observation_names``
order:

| index | name | unit | | index | name | unit |
|---|---|---|---|---|---|---|
| 0 | LTB131 bath level | % | | 6 | TTb128 turbine inlet | K |
| 1 | TTb108 JT inlet | K | | 7 | Feb150 total HP flow | kg/s |
| 2 | TTb130 turbine outlet | K | | 8 | LTB131 set-point | % |
| 3 | M_out return flow | kg/s | | 9 | TTb108 set-point | K |
| 4 | PTb207 turbine inlet pressure | Pa | | 10 | TTb130 set-point | K |
| 5 | PTb218 bath pressure | Pa | | 11 | NCR22_w heat load (optional) | W |

``info["observation"]`` maps the same names to the values. Gaussian measurement noise
``observation_noise`` x ``SENSOR_NOISE_STD`` is added to the measured tags (not to the
set-points); the true load is not observed by default. Observations are never clipped: the
bounds contain every value of a state inside the property domain (with up to 10 sensor
standard deviations of noise), the set-point ranges (``SETPOINT_RANGES``) and the load
range.

## Rewards
``-reward_scale * sum over the cost-grid instants inside the step of sum_s J_s`` with the
paper's stage costs (``cryo_gym.costs``). Over an episode the rewards sum to
``-reward_scale * N_sim * J_c_cl``. ``info["J_s"]`` has the stage costs at the end of the
step, ``info["cost_grid"]`` the (t, J_S1..J_S4) rows of the step.

## Starting State
A steady state at the scenario's t = 0 load and LTB131 set-point: CV155 55 %, DeltaP156 at
the reference drop, the heater solving for the level (else CV155 solving with the heater at
its nearest bound); ``info["initial_action"]`` is the input that holds it. A load that no
input holds (above about 430 W) starts at the steady state of the largest held load, with a
UserWarning and ``info["initial_state_note"]`` saying so. ``initial_state`` may instead
give a state vector, or {"x": state, "action": initial action}. ``reset(options=...)``
takes ``scenario``, ``setpoints`` and ``initial_state`` for that episode only; other keys
raise ValueError.

## Episode End
``terminated``: the plant leaves its physical domain: bath empty (LTB131 <= 0) or full of
liquid (LTB131 >= 100), a helium-property query outside the tables, or a non-finite state
(integrator failure); ``info["termination_reason"]`` says which. ``truncated``: the end of
the episode (``episode_length``, default the scenario's duration). After either, ``step``
raises RuntimeError until ``reset()`` (nothing is integrated past the end).

## Arguments
scenario (name, YAML/TOML path or Scenario; default "paper-pulses"), dt (control period
[0.01, 600] s; default 2.0), episode_length ([dt, 1e6] s; default the scenario's duration),
setpoints (dict overriding the scenario's: a number, a [[t, value], ...] profile or
"reference"), observation_noise (multiple of SENSOR_NOISE_STD in [0, 10], default 0),
observe_load (bool), initial_state, reward_scale ((0, 1e6], default 1.0), sim_dt (max
integration sub-step [0.01, 10] s, default 1.0), jacobian_every (integer >= 1: ROS2 W^-1
reuse in sub-steps; default None: once per control step, i.e. every ceil(dt / sim_dt)
sub-steps of the same size), render_mode (None, "rgb_array", "human"), render_window
(s of history drawn, (0, 1e6], default 1800), params (PlantParams; the plant, and the
"reference" set-points, come from them), info_level ("full", default, or "minimal").

## Info
Every step: ``time`` [s], ``cost_grid``, ``action_clipped``, ``applied_action``,
``setpoints``, ``load`` [W], ``property_margin``, ``termination_reason``
(``INFO_MINIMAL_KEYS``). With ``info_level="full"`` (default) also ``tags`` (all
``plant.tag_names``, SI), ``state``, ``J_s``, ``M_out_violation``, ``observation``,
``coupling_residual``, ``integrator_ok`` (``INFO_FULL_KEYS``); "minimal" skips building
them (about 90 values a step), and ``snapshot()`` still gives every tag on request. At
reset: ``time``, ``initial_action``, ``initial_state_note``, ``setpoints``, ``load``,
``scenario``, and with "full" ``observation`` and ``tags``. The history drawn by
``render`` is recorded only with a render_mode.

Numbers may be of any real type (int, float, numpy scalars); booleans and strings are
rejected; every out-of-range value raises ValueError naming the argument and its range.
Set-point overrides are checked like a scenario's set-points (``cryo_gym.scenarios``) and
replace the scenario's profile (and its PRBS) for that set-point. The env can be copied
(``copy.deepcopy``) and pickled: the copy rebuilds its compiled plant and continues the
same trajectory.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np

from cryo_gym import costs
from cryo_gym.envs.render import HISTORY_KEYS
from cryo_gym.envs.snapshot import PlantSnapshot
from cryo_gym.numerics.buffers import Buffered
from cryo_gym.parameters import BAR, PlantParams
from cryo_gym.plant import DOMAIN_TOLERANCE, shared_plant
from cryo_gym.scenarios import SETPOINT_NAMES, SETPOINT_RANGES, Scenario, get_scenario
from cryo_gym.scenarios.base import LOAD_RANGE
from cryo_gym.signals import ACTION_ORDER, INPUTS, OBSERVATION_NOISE_RANGE, REFERENCE_ACTION
from cryo_gym.simulator import PlantSimulator
from cryo_gym.steady_state import initial_steady_state
from cryo_gym.validation import flag, integer, real

# The action's names, units and ranges, from the one table of inputs (cryo_gym.signals).
ACTION_NAMES = ACTION_ORDER
ACTION_UNITS = tuple(INPUTS[n].action_unit for n in ACTION_ORDER)
ACTION_LOW = np.array([INPUTS[n].lo / INPUTS[n].action_to_plant for n in ACTION_ORDER])
ACTION_HIGH = np.array([INPUTS[n].hi / INPUTS[n].action_to_plant for n in ACTION_ORDER])
MEASURED_TAGS = ("LTB131", "TTb108", "TTb130", "M_out", "PTb207", "PTb218", "TTb128", "Feb150")
SENSOR_NOISE_STD = {  # one sensor standard deviation, SI
    "LTB131": 0.1, "TTb108": 0.01, "TTb130": 0.01, "M_out": 1e-4,
    "PTb207": 200.0, "PTb218": 50.0, "TTb128": 0.01, "Feb150": 1e-4,
}  # fmt: skip
# Observation bounds, SI: they contain every value a state inside the property domain
# (3.5-85 K, HP P <= 20 bar, LP P <= 2.2 bar) and the level (0-100 %) can show with up to
# 10 sensor standard deviations of noise, the set-point ranges and the load range, so
# observations are never clipped.
_OBS_BOUNDS = {
    "LTB131": (-50.0, 150.0), "TTb108": (0.0, 100.0), "TTb130": (0.0, 100.0),
    "M_out": (-1.0, 1.0), "PTb207": (0.0, 3.0e6), "PTb218": (0.0, 5.0e5),
    "TTb128": (0.0, 100.0), "Feb150": (-1.0, 1.0), "NCR22_w": LOAD_RANGE,
}  # fmt: skip
_UNIT_WORDS = {"%": "percent"}  # messages avoid the percent sign (see cryo_gym.validation)
RESET_OPTIONS = ("scenario", "setpoints", "initial_state")
INFO_LEVELS = ("full", "minimal")
# info keys of every step; "full" adds INFO_FULL_KEYS (the dicts of all tags and of the
# observation, the state, ...; about 90 values built per step)
INFO_MINIMAL_KEYS = (
    "time", "cost_grid", "action_clipped", "applied_action", "setpoints", "load",
    "property_margin", "termination_reason",
)  # fmt: skip
INFO_FULL_KEYS = (
    "tags", "state", "J_s", "M_out_violation", "observation", "coupling_residual",
    "integrator_ok",
)  # fmt: skip


# -- the control step's bookkeeping as array functions, shared by the single env (one row)
# and the batched env (``envs/vector.py``, one row per env), so both give the same bits
_ACTION_TO_PLANT = np.array([INPUTS[n].action_to_plant for n in ACTION_ORDER])
TERMINATION_REASONS = ("integrator_failure", "property_domain", "bath_empty", "bath_overfull")


def clip_action(a: np.ndarray) -> np.ndarray:
    """Finite action(s) (..., 3) clipped to [ACTION_LOW, ACTION_HIGH]."""
    return np.minimum(np.maximum(a, ACTION_LOW), ACTION_HIGH)


def plant_input(a: np.ndarray) -> np.ndarray:
    """Plant inputs u (..., 3) [%, W, Pa] of action(s) a (..., 3) [%, W, bar]."""
    return np.asarray(a, dtype=float) * _ACTION_TO_PLANT


def substep_lengths(
    t: Any, t_end: Any, sim_dt: float, floor: Any = np.floor, minimum: Any = np.minimum
) -> Any:
    """The next integration sub-step(s) [s] from t [s]: at most sim_dt, stopping at t_end
    and at the next cost-grid instant (arrays; floats with ``floor=math.floor,
    minimum=min``, the same bits)."""
    next_grid = (floor(t / costs.COST_GRID_DT + 1e-9) + 1.0) * costs.COST_GRID_DT
    return minimum(minimum(sim_dt, t_end - t), next_grid - t)


def on_cost_grid(t: Any, rint: Any = np.rint, absolute: Any = np.abs) -> Any:
    """Whether t [s] is a cost-grid instant, within 1e-9 s (arrays; a float with
    ``rint=round, absolute=abs``)."""
    return absolute(t - rint(t / costs.COST_GRID_DT) * costs.COST_GRID_DT) < 1e-9


def grid_stage_costs(y: np.ndarray, r: np.ndarray) -> np.ndarray:
    """(m, 4) stage costs J_S1..J_S4 (``cryo_gym.costs``) from (m, 4) regulated outputs y
    (``plant.y_names``: LTB131 %, TTb108 K, M_out kg/s, TTb130 K) and (m, 3) set-points r
    (``SETPOINT_NAMES``: LTB131 %, TTb108 K, TTb130 K)."""
    J = np.zeros((y.shape[0], 4))
    J[:, 0] = costs.J_S1(y[:, 0], y[:, 1], r[:, 0], r[:, 1])
    J[:, 2] = costs.J_S3(y[:, 2])
    J[:, 3] = costs.J_S4(y[:, 3], r[:, 2])
    return J


def grid_row_costs(J: np.ndarray) -> np.ndarray:
    """(m,) sum over the subsystems of (m, 4) stage costs, added S1 to S4 in order."""
    return ((J[:, 0] + J[:, 1]) + J[:, 2]) + J[:, 3]


def min_margins(margins: np.ndarray) -> np.ndarray:
    """(m,) smallest property margin of each row of (m, k) margins, a NaN counting as -inf
    (it comes from an out-of-domain query)."""
    m = margins.min(axis=1)
    nan = np.isnan(m)
    if nan.any():
        m[nan] = np.where(np.isnan(margins[nan]), -np.inf, margins[nan]).min(axis=1)
    return m


def termination_codes(level: np.ndarray, xdot: np.ndarray, margin: np.ndarray) -> np.ndarray:
    """(m,) why each plant has left its physical domain at the end of a step: an index into
    ``TERMINATION_REASONS``, or -1 (still inside). level (m,) LTB131 [%], xdot (m, n_x),
    margin (m,) smallest property margin. The first that holds of: a non-finite xdot, a
    margin below -DOMAIN_TOLERANCE, LTB131 <= 0, LTB131 >= 100 % (the single env runs the
    same checks on floats, ``CryoColdBoxEnv._termination``; tested equal). When every
    plant is inside (finite xdot, smallest margin >= -DOMAIN_TOLERANCE, 0 < LTB131 < 100;
    a NaN fails these checks) the codes are all -1 without the row-wise selection."""
    if (
        level.size
        and math.isfinite(xdot.sum())  # a finite sum: every entry finite
        and margin.min() >= -DOMAIN_TOLERANCE
        and level.min() > 0.0
        and level.max() < 100.0
    ):
        return np.full(level.shape[0], -1)
    return np.select(
        [
            ~np.isfinite(xdot).all(axis=1),
            ~(margin >= -DOMAIN_TOLERANCE),
            level <= 0.0,
            level >= 100.0,
        ],
        [0, 1, 2, 3],
        -1,
    )


class CryoColdBoxEnv(gym.Env):
    """The cold box; see the module docstring for the full manual."""

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 4}

    def __init__(
        self,
        scenario: str | Scenario = "paper-pulses",
        dt: float = 2.0,
        episode_length: float | None = None,
        setpoints: dict[str, float] | None = None,
        observation_noise: float = 0.0,
        observe_load: bool = False,
        initial_state: Any = None,
        reward_scale: float = 1.0,
        sim_dt: float = 1.0,
        jacobian_every: int | None = None,
        render_mode: str | None = None,
        render_window: float = 1800.0,
        params: PlantParams | None = None,
        info_level: str = "full",
    ) -> None:
        if params is not None and not isinstance(params, PlantParams):
            raise ValueError(f"params must be a PlantParams or None, got {type(params).__name__}")
        self.params = params or PlantParams()
        if info_level not in INFO_LEVELS:
            raise ValueError(f"info_level must be one of {INFO_LEVELS}, got {info_level!r}")
        self.info_level = info_level
        self.dt = real("dt", dt, 0.01, 600.0, "s", example=2.0)
        self.sim_dt = real("sim_dt", sim_dt, 0.01, 10.0, "s", example=1.0)
        if setpoints is not None and not isinstance(setpoints, Mapping):
            raise ValueError(f"setpoints must be a dict of set-points, got {setpoints!r}")
        self.setpoint_override = dict(setpoints or {})
        self._episode_length_arg = episode_length
        self._base_scenario = get_scenario(scenario).with_setpoints(self.setpoint_override)
        self.scenario = self._base_scenario
        self.episode_length = self._episode_length(self.scenario)
        self.observation_noise = real(
            "observation_noise", observation_noise, *OBSERVATION_NOISE_RANGE, example=1.0
        )
        self.observe_load = flag("observe_load", observe_load)
        self.reward_scale = real("reward_scale", reward_scale, 0.0, 1e6, lo_open=True, example=1.0)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, "
                f"got {render_mode!r}"
            )
        self.render_mode = render_mode
        self.render_window = real(
            "render_window", render_window, 0.0, 1e6, "s", lo_open=True, example=1800.0
        )
        if jacobian_every is not None:
            jacobian_every = integer("jacobian_every", jacobian_every, 1, 100_000)

        self.jacobian_every = jacobian_every
        self._build_simulator()
        self._base_initial = self._check_initial_state(initial_state)
        self.initial_state = initial_state
        self.tag_names = list(self.plant.tag_names)
        self._tag_index = {n: i for i, n in enumerate(self.tag_names)}
        self._i_measured = np.array([self._tag_index[n] for n in MEASURED_TAGS])
        self._i_level = self._tag_index["LTB131"]
        self._y_index = {n: i for i, n in enumerate(self.plant.y_names)}
        self.observation_names = [*MEASURED_TAGS, *(f"{k}_sp" for k in SETPOINT_NAMES)]
        if self.observe_load:
            self.observation_names.append("NCR22_w")
        bounds = {**_OBS_BOUNDS, **{f"{k}_sp": v for k, v in SETPOINT_RANGES.items()}}
        lo = [bounds[n][0] for n in self.observation_names]
        hi = [bounds[n][1] for n in self.observation_names]
        self.observation_space = gym.spaces.Box(
            np.array(lo, np.float32), np.array(hi, np.float32), dtype=np.float32
        )
        self.action_space = gym.spaces.Box(
            ACTION_LOW.astype(np.float32), ACTION_HIGH.astype(np.float32), dtype=np.float32
        )
        self._noise_std = np.array([SENSOR_NOISE_STD[n] for n in MEASURED_TAGS])
        self._x: np.ndarray | None = None
        self._last_setpoints: tuple | None = None
        self._last_load: tuple | None = None
        self._done: str | None = None  # why the episode ended, until the next reset
        self._history: dict[str, list[float]] = {}
        self._fig = None

    def _build_simulator(self) -> None:
        """The plant and its simulator (CasADi buffers: rebuilt, never copied or pickled)."""
        self.plant = shared_plant(self.params)
        self.sim = PlantSimulator(self.plant, self.sim_dt, jacobian_every=self._w_every())
        self._out = Buffered(self.plant.fast_outputs)
        self._y = Buffered(self.plant.fast_y)

    def _w_every(self) -> int:
        """Sub-steps over which W^-1 is reused (``jacobian_every``, default one control
        step's sub-steps)."""
        if self.jacobian_every is not None:
            return self.jacobian_every
        return max(1, math.ceil(self.dt / self.sim_dt - 1e-9))

    def _episode_length(self, scenario: Scenario) -> float:
        length = self._episode_length_arg
        if length is None:
            length = scenario.duration
        return real("episode_length", length, self.dt, 1e6, "s", example=max(self.dt, 1500.0))

    # -- copy and pickle ----------------------------------------------------------------
    def __getstate__(self) -> dict[str, Any]:
        """Everything but the plant, the simulator's CasADi buffers and the figure; the
        copy rebuilds them (a step starts by re-evaluating W^-1, so it continues the same
        trajectory)."""
        state = self.__dict__.copy()
        for key in ("plant", "sim", "_out", "_y", "_fig"):
            state.pop(key, None)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._fig = None
        self._build_simulator()

    # -- gymnasium API ------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode: draw the scenario (seeded), start from the steady state.

        ``options`` (this episode only): ``scenario`` (name, file or Scenario),
        ``setpoints`` (overrides, checked like the constructor's), ``initial_state``
        (a state vector or {"x": ..., "action": ...}); other keys raise ValueError.
        """
        super().reset(seed=seed)
        scenario, initial = self._base_scenario, self._base_initial
        if options is not None:
            if not isinstance(options, Mapping):
                raise ValueError(f"reset options must be a dict, got {options!r}")
            unknown = set(options) - set(RESET_OPTIONS)
            if unknown:
                raise ValueError(
                    f"reset options: unknown keys {sorted(unknown)}; use {RESET_OPTIONS}"
                )
            if "scenario" in options:
                scenario = get_scenario(options["scenario"]).with_setpoints(self.setpoint_override)
            if "setpoints" in options:
                scenario = scenario.with_setpoints(options["setpoints"])
            if "initial_state" in options:
                initial = self._check_initial_state(options["initial_state"])
        self.episode_length = self._episode_length(scenario)
        self.scenario = scenario
        self.instance = scenario.instantiate(self.np_random, self.params)
        self.t = 0.0
        self._done = None
        load0 = self.instance.load_at(0.0)
        r0 = self._setpoints(0.0)
        if initial is None:
            x, u, note = initial_steady_state(self.plant, load0, r0["LTB131"])
            self.initial_action = np.array([u[0], u[1], u[2] / BAR])
            if note.startswith("not steady"):
                warnings.warn(f"CryoColdBox reset: {note}", UserWarning, stacklevel=2)
        else:
            x, self.initial_action = initial
            note = "given"
        self._x = np.array(x, dtype=float)
        self._u = plant_input(self.initial_action)
        self.sim.reset_jacobian()
        tags = self._out(self._x, self._u, load0)[0]
        self._history = {k: [] for k in HISTORY_KEYS}
        if self.render_mode is not None:
            self._record(tags, load0, r0)
        obs = self._observe(tags, r0, load0)
        info = {
            "time": 0.0,
            "initial_action": self.initial_action.astype(np.float32),
            "initial_state_note": note,
            "setpoints": r0,
            "load": load0,
            "scenario": self.scenario.name,
        }
        if self.info_level == "full":
            info["observation"] = dict(zip(self.observation_names, obs.astype(float).tolist()))
            info["tags"] = dict(zip(self.tag_names, tags.tolist()))
        return obs, info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply ``action`` for dt seconds; see the module docstring for the return values."""
        self._begin_step(action)
        sim = self.sim
        sim.reset_jacobian()  # W^-1 at the new input, reused within the step
        while (h := self._next_substep()) is not None:
            x_new, h, bath_limit = sim.step_in_bath_range(self._x, self._u, self._load(self.t), h)
            if self._advance(x_new, h, bath_limit):
                self._add_grid_cost(self._y(self._x, self._u, self._load(self.t))[0])
        tags, y, _v, xdot, margins, resid, _e = self._out(self._x, self._u, self._load(self.t))
        return self._end_step(tags, y, xdot, margins, float(resid[0]))

    # -- one control step in phases (shared with the batched env, ``envs/vector.py``) ----
    def _begin_step(self, action: Any) -> None:
        """Check the action and the episode, hold the (clipped) input for the step."""
        if self._x is None:
            raise RuntimeError("call reset() before step()")
        if self._done is not None:
            raise RuntimeError(
                f"the episode has ended ({self._done}) at t = {self.t:g} s: call reset() "
                "before stepping again"
            )
        a = self._check_action(action)
        clipped = clip_action(a)  # a is finite
        self._action_clipped = bool((clipped != a).any())
        self._applied = clipped
        self._u = plant_input(clipped)
        self._t_end = self.t + self.dt
        self._grid_rows: list[list[float]] = []
        self._step_cost = 0.0
        self._reason: str | None = None
        self._grid_pending = False

    def _next_substep(self) -> float | None:
        """The next integration sub-step [s] (at most sim_dt, stopping at the end of the
        control step and at every cost-grid instant), or None when the step is done."""
        if self._reason is not None or self.t >= self._t_end - 1e-9:
            return None
        return substep_lengths(self.t, self._t_end, self.sim_dt, math.floor, min)

    def _advance(self, x_new: np.ndarray, h: float, bath_limit: str | None) -> bool:
        """Take the sub-step's result (state after h [s], or the bath limit it stopped
        at); True when the regulated outputs y are wanted now for the cost grid (a grid
        instant before the end of the control step: the one at the end is scored from
        the end-of-step outputs)."""
        self.t += h
        if not np.isfinite(x_new).all():
            self._reason = "integrator_failure"
            return False
        self._x = x_new
        if bath_limit is not None:  # stopped where the bath emptied or filled
            self._reason = bath_limit
            return False
        on_grid = on_cost_grid(self.t, round, abs)
        if on_grid and self.t >= self._t_end - 1e-9:
            self._grid_pending = True
            return False
        return on_grid

    def _add_grid_cost(self, y: np.ndarray) -> None:
        """One cost-grid row (t, J_S1..J_S4) from the regulated outputs y at time t."""
        J = costs.stage_costs(self._y_dict(y), self._setpoints(self.t))
        row = [round(self.t, 9), J["S1"], J["S2"], J["S3"], J["S4"]]
        self._grid_rows.append(row)
        self._step_cost += ((row[1] + row[2]) + row[3]) + row[4]  # as grid_row_costs

    def _end_step(
        self,
        tags: np.ndarray,
        y: np.ndarray,
        xdot: np.ndarray,
        margins: np.ndarray,
        coupling_residual: float,
    ) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Finish the control step from the plant outputs at its end (``plant.tag_names``
        tags, y, xdot, property margins, coupling residual): costs, episode end,
        observation, info."""
        if self._grid_pending:
            self._add_grid_cost(y)
        load = self._load(self.t)
        r = self._setpoints(self.t)
        margin = float(margins.min())
        if math.isnan(margin):  # a NaN margin comes from an out-of-domain query
            margin = float(min_margins(margins.reshape(1, -1))[0])
        reason = self._reason
        if reason is None:
            reason = self._termination(float(tags[self._i_level]), xdot, margin)
        terminated = reason is not None
        truncated = (not terminated) and self.t >= self.episode_length - 1e-9
        if terminated or truncated:
            self._done = f"terminated: {reason}" if terminated else "truncated"
        grid_rows = self._grid_rows
        reward = -self.reward_scale * self._step_cost
        if self.render_mode is not None:
            self._record(tags, load, r)
        obs = self._observe(tags, r, load)
        info: dict[str, Any] = {
            "time": self.t,
            "cost_grid": grid_rows,
            "action_clipped": self._action_clipped,
            "applied_action": self._applied.astype(np.float32),
            "setpoints": r,
            "load": load,
            "property_margin": margin,
            "termination_reason": reason,
        }
        if self.info_level == "full":
            tag_map = dict(zip(self.tag_names, tags.tolist()))
            info["tags"] = tag_map
            info["state"] = self._x.copy()
            info["J_s"] = costs.stage_costs(tag_map, r)
            info["M_out_violation"] = max(tag_map["M_out"] - costs.M_OUT_MAX, 0.0)
            info["observation"] = dict(zip(self.observation_names, obs.astype(float).tolist()))
            info["coupling_residual"] = coupling_residual
            info["integrator_ok"] = reason != "integrator_failure"
        if self.render_mode == "human":
            self.render()
        return obs, reward, terminated, truncated, info

    def render(self) -> np.ndarray | None:
        """The recent trajectories as an RGB image (``rgb_array``) or a window (``human``)."""
        if self.render_mode is None:
            gym.logger.warn("render() without render_mode: pass render_mode='rgb_array'")
            return None
        from cryo_gym.envs.render import draw  # matplotlib is imported on first render

        self._fig, image = draw(self._history, self.render_window, self._fig, self.render_mode)
        return image

    def close(self) -> None:
        if self._fig is not None:
            from cryo_gym.envs.render import close_figure

            close_figure(self._fig)
            self._fig = None

    # -- helpers ------------------------------------------------------------------------
    @property
    def state(self) -> np.ndarray:
        """Full plant state (``plant.state_names`` order)."""
        if self._x is None:
            raise RuntimeError("call reset() first")
        return self._x.copy()

    @property
    def state_names(self) -> list[str]:
        return list(self.plant.state_names)

    def snapshot(self) -> PlantSnapshot:
        """The plant now, in plant units (``cryo_gym.envs.snapshot``): for model-based
        controllers, instead of private attributes."""
        if self._x is None:
            raise RuntimeError("call reset() first")
        load = self.instance.load_at(self.t)
        out = self.sim.outputs(self._x, self._u, load)
        return PlantSnapshot(
            t=self.t, x=self._x.copy(),
            x_sub={k: v.copy() for k, v in self.plant.subsystem_states(self._x).items()},
            state_names=tuple(self.plant.state_names), u=self._u.copy(), load=float(load),
            coupling=dict(out.v), tags=dict(out.tags), setpoints=self._setpoints(self.t),
        )  # fmt: skip

    def _y_dict(self, y: np.ndarray) -> dict[str, float]:
        return {n: float(y[i]) for n, i in self._y_index.items()}

    def _check_action(self, action: Any) -> np.ndarray:
        try:
            a = np.asarray(action, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError) as err:
            raise ValueError(f"action must be 3 numbers {ACTION_NAMES}, got {action!r}") from err
        if a.shape != (3,):
            raise ValueError(f"action must have 3 entries {ACTION_NAMES}, got shape {a.shape}")
        if np.isfinite(a).all():
            return a
        for i, v in enumerate(a):
            if not math.isfinite(v):
                unit = _UNIT_WORDS.get(ACTION_UNITS[i], ACTION_UNITS[i])
                raise ValueError(
                    f"action[{i}] ({ACTION_NAMES[i]}, {unit}) is {v}: must be finite, in "
                    f"[{ACTION_LOW[i]:g}, {ACTION_HIGH[i]:g}]"
                )
        return a

    def _load(self, t: float) -> float:
        """NCR22_w [W] at t [s] (the last lookup is kept: a step asks several times)."""
        last = self._last_load
        if last is not None and last[0] == t and last[1] is self.instance:
            return last[2]
        load = self.instance.load_at(t)
        self._last_load = (t, self.instance, load)
        return load

    def _setpoints(self, t: float) -> dict[str, float]:
        """The desired set-points at t [s] (the last lookup is kept: a step asks at its
        end twice)."""
        last = self._last_setpoints
        if last is not None and last[0] == t and last[1] is self.instance:
            return dict(last[2])
        r = self.instance.setpoint_at(t)
        self._last_setpoints = (t, self.instance, r)
        return dict(r)

    def _observe(self, tags: np.ndarray, r: dict[str, float], load: float) -> np.ndarray:
        meas = tags[self._i_measured]
        if self.observation_noise > 0:
            meas = meas + self.observation_noise * self._noise_std * self.np_random.standard_normal(
                meas.size
            )
        values = [*meas, *(r[k] for k in SETPOINT_NAMES)]
        if self.observe_load:
            values.append(load)
        return np.array(values, dtype=np.float32)  # not clipped: the bounds contain the values

    def _termination(self, level: float, xdot: np.ndarray, margin: float) -> str | None:
        """Why the plant has left its physical domain at the end of a step, or None."""
        if not np.isfinite(xdot).all():  # the checks of termination_codes, in its order
            return TERMINATION_REASONS[0]
        if not margin >= -DOMAIN_TOLERANCE:
            return TERMINATION_REASONS[1]
        if level <= 0.0:
            return TERMINATION_REASONS[2]
        if level >= 100.0:
            return TERMINATION_REASONS[3]
        return None

    def _record(self, tags: np.ndarray, load: float, r: dict[str, float]) -> None:
        h = self._history
        h["t"].append(self.t)
        for k in ("LTB131", "TTb108", "TTb130", "M_out"):
            h[k].append(float(tags[self._tag_index[k]]))
        a = np.array([self._u[0], self._u[1], self._u[2] / BAR])
        for i, k in enumerate(ACTION_NAMES):
            h[k].append(float(a[i]))
        h["NCR22_w"].append(load)
        for k in SETPOINT_NAMES:
            h[f"r_{k}"].append(r[k])

    def _check_initial_state(self, given: Any) -> tuple[np.ndarray, np.ndarray] | None:
        """None, or (x, action) from a state vector or {"x": state, "action": action}."""
        if given is None:
            return None
        n = len(self.plant.state_names)
        a = REFERENCE_ACTION.copy()
        if isinstance(given, Mapping):
            unknown = set(given) - {"x", "action"}
            if unknown or "x" not in given:
                raise ValueError(
                    f"initial_state: expected a state vector or {{'x': state, 'action': "
                    f"[CV155, NCR22_a, DeltaP156]}}, got keys {sorted(given)}"
                )
            x, a = given["x"], given.get("action", a)
        else:
            x = given
        try:
            x = np.asarray(x, dtype=float)
            a = np.asarray(a, dtype=float)
        except (TypeError, ValueError) as err:
            raise ValueError(f"initial_state: expected numbers ({err})") from err
        if x.shape != (n,) or not np.all(np.isfinite(x)):
            raise ValueError(
                f"initial_state must be a finite state vector of {n} entries "
                f"(env.unwrapped.state_names), got shape {x.shape}"
            )
        if a.shape != (3,) or not np.all(np.isfinite(a)):
            raise ValueError(f"initial_state['action'] must be 3 finite entries {ACTION_NAMES}")
        return x, np.clip(a, ACTION_LOW, ACTION_HIGH)
