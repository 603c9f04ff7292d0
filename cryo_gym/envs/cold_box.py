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
``info["action_clipped"]`` is True. ``NormalizedActions`` maps [-1, 1]^3 to these ranges.

## Observation Space
``Box(11,)`` (or 12 with ``observe_load=True``) float32, SI units, in ``OBSERVATION_NAMES``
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
set-points); the true load is not observed by default.

## Rewards
``-reward_scale * sum over the cost-grid instants inside the step of sum_s J_s`` with the
paper's stage costs (``cryo_gym.costs``). Over an episode the rewards sum to
``-reward_scale * N_sim * J_c_cl``. ``info["J_s"]`` has the stage costs at the end of the
step, ``info["cost_grid"]`` the (t, J_S1..J_S4) rows of the step.

## Starting State
A steady state at the scenario's t = 0 load and LTB131 set-point: CV155 55 %, DeltaP156 at
the reference drop, the heater solving for the level (else CV155 solving with the heater at
its nearest bound); ``info["initial_action"]`` is the input that holds it. ``initial_state``
may instead give a state vector, or {"x": state, "action": initial action}.

## Episode End
``terminated``: the plant leaves its physical domain: bath empty (LTB131 <= 0) or full of
liquid (LTB131 >= 100), a helium-property query outside the tables, or a non-finite state
(integrator failure); ``info["termination_reason"]`` says which. ``truncated``: the end of
the episode (``episode_length``, default the scenario's duration).

## Arguments
scenario (name, YAML/TOML path or Scenario; default "paper-pulses"), dt (control period,
s; default 2.0), episode_length (s), setpoints (dict overriding the scenario's, constant
values), observation_noise (multiple of SENSOR_NOISE_STD, default 0), observe_load (bool),
initial_state, reward_scale (default 1.0), sim_dt (max integration sub-step, default 1.0
s), jacobian_every (ROS2 W^-1 reuse in sub-steps; default None: once per control step,
i.e. every ceil(dt / sim_dt) sub-steps of the same size), render_mode (None, "rgb_array",
"human"),
render_window (s of history drawn, default 1800).
"""

from __future__ import annotations

import math
from functools import cache
from typing import Any

import gymnasium as gym
import numpy as np

from cryo_gym import costs
from cryo_gym.envs.snapshot import PlantSnapshot
from cryo_gym.parameters import BAR, PlantParams
from cryo_gym.plant import ColdBoxPlant, in_domain
from cryo_gym.scenarios import SETPOINT_NAMES, Scenario, get_scenario
from cryo_gym.simulator import PlantSimulator
from cryo_gym.steady_state import SteadyStateError, solve_steady_state

ACTION_NAMES = ("CV155", "NCR22_a", "DeltaP156")
ACTION_UNITS = ("%", "W", "bar")
ACTION_LOW = np.array([0.0, 0.0, 0.0])
ACTION_HIGH = np.array([100.0, 55.0, 12.0])
MEASURED_TAGS = ("LTB131", "TTb108", "TTb130", "M_out", "PTb207", "PTb218", "TTb128", "Feb150")
SENSOR_NOISE_STD = {  # one sensor standard deviation, SI
    "LTB131": 0.1, "TTb108": 0.01, "TTb130": 0.01, "M_out": 1e-4,
    "PTb207": 200.0, "PTb218": 50.0, "TTb128": 0.01, "Feb150": 1e-4,
}  # fmt: skip
_OBS_BOUNDS = {
    "LTB131": (0.0, 100.0), "TTb108": (0.0, 100.0), "TTb130": (0.0, 100.0),
    "M_out": (0.0, 1.0), "PTb207": (0.0, 3.0e6), "PTb218": (0.0, 5.0e5),
    "TTb128": (0.0, 100.0), "Feb150": (0.0, 1.0), "NCR22_w": (0.0, 2000.0),
}  # fmt: skip
REFERENCE_DP156 = 0.7212 * BAR  # Pa, DeltaP156 of the reference operating point


@cache
def _plant(params: PlantParams) -> ColdBoxPlant:
    return ColdBoxPlant(params, cv156_mode="pi")


_STEADY_CACHE: dict[tuple, tuple[np.ndarray, np.ndarray, str]] = {}


def _initial_steady_state(plant: ColdBoxPlant, load: float, level: float) -> tuple:
    """(x, u [plant units], note) of the starting steady state; cached per (load, level)."""
    key = (id(plant), round(load, 9), round(level, 9))
    if key in _STEADY_CACHE:
        return _STEADY_CACHE[key]
    inputs = {"CV155": 55.0, "DeltaP156": REFERENCE_DP156}
    try:
        ss = solve_steady_state(plant, inputs, load=load, level=level, solve_for="heater")
        heater = float(ss.u[1])
        note = "steady (heater holds the level)"
        if not 0.0 <= heater <= 55.0:
            bound = min(max(heater, 0.0), 55.0)
            ss = solve_steady_state(
                plant, {**inputs, "NCR22_a": bound}, load=load, level=level, solve_for="cv155"
            )
            note = f"steady (CV155 holds the level, heater at {bound:g} W)"
            if not 0.0 <= ss.u[0] <= 100.0:
                raise SteadyStateError("CV155 out of range")
    except SteadyStateError:
        ss = solve_steady_state(plant, inputs, level=level, solve_for="load")
        note = f"not steady: no input holds {load:.1f} W; started where {ss.d[0]:.1f} W is held"
    _STEADY_CACHE[key] = (ss.x.copy(), ss.u.copy(), note)
    return _STEADY_CACHE[key]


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
    ) -> None:
        self.scenario = get_scenario(scenario)
        _positive("dt", dt, 0.01, 600.0)
        _positive("sim_dt", sim_dt, 0.01, 10.0)
        self.dt = float(dt)
        self.sim_dt = float(sim_dt)
        self.episode_length = float(
            self.scenario.duration if episode_length is None else episode_length
        )
        _positive("episode_length", self.episode_length, self.dt, 1e6)
        if not (math.isfinite(observation_noise) and observation_noise >= 0):
            raise ValueError(f"observation_noise must be >= 0, got {observation_noise}")
        if not (math.isfinite(reward_scale) and reward_scale > 0):
            raise ValueError(f"reward_scale must be > 0, got {reward_scale}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}")
        self.setpoint_override = dict(setpoints or {})
        bad = set(self.setpoint_override) - set(SETPOINT_NAMES)
        if bad:
            raise ValueError(f"setpoints: unknown names {sorted(bad)}; use {SETPOINT_NAMES}")
        self.observation_noise = float(observation_noise)
        self.observe_load = bool(observe_load)
        self.initial_state = initial_state
        self.reward_scale = float(reward_scale)
        self.render_mode = render_mode
        self.render_window = float(render_window)

        self.plant = _plant(params or PlantParams())
        if jacobian_every is None:
            jacobian_every = max(1, math.ceil(self.dt / self.sim_dt - 1e-9))
        self.sim = PlantSimulator(self.plant, self.sim_dt, jacobian_every=jacobian_every)
        self.tag_names = list(self.plant.tag_names)
        self._tag_index = {n: i for i, n in enumerate(self.tag_names)}
        self._y_index = {n: i for i, n in enumerate(self.plant.y_names)}
        self.observation_names = [*MEASURED_TAGS, *(f"{k}_sp" for k in SETPOINT_NAMES)]
        if self.observe_load:
            self.observation_names.append("NCR22_w")
        lo = [_OBS_BOUNDS[n.removesuffix("_sp")][0] for n in self.observation_names]
        hi = [_OBS_BOUNDS[n.removesuffix("_sp")][1] for n in self.observation_names]
        self.observation_space = gym.spaces.Box(
            np.array(lo, np.float32), np.array(hi, np.float32), dtype=np.float32
        )
        self.action_space = gym.spaces.Box(
            ACTION_LOW.astype(np.float32), ACTION_HIGH.astype(np.float32), dtype=np.float32
        )
        self._noise_std = np.array([SENSOR_NOISE_STD[n] for n in MEASURED_TAGS])
        self._x: np.ndarray | None = None
        self._history: dict[str, list[float]] = {}
        self._fig = None

    # -- gymnasium API ------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode: draw the scenario (seeded), start from the steady state."""
        super().reset(seed=seed)
        self.instance = self.scenario.instantiate(self.np_random)
        self.t = 0.0
        load0 = self.instance.load_at(0.0)
        r0 = self._setpoints(0.0)
        if self.initial_state is None:
            x, u, note = _initial_steady_state(self.plant, load0, r0["LTB131"])
            self.initial_action = np.array([u[0], u[1], u[2] / BAR])
        else:
            x, self.initial_action, note = self._given_initial_state(self.initial_state)
        self._x = np.array(x, dtype=float)
        self._u = self._plant_input(self.initial_action)
        self.sim.reset_jacobian()
        tags = self.sim.tags_array(self._x, self._u, load0)
        self._history = {k: [] for k in ("t", "LTB131", "TTb108", "TTb130", "M_out", "CV155",
                                         "NCR22_a", "DeltaP156", "NCR22_w", "r_LTB131",
                                         "r_TTb108", "r_TTb130")}  # fmt: skip
        self._record(tags, load0, r0)
        obs, obs_map = self._observe(tags, r0, load0)
        info = {
            "time": 0.0,
            "initial_action": self.initial_action.astype(np.float32),
            "initial_state_note": note,
            "observation": obs_map,
            "tags": dict(zip(self.tag_names, tags.tolist())),
            "setpoints": r0,
            "load": load0,
            "scenario": self.scenario.name,
        }
        return obs, info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply ``action`` for dt seconds; see the module docstring for the return values."""
        if self._x is None:
            raise RuntimeError("call reset() before step()")
        a = self._check_action(action)
        clipped = np.clip(a, ACTION_LOW, ACTION_HIGH)
        self._u = self._plant_input(clipped)
        self.sim.reset_jacobian()  # W^-1 at the new input, reused within the step
        t_end = self.t + self.dt
        grid_rows: list[list[float]] = []
        reason = None
        while self.t < t_end - 1e-9:
            next_grid = (math.floor(self.t / costs.COST_GRID_DT + 1e-9) + 1) * costs.COST_GRID_DT
            h = min(self.sim_dt, t_end - self.t, next_grid - self.t)
            load = self.instance.load_at(self.t)
            x_new = self.sim.step(self._x, self._u, load, h)
            self.t += h
            if not np.all(np.isfinite(x_new)):
                reason = "integrator_failure"
                break
            self._x = x_new
            if abs(self.t - round(self.t / costs.COST_GRID_DT) * costs.COST_GRID_DT) < 1e-9:
                y = self.sim.y(self._x, self._u, self.instance.load_at(self.t))
                r = self._setpoints(self.t)
                J = costs.stage_costs(self._y_dict(y), r)
                grid_rows.append([round(self.t, 9), J["S1"], J["S2"], J["S3"], J["S4"]])
        load = self.instance.load_at(self.t)
        out = self.sim.outputs(self._x, self._u, load)
        tags = np.array([out.tags[n] for n in self.tag_names])
        r = self._setpoints(self.t)
        if reason is None:
            reason = self._termination(out)
        terminated = reason is not None
        truncated = (not terminated) and self.t >= self.episode_length - 1e-9
        J_end = costs.stage_costs(out.tags, r)
        reward = -self.reward_scale * float(sum(sum(row[1:]) for row in grid_rows))
        self._record(tags, load, r)
        obs, obs_map = self._observe(tags, r, load)
        info = {
            "time": self.t,
            "tags": out.tags,
            "state": self._x.copy(),
            "J_s": J_end,
            "cost_grid": grid_rows,
            "M_out_violation": max(out.tags["M_out"] - costs.M_OUT_MAX, 0.0),
            "action_clipped": bool(np.any(clipped != a)),
            "applied_action": clipped.astype(np.float32),
            "setpoints": r,
            "load": load,
            "observation": obs_map,
            "coupling_residual": out.coupling_residual,
            "property_margin": out.margin,
            "integrator_ok": reason != "integrator_failure",
            "termination_reason": reason,
        }
        if self.render_mode == "human":
            self.render()
        return obs, reward, terminated, truncated, info

    def render(self) -> np.ndarray | None:
        """The recent trajectories as an RGB image (``rgb_array``) or a window (``human``)."""
        if self.render_mode is None:
            gym.logger.warn("render() without render_mode: pass render_mode='rgb_array'")
            return None
        from cryo_gym.envs.render import draw

        self._fig, image = draw(self._history, self.render_window, self._fig, self.render_mode)
        return image

    def close(self) -> None:
        if self._fig is not None:
            import matplotlib.pyplot as plt

            plt.close(self._fig)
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

    def _check_action(self, action: Any) -> np.ndarray:
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (3,):
            raise ValueError(f"action must have 3 entries {ACTION_NAMES}, got shape {a.shape}")
        for i, v in enumerate(a):
            if not math.isfinite(v):
                raise ValueError(
                    f"action[{i}] ({ACTION_NAMES[i]}, {ACTION_UNITS[i]}) is {v}: must be finite"
                )
        return a

    def _plant_input(self, a: np.ndarray) -> np.ndarray:
        return np.array([a[0], a[1], a[2] * BAR], dtype=float)

    def _setpoints(self, t: float) -> dict[str, float]:
        r = self.instance.setpoint_at(t)
        r.update({k: float(v) for k, v in self.setpoint_override.items()})
        return r

    def _y_dict(self, y: np.ndarray) -> dict[str, float]:
        return {n: float(y[i]) for n, i in self._y_index.items()}

    def _observe(
        self, tags: np.ndarray, r: dict[str, float], load: float
    ) -> tuple[np.ndarray, dict[str, float]]:
        meas = np.array([tags[self._tag_index[n]] for n in MEASURED_TAGS])
        if self.observation_noise > 0:
            meas = meas + self.observation_noise * self._noise_std * self.np_random.standard_normal(
                meas.size
            )
        values = [*meas, *(r[k] for k in SETPOINT_NAMES)]
        if self.observe_load:
            values.append(load)
        obs = np.clip(np.array(values), self.observation_space.low, self.observation_space.high)
        obs = obs.astype(np.float32)
        return obs, dict(zip(self.observation_names, obs.astype(float).tolist()))

    def _termination(self, out: Any) -> str | None:
        level = out.tags["LTB131"]
        if not np.all(np.isfinite(out.xdot)):
            return "integrator_failure"
        if not in_domain(out.margin):
            return "property_domain"
        if level <= 0.0:
            return "bath_empty"
        if level >= 100.0:
            return "bath_overfull"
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

    def _given_initial_state(self, given: Any) -> tuple[np.ndarray, np.ndarray, str]:
        n = len(self.plant.state_names)
        if isinstance(given, dict):
            x = np.asarray(given.get("x"), dtype=float)
            a = np.asarray(given.get("action", [55.0, 0.0, REFERENCE_DP156 / BAR]), dtype=float)
        else:
            x = np.asarray(given, dtype=float)
            a = np.array([55.0, 0.0, REFERENCE_DP156 / BAR])
        if x.shape != (n,) or not np.all(np.isfinite(x)):
            raise ValueError(f"initial_state must be a finite state vector of {n} entries")
        if a.shape != (3,) or not np.all(np.isfinite(a)):
            raise ValueError("initial_state['action'] must be 3 finite entries")
        return x, np.clip(a, ACTION_LOW, ACTION_HIGH), "given"


def _positive(name: str, value: float, lo: float, hi: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and lo <= value <= hi):
        raise ValueError(f"{name} must be in [{lo:g}, {hi:g}] s, got {value!r}")
