"""A native batched CryoColdBox: K plants stepped together in mapped compiled calls.

``gym.make_vec("CryoColdBox-v0", num_envs=K, vectorization_mode="vector_entry_point")``
builds ``CryoColdBoxVectorEnv``: Gymnasium's ``VectorEnv`` API over K cold boxes whose
plant functions (W^-1, the ROS2 step, the cost-grid outputs y and the end-of-step outputs)
are evaluated for all K plants in one call (``simd_map``'s lane-parallel C of the same SX
functions by default, or CasADi's ``Function.map`` over the compiled functions the single
env uses; the same numbers), so every plant follows exactly (bitwise) the
trajectory of a single ``CryoColdBoxEnv`` with the same seed, scenario and actions.

The vector env holds K ``CryoColdBoxEnv`` objects for what happens once an episode
(resets: scenario draw, starting steady state, seeds, options) and for the sub-step that
leaves the bath's range (LTB131 below 0 or above 100 %: finished by that env's own
``PlantSimulator.step_in_bath_range``, bisection, from the same W^-1). The control step's
bookkeeping (action clipping, sub-step lengths, scenario load and set-point lookups
(``scenarios.batch.InstanceBatch``), the cost grid, rewards, margins, termination and
truncation, observations and the "minimal" infos) runs in numpy arrays across the envs
(``ARRAY_MIN_ENVS`` or more), through the same array functions of ``envs/cold_box.py``
that the single env runs on one row, so the bits are the same. With ``info_level="full"``
the step is driven env by env through the single env's phases (``_begin_step``,
``_next_substep``, ``_advance``, ``_add_grid_cost``, ``_end_step``); one env is stepped by
its own ``step``.

Autoreset follows Gymnasium 1.x (``metadata["autoreset_mode"]``): ``NEXT_STEP`` (default,
as ``SyncVectorEnv``: the step after an episode ends resets that env, with reward 0),
``SAME_STEP`` (reset in the same step, ``infos["final_obs"]``/``infos["final_info"]``) or
``DISABLED`` (reset yourself with ``reset(options={"reset_mask": mask})``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from gymnasium.wrappers.utils import rescale_box

from cryo_gym.envs.cold_box import (
    ACTION_NAMES,
    TERMINATION_REASONS,
    CryoColdBoxEnv,
    clip_action,
    grid_row_costs,
    grid_stage_costs,
    min_margins,
    on_cost_grid,
    plant_input,
    substep_lengths,
    termination_codes,
)
from cryo_gym.envs.wrappers import (
    NORMALIZED_REWARD_SCALE,
    OBSERVATION_CENTER,
    OBSERVATION_SCALE,
    _scale,
)
from cryo_gym.plant import ColdBoxPlant
from cryo_gym.properties.helium import SATURATION_KEYS, _saturation
from cryo_gym.scenarios import SETPOINT_NAMES
from cryo_gym.scenarios.batch import InstanceBatch
from cryo_gym.simd_map import simd_map
from cryo_gym.simulator import Buffered, liquid_level
from cryo_gym.validation import flag, integer

PARALLEL_MODES = ("serial", "thread", "simd")
MAX_NUM_ENVS = 100_000
ARRAY_MIN_ENVS = 2
"""Smallest batch whose bookkeeping runs in arrays (one env: the env's own, cheaper)."""
_I_RHO_L, _I_RHO_V = SATURATION_KEYS.index("rho_L"), SATURATION_KEYS.index("rho_V")

_MAPS: dict[tuple, tuple[Any, ...]] = {}


def _mapped(plant: ColdBoxPlant, n: int, parallel: str, threads: int) -> tuple[Any, ...]:
    """The plant's compiled (ROS2 step with a fresh W^-1, ROS2 step with a given W^-1, y,
    outputs) functions mapped over n plants ("simd": ``simd_map``'s lane-parallel C of
    the same SX Functions, bitwise the serial map's numbers; the serial map if it cannot
    be built, with a warning)."""
    key = (id(plant), n, parallel, threads)
    if key not in _MAPS:
        fs = (plant.ros2_fresh(), plant.ros2_step_w(), plant.fast_y, plant.fast_outputs)
        if parallel == "simd":
            sx = (*plant.symbolic_steps(), plant.y_function, plant.output_function)
            on = plant.jit  # None: codegen.jit_enabled()
            _MAPS[key] = tuple(simd_map(s, n, fallback=f, enabled=on) for s, f in zip(sx, fs))
        elif parallel == "thread":
            _MAPS[key] = tuple(f.map(n, "thread", threads) for f in fs)
        else:
            _MAPS[key] = tuple(f.map(n, "serial") for f in fs)
    return _MAPS[key]


class BatchPlant:
    """Preallocated column-major buffers of the mapped plant functions for n plants.

    Inputs and outputs are exposed as (n, size) numpy views: row j is plant j's vector.
    """

    def __init__(self, plant: ColdBoxPlant, n: int, parallel: str, threads: int) -> None:
        fresh, step_w, y, out = _mapped(plant, n, parallel, threads)
        self.n = n
        self.fresh, self.step, self.y, self.out = (Buffered(f) for f in (fresh, step_w, y, out))
        # single-plant calls of the same compiled functions, for subsets of the batch
        self.fresh1, self.step1 = Buffered(plant.ros2_fresh()), Buffered(plant.ros2_step_w())
        self.y1 = Buffered(plant.fast_y)
        # the saturation properties of the bath (for LTB131 after a sub-step)
        sat = _saturation().props.fun
        if parallel == "simd" and sat.is_a("SXFunction"):
            self.sat = Buffered(simd_map(sat, n, enabled=plant.jit))
        else:
            self.sat = Buffered(sat.map(n, "serial"))

    @staticmethod
    def rows(a: np.ndarray, n: int) -> np.ndarray:
        return a.reshape(n, -1)


class CryoColdBoxVectorEnv(VectorEnv):
    """K CryoColdBox-v0 plants stepped in one process by mapped compiled calls.

    Arguments: ``num_envs`` K in [1, 100000]; ``autoreset_mode`` (an ``AutoresetMode`` or
    its value, default NEXT_STEP); ``parallel`` "simd" (default; ``simd_map``:
    lane-parallel compiled code, 8 plants per vector instruction, bitwise the serial map's
    numbers), "serial" (CasADi's serial map) or "thread" (its thread map, ``threads``
    workers); ``info_level`` of
    the sub-envs' infos ("minimal", default, or "full"); ``jacobian_across_steps``
    (opt-in, default False): keep W^-1 across control steps, re-evaluated every
    ``jacobian_every`` sub-steps whatever the input does (the single env re-evaluates it
    at each new input), faster but no longer the single env's trajectory (errors:
    docs/environment.md, Speed); every other keyword is ``CryoColdBoxEnv``'s (same for
    every env), except that ``scenario`` may also be a
    list of K scenarios, one per env. ``render_mode`` is not supported (ValueError).
    """

    def __init__(
        self,
        num_envs: int = 1,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        parallel: str = "simd",
        threads: int = 2,
        info_level: str = "minimal",
        jacobian_across_steps: bool = False,
        **env_kwargs: Any,
    ) -> None:
        self.num_envs = n = integer("num_envs", num_envs, 1, MAX_NUM_ENVS)
        try:
            self.autoreset_mode = AutoresetMode(autoreset_mode)
        except ValueError as err:
            modes = [m.value for m in AutoresetMode]
            raise ValueError(
                f"autoreset_mode must be one of {modes}, got {autoreset_mode!r}"
            ) from err
        if parallel not in PARALLEL_MODES:
            raise ValueError(f"parallel must be one of {PARALLEL_MODES}, got {parallel!r}")
        threads = integer("threads", threads, 1, 256)
        self.jacobian_across_steps = flag("jacobian_across_steps", jacobian_across_steps)
        if env_kwargs.get("render_mode") is not None:
            raise ValueError("render_mode: the batched env does not render; use a single env")
        env_kwargs.pop("render_mode", None)
        if env_kwargs.pop("max_episode_steps", None) is not None:
            raise ValueError("max_episode_steps: give the episode length in s, episode_length")
        scenarios = env_kwargs.pop("scenario", "paper-pulses")
        if isinstance(scenarios, (list, tuple)):
            if len(scenarios) != n:
                raise ValueError(
                    f"scenario: a list needs one scenario per env ({n}), got {len(scenarios)}"
                )
        else:
            scenarios = [scenarios] * n
        self.envs = [
            CryoColdBoxEnv(scenario=s, info_level=info_level, **env_kwargs) for s in scenarios
        ]
        first = self.envs[0]
        self.metadata = {"autoreset_mode": self.autoreset_mode, "render_modes": []}
        self.render_mode = None
        self.single_observation_space = first.observation_space
        self.single_action_space = first.action_space
        self.observation_space = batch_space(first.observation_space, n)
        self.action_space = batch_space(first.action_space, n)
        self.observation_names = list(first.observation_names)
        self.tag_names = list(first.tag_names)
        self.parallel, self.threads, self.info_level = parallel, threads, info_level
        self._build()
        # the plants' state, time and input, one row per env (the envs' own copies are
        # updated after each step); the scenario profiles of the running episodes
        self._X = np.zeros((n, self._nx))
        self._U = np.zeros((n, self._nu))
        self._T = np.zeros(n)
        self._episode_length = np.zeros(n)
        self._instances = InstanceBatch(n)
        # the bookkeeping in arrays across the envs ("minimal" infos), else env by env
        self._fast = info_level == "minimal" and n >= ARRAY_MIN_ENVS
        self._i_measured = first._i_measured
        self._i_level = first._i_level
        self._obs = np.zeros((n, first.observation_space.shape[0]), dtype=np.float32)
        self._autoreset = np.zeros(n, dtype=bool)
        self._reset_done = False

    def _build(self) -> None:
        """Mapped functions and buffers (rebuilt, never copied or pickled)."""
        first = self.envs[0]
        self._batch = BatchPlant(first.plant, self.num_envs, self.parallel, self.threads)
        nx = len(first.plant.state_names)
        self._nx, self._nu = nx, len(first.plant.input_names)
        # W^-1 of each plant (column-major), kept in the mapped step's input buffer
        self._W = BatchPlant.rows(self._batch.step.args[2], self.num_envs)
        self._w_age = np.zeros(self.num_envs, dtype=int)
        self._w_h = np.full(self.num_envs, np.nan)
        self._w_every = first._w_every()
        sim = first.sim
        self._i_P, self._i_M, self._V_bath = sim._i_P, sim._i_M, sim._V_bath

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state.pop("_batch", None)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        W, age, wh = state["_W"], state["_w_age"], state["_w_h"]
        self.__dict__.update(state)
        self._build()
        self._W[:] = W
        self._w_age, self._w_h = age, wh

    # -- gymnasium VectorEnv API ----------------------------------------------------------
    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: Mapping[str, Any] | Sequence[Mapping[str, Any] | None] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset the envs: ``seed`` None, an int (env j gets seed + j) or K seeds;
        ``options`` one dict for every env or a list of K dicts (or None), each as
        ``CryoColdBoxEnv.reset``'s; a ``reset_mask`` key (bool array of K) resets only
        those envs."""
        n = self.num_envs
        if seed is None:
            seeds: list[int | None] = [None] * n
        elif isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            seeds = [int(seed) + j for j in range(n)]
        elif isinstance(seed, Sequence) and len(seed) == n:
            seeds = list(seed)
        else:
            raise ValueError(f"seed must be None, an int or a list of {n} seeds, got {seed!r}")
        mask = np.ones(n, dtype=bool)
        if options is None or isinstance(options, Mapping):
            opts = dict(options or {})
            if "reset_mask" in opts:
                mask = self._reset_mask(opts.pop("reset_mask"))
            per_env: list[Any] = [opts or None] * n
        elif isinstance(options, Sequence) and not isinstance(options, str) and len(options) == n:
            per_env = list(options)
        else:
            raise ValueError(f"options must be a dict or a list of {n} dicts, got {options!r}")
        infos: dict[str, Any] = {}
        for j in np.flatnonzero(mask):
            self._obs[j], info = self.envs[j].reset(seed=seeds[j], options=per_env[j])
            self._pull(j)
            infos = self._add_info(infos, info, j)
        self._autoreset[mask] = False
        self._reset_done = True
        return self._obs.copy(), infos

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every env by dt with its row of ``actions`` (K x 3, physical units)."""
        if not self._reset_done:
            raise RuntimeError("call reset() before step()")
        n = self.num_envs
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            stepping = ~self._autoreset  # the others are reset; their actions are ignored
        else:
            stepping = np.ones(n, dtype=bool)
        idx = np.flatnonzero(stepping)
        acts = self._check_actions(actions, idx)
        for j in idx:
            if self.envs[j]._done is not None:
                raise RuntimeError(
                    f"env {j}: the episode has ended ({self.envs[j]._done}): reset it, e.g. "
                    "reset(options={'reset_mask': mask}) (autoreset_mode DISABLED)"
                )
        rewards = np.zeros(n)
        terms = np.zeros(n, dtype=bool)
        truncs = np.zeros(n, dtype=bool)
        infos: dict[str, Any] = {}
        for j in np.flatnonzero(~stepping):
            self._obs[j], info = self.envs[j].reset()
            self._pull(j)
            infos = self._add_info(infos, info, j)
        if self._fast:
            obs, rewards[idx], terms[idx], truncs[idx], step_info = self._step_fast(idx, acts)
            self._obs[idx] = obs
            ended = terms | truncs
            if (
                not infos
                and len(idx) == n
                and not (self.autoreset_mode == AutoresetMode.SAME_STEP and ended.any())
            ):
                infos = self._minimal_infos(step_info)
                self._autoreset = ended
                return self._obs.copy(), rewards, terms, truncs, infos
            results = [
                (obs[q], rewards[j], terms[j], truncs[j], self._minimal_info(step_info, q))
                for q, j in enumerate(idx)
            ]
        elif n == 1 and not self.jacobian_across_steps:  # the env's own step and calls
            results = [self.envs[j].step(acts[j]) for j in idx]
            if results and not infos and self.info_level == "minimal":
                obs, rewards[0], terms[0], truncs[0], info = results[0]
                if not (self.autoreset_mode == AutoresetMode.SAME_STEP and (terms | truncs)[0]):
                    self._obs[0] = obs
                    self._pull(0, reset=False)
                    self._autoreset = terms | truncs
                    return self._obs.copy(), rewards, terms, truncs, self._one_env_infos(info)
        else:
            results = self._step_batch(idx, acts)
        step_infos = []
        for j, (obs, r, term, trunc, info) in zip(idx, results):
            self._obs[j], rewards[j], terms[j], truncs[j] = obs, r, term, trunc
            if self.autoreset_mode == AutoresetMode.SAME_STEP and (term or trunc):
                infos = self._add_info(infos, {"final_obs": obs, "final_info": info}, j)
                self._obs[j], info = self.envs[j].reset()
                self._pull(j)
                infos = self._add_info(infos, info, j)
            else:
                step_infos.append((j, info))
        infos = self._merge_infos(infos, step_infos)
        self._autoreset = terms | truncs
        if not self._fast:
            for j in idx:
                self._pull(j, reset=False)
        return self._obs.copy(), rewards, terms, truncs, infos

    def close_extras(self, **kwargs: Any) -> None:
        for e in self.envs:
            e.close()

    # -- helpers --------------------------------------------------------------------------
    def _merge_infos(self, infos: dict[str, Any], items: list[tuple[int, dict]]) -> dict:
        """``_add_info`` for many envs at once: the step infos of the envs stepped (all
        with the same keys) merged key by key into Gymnasium's dict of arrays and masks;
        the same arrays, dtypes and masks as ``_add_info`` one env at a time."""
        if not items:
            return infos
        idx = np.array([j for j, _ in items])
        first = items[0][1]
        if any(info.keys() != first.keys() for _, info in items) or any(k in infos for k in first):
            for j, info in items:
                infos = self._add_info(infos, info, j)
            return infos
        n = self.num_envs
        every = len(items) == n  # all envs: idx is 0..n-1 in order
        for key, value in first.items():
            if isinstance(value, dict):
                infos[key] = self._merge_infos({}, [(j, info[key]) for j, info in items])
            else:
                values = [info[key] for _, info in items]
                if type(value) in (int, float, bool) or issubclass(type(value), np.number):
                    dtype: Any = type(value)
                elif isinstance(value, np.ndarray):
                    dtype = value.dtype
                else:
                    dtype = object
                if dtype is object:
                    array = np.full(n, fill_value=None, dtype=object)
                    for j, v in zip(idx, values):
                        array[j] = v
                elif every:
                    array = np.array(values, dtype=dtype)
                else:
                    shape = value.shape if isinstance(value, np.ndarray) else ()
                    array = np.zeros((n, *shape), dtype=dtype)
                    array[idx] = values
                infos[key] = array
            if every:
                mask = np.ones(n, dtype=np.bool_)
            else:
                mask = np.zeros(n, dtype=np.bool_)
                mask[idx] = True
            infos[f"_{key}"] = mask
        return infos

    def _reset_mask(self, mask: Any) -> np.ndarray:
        m = np.asarray(mask)
        if m.dtype != np.bool_ or m.shape != (self.num_envs,) or not m.any():
            raise ValueError(
                f"options['reset_mask'] must be a bool array of shape ({self.num_envs},) "
                f"with at least one True, got {mask!r}"
            )
        return m

    def _check_actions(self, actions: Any, idx: np.ndarray) -> np.ndarray:
        """The (K, 3) actions as float64; a non-finite entry in a row of the envs ``idx``
        (those stepping) raises ValueError naming the env and the entry."""
        n = self.num_envs
        try:
            a = np.asarray(actions, dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise ValueError(
                f"actions must be a ({n}, 3) array of {ACTION_NAMES}, got {actions!r}"
            ) from err
        if a.shape != (n, 3):
            raise ValueError(f"actions must have shape ({n}, 3) {ACTION_NAMES}, got {a.shape}")
        bad = ~np.isfinite(a[idx]).all(axis=1)
        if bad.any():
            j = int(idx[np.flatnonzero(bad)[0]])
            try:
                self.envs[j]._check_action(a[j])
            except ValueError as err:
                raise ValueError(f"actions[{j}]: {err}") from None
        return a

    # -- the step with the bookkeeping in arrays (info_level "minimal") -----------------
    def _pull(self, j: int, reset: bool = True) -> None:
        """Env j's plant, time and episode into the batch's arrays (after its reset, or
        ``reset=False`` after a step it took itself)."""
        e = self.envs[j]
        self._X[j], self._U[j], self._T[j] = e._x, e._u, e.t
        self._episode_length[j] = e.episode_length
        self._instances.set(j, e.instance)
        if reset:  # a new episode: W^-1 at its first sub-step
            self._w_age[j] = self._w_every

    def _levels(self, x: np.ndarray) -> np.ndarray:
        """LTB131 [%] of the states x (m, n_x), as ``PlantSimulator.level`` (the same
        compiled saturation properties, mapped)."""
        sat, n, m = self._batch.sat, self.num_envs, x.shape[0]
        P = sat.args[0]
        P[:m] = x[:, self._i_P]
        sat.trigger()
        props = sat.res[0].reshape(n, -1)[:m]
        return liquid_level(x[:, self._i_M], props[:, _I_RHO_L], props[:, _I_RHO_V], self._V_bath)

    def _step_fast(self, idx: np.ndarray, acts: np.ndarray) -> tuple:
        """One control step of the envs ``idx`` with every env's bookkeeping in arrays
        (the array functions of ``envs/cold_box.py`` that the single env runs on one row):
        (obs, rewards, terminated, truncated) of those envs and the arrays of their infos."""
        envs, b, n, nu = self.envs, self._batch, self.num_envs, self._nu
        X, U, T = self._X, self._U, self._T
        first = envs[0]
        a = acts[idx]
        clipped = clip_action(a)
        was_clipped = (clipped != a).any(axis=1)
        U[idx] = plant_input(clipped)
        t_end = T.copy()
        t_end[idx] = T[idx] + first.dt
        reason = np.full(n, -1)  # index into TERMINATION_REASONS, -1: none
        pending = np.zeros(n, dtype=bool)
        cost = np.zeros(n)
        grid: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # (envs, t, J) per instant
        active = np.zeros(n, dtype=bool)
        active[idx] = True
        if not self.jacobian_across_steps:  # W^-1 at the new input (reset_jacobian)
            self._w_age[idx] = self._w_every
        Xin, Pin = b.rows(b.step.args[0], n), b.rows(b.step.args[1], n)
        H = b.step.args[3]

        def add_grid_cost(js: np.ndarray, Y: np.ndarray) -> None:
            J = grid_stage_costs(Y, self._instances.setpoints_at(T)[js])
            cost[js] += grid_row_costs(J)
            grid.append((js, T[js].copy(), J))

        while True:
            h = substep_lengths(T, t_end, first.sim_dt)
            active &= (reason < 0) & ~(t_end - 1e-9 <= T)
            live = np.flatnonzero(active)
            if live.size == 0:
                break
            load = self._instances.load_at(T)
            Xin[live], Pin[live, :nu], Pin[live, nu], H[live] = (
                X[live],
                U[live],
                load[live],
                h[live],
            )
            xl = self._ros2_rows(live, Xin, Pin, H)[live]
            hl = h[live]
            bath = np.full(live.size, -1)
            level = self._levels(xl)
            for q in np.flatnonzero(~((0.0 <= level) & (level <= 100.0) | ~np.isfinite(level))):
                j = live[q]  # left the bath's range: that env's own bisection, same W^-1
                sim = envs[j].sim
                sim.use_jacobian(self._W[j], self._w_h[j], self._w_age[j] - 1)
                xl[q], hl[q], limit = sim.step_in_bath_range(Xin[j], U[j], Pin[j, nu], hl[q])
                if limit is not None:
                    bath[q] = TERMINATION_REASONS.index(limit)
            T[live] += hl
            finite = np.isfinite(xl).all(axis=1)
            reason[live[~finite]] = TERMINATION_REASONS.index("integrator_failure")
            X[live[finite]] = xl[finite]
            limited = finite & (bath >= 0)
            reason[live[limited]] = bath[limited]
            on_grid = finite & (bath < 0) & on_cost_grid(T[live])
            at_end = on_grid & (t_end[live] - 1e-9 <= T[live])
            pending[live[at_end]] = True  # scored from the end-of-step outputs
            need = live[on_grid & ~at_end]
            if need.size:
                Xy, Uy, Dy = (b.rows(b.y.args[k], n) for k in range(3))
                Xy[need], Uy[need], Dy[need, 0] = X[need], U[need], self._instances.load_at(T)[need]
                add_grid_cost(need, self._mapped_or_single(need, b.y, b.y1, (Xy, Uy, Dy))[need])
        out = b.out
        Xo, Uo, Do = (b.rows(out.args[k], n) for k in range(3))
        load = self._instances.load_at(T)
        Xo[idx], Uo[idx], Do[idx, 0] = X[idx], U[idx], load[idx]
        out.trigger()
        tags, y, _v, xdot, margins, _resid, _e = (b.rows(r, n) for r in out.res)
        js = np.flatnonzero(pending)
        if js.size:
            add_grid_cost(js, y[js])
        r = self._instances.setpoints_at(T)[idx]
        margin = min_margins(margins[idx])
        code = reason[idx]
        code = np.where(
            code < 0, termination_codes(tags[idx, self._i_level], xdot[idx], margin), code
        )
        terminated = code >= 0
        truncated = ~terminated & (self._episode_length[idx] - 1e-9 <= T[idx])
        rewards = -first.reward_scale * cost[idx]
        meas = tags[idx][:, self._i_measured]
        if first.observation_noise > 0:
            for q, j in enumerate(idx):
                e = envs[j]
                meas[q] = meas[q] + e.observation_noise * e._noise_std * (
                    e.np_random.standard_normal(meas.shape[1])
                )
        columns = [meas, r]
        if first.observe_load:
            columns.append(load[idx, None])
        obs = np.concatenate(columns, axis=1).astype(np.float32)
        rows = self._grid_rows(idx, grid)
        for q, j in enumerate(idx):  # the envs' own state, for reset, snapshot and copies
            e = envs[j]
            e._x, e._u, e.t = X[j].copy(), U[j].copy(), float(T[j])
            e._applied, e._action_clipped = clipped[q], bool(was_clipped[q])
            if terminated[q]:
                e._done = f"terminated: {TERMINATION_REASONS[code[q]]}"
            elif truncated[q]:
                e._done = "truncated"
        info = {
            "idx": idx, "time": T[idx].copy(), "cost_grid": rows,
            "action_clipped": was_clipped, "applied_action": clipped.astype(np.float32),
            "setpoints": r, "load": load[idx].copy(), "property_margin": margin, "code": code,
        }  # fmt: skip
        return obs, rewards, terminated, truncated, info

    def _grid_rows(self, idx: np.ndarray, grid: list[tuple]) -> list[list[list[float]]]:
        """Each env's cost-grid rows [t, J_S1..J_S4] of the step (as the single env's)."""
        where = np.full(self.num_envs, -1)
        where[idx] = np.arange(idx.size)
        rows: list[list[list[float]]] = [[] for _ in idx]
        for js, ts, J in grid:
            for j, t, Jrow in zip(js.tolist(), ts.tolist(), J.tolist()):
                rows[where[j]].append([round(t, 9), *Jrow])
        return rows

    def _minimal_info(self, info: dict[str, Any], q: int) -> dict[str, Any]:
        """The single env's "minimal" step info of the q-th env stepped."""
        code = int(info["code"][q])
        return {
            "time": float(info["time"][q]),
            "cost_grid": info["cost_grid"][q],
            "action_clipped": bool(info["action_clipped"][q]),
            "applied_action": info["applied_action"][q],
            "setpoints": dict(zip(SETPOINT_NAMES, info["setpoints"][q].tolist())),
            "load": float(info["load"][q]),
            "property_margin": float(info["property_margin"][q]),
            "termination_reason": None if code < 0 else TERMINATION_REASONS[code],
        }

    def _one_env_infos(self, info: dict[str, Any]) -> dict[str, Any]:
        """``_minimal_infos`` of one env's "minimal" step info."""
        reason = info["termination_reason"]
        return self._minimal_infos(
            {
                "time": np.array([info["time"]]),
                "cost_grid": [info["cost_grid"]],
                "action_clipped": np.array([info["action_clipped"]]),
                "applied_action": info["applied_action"][None],
                "setpoints": np.array([[info["setpoints"][k] for k in SETPOINT_NAMES]]),
                "load": np.array([info["load"]], dtype=float),
                "property_margin": np.array([info["property_margin"]]),
                "code": np.array([-1 if reason is None else TERMINATION_REASONS.index(reason)]),
            }
        )

    def _minimal_infos(self, info: dict[str, Any]) -> dict[str, Any]:
        """Gymnasium's dict of arrays and masks of the "minimal" step infos of all envs
        (the arrays ``_add_info`` would build from the single envs' infos)."""
        n = self.num_envs
        mask = np.ones(n, dtype=np.bool_)
        grid = np.full(n, fill_value=None, dtype=object)
        reasons = np.full(n, fill_value=None, dtype=object)
        for j, (rows, code) in enumerate(zip(info["cost_grid"], info["code"].tolist())):
            grid[j] = rows
            if code >= 0:
                reasons[j] = TERMINATION_REASONS[code]
        r = info["setpoints"]
        setpoints: dict[str, Any] = {}
        for i, k in enumerate(SETPOINT_NAMES):
            setpoints[k], setpoints[f"_{k}"] = r[:, i].copy(), mask.copy()
        out = {
            "time": info["time"], "cost_grid": grid, "action_clipped": info["action_clipped"],
            "applied_action": info["applied_action"], "setpoints": setpoints,
            "load": info["load"], "property_margin": info["property_margin"],
            "termination_reason": reasons,
        }  # fmt: skip
        for k in list(out):
            out[f"_{k}"] = mask.copy()
        return out

    def _step_batch(self, idx: np.ndarray, acts: np.ndarray) -> list[tuple]:
        """One control step of the envs ``idx``: rounds of sub-steps, each evaluated for
        all of them in mapped calls (or one by one when few take part)."""
        envs, b, n = self.envs, self._batch, self.num_envs
        for j in idx:
            envs[j]._begin_step(acts[j])
        if not self.jacobian_across_steps:  # W^-1 at the new input (reset_jacobian)
            self._w_age[idx] = self._w_every
        X = b.rows(b.step.args[0], n)
        P = b.rows(b.step.args[1], n)
        H = b.step.args[3]
        live = list(idx)
        while True:
            hs = [(j, envs[j]._next_substep()) for j in live]
            live = [j for j, h in hs if h is not None]
            if not live:
                break
            for j, h in hs:
                if h is not None:
                    e = envs[j]
                    X[j] = e._x
                    P[j, : self._nu] = e._u
                    P[j, self._nu] = e._load(e.t)
                    H[j] = h
            x_new = self._ros2_rows(live, X, P, H)
            need_y = []
            for j in live:
                e = envs[j]
                xj, h, bath = x_new[j], float(H[j]), None
                level = e.sim.level(xj)
                if not (0.0 <= level <= 100.0 or not np.isfinite(level)):
                    e.sim.use_jacobian(self._W[j], self._w_h[j], self._w_age[j] - 1)
                    xj, h, bath = e.sim.step_in_bath_range(X[j], e._u, P[j, self._nu], h)
                if e._advance(xj.copy(), h, bath):
                    need_y.append(j)
            if need_y:
                Y = self._outputs_y(need_y)
                for j in need_y:
                    envs[j]._add_grid_cost(Y[j])
        out = b.out
        Xo, Uo, Do = (b.rows(out.args[k], n) for k in range(3))
        for j in idx:
            e = envs[j]
            Xo[j], Uo[j], Do[j] = e._x, e._u, e._load(e.t)
        out.trigger()
        tags, y, _v, xdot, margins, resid, _e = (b.rows(r, n) for r in out.res)
        return [
            envs[j]._end_step(tags[j], y[j], xdot[j], margins[j], float(resid[j, 0])) for j in idx
        ]

    def _ros2_rows(self, live: Any, X: np.ndarray, P: np.ndarray, H: np.ndarray) -> np.ndarray:
        """States after one sub-step (rows, valid for the envs ``live``), with W^-1
        re-evaluated for the envs whose reuse count is up or whose sub-step changed (as
        ``PlantSimulator.step``: one call gives their W^-1 and step), the others stepped
        with their W^-1; counts one use for every env stepping."""
        b = self._batch
        live = np.asarray(live, dtype=int)
        stale = (self._w_age[live] >= self._w_every) | (H[live] != self._w_h[live])
        need, rest = live[stale], live[~stale]
        if need.size:
            W, x_fresh = self._mapped_or_single(need, b.fresh, b.fresh1, (X, P, H), n_out=2)
            self._W[need] = W[need]
            self._w_age[need], self._w_h[need] = 0, H[need]
        self._w_age[live] += 1
        if not rest.size:
            return x_fresh
        x_rest = self._mapped_or_single(rest, b.step, b.step1, (X, P, self._W, H))
        if not need.size:
            return x_rest
        out = np.empty_like(x_rest)
        out[need], out[rest] = x_fresh[need], x_rest[rest]
        return out

    def _mapped_or_single(
        self, js: Any, mapped: Buffered, single: Buffered, args: tuple, n_out: int = 1
    ) -> Any:
        """mapped(args) as (n, size) rows for the envs js: one mapped call when they are
        at least half the batch (the other columns are computed and ignored), else the
        single-plant function once per env. Returns the rows (valid for js) of the first
        output, or a list of the first ``n_out`` outputs' rows when n_out > 1."""
        n = self.num_envs
        if 2 * len(js) >= n:
            for k, a in enumerate(args):
                if not np.may_share_memory(mapped.args[k], a):  # not a view of the buffer
                    mapped.args[k][:] = a.reshape(-1)
            mapped.trigger()
            outs = [mapped.res[i].reshape(n, -1) for i in range(n_out)]
        else:
            outs = [np.empty((n, mapped.res[i].size // n)) for i in range(n_out)]
            for j in js:
                for k, a in enumerate(args):
                    single.args[k][:] = a[j]
                single.trigger()
                for i in range(n_out):
                    outs[i][j] = single.res[i]
        return outs[0] if n_out == 1 else outs

    def _outputs_y(self, js: list) -> np.ndarray:
        b, n, envs = self._batch, self.num_envs, self.envs
        Xy, Uy, Dy = (b.rows(b.y.args[k], n) for k in range(3))
        for j in js:
            e = envs[j]
            Xy[j], Uy[j], Dy[j] = e._x, e._u, e._load(e.t)
        return self._mapped_or_single(js, b.y, b.y1, (Xy, Uy, Dy))


class CryoColdBoxNormalizedVectorEnv(CryoColdBoxVectorEnv):
    """The batched CryoColdBoxNormalized-v0: actions in [-1, 1]^3 (Gymnasium's
    ``rescale_box``, the map of ``RescaleAction``), scaled observations and
    ``reward_scale = NORMALIZED_REWARD_SCALE`` by default, as ``envs/wrappers.py`` (the same
    trajectories as K ``CryoColdBoxNormalizedEnv``, tested); infos are physical, plus
    ``initial_action_normalized`` at reset."""

    def __init__(
        self, num_envs: int = 1, reward_scale: float = NORMALIZED_REWARD_SCALE, **kwargs: Any
    ) -> None:
        super().__init__(num_envs, reward_scale=reward_scale, **kwargs)
        names = [k.removesuffix("_sp") for k in self.observation_names]
        self.observation_center = np.array([OBSERVATION_CENTER[k] for k in names])
        self.observation_scale = np.array([OBSERVATION_SCALE[k] for k in names])
        phys_obs, phys_act = self.single_observation_space, self.single_action_space
        c, s = self.observation_center, self.observation_scale
        self.single_observation_space = gym.spaces.Box(
            _scale(phys_obs.low, c, s), _scale(phys_obs.high, c, s), dtype=np.float32
        )
        m = phys_act.shape[0]
        self.single_action_space, _, self._to_physical = rescale_box(
            phys_act, np.full(m, -1.0, np.float32), np.full(m, 1.0, np.float32)
        )
        self._physical_low, self._physical_high = phys_act.low, phys_act.high
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)

    def reset(self, **kwargs: Any) -> tuple[np.ndarray, dict[str, Any]]:
        obs, infos = super().reset(**kwargs)
        return _scale(obs, self.observation_center, self.observation_scale), self._normalized(infos)

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """As ``CryoColdBoxVectorEnv.step`` with actions in [-1, 1]^3 (K x 3)."""
        a = np.asarray(actions)
        if a.ndim != 2 or a.shape[0] != self.num_envs:
            raise ValueError(f"actions must have shape ({self.num_envs}, 3), got {a.shape}")
        physical = np.array([self._to_physical(row) for row in a])
        obs, rewards, terms, truncs, infos = super().step(physical)
        c, s = self.observation_center, self.observation_scale
        if "final_obs" in infos:
            for j in np.flatnonzero(infos["_final_obs"]):
                infos["final_obs"][j] = _scale(infos["final_obs"][j], c, s)
        return _scale(obs, c, s), rewards, terms, truncs, self._normalized(infos)

    def _normalized(self, infos: dict[str, Any]) -> dict[str, Any]:
        if "initial_action" in infos:
            lo, hi = self._physical_low, self._physical_high
            a0 = 2.0 * (infos["initial_action"] - lo) / (hi - lo) - 1.0
            infos["initial_action_normalized"] = a0.astype(np.float32)
            infos["_initial_action_normalized"] = infos["_initial_action"].copy()
        return infos


__all__ = [
    "PARALLEL_MODES",
    "BatchPlant",
    "CryoColdBoxNormalizedVectorEnv",
    "CryoColdBoxVectorEnv",
]
