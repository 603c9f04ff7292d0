"""One control step of n cold boxes, in arrays: the rules of ``CryoColdBoxEnv.step``.

``ControlStep`` holds n plants (state, input, time, episode end, scenario profiles, W^-1)
and steps any of them by one control period ``dt``. The single env is a ``ControlStep`` of
one plant, the batched env (``envs/vector.py``) one of K, so each rule below is written
once, here, and both give the same bits:

1. **Action.** A non-finite entry raises ValueError naming it (``check_action``); the
   action is clipped to [``ACTION_LOW``, ``ACTION_HIGH``] (``clip_action``) and held as the
   plant input for the step (``plant_input``).
2. **Physics.** Sub-steps of at most ``sim_dt`` that stop at the end of the step and at
   every instant of the 1 s cost grid (``substep_lengths``). ROS2 evaluates W^-1 at the
   step's first sub-step (not with ``jacobian_across_steps``), again when the sub-step
   length changes and after ``jacobian_every`` sub-steps. A sub-step that leaves the
   bath's range (LTB131 < 0 or > 100 %) is redone by bisection up to where the bath
   empties or fills (``PlantSimulator.step_in_bath_range``, from the same W^-1), which
   ends the episode; so does a non-finite state (the last finite state is kept).
3. **Costs.** At each grid instant inside the step, the paper's stage costs J_S1..J_S4 of
   the regulated outputs y against the set-points (``stage_costs``). The instant at the
   step's end is scored from the end-of-step outputs. The reward is -reward_scale times
   their sum, added instant by instant in time order, each instant's S1 to S4 in order
   (``stage_cost_sum``). One plant's few rows are evaluated as Python numbers, a batch's
   as arrays: the same functions and bits (``cryo_gym.costs`` squares numbers and arrays
   alike), but for a NaN M_out, which ``costs.J_S3`` prices 0 as a number, NaN in arrays.
   With ``reward_transform="bounded"`` the reward is ``-x / (1 + x)`` of the linear
   reward's magnitude ``x = reward_scale * cost`` (``bounded_reward``): in (-1, 0], about
   ``-x`` for small costs, near -1 for any large one.
4. **Flags.** Terminated by the first of ``TERMINATION_REASONS``: an integrator failure or
   a bath limit met during the step, then at its end a non-finite xdot, a property margin
   below -DOMAIN_TOLERANCE, LTB131 <= 0 %, LTB131 >= 100 % (``termination_codes``).
   Otherwise truncated when the episode's end is reached (within 1e-9 s).
5. **Observation and info.** The measured tags plus Gaussian sensor noise drawn from each
   plant's own generator, the set-points, and optionally the load (``observations``). The
   single env's info dict (``step_info``) and the batched env's arrays come from the same
   ``StepResult``.
6. **Never a non-finite value.** The outputs at the end of a step that leaves the domain
   can be NaN (a property query outside the tables, an integrator failure). Then the
   plant's observation and tags are its last finite ones (those of the previous step's
   end, or of its reset), a cost-grid instant with a non-finite stage cost is dropped
   (not scored: the plant has no defined outputs there) and the reward is that of the
   step's other instants, and a property margin of a query outside the tables (-inf,
   ``min_margins``) is reported as ``OUT_OF_TABLES_MARGIN`` (``finite_results``). So the
   observation, the reward and every info value are finite on every step.

When every plant steps from the same time (one plant always; a batch reset together), the
times, sub-step lengths and grid checks are Python floats through the scalar forms of the
same functions (the same bits), and y at a grid instant comes with the next sub-step's
call (the batch steps give y at their start state), until a plant leaves its domain.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from cryo_gym import costs
from cryo_gym.components.bath import liquid_level
from cryo_gym.envs.batch_plant import STEP_TAGS, BatchPlant
from cryo_gym.fileio import quote
from cryo_gym.numerics.buffers import Buffered
from cryo_gym.plant import DOMAIN_TOLERANCE, ColdBoxPlant
from cryo_gym.properties.helium import SATURATION_KEYS
from cryo_gym.scenarios import SETPOINT_NAMES
from cryo_gym.scenarios.base import ScenarioInstance
from cryo_gym.scenarios.batch import InstanceBatch
from cryo_gym.signals import ACTION_ORDER, INPUTS, MEASURED_TAGS, SENSOR_NOISE_STD
from cryo_gym.simulator import PlantSimulator

# The action's names, units and ranges, from the one table of inputs (cryo_gym.signals).
ACTION_NAMES = ACTION_ORDER
ACTION_UNITS = tuple(INPUTS[n].action_unit for n in ACTION_ORDER)
ACTION_LOW = np.array([INPUTS[n].lo / INPUTS[n].action_to_plant for n in ACTION_ORDER])
ACTION_HIGH = np.array([INPUTS[n].hi / INPUTS[n].action_to_plant for n in ACTION_ORDER])
_ACTION_TO_PLANT = np.array([INPUTS[n].action_to_plant for n in ACTION_ORDER])
_UNIT_WORDS = {"%": "percent"}  # messages avoid the percent sign (see cryo_gym.validation)
TERMINATION_REASONS = ("integrator_failure", "property_domain", "bath_empty", "bath_overfull")
_NOISE_STD = np.array([SENSOR_NOISE_STD[n] for n in MEASURED_TAGS])
_I_RHO_L, _I_RHO_V = SATURATION_KEYS.index("rho_L"), SATURATION_KEYS.index("rho_V")
_Y_TAGS = ("LTB131", "TTb108", "M_out", "TTb130")  # the regulated outputs (plant.y_names)
OUT_OF_TABLES_MARGIN = -1e6  # the reported margin of a query outside the tables (rule 6)
_FEW = 16  # up to so many entries, Python's comparisons are cheaper than numpy reductions


def _within(a: np.ndarray, lo: float, hi: float, closed: bool = True) -> bool:
    """Whether every entry of a lies in [lo, hi] (``closed``) or (lo, hi); a NaN does not."""
    if a.size <= _FEW:
        v = a.tolist()
        return all(lo <= e <= hi for e in v) if closed else all(lo < e < hi for e in v)
    if closed:
        return bool(a.min() >= lo and a.max() <= hi)
    return bool(a.min() > lo and a.max() < hi)


# -- the rules, as functions of arrays ----------------------------------------------------
def check_action(action: Any) -> np.ndarray:
    """``action`` as 3 float64 numbers (CV155 %, NCR22_a W, DeltaP156 bar), from any array
    or sequence that holds exactly 3 numbers (shape (3,), or (1, 3) as a batched policy
    returns it); ValueError for booleans, complex numbers, another number of entries or a
    non-finite entry (naming it, its unit and its range)."""
    if np.iscomplexobj(action):  # the imaginary parts would be dropped
        raise ValueError(f"action must be 3 real numbers {ACTION_NAMES}, got {quote(action)}")
    if _is_boolean(action):
        raise ValueError(f"action must be 3 numbers {ACTION_NAMES}, got booleans {quote(action)}")
    try:
        a = np.asarray(action, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as err:
        raise ValueError(f"action must be 3 numbers {ACTION_NAMES}, got {quote(action)}") from err
    if a.shape != (3,):
        raise ValueError(f"action must have 3 entries {ACTION_NAMES}, got shape {a.shape}")
    if all(map(math.isfinite, a.tolist())):
        return a
    for i, v in enumerate(a):
        if not math.isfinite(v):
            unit = _UNIT_WORDS.get(ACTION_UNITS[i], ACTION_UNITS[i])
            raise ValueError(
                f"action[{i}] ({ACTION_NAMES[i]}, {unit}) is {v}: must be finite, in "
                f"[{ACTION_LOW[i]:g}, {ACTION_HIGH[i]:g}]"
            )
    return a


def _is_boolean(action: Any) -> bool:
    """Whether ``action`` holds booleans (a bool array, or a sequence with a bool in it):
    they would be read as 1 and 0."""
    if isinstance(action, np.ndarray):
        return action.dtype == np.bool_
    if isinstance(action, (list, tuple)):
        return any(isinstance(v, (bool, np.bool_)) or _is_boolean(v) for v in action)
    return isinstance(action, (bool, np.bool_))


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


def rounded_times(t: np.ndarray | float) -> np.ndarray | float:
    """round(t, 9) of each cost-grid time [s], as the grid rows record it: t itself when
    every t is a whole number of seconds (round leaves those unchanged)."""
    if not isinstance(t, np.ndarray):
        return round(t, 9)
    if (np.rint(t) == t).all():
        return t
    return np.array([round(v, 9) for v in t.tolist()])


def stage_costs(y: Any, r: Any) -> tuple[Any, Any, Any, Any]:
    """(J_S1, J_S2, J_S3, J_S4), the paper's stage costs (``cryo_gym.costs``), of the
    regulated outputs y = (LTB131 %, TTb108 K, M_out kg/s, TTb130 K) (``plant.y_names``)
    and the set-points r = (LTB131 %, TTb108 K, TTb130 K) (``SETPOINT_NAMES``): numbers,
    or arrays of as many rows each."""
    zero = np.zeros_like(y[0]) if isinstance(y[0], np.ndarray) else 0.0
    return (costs.J_S1(y[0], y[1], r[0], r[1]), zero, costs.J_S3(y[2]), costs.J_S4(y[3], r[2]))


def stage_cost_sum(J: Any) -> Any:
    """The sum over the subsystems of stage costs J = (J_S1, .., J_S4) (numbers or arrays),
    added S1 to S4 in order."""
    return ((J[0] + J[1]) + J[2]) + J[3]


def bounded_reward(cost: Any, reward_scale: float) -> Any:
    """The bounded reward ``-x / (1 + x)``, ``x = reward_scale * cost`` (>= 0), of a step's
    summed stage costs (numbers or arrays): in (-1, 0], ``-x`` to first order for small
    costs (rule 3)."""
    x = reward_scale * cost
    return -x / (1.0 + x)


def grid_stage_costs(y: np.ndarray, r: np.ndarray) -> np.ndarray:
    """(m, 4) ``stage_costs`` of (m, 4) regulated outputs y and (m, 3) set-points r."""
    return np.array(stage_costs(y.T, r.T)).T


def grid_row_costs(J: np.ndarray) -> np.ndarray:
    """(m,) ``stage_cost_sum`` of (m, 4) stage costs."""
    return stage_cost_sum(J.T)


def min_margins(margins: np.ndarray) -> np.ndarray:
    """(m,) smallest property margin of each row of (m, k) margins, a NaN counting as -inf
    (it comes from an out-of-domain query)."""
    m = np.minimum.reduce(margins, axis=1)
    nan = np.isnan(m)
    if np.count_nonzero(nan):
        m[nan] = np.where(np.isnan(margins[nan]), -np.inf, margins[nan]).min(axis=1)
    return m


def termination_codes(level: np.ndarray, xdot: np.ndarray, margin: np.ndarray) -> np.ndarray:
    """(m,) why each plant has left its physical domain at the end of a step: an index into
    ``TERMINATION_REASONS``, or -1 (still inside). level (m,) LTB131 [%], xdot (m, n_x),
    margin (m,) smallest property margin. The first that holds of: a non-finite xdot, a
    margin below -DOMAIN_TOLERANCE, LTB131 <= 0, LTB131 >= 100 %. When every plant is
    inside (finite xdot, smallest margin >= -DOMAIN_TOLERANCE, 0 < LTB131 < 100; a NaN
    fails these checks) the codes are all -1 without the row-wise selection."""
    if (
        level.size
        and math.isfinite(np.add.reduce(xdot, axis=None))  # a finite sum: all entries finite
        and _within(margin, -DOMAIN_TOLERANCE, math.inf)
        and _within(level, 0.0, 100.0, closed=False)
    ):
        codes = np.empty(level.shape[0], dtype=int)
        codes.fill(-1)
        return codes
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


def observations(
    meas: np.ndarray,
    r: np.ndarray,
    load: np.ndarray | None,
    noise: float,
    rngs: list[np.random.Generator],
) -> np.ndarray:
    """(m, n_obs) float32 observations: the measured tags meas (m, 8) (``MEASURED_TAGS``,
    overwritten) plus ``noise`` x ``SENSOR_NOISE_STD`` x a standard normal draw of each
    row's generator ``rngs[q]`` (none when noise is 0), the set-points r (m, 3) and, if
    given, the load (m,) [W]."""
    if noise > 0:
        for q, rng in enumerate(rngs):
            meas[q] = meas[q] + noise * _NOISE_STD * rng.standard_normal(meas.shape[1])
    k, nr = meas.shape[1], r.shape[1]
    obs = np.empty((meas.shape[0], k + nr + (load is not None)), dtype=np.float32)
    obs[:, :k], obs[:, k : k + nr] = meas, r  # never clipped: the bounds contain the values
    if load is not None:
        obs[:, k + nr] = load
    return obs


# -- settings, result -----------------------------------------------------------------------
@dataclass(frozen=True)
class StepSettings:
    """What every plant of a ``ControlStep`` shares (``CryoColdBoxEnv``'s arguments):
    control period dt and maximum sub-step sim_dt [s], W^-1 reuse ``jacobian_every``
    [sub-steps], reward scale, observation noise (multiple of ``SENSOR_NOISE_STD``), the
    load observed, ``all_tags`` (info_level "full": every tag at the end of the step,
    else only ``STEP_TAGS``), W^-1 kept across control steps (the batched env's opt-in),
    and the map of the compiled calls (``batch_plant``)."""

    dt: float
    sim_dt: float
    jacobian_every: int
    reward_scale: float = 1.0
    reward_transform: str = "linear"
    observation_noise: float = 0.0
    observe_load: bool = False
    all_tags: bool = True
    jacobian_across_steps: bool = False
    parallel: str = "simd"
    threads: int = 2


@dataclass(slots=True)
class StepResult:
    """One control step of the plants ``rows`` (m of them), row q for plant rows[q]:
    observations (m, n_obs) float32, rewards, terminated and truncated (m,), and the
    info arrays: time [s], each plant's cost-grid rows [t, J_S1..J_S4], action clipped,
    applied action (m, 3) float32, set-points (m, 3) (``SETPOINT_NAMES``), load [W],
    smallest property margin, termination code (index into ``TERMINATION_REASONS``, -1:
    none). ``tags`` (m, len(tag_names)) at the end of the step, and with ``all_tags``
    the states (m, n_x) and coupling residuals (m,) (else None). ``tags`` may view the
    compiled call's buffer: read it before the next step."""

    rows: np.ndarray
    obs: np.ndarray
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    time: np.ndarray
    cost_grid: list[list[list[float]]]
    action_clipped: np.ndarray
    applied_action: np.ndarray
    setpoints: np.ndarray
    load: np.ndarray
    property_margin: np.ndarray
    code: np.ndarray
    tags: np.ndarray
    tag_names: tuple[str, ...]
    observation_names: tuple[str, ...]
    state: np.ndarray | None = None
    coupling_residual: np.ndarray | None = None

    @property
    def ended(self) -> bool:
        """Whether any plant's episode ended in this step."""
        return bool(self.terminated.any() or self.truncated.any())

    def reason(self, q: int) -> str | None:
        """Row q's termination reason, or None."""
        code = int(self.code[q])
        return None if code < 0 else TERMINATION_REASONS[code]


def step_info(result: StepResult, q: int) -> dict[str, Any]:
    """The single env's step info of row q (``INFO_MINIMAL_KEYS``, and with all tags
    ``INFO_FULL_KEYS``): Python numbers, dicts and lists, as ``CryoColdBoxEnv.step``
    returns it."""
    r = dict(zip(SETPOINT_NAMES, result.setpoints[q].tolist()))
    reason = result.reason(q)
    info: dict[str, Any] = {
        "time": float(result.time[q]),
        "cost_grid": result.cost_grid[q],
        "action_clipped": bool(result.action_clipped[q]),
        "applied_action": result.applied_action[q],
        "setpoints": r,
        "load": float(result.load[q]),
        "property_margin": float(result.property_margin[q]),
        "termination_reason": reason,
    }
    if result.state is not None:
        tags = dict(zip(result.tag_names, result.tags[q].tolist()))
        obs = result.obs[q].astype(float).tolist()
        info["tags"] = tags
        info["state"] = result.state[q]
        J = stage_costs([tags[k] for k in _Y_TAGS], result.setpoints[q].tolist())
        info["J_s"] = dict(zip(costs.SUBSYSTEMS, J))
        info["M_out_violation"] = max(tags["M_out"] - costs.M_OUT_MAX, 0.0)
        info["observation"] = dict(zip(result.observation_names, obs))
        info["coupling_residual"] = float(result.coupling_residual[q])
        info["integrator_ok"] = reason != "integrator_failure"
    return info


# -- the step -------------------------------------------------------------------------------
@dataclass(slots=True)
class _SubSteps:
    """What the sub-steps of a control step leave for its end: the scenario values (n, 4)
    at each plant's time, the reason found during the step (n,) (-1: none; ``irregular``
    False: none anywhere), the plants whose grid instant at the step's end is still to
    score, the outputs y kept at the grid instants inside the step (plants or None for
    all, t, y, r), and the common time [s] of a step taken in lockstep (else None)."""

    values: np.ndarray
    reason: np.ndarray
    irregular: bool
    pending: np.ndarray
    scored: list[tuple]
    t: float | None


class ControlStep:
    """n cold boxes stepped together by one control period (module docstring).

    ``start(j, ...)`` begins plant j's episode (after its env's reset), ``step(rows,
    actions)`` steps the plants ``rows``. Between steps ``X``, ``U`` and ``T`` hold each
    plant's state, input [plant units] and time [s], and ``ended[j]`` why its episode
    ended ("terminated: <reason>", "truncated" or None; ``done[j]``: not None).
    The compiled calls' buffers are rebuilt, never copied or pickled: after unpickling,
    ``build(plant)`` before the next step.
    """

    def __init__(self, plant: ColdBoxPlant, n: int, settings: StepSettings) -> None:
        self.n, self.settings = n, settings
        self.observation_names = (
            *MEASURED_TAGS, *(f"{k}_sp" for k in SETPOINT_NAMES),
            *(("NCR22_w",) if settings.observe_load else ()),
        )  # fmt: skip
        self.T = np.zeros(n)
        self.ended: list[str | None] = [None] * n
        self.done = np.zeros(n, dtype=bool)  # ended[j] is not None
        self.rngs: list[Any] = [None] * n  # each plant's generator (observation noise)
        self._end = np.zeros(n)  # each episode's end [s]: its last step stops there
        self._end_m = np.zeros(n)  # each episode's end less 1e-9 s, as the step compares
        self._instances = InstanceBatch(n)
        self._w_age = np.zeros(n, dtype=int)  # sub-steps since each plant's W^-1
        self._w_h = np.full(n, np.nan)  # the sub-step it was evaluated for
        self._all = np.arange(n)
        self._kept: tuple | None = None
        self.build(plant)

    # -- buffers --------------------------------------------------------------------------
    def build(self, plant: ColdBoxPlant) -> None:
        """The compiled calls, their buffers and (n, size) views of them. Each input is one
        array shared by the calls that take it (x and p = [u, NCR22_w] of both ROS2 steps,
        h, x/u/NCR22_w of y and the outputs), so nothing is copied into them per call; the
        step with a fresh W^-1 writes W^-1 straight into the kept step's W input. ``X`` and
        ``U`` are the buffers' state and input."""
        s, n = self.settings, self.n
        self.plant = plant
        self.batch = b = BatchPlant(plant, n, s.parallel, s.threads, s.all_tags)
        self._nu = nu = len(plant.input_names)
        nx = len(plant.state_names)
        shared = [
            (b.fresh, 0, b.step.args[0]), (b.fresh, 1, b.step.args[1]),
            (b.fresh, 2, b.step.args[3]), (b.y, 0, b.step.args[0]), (b.out, 0, b.step.args[0]),
            (b.out, 1, b.y.args[1]), (b.out, 2, b.y.args[2]),
        ]  # fmt: skip
        for f, k, array in shared:
            f.bind_arg(k, array)
        b.fresh.bind_res(0, b.step.args[2])
        self.X = b.step.args[0].reshape(n, nx)
        self._P = b.step.args[1].reshape(n, -1)  # [u, NCR22_w] of the ROS2 steps
        self._W = b.step.args[2].reshape(n, -1)  # W^-1 of each plant (packed)
        self._H = b.step.args[3]
        self.U = b.y.args[1].reshape(n, nu)
        self._D = b.y.args[2]  # NCR22_w at each plant's time
        self._Xf = b.fresh.res[1].reshape(n, nx)  # states after the sub-step (fresh W^-1)
        self._Xs = b.step.res[0].reshape(n, nx)  # (kept W^-1)
        # y at each sub-step's start state (x0, u, NCR22_w), LTB131 at its end
        self._Yf, self._Ys = b.fresh.res[2].reshape(n, -1), b.step.res[1].reshape(n, -1)
        self._Lf, self._Ls = b.fresh.res[3], b.step.res[2]
        self._Y = b.y.res[0].reshape(n, -1)
        out = dict(zip(b.out_names, (r.reshape(n, -1) for r in b.out.res)))
        self._tags, self._y_end = out["tags"], out["y"]
        self._xdot, self._margins = out["xdot"], out["margins"]
        self._resid = out.get("coupling_residual")
        self.out_tag_names = tuple(plant.tag_names) if s.all_tags else STEP_TAGS
        self._i_measured = np.array([self.out_tag_names.index(k) for k in MEASURED_TAGS])
        self._i_level = self.out_tag_names.index("LTB131")
        self._i_out_tags = np.array([plant.tag_names.index(k) for k in self.out_tag_names])
        if getattr(self, "_last_tags", None) is None or self._last_tags.shape[1] != len(
            self.out_tag_names
        ):
            self._last_tags = np.zeros((n, len(self.out_tag_names)))
            self._last_resid = np.zeros(n)
        self._sat_rows = b.sat.res[0].reshape(n, -1)
        self._values_version = -1  # the load is copied into the new buffers at the next step
        self._w_every = s.jacobian_every
        # the sub-step that leaves the bath's range: bisected by a simulator given W^-1
        self.sim = PlantSimulator(plant, s.sim_dt, jacobian_every=s.jacobian_every)
        self._i_P = plant.state_names.index("P_bath")
        self._i_M = plant.state_names.index("M_bath")
        self._V_bath = plant.params.V_bath
        if self._kept is not None:
            self.X[:], self.U[:], self._W[:] = self._kept
            self._kept = None

    _VIEWS = ("plant", "sim", "batch", "X", "_P", "_W", "_H", "U", "_D", "_Xf", "_Xs", "_Yf",
              "_Ys", "_Lf", "_Ls", "_Y", "_tags", "_y_end", "_xdot", "_margins", "_resid",
              "_sat_rows")  # fmt: skip

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        for key in self._VIEWS:
            state.pop(key, None)
        state["_kept"] = (self.X.copy(), self.U.copy(), self._W.copy())
        return state

    @property
    def built(self) -> bool:
        """Whether the compiled calls are there (False after unpickling until ``build``)."""
        return "batch" in self.__dict__

    def calls(self) -> list[tuple[str, Buffered]]:
        """(name, buffer) of every compiled call a step makes (``bench-env`` times them):
        the batch's, and the bath-limit simulator's."""
        return [*self.batch.calls(), *self.sim.calls()]

    # -- episodes ---------------------------------------------------------------------------
    def start(
        self,
        j: int,
        x: np.ndarray,
        u: np.ndarray,
        episode_length: float,
        instance: ScenarioInstance,
        rng: np.random.Generator,
    ) -> None:
        """Plant j starts an episode at t = 0 from state x with input u [plant units]:
        ``episode_length`` [s], the scenario's profiles ``instance``, the generator of its
        observation noise; W^-1 is evaluated at its first sub-step."""
        self.X[j], self.U[j], self.T[j] = x, u, 0.0
        self._w_age[j] = self._w_every
        self.done[j], self.ended[j] = False, None
        self._end[j] = episode_length
        self._end_m[j] = episode_length - 1e-9
        self._instances.set(j, instance, 0.0)
        self.rngs[j] = rng

    # -- one control step -------------------------------------------------------------------
    def step(self, rows: np.ndarray, actions: np.ndarray, every: bool = False) -> StepResult:
        """One control step of the plants ``rows`` with their (m, 3) finite ``actions``
        (``check_action``'s): ``every``, rows is every plant in order. The episodes of
        rows must not have ended."""
        sel: Any = slice(None) if every else rows
        clipped, was_clipped = self._hold(sel, actions)
        sub = self._integrate(rows, every)
        return self._finish(rows, every, clipped, was_clipped, sub)

    def _hold(self, sel: Any, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rule 1: the clipped actions held as the plants' inputs (W^-1 due at the new
        input, unless kept across steps); (clipped, whether each was clipped)."""
        clipped = clip_action(actions)
        was_clipped = np.logical_or.reduce(clipped != actions, axis=1)
        self.U[sel] = plant_input(clipped)
        self._P[:, : self._nu] = self.U
        if not self.settings.jacobian_across_steps:
            self._w_age[sel] = self._w_every
        return clipped, was_clipped

    def _integrate(self, idx: np.ndarray, every: bool) -> _SubSteps:
        """Rule 2, and the outputs y at the grid instants inside the step (rule 3): the
        sub-steps of the plants idx (``every``: all) over dt."""
        s, n, nu = self.settings, self.n, self._nu
        X, U, P, H, T = self.X, self.U, self._P, self._H, self.T
        # lockstep: every plant from the same time, kept as Python floats t, te (the
        # step's end) and te_m (its end less 1e-9 s, as a step ends within 1e-9 s of it)
        lock = every and (n == 1 or bool((T == T[0]).all()))
        t = te = te_m = 0.0
        t_end = t_end_m = active = None  # otherwise, per plant
        if lock:
            t = float(T[0])
            te = t + s.dt
            te_m = te - 1e-9
            if te > float(self._end[idx].min()) + 1e-9:  # an episode ends inside this step
                lock = False
        if not lock:
            # a step that would pass the episode's end stops at it (a last, shorter step)
            t_end = T.copy()
            stop = T[idx] + s.dt
            t_end[idx] = np.where(stop > self._end[idx] + 1e-9, self._end[idx], stop)
            t_end_m = t_end - 1e-9
            active = np.zeros(n, dtype=bool)
            active[idx] = True
        reason = None  # (n,) index into TERMINATION_REASONS, -1: none (once irregular)
        irregular = False  # a plant left the bath's range or its state is not finite
        pending = np.zeros(n, dtype=bool)  # scored from the end-of-step outputs
        scored: list[tuple[Any, Any, np.ndarray, np.ndarray]] = []  # (plants, t, y, r)
        # lockstep with W^-1 at each new input: every plant's W^-1 age and sub-step are
        # the same, kept as two numbers until the step ends or leaves the lockstep
        common_w = lock and not s.jacobian_across_steps
        w_age, w_h = self._w_every, math.nan
        # with common_w, y at a grid instant inside the step comes with the next sub-step
        # (the ROS2 steps give y at their start state): its time and set-points till then;
        # the level after each sub-step comes with the step (LTB131 at its end state)
        y_due: tuple[float, np.ndarray] | None = None
        values = None  # (n, 4) at each plant's time, looked up after each sub-step
        if self._instances.version != self._values_version:  # an episode started
            values = self._values(t if lock else T)  # (its load into the buffers)

        def score(on: Any, Y: np.ndarray) -> None:
            """Keep the outputs y of the plants ``on`` (None: all) at this grid instant."""
            if on is None:
                scored.append((None, t if lock else T.copy(), Y.copy(), values[:, 1:].copy()))
            else:
                js = np.flatnonzero(on)
                scored.append((js, T[js], Y[js], values[js, 1:]))

        while True:
            if lock:
                if not t < te_m:
                    break
                live: Any = slice(None)
                h = substep_lengths(t, te, s.sim_dt, math.floor, min)
                H[:] = h
            else:
                active &= T < t_end_m
                m = np.count_nonzero(active)
                if m == 0:
                    break
                live = slice(None) if m == n else np.flatnonzero(active)
                h = substep_lengths(T, t_end, s.sim_dt)
                H[live] = h[live]
            if common_w:  # as _ros2_rows: a fresh W^-1 when its age is up or h changed
                if w_age >= self._w_every or h != w_h:
                    self._fresh_rows(live)
                    w_age, w_h, xn, y0, level = 0, h, self._Xf, self._Yf, self._Lf
                else:
                    xn = self._mapped_or_single(live, self.batch.step, None, self._Xs)
                    y0, level = self._Ys, self._Ls
                w_age += 1
                if y_due is not None:  # y at the grid instant this sub-step started from
                    scored.append((None, y_due[0], y0.copy(), y_due[1]))
                    y_due = None
                xl = xn  # live: every plant
            else:
                xn = self._ros2_rows(live)  # (n, n_x), valid in the rows of live
                xl = xn[live]
                level = self._levels(xl)
            if _within(level, 0.0, 100.0) and math.isfinite(np.add.reduce(xl, axis=None)):
                # inside the bath's range (no NaN) and finite (a finite sum)
                if lock:
                    T.fill(t + h)  # each T + h: T is t
                else:
                    T[live] += h[live]
                X[live] = xl
            else:
                irregular = True
                if reason is None:
                    reason = np.full(n, -1)
                if common_w:
                    self._w_age[:], self._w_h[:], common_w = w_age, w_h, False
                if lock:  # from here on per plant
                    lock, h = False, np.full(n, h)
                    t_end = np.full(n, te)
                    t_end_m = t_end - 1e-9
                    active = np.ones(n, dtype=bool)
                rows = self._all[live]
                out = ((level < 0.0) | (level > 100.0)) & np.isfinite(level)
                bath = np.full(n, -1)
                for j in rows[out].tolist():  # left the bath's range: bisection, same W^-1
                    self.sim.use_jacobian(self._W[j], self._w_h[j], self._w_age[j] - 1)
                    xn[j], h[j], limit = self.sim.step_in_bath_range(X[j], U[j], P[j, nu], h[j])
                    if limit is not None:
                        bath[j] = TERMINATION_REASONS.index(limit)
                T[live] += h[live]
                xl = xn[live]
                finite = np.isfinite(xl).all(axis=1)
                reason[rows[~finite]] = TERMINATION_REASONS.index("integrator_failure")
                X[rows[finite]] = xl[finite]
                limited = rows[finite][bath[rows[finite]] >= 0]
                reason[limited] = bath[limited]
                active &= reason < 0
            if lock:
                t += h
                values = self._values(t)
                if on_cost_grid(t, round, abs):
                    if te_m <= t:
                        pending[:] = True
                    elif common_w:  # the next sub-step (t < te_m) gives y at this state
                        y_due = (t, values[:, 1:].copy())
                    else:
                        score(None, self._y_rows(None))
            else:
                values = self._values(T)
                on_grid = active & on_cost_grid(T)
                at_end = on_grid & (t_end_m <= T)
                pending |= at_end
                need = on_grid & ~at_end
                k = np.count_nonzero(need)
                if k:
                    score(None if k == n else need, self._y_rows(None if k == n else need))
        if common_w:
            self._w_age[:], self._w_h[:] = w_age, w_h
        return _SubSteps(values, reason, irregular, pending, scored, t if lock else None)

    def _finish(
        self,
        idx: np.ndarray,
        every: bool,
        clipped: np.ndarray,
        was_clipped: np.ndarray,
        sub: _SubSteps,
    ) -> StepResult:
        """Rules 3 to 5 from the end-of-step outputs: the rewards, the flags, the
        observations and the info arrays of the plants idx."""
        s, n, T = self.settings, self.n, self.T
        sel: Any = slice(None) if every else idx
        self.batch.out.trigger()  # every plant's x, u and NCR22_w are in the buffers
        values, scored, reason = sub.values, sub.scored, sub.reason
        k = np.count_nonzero(sub.pending)
        if k:  # the grid instant at the step's end, from the end-of-step outputs y
            if k == n:  # (the buffer and the values are read before they change)
                t = T.copy() if sub.t is None else sub.t
                scored.append((None, t, self._y_end, values[:, 1:]))
            else:
                js = np.flatnonzero(sub.pending)
                scored.append((js, T[js], self._y_end[js], values[js, 1:]))
        cost, cost_grid = self._cost_grid(scored, idx, every)
        r = values[sel, 1:].copy()
        load = self._D[sel].copy()
        tags = self._tags[sel]
        margin = min_margins(self._margins[sel])
        code = termination_codes(tags[:, self._i_level], self._xdot[sel], margin)
        if sub.irregular:  # a reason found during the step comes first
            code = np.where(reason[sel] < 0, code, reason[sel])
        terminated = code >= 0
        truncated = self._end_m[sel] <= T[sel]
        if np.count_nonzero(terminated):
            truncated &= ~terminated
        resid = self._resid[sel, 0].copy() if s.all_tags else None
        tags, margin = self._finite_results(idx, sel, cost, cost_grid, tags, margin, resid)
        if s.reward_transform == "bounded":
            rewards = bounded_reward(cost[sel], s.reward_scale)
        else:
            rewards = -s.reward_scale * cost[sel]
        noisy = s.observation_noise > 0
        rngs = (self.rngs if every else [self.rngs[j] for j in idx.tolist()]) if noisy else []
        obs = observations(
            tags[:, self._i_measured], r, load if s.observe_load else None,
            s.observation_noise, rngs,
        )  # fmt: skip
        ended = terminated | truncated
        if np.count_nonzero(ended):
            for q in np.flatnonzero(ended).tolist():
                j = int(idx[q])
                self.done[j] = True
                self.ended[j] = (
                    f"terminated: {TERMINATION_REASONS[code[q]]}" if terminated[q] else "truncated"
                )
        return StepResult(
            rows=idx, obs=obs, reward=rewards, terminated=terminated, truncated=truncated,
            time=T[sel].copy(), cost_grid=cost_grid,
            action_clipped=was_clipped, applied_action=clipped.astype(np.float32),
            setpoints=r, load=load, property_margin=margin, code=code, tags=tags,
            tag_names=self.out_tag_names, observation_names=self.observation_names,
            state=self.X[sel].copy() if s.all_tags else None, coupling_residual=resid,
        )  # fmt: skip

    def _finite_results(
        self,
        idx: np.ndarray,
        sel: Any,
        cost: np.ndarray,
        cost_grid: list[list[list[float]]],
        tags: np.ndarray,
        margin: np.ndarray,
        resid: np.ndarray | None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Rule 6: the step's results of the plants idx made finite in place (cost,
        cost-grid rows, coupling residuals) or as new arrays (tags, margins, returned); each
        plant's finite tags and coupling residual kept for the next step. One sum per
        array when everything is finite (the common case)."""
        if not math.isfinite(np.add.reduce(cost[sel], axis=None)):
            for q, j in enumerate(idx.tolist()):
                if math.isfinite(cost[j]):
                    continue
                rows = [row for row in cost_grid[q] if all(map(math.isfinite, row[1:]))]
                c = 0.0
                for row in rows:  # time order, as the step adds them
                    c += stage_cost_sum(row[1:])
                cost_grid[q][:], cost[j] = rows, c
        if not math.isfinite(np.add.reduce(tags, axis=None)):
            tags = tags.copy()
            bad = ~np.isfinite(tags).all(axis=1)
            tags[bad] = self._last_tags[idx[bad]]
        self._last_tags[sel] = tags
        if resid is not None:
            if not math.isfinite(np.add.reduce(resid, axis=None)):
                bad = ~np.isfinite(resid)
                resid[bad] = self._last_resid[idx[bad]]
            self._last_resid[sel] = resid
        if not math.isfinite(np.add.reduce(margin, axis=None)):
            margin = np.where(np.isfinite(margin), margin, OUT_OF_TABLES_MARGIN)
        return tags, margin

    def remember(self, j: int, tags: np.ndarray) -> None:
        """Plant j's tags at its reset (every tag of the plant, ``plant.tag_names``
        order): the last finite ones until its first step (rule 6)."""
        self._last_tags[j] = np.asarray(tags)[self._i_out_tags]
        self._last_resid[j] = 0.0

    # -- the compiled calls for all plants or some -------------------------------------------
    def _ros2_rows(self, live: Any) -> np.ndarray:
        """States after one sub-step (n, n_x) (a buffer, valid in the rows of the plants
        ``live``: an index array or slice(None), all), with W^-1 re-evaluated for the
        plants whose reuse count is up or whose sub-step changed (as
        ``PlantSimulator.step``: one call gives their W^-1 and step), the others stepped
        with their W^-1; counts one use for every plant stepping. The inputs are in the
        buffers (``X``, ``_P``, ``_H``)."""
        H = self._H
        stale = (self._w_age[live] >= self._w_every) | (H[live] != self._w_h[live])
        need: Any
        rest: Any
        if stale.all():
            need, rest = live, None
        elif not stale.any():
            need, rest = None, live
        else:
            rows = self._all[live]
            need, rest = rows[stale], rows[~stale]
        if need is not None:
            self._fresh_rows(need)
            self._w_age[need], self._w_h[need] = 0, H[need]
        self._w_age[live] += 1
        if rest is None:
            return self._Xf
        self._mapped_or_single(rest, self.batch.step, self.batch.step1, self._Xs)
        if need is not None:
            self._Xs[need] = self._Xf[need]
        return self._Xs

    def _fresh_rows(self, need: Any) -> None:
        """The step with a fresh W^-1 for the plants ``need`` (index array or
        slice(None)): W^-1 into ``_W`` (the kept step's input), the states into ``_Xf``.
        One mapped call when they are at least half the batch (the others' W^-1 kept
        across it), else the single-plant call once per plant."""
        b, n = self.batch, self.n
        if isinstance(need, slice):
            b.fresh.trigger()
        elif 2 * need.size >= n:
            others = np.ones(n, dtype=bool)
            others[need] = False
            kept = self._W[others]
            b.fresh.trigger()
            self._W[others] = kept
        else:
            f = b.fresh1
            for j in need.tolist():
                f.args[0][:], f.args[1][:], f.args[2][:] = self.X[j], self._P[j], self._H[j]
                f.trigger()
                self._W[j], self._Xf[j] = f.res[0], f.res[1]

    def _mapped_or_single(
        self, js: Any, mapped: Buffered, single: Buffered | None, rows: Any
    ) -> Any:
        """The first output of ``mapped`` (the kept-W^-1 step or y, whose inputs are in
        the shared buffers) as the (n, size) ``rows`` of its buffer, valid for the plants
        js (slice(None), an index array or a bool mask): one mapped call when they are at
        least half the batch (the other columns are computed and ignored), else the
        single-plant function once per plant, written into the same rows."""
        n = self.n
        if isinstance(js, slice):
            mapped.trigger()
            return rows
        if js.dtype == bool:
            js = np.flatnonzero(js)
        if 2 * js.size >= n:
            mapped.trigger()
            return rows
        args = [a.reshape(n, -1) for a in mapped.args]
        for j in js.tolist():
            for k, a in enumerate(args):
                single.args[k][:] = a[j]
            single.trigger()
            rows[j] = single.res[0]
        return rows

    def _y_rows(self, need: np.ndarray | None) -> np.ndarray:
        """The regulated outputs y (n, 4) at the buffers' x, u, NCR22_w, valid for the
        plants of the bool mask ``need`` (None: all)."""
        b = self.batch
        return self._mapped_or_single(slice(None) if need is None else need, b.y, b.y1, self._Y)

    def _levels(self, x: np.ndarray) -> np.ndarray:
        """LTB131 [%] of the states x (m, n_x), m <= n, as ``PlantSimulator.level`` (the
        same saturation properties, mapped: the first m slots)."""
        sat, m = self.batch.sat, x.shape[0]
        sat.args[0][:m] = x[:, self._i_P]
        sat.trigger()
        props = self._sat_rows[:m]
        return liquid_level(x[:, self._i_M], props[:, _I_RHO_L], props[:, _I_RHO_V], self._V_bath)

    def _values(self, t: Any) -> np.ndarray:
        """The scenario values (n, 4) at t (n,) or one time t [s] for every plant; the load
        column into the buffers (``_D`` for y and the outputs, ``_P`` for the ROS2 steps)
        when it has changed."""
        batch = self._instances
        values = batch.values_at(t)
        if batch.version != self._values_version:
            self._D[:] = values[:, 0]
            self._P[:, self._nu] = self._D
            self._values_version = batch.version
        return values

    # -- the cost grid ------------------------------------------------------------------------
    def _cost_grid(
        self, scored: list[tuple], idx: np.ndarray, every: bool
    ) -> tuple[np.ndarray, list[list[list[float]]]]:
        """Rule 3: the step's cost (n,) and the cost-grid rows [t, J_S1..J_S4] of each
        plant idx from the outputs y and set-points r kept at its grid instants (plants or
        None: all, t, y, r): ``stage_costs`` of every row, each instant's summed by
        ``stage_cost_sum``, added instant by instant in time order. One plant: its few
        rows as Python numbers (numpy's per-call cost would be most of it); more: all rows
        in arrays at once."""
        if self.n == 1:  # every entry is one row, of plant 0
            rows, c = [], 0.0
            for _js, ts, Y, R in scored:
                J = stage_costs(Y.tolist()[0], R.tolist()[0])
                c += stage_cost_sum(J)
                t = rounded_times(ts)
                rows.append([t if isinstance(t, float) else t.tolist()[0], *J])
            return np.array([c]), [rows]
        cost = np.zeros(self.n)
        if not scored:
            return cost, [[] for _ in range(idx.size)]
        if len(scored) == 1:
            Ys, Rs = scored[0][2], scored[0][3]
        else:
            Ys = np.concatenate([s[2] for s in scored])
            Rs = np.concatenate([s[3] for s in scored])
        J = grid_stage_costs(Ys, Rs)
        row_costs = grid_row_costs(J)
        start = 0
        for js, _ts, Y, _r in scored:
            stop = start + Y.shape[0]
            if js is None:
                cost += row_costs[start:stop]
            else:
                cost[js] += row_costs[start:stop]
            start = stop
        return cost, self._grid_rows(scored, J, idx, every)

    def _grid_rows(
        self, scored: list[tuple], J: np.ndarray, idx: np.ndarray, every: bool
    ) -> list[list[list[float]]]:
        """Each plant idx's cost-grid rows from the kept instants and all their stage costs
        J: one (plants, instants, 5) array turned into lists at once when every instant
        scored every plant, else plant by plant."""
        m, G = idx.size, len(scored)
        if every and all([s[0] is None for s in scored]):  # J: (instants x plants, 4)
            rows = np.empty((m, G, 5))
            rows[:, :, 0] = np.array([rounded_times(s[1]) for s in scored]).T
            rows[:, :, 1:] = J.reshape(G, m, 4).swapaxes(0, 1)
            return rows.tolist()
        where = np.full(self.n, -1)
        where[idx] = np.arange(m)
        out: list[list[list[float]]] = [[] for _ in range(m)]
        start = 0
        for js, ts, Y, _r in scored:
            stop = start + Y.shape[0]
            js = self._all if js is None else js
            times = np.broadcast_to(rounded_times(ts), js.shape).tolist()
            for j, tj, Jrow in zip(js.tolist(), times, J[start:stop].tolist()):
                out[where[j]].append([tj, *Jrow])
            start = stop
        return out


__all__ = [
    "ACTION_HIGH",
    "ACTION_LOW",
    "ACTION_NAMES",
    "ACTION_UNITS",
    "OUT_OF_TABLES_MARGIN",
    "TERMINATION_REASONS",
    "ControlStep",
    "StepResult",
    "StepSettings",
    "bounded_reward",
    "check_action",
    "clip_action",
    "grid_row_costs",
    "grid_stage_costs",
    "min_margins",
    "observations",
    "on_cost_grid",
    "plant_input",
    "rounded_times",
    "stage_cost_sum",
    "stage_costs",
    "step_info",
    "substep_lengths",
    "termination_codes",
]
