"""CryoColdBox-v0: the 4.5 K cold box of a 400 W helium refrigerator as a Gymnasium env.

## Description
The cold end of the refrigerator (Joule-Thomson cycle: JT valve CV155, helium bath with
level LTB131 and heater NCR22; Brayton cycle: NEF2, NEF34, turbine T1, valve CV156 driven
through its pressure drop DeltaP156 by an inner PI loop), simulated by the coupled plant of
``cryo_gym.plant`` with real helium properties. A heat load NCR22_w(t) from the scenario
disturbs the bath; the agent holds LTB131, TTb108 and TTb130 at their set-points and keeps
the return flow M_out under 0.07 kg/s. The control period is ``dt``; inside ``step`` the
plant integrates in sub-steps of at most ``sim_dt`` that also stop at every instant of the
1 s cost grid. The step's rules are written once, in ``envs/control_step.py``: this env is
a ``ControlStep`` of one plant, the batched ``CryoColdBoxVectorEnv`` one of K.

## Action Space
``Box(3,)`` float32, physical units:

| index | input | unit | range |
|---|---|---|---|
| 0 | CV155 JT valve opening | % | [0, 100] |
| 1 | NCR22_a heater power | W | [0, 55] |
| 2 | DeltaP156 set-point of the CV156 PI loop | bar | [0, 12] |

A NaN or infinite entry (or booleans) raises ValueError naming it; an out-of-range action
is clipped and ``info["action_clipped"]`` is True. ``CryoColdBoxNormalized-v0``
(``envs/wrappers.py``) takes actions in [-1, 1]^3 through Gymnasium's ``RescaleAction``.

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
``-reward_scale * N_sim * J_c_cl``. With ``reward_transform="bounded"`` the reward is
``-x / (1 + x)`` of that magnitude x (``control_step.bounded_reward``): in (-1, 0], about
``-x`` while x is small (the default of ``CryoColdBoxNormalized-v0``). Neither changes
J_c_cl, which the cost grid gives. A step that leaves the domain returns the last finite
observation and a finite reward, that of its instants whose stage costs are finite (an
instant outside the property domain is not scored); no observation, reward or info value
is ever NaN or infinite (``control_step``, rule 6). ``info["J_s"]`` has the stage costs
at the end of the step, ``info["cost_grid"]`` the (t, J_S1..J_S4) rows of the step.

## Starting State
A steady state at the scenario's t = 0 load and LTB131 set-point: CV155 55 %, DeltaP156 at
the reference drop, the heater solving for the level (else CV155 solving with the heater at
its nearest bound); ``info["initial_action"]`` is the input that holds it. A load that no
input holds (above about 430 W) starts at the steady state of the largest held load, with a
UserWarning and ``info["initial_state_note"]`` saying so. ``initial_state`` may instead
give a state vector, or {"x": state, "action": initial action}: it must be finite and a
state the plant can start from (every property query inside the tables, 0 < LTB131 <
100 %), else ValueError says what is wrong. ``reset(options=...)``
takes ``scenario``, ``setpoints`` and ``initial_state`` for that episode only; other keys
raise ValueError.

## Episode End
``terminated``: the plant leaves its physical domain: bath empty (LTB131 <= 0) or full of
liquid (LTB131 >= 100), a helium-property query outside the tables, or a non-finite state
(integrator failure); ``info["termination_reason"]`` says which. ``truncated``: the end of
the episode (``episode_length``, default the scenario's duration); a length that is not a
multiple of dt ends exactly at it (the last control step is shorter). After either,
``step`` raises RuntimeError until ``reset()`` (nothing is integrated past the end).

## Arguments
scenario (name, YAML/TOML path or Scenario; default "paper-pulses"), dt (control period
[0.01, 600] s; default 2.0), episode_length ([dt, 1e6] s; default the scenario's duration),
setpoints (dict overriding the scenario's: a number, a [[t, value], ...] profile or
"reference"), observation_noise (multiple of SENSOR_NOISE_STD in [0, 10], default 0),
observe_load (bool), initial_state, reward_scale ((0, 1e6], default 1.0),
reward_transform ("linear", the default, or "bounded"; see Rewards), sim_dt (max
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
from dataclasses import replace
from typing import Any

import gymnasium as gym
import numpy as np

from cryo_gym.envs.control_step import (
    ACTION_HIGH,
    ACTION_LOW,
    ACTION_NAMES,
    ACTION_UNITS,
    TERMINATION_REASONS,
    ControlStep,
    StepSettings,
    check_action,
    clip_action,
    grid_row_costs,
    grid_stage_costs,
    min_margins,
    observations,
    on_cost_grid,
    plant_input,
    step_info,
    substep_lengths,
    termination_codes,
)
from cryo_gym.envs.errors import ResetNeeded
from cryo_gym.envs.render import HISTORY_KEYS
from cryo_gym.envs.snapshot import PlantSnapshot
from cryo_gym.fileio import quote
from cryo_gym.numerics.buffers import Buffered
from cryo_gym.parameters import BAR, PlantParams
from cryo_gym.plant import DOMAIN_TOLERANCE, shared_plant
from cryo_gym.scenarios import SETPOINT_NAMES, SETPOINT_RANGES, Scenario, get_scenario
from cryo_gym.scenarios.base import LOAD_RANGE
from cryo_gym.signals import (
    MEASURED_TAGS,
    OBSERVATION_BOUNDS,
    OBSERVATION_NOISE_RANGE,
    REFERENCE_ACTION,
    SENSOR_NOISE_STD,
)
from cryo_gym.simulator import PlantSimulator
from cryo_gym.steady_state import initial_steady_state
from cryo_gym.validation import flag, integer, real

RESET_OPTIONS = ("scenario", "setpoints", "initial_state")
INFO_LEVELS = ("full", "minimal")
REWARD_TRANSFORMS = ("linear", "bounded")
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


def _checked_noise(value: Any) -> float:
    return real("observation_noise", value, *OBSERVATION_NOISE_RANGE, example=1.0)


def _checked_reward_scale(value: Any) -> float:
    return real("reward_scale", value, 0.0, 1e6, lo_open=True, example=1.0)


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
        reward_transform: str = "linear",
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
            raise ValueError(f"info_level must be one of {INFO_LEVELS}, got {quote(info_level)}")
        self.info_level = info_level
        self.dt = real("dt", dt, 0.01, 600.0, "s", example=2.0)
        self.sim_dt = real("sim_dt", sim_dt, 0.01, 10.0, "s", example=1.0)
        if setpoints is not None and not isinstance(setpoints, Mapping):
            raise ValueError(f"setpoints must be a dict of set-points, got {quote(setpoints)}")
        self.setpoint_override = dict(setpoints or {})
        self._episode_length_arg = episode_length
        self._base_scenario = get_scenario(scenario).with_setpoints(self.setpoint_override)
        self.scenario = self._base_scenario
        self.episode_length = self._episode_length(self.scenario)
        observation_noise = _checked_noise(observation_noise)
        self.observe_load = flag("observe_load", observe_load)
        reward_scale = _checked_reward_scale(reward_scale)
        if reward_transform not in REWARD_TRANSFORMS:
            raise ValueError(
                f"reward_transform must be one of {list(REWARD_TRANSFORMS)}, "
                f"got {reward_transform!r}"
            )
        self.reward_transform = reward_transform
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, "
                f"got {quote(render_mode)}"
            )
        self.render_mode = render_mode
        self.render_window = real(
            "render_window", render_window, 0.0, 1e6, "s", lo_open=True, example=1800.0
        )
        if jacobian_every is not None:
            jacobian_every = integer("jacobian_every", jacobian_every, 1, 100_000)

        self.jacobian_every = jacobian_every
        self.settings = StepSettings(
            dt=self.dt, sim_dt=self.sim_dt, jacobian_every=self._w_every(),
            reward_scale=reward_scale, reward_transform=reward_transform,
            observation_noise=observation_noise, observe_load=self.observe_load,
            all_tags=info_level == "full",
        )  # fmt: skip
        self._build_simulator()
        self._base_initial = self._check_initial_state(initial_state)
        self.initial_state = initial_state
        self.tag_names = list(self.plant.tag_names)
        self._i_measured = np.array([self.tag_names.index(n) for n in MEASURED_TAGS])
        self.observation_names = [*MEASURED_TAGS, *(f"{k}_sp" for k in SETPOINT_NAMES)]
        if self.observe_load:
            self.observation_names.append("NCR22_w")
        bounds = {
            **OBSERVATION_BOUNDS, "NCR22_w": LOAD_RANGE,
            **{f"{k}_sp": v for k, v in SETPOINT_RANGES.items()},
        }  # fmt: skip
        lo = [bounds[n][0] for n in self.observation_names]
        hi = [bounds[n][1] for n in self.observation_names]
        self.observation_space = gym.spaces.Box(
            np.array(lo, np.float32), np.array(hi, np.float32), dtype=np.float32
        )
        self.action_space = gym.spaces.Box(
            ACTION_LOW.astype(np.float32), ACTION_HIGH.astype(np.float32), dtype=np.float32
        )
        # the plant as one row of a ControlStep (its own, built at the first reset, or a
        # batched env's, ``attach``)
        self._kernel: ControlStep | None = None
        self._row, self._rows = 0, np.array([0])
        self._started = False  # reset() has been called
        self._history: dict[str, list[float]] = {}
        self._fig = None

    def _build_simulator(self) -> None:
        """The plant, its simulator and outputs (CasADi buffers: rebuilt, never copied or
        pickled), for resets and snapshots; the steps are the ControlStep's."""
        self.plant = shared_plant(self.params)
        self.sim = PlantSimulator(self.plant, self.sim_dt, jacobian_every=self._w_every())
        self._out = Buffered(self.plant.fast_outputs)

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

    @property
    def reward_scale(self) -> float:
        """The reward's factor on the summed stage costs (settable; for a plant of a batched
        env, that of every plant)."""
        return self._step_settings().reward_scale

    @reward_scale.setter
    def reward_scale(self, value: float) -> None:
        self._update_settings(reward_scale=_checked_reward_scale(value))

    @property
    def observation_noise(self) -> float:
        """The sensor noise, a multiple of ``SENSOR_NOISE_STD`` (settable, as
        ``reward_scale``)."""
        return self._step_settings().observation_noise

    @observation_noise.setter
    def observation_noise(self, value: float) -> None:
        self._update_settings(observation_noise=_checked_noise(value))

    def _step_settings(self) -> StepSettings:
        return self.settings if self._kernel is None else self._kernel.settings

    def _update_settings(self, **changes: Any) -> None:
        self.settings = replace(self.settings, **changes)
        if self._kernel is not None:
            self._kernel.settings = replace(self._kernel.settings, **changes)

    def attach(self, kernel: ControlStep, row: int) -> None:
        """Run this env as plant ``row`` of ``kernel`` (a batched env's ``ControlStep``,
        built with this env's ``settings`` but for the map of its calls): its resets start
        that row, its state and time are that row's, ``step`` steps that row alone."""
        ours = self.settings
        same = replace(kernel.settings, parallel=ours.parallel, threads=ours.threads)
        if replace(same, jacobian_across_steps=False) != ours:
            raise ValueError("attach: the ControlStep's settings are not this env's")
        self._kernel, self._row, self._rows = kernel, int(row), np.array([int(row)])

    @property
    def kernel(self) -> ControlStep:
        """The ``ControlStep`` this env is a row of (its own until ``attach``)."""
        if self._kernel is None:
            self._kernel = ControlStep(self.plant, 1, self.settings)
        return self._kernel

    # -- copy and pickle ----------------------------------------------------------------
    def __getstate__(self) -> dict[str, Any]:
        """Everything but the plant, the simulator's CasADi buffers and the figure; the
        copy rebuilds them (a step starts by re-evaluating W^-1, so it continues the same
        trajectory)."""
        state = self.__dict__.copy()
        for key in ("plant", "sim", "_out", "_fig"):
            state.pop(key, None)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._fig = None
        self._build_simulator()
        if self._kernel is not None and not self._kernel.built:  # a batched env's: once
            self._kernel.build(self.plant)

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
                raise ValueError(f"reset options must be a dict, got {quote(options)}")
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
        load0 = self.instance.load_at(0.0)
        r0 = self.instance.setpoint_at(0.0)
        if initial is None:
            x, u, note = initial_steady_state(self.plant, load0, r0["LTB131"])
            self.initial_action = np.array([u[0], u[1], u[2] / BAR])
            if note.startswith("not steady"):
                warnings.warn(f"CryoColdBox reset: {note}", UserWarning, stacklevel=2)
        else:
            x, self.initial_action = initial
            note = "given"
        u0 = plant_input(self.initial_action)
        self.kernel.start(self._row, x, u0, self.episode_length, self.instance, self.np_random)
        self._started = True
        tags = self._out(x, u0, load0)[0]
        self.kernel.remember(self._row, tags)
        self._history = {k: [] for k in HISTORY_KEYS}
        if self.render_mode is not None:
            self._record(self.tag_names, tags, load0, r0)
        r = np.array([[r0[k] for k in SETPOINT_NAMES]])
        load = np.array([load0]) if self.observe_load else None
        meas = tags[self._i_measured][None]
        obs = observations(meas, r, load, self.observation_noise, [self.np_random])[0]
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
        self._check_running()
        a = check_action(action)
        kernel = self._kernel  # (reset() has built it)
        step = kernel.step(self._rows, a[None], every=kernel.n == 1)
        info = step_info(step, 0)
        if self.render_mode is not None:
            self._record(step.tag_names, step.tags[0], info["load"], info["setpoints"])
        if self.render_mode == "human":
            self.render()
        return (
            step.obs[0],
            float(step.reward[0]),
            bool(step.terminated[0]),
            bool(step.truncated[0]),
            info,
        )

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
            import matplotlib.pyplot as plt

            plt.close(self._fig)
            self._fig = None

    # -- helpers ------------------------------------------------------------------------
    @property
    def t(self) -> float:
        """Simulated time of the episode [s]."""
        return float(self.kernel.T[self._row])

    @property
    def state(self) -> np.ndarray:
        """Full plant state (``plant.state_names`` order)."""
        if not self._started:
            raise RuntimeError("call reset() first")
        return self.kernel.X[self._row].copy()

    @property
    def state_names(self) -> list[str]:
        return list(self.plant.state_names)

    def snapshot(self) -> PlantSnapshot:
        """The plant now, in plant units (``cryo_gym.envs.snapshot``): for model-based
        controllers, instead of private attributes."""
        if not self._started:
            raise RuntimeError("call reset() first")
        t, x, u = self.t, self.kernel.X[self._row].copy(), self.kernel.U[self._row].copy()
        load = self.instance.load_at(t)
        out = self.sim.outputs(x, u, load)
        return PlantSnapshot(
            t=t, x=x, x_sub={k: v.copy() for k, v in self.plant.subsystem_states(x).items()},
            state_names=tuple(self.plant.state_names), u=u, load=float(load),
            coupling=dict(out.v), tags=dict(out.tags), setpoints=dict(self.instance.setpoint_at(t)),
        )  # fmt: skip

    def _check_running(self) -> None:
        """:class:`~cryo_gym.envs.errors.ResetNeeded` (a RuntimeError) before the first
        reset and after the episode's end."""
        if not self._started:
            raise ResetNeeded("call reset() before step()")
        ended = self._kernel.ended[self._row]
        if ended is not None:
            raise ResetNeeded(
                f"the episode has ended ({ended}) at t = {self.t:g} s: call reset() "
                "before stepping again"
            )

    def _record(self, names: Any, tags: np.ndarray, load: float, r: Mapping[str, float]) -> None:
        """The render history's row now: tags (values of the tags ``names``), the action
        held, the load [W] and the set-points."""
        h, u = self._history, self.kernel.U[self._row]
        h["t"].append(self.t)
        for k in ("LTB131", "TTb108", "TTb130", "M_out"):
            h[k].append(float(tags[names.index(k)]))
        a = np.array([u[0], u[1], u[2] / BAR])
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
        a = np.clip(a, ACTION_LOW, ACTION_HIGH)
        self._check_in_domain(x, a)
        return x, a

    def _check_in_domain(self, x: np.ndarray, a: np.ndarray) -> None:
        """ValueError unless the plant at state x with action a is inside its physical
        domain: every helium-property query inside the tables, a finite right-hand side and
        outputs, the bath two-phase with 0 < LTB131 < 100 % (the start of an episode must be
        a state the env can step; the scenario's load at t = 0 is assumed)."""
        load = float(self._base_scenario.load[0][1])
        out = self.sim.outputs(x, plant_input(a), load)
        values = np.array([*out.tags.values(), *out.xdot])
        problems = []
        if not np.all(np.isfinite(values)):
            problems.append("non-finite outputs or derivatives")
        if not out.margin >= -DOMAIN_TOLERANCE:
            bad = [k for k, m in self.plant.margins(x, plant_input(a), load).items()
                   if not m >= -DOMAIN_TOLERANCE]  # fmt: skip
            problems.append(f"helium properties outside their tables at {bad[:5]}")
        level = out.tags.get("LTB131", float("nan"))
        if not 0.0 < level < 100.0:
            problems.append(f"bath level LTB131 {level:.4g} % not in (0, 100) %")
        if problems:
            raise ValueError(
                "initial_state is not a state the plant can start from: "
                + "; ".join(problems)
                + " (start from a state of env.unwrapped.state, or leave initial_state unset)"
            )


# names kept importable from here: the step's rules live in envs/control_step.py, the
# observation's tags, noise and bounds in cryo_gym.signals
__all__ = [
    "ACTION_HIGH",
    "ACTION_LOW",
    "ACTION_NAMES",
    "ACTION_UNITS",
    "INFO_FULL_KEYS",
    "INFO_LEVELS",
    "INFO_MINIMAL_KEYS",
    "MEASURED_TAGS",
    "OBSERVATION_BOUNDS",
    "RESET_OPTIONS",
    "SENSOR_NOISE_STD",
    "TERMINATION_REASONS",
    "CryoColdBoxEnv",
    "clip_action",
    "grid_row_costs",
    "grid_stage_costs",
    "min_margins",
    "on_cost_grid",
    "plant_input",
    "substep_lengths",
    "termination_codes",
]
