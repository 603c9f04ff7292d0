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

import math
from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from gymnasium.wrappers.utils import rescale_box

from cryo_gym.components.bath import liquid_level
from cryo_gym.envs.cold_box import (
    ACTION_NAMES,
    INFO_MINIMAL_KEYS,
    MEASURED_TAGS,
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
from cryo_gym.numerics.buffers import Buffered
from cryo_gym.numerics.simd_map import simd_map
from cryo_gym.plant import ColdBoxPlant
from cryo_gym.properties.helium import SATURATION_KEYS, _saturation
from cryo_gym.scenarios import SETPOINT_NAMES
from cryo_gym.scenarios.batch import InstanceBatch
from cryo_gym.validation import flag, integer

PARALLEL_MODES = ("serial", "thread", "simd")
MAX_NUM_ENVS = 100_000
ARRAY_MIN_ENVS = 2
"""Smallest batch whose bookkeeping runs in arrays (one env: the env's own, cheaper)."""
_I_RHO_L, _I_RHO_V = SATURATION_KEYS.index("rho_L"), SATURATION_KEYS.index("rho_V")

STEP_TAGS = (*MEASURED_TAGS, *(() if "LTB131" in MEASURED_TAGS else ("LTB131",)))
"""The tags the array step ("minimal" infos) reads at the end of a control step: the
measured ones (the observation), LTB131 (termination) among them."""

_MAPS: dict[tuple, tuple[Any, ...]] = {}


def _mapped(
    plant: ColdBoxPlant, n: int, parallel: str, threads: int, minimal: bool
) -> tuple[Any, ...]:
    """The plant's compiled (ROS2 step with a fresh W^-1, ROS2 step with a given W^-1, y,
    end-of-step outputs) functions mapped over n plants ("simd": ``simd_map``'s
    lane-parallel C of the same SX Functions, bitwise the serial map's numbers; the serial
    map if it cannot be built, with a warning). ``minimal`` (the array step): the ROS2
    steps that also give y at their start state and LTB131 at their end state
    (``ColdBoxPlant.symbolic_batch_steps``) and only the end-of-step outputs it reads
    (``step_output_function(STEP_TAGS)``); otherwise ``symbolic_steps`` and
    ``output_function``. The same numbers either way."""
    key = (id(plant), n, parallel, threads, minimal)
    if key not in _MAPS:
        if minimal:
            steps_sx, steps_fast = plant.symbolic_batch_steps(), plant.fast_batch_steps()
            out_sx = plant.step_output_function(STEP_TAGS)
            out_fast = plant.fast_step_outputs(STEP_TAGS)
        else:
            steps_sx = plant.symbolic_steps()
            steps_fast = (plant.ros2_fresh(), plant.ros2_step_w())
            out_sx, out_fast = plant.output_function, plant.fast_outputs
        fs = (*steps_fast, plant.fast_y, out_fast)
        if parallel == "simd":
            sx = (*steps_sx, plant.y_function, out_sx)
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
    ``fresh`` (x0, p, h) -> (W_qr, xf) and ``step`` (x0, p, W_qr, h) -> xf are the ROS2
    steps, ``y`` the regulated outputs, ``out`` the end-of-step outputs: all of
    ``ColdBoxPlant.output_function``'s. ``minimal`` (the array step of "minimal" infos):
    the steps also give y at x0 and LTB131 at xf (``symbolic_batch_steps``) and ``out`` is
    ``step_output_function(STEP_TAGS)`` (those tags, y, xdot, margins); the same values.
    """

    def __init__(
        self, plant: ColdBoxPlant, n: int, parallel: str, threads: int, minimal: bool = False
    ) -> None:
        fresh, step_w, y, out = _mapped(plant, n, parallel, threads, minimal)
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
        # the bookkeeping in arrays across the envs ("minimal" infos), else env by env
        self._fast = info_level == "minimal" and n >= ARRAY_MIN_ENVS
        self._w_age = np.zeros(n, dtype=int)  # sub-steps since each plant's W^-1
        self._w_h = np.full(n, np.nan)  # the sub-step it was evaluated for
        self._build()
        # the plants' time, episode ends (less 1e-9 s, as the single env compares) and
        # scenario profiles, the actions applied, the ended episodes; the state and input
        # are the mapped functions' input buffers (``_build``)
        self._T = np.zeros(n)
        self._end_m = np.zeros(n)
        self._instances = InstanceBatch(n)
        self._A = np.zeros((n, len(ACTION_NAMES)))
        self._done_mask = np.zeros(n, dtype=bool)
        self._all = np.arange(n)
        # the array step reads the end-of-step tags STEP_TAGS only (``_build``)
        self._i_measured = np.array([STEP_TAGS.index(k) for k in MEASURED_TAGS])
        self._i_level = STEP_TAGS.index("LTB131")
        self._obs = np.zeros((n, first.observation_space.shape[0]), dtype=np.float32)
        self._autoreset = np.zeros(n, dtype=bool)
        self._reset_done = False

    def _build(self) -> None:
        """Mapped functions, buffers and the (n, size) views of them (rebuilt, never copied
        or pickled). Each input is one array shared by the mapped functions that take it
        (x and p = [u, NCR22_w] of both ROS2 steps, h, x/u/NCR22_w of y and the outputs),
        so nothing is copied into them per call; the step with a fresh W^-1 writes W^-1
        straight into the kept step's W input. ``_X``, ``_U`` hold every plant's state and
        input between steps."""
        first, n = self.envs[0], self.num_envs
        # the array step ("minimal" infos) computes only the end-of-step outputs it reads,
        # and y at a sub-step's start and LTB131 at its end with the step; the env-by-env
        # step all outputs, y and the level in their own calls
        self._batch = b = BatchPlant(first.plant, n, self.parallel, self.threads, self._fast)
        self._nx, self._nu = nx, nu = len(first.plant.state_names), len(first.plant.input_names)
        shared = [
            (b.fresh, 0, b.step.args[0]), (b.fresh, 1, b.step.args[1]),
            (b.fresh, 2, b.step.args[3]), (b.y, 0, b.step.args[0]), (b.out, 0, b.step.args[0]),
            (b.out, 1, b.y.args[1]), (b.out, 2, b.y.args[2]),
        ]  # fmt: skip
        for f, k, array in shared:
            f.bind_arg(k, array)
        b.fresh.bind_res(0, b.step.args[2])
        self._X = b.step.args[0].reshape(n, nx)
        self._P = b.step.args[1].reshape(n, -1)  # [u, NCR22_w] of the ROS2 steps
        self._W = b.step.args[2].reshape(n, -1)  # W^-1 of each plant (packed)
        self._H = b.step.args[3]
        self._U = b.y.args[1].reshape(n, nu)
        self._D = b.y.args[2]  # NCR22_w at each plant's time
        self._Xf = b.fresh.res[1].reshape(n, nx)  # states after the sub-step (fresh W^-1)
        self._Xs = b.step.res[0].reshape(n, nx)  # (kept W^-1)
        if self._fast:  # y at each step's start state (x0, u, NCR22_w), LTB131 at its end
            self._Yf, self._Ys = b.fresh.res[2].reshape(n, -1), b.step.res[1].reshape(n, -1)
            self._Lf, self._Ls = b.fresh.res[3], b.step.res[2]
        self._Y = b.y.res[0].reshape(n, -1)
        self._out_rows = [r.reshape(n, -1) for r in b.out.res]
        self._sat_rows = b.sat.res[0].reshape(n, -1)
        self._values_version = -1  # the load is copied into the new buffers at the next step
        self._w_every = first._w_every()
        sim = first.sim
        self._i_P, self._i_M, self._V_bath = sim._i_P, sim._i_M, sim._V_bath

    _VIEWS = ("_batch", "_X", "_P", "_W", "_H", "_U", "_D", "_Xf", "_Xs", "_Yf", "_Ys", "_Lf",
              "_Ls", "_Y", "_out_rows", "_sat_rows")  # fmt: skip

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        for key in self._VIEWS:
            state.pop(key, None)
        state["_kept"] = (self._X.copy(), self._U.copy(), self._W.copy())
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        X, U, W = state.pop("_kept")
        self.__dict__.update(state)
        self._build()
        self._X[:], self._U[:], self._W[:] = X, U, W
        if self._fast:
            for j in range(self.num_envs):
                self._bind(j)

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
        if self.autoreset_mode == AutoresetMode.NEXT_STEP and self._autoreset.any():
            stepping = ~self._autoreset  # the others are reset; their actions are ignored
            idx = np.flatnonzero(stepping)
        else:
            stepping, idx = None, self._all  # every env steps
        every = stepping is None
        acts = self._check_actions(actions, idx, every)
        if self._fast:
            done = self._done_mask if every else self._done_mask[idx]
            ended = idx[done] if done.any() else ()
        else:
            ended = [j for j in idx if self.envs[j]._done is not None]
        for j in ended[:1]:
            raise RuntimeError(
                f"env {j}: the episode has ended ({self.envs[j]._done}): reset it, e.g. "
                "reset(options={'reset_mask': mask}) (autoreset_mode DISABLED)"
            )
        infos: dict[str, Any] = {}
        if not every:
            for j in np.flatnonzero(~stepping):
                self._obs[j], info = self.envs[j].reset()
                self._pull(j)
                infos = self._add_info(infos, info, j)
        if self._fast:
            obs, r, term, trunc, step_info = self._step_fast(idx, acts, every)
            same_step_end = self.autoreset_mode == AutoresetMode.SAME_STEP and step_info["ended"]
            if every and not same_step_end:  # Gymnasium's infos straight from the arrays
                self._obs[:] = obs
                self._autoreset = term | trunc
                return obs, r, term, trunc, self._minimal_infos(step_info)
        rewards, terms, truncs = np.zeros(n), np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
        if self._fast:
            self._obs[idx], rewards[idx], terms[idx], truncs[idx] = obs, r, term, trunc
            if not same_step_end:  # some envs were reset (NEXT_STEP), the others stepped
                self._autoreset = terms | truncs
                infos = self._array_infos_into(infos, step_info)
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

    def _check_actions(self, actions: Any, idx: np.ndarray, every: bool) -> np.ndarray:
        """The (K, 3) actions as float64; a non-finite entry in a row of the envs ``idx``
        (those stepping; ``every``: all) raises ValueError naming the env and the entry."""
        n = self.num_envs
        try:
            a = np.asarray(actions, dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise ValueError(
                f"actions must be a ({n}, 3) array of {ACTION_NAMES}, got {actions!r}"
            ) from err
        if a.shape != (n, 3):
            raise ValueError(f"actions must have shape ({n}, 3) {ACTION_NAMES}, got {a.shape}")
        rows = a if every else a[idx]
        if not np.isfinite(rows).all():
            bad = ~np.isfinite(rows).all(axis=1)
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
        if reset:  # a new episode: W^-1 at its first sub-step
            self._w_age[j] = self._w_every
            self._done_mask[j] = False
        if self._fast:  # the array step's episode end, profiles and views
            self._end_m[j] = e.episode_length - 1e-9
            self._instances.set(j, e.instance, e.t)
            self._bind(j)

    def _bind(self, j: int) -> None:
        """Env j's state, input and applied action as views of the batch's rows (the
        array step updates them in place; the env's time and episode end are set after
        each step), for its snapshot, reset and copies."""
        e = self.envs[j]
        e._x, e._u, e._applied = self._X[j], self._U[j], self._A[j]

    def _levels(self, x: np.ndarray) -> np.ndarray:
        """LTB131 [%] of the states x (m, n_x), m <= n, as ``PlantSimulator.level`` (the
        same compiled saturation properties, mapped: the first m slots)."""
        sat, m = self._batch.sat, x.shape[0]
        sat.args[0][:m] = x[:, self._i_P]
        sat.trigger()
        props = self._sat_rows[:m]
        return liquid_level(x[:, self._i_M], props[:, _I_RHO_L], props[:, _I_RHO_V], self._V_bath)

    def _step_fast(self, idx: np.ndarray, acts: np.ndarray, every: bool) -> tuple:
        """One control step of the envs ``idx`` (``every``: all, in order) with every env's
        bookkeeping in arrays (the array functions of ``envs/cold_box.py`` that the single
        env runs on one row): (obs, rewards, terminated, truncated) of those envs and the
        arrays of their infos.

        Rounds of sub-steps; the envs of a round ("live") are all (a slice: views, no
        gathers) or an index array. When every env steps from the same time (lockstep,
        the usual case: envs reset together), the times, sub-steps and cost-grid checks
        are Python floats through the scalar forms of the same functions (the same bits),
        until a plant leaves its domain. The stage costs of the step's grid instants are
        evaluated together at its end."""
        envs, n, nu = self.envs, self.num_envs, self._nu
        X, U, P, H, T = self._X, self._U, self._P, self._H, self._T
        first = envs[0]
        sel: Any = slice(None) if every else idx
        a = acts if every else acts[idx]
        clipped = clip_action(a)
        was_clipped = (clipped != a).any(axis=1)
        U[sel] = plant_input(clipped)
        self._A[sel] = clipped
        P[:, :nu] = U
        lock = every and bool((T == T[0]).all())
        t = te = te_m = 0.0  # lockstep: the common time, step end and end less 1e-9 s
        t_end = t_end_m = active = None  # otherwise, per env
        if lock:
            t = float(T[0])
            te = t + first.dt
            te_m = te - 1e-9
        else:
            t_end = T.copy()
            t_end[idx] = T[idx] + first.dt
            t_end_m = t_end - 1e-9  # a step ends within 1e-9 s of t_end, as the single env's
            active = np.zeros(n, dtype=bool)
            active[idx] = True
        reason = np.full(n, -1)  # index into TERMINATION_REASONS, -1: none
        irregular_step = False  # a plant left the bath's range or its state is not finite
        pending = np.zeros(n, dtype=bool)  # scored from the end-of-step outputs
        scored: list[tuple[Any, Any, np.ndarray, np.ndarray]] = []  # (envs, t, y, r)
        if not self.jacobian_across_steps:  # W^-1 at the new input (reset_jacobian)
            self._w_age[sel] = self._w_every
        # lockstep with W^-1 at each new input: every plant's W^-1 age and sub-step are
        # the same, kept as two numbers until the step ends or leaves the lockstep
        common_w = lock and not self.jacobian_across_steps
        w_age, w_h = self._w_every, math.nan
        # with common_w, y at a grid instant inside the step comes with the next sub-step
        # (the ROS2 steps give y at their start state): its time and set-points till then;
        # the level after each sub-step comes with the step (LTB131 at its end state)
        y_due: tuple[float, np.ndarray] | None = None
        values = self._values(t if lock else T)

        def score(on: Any, Y: np.ndarray) -> None:
            """Keep the outputs y of the envs ``on`` (None: all) at this grid instant."""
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
                h = substep_lengths(t, te, first.sim_dt, math.floor, min)
                H[:] = h
            else:
                active &= T < t_end_m
                m = np.count_nonzero(active)
                if m == 0:
                    break
                live = slice(None) if m == n else np.flatnonzero(active)
                h = substep_lengths(T, t_end, first.sim_dt)
                H[live] = h[live]
            if common_w:  # as _ros2_rows: a fresh W^-1 when its age is up or h changed
                if w_age >= self._w_every or h != w_h:
                    self._fresh_rows(live)
                    w_age, w_h, xn, y0, level = 0, h, self._Xf, self._Yf, self._Lf
                else:
                    xn = self._mapped_or_single(live, self._batch.step, None, self._Xs)
                    y0, level = self._Ys, self._Ls
                w_age += 1
                if y_due is not None:  # y at the grid instant this sub-step started from
                    scored.append((None, y_due[0], y0.copy(), y_due[1]))
                    y_due = None
                xl, level = xn, level.copy()  # live: every env
            else:
                xn = self._ros2_rows(live)  # (n, n_x), valid in the rows of live
                xl = xn[live]
                level = self._levels(xl)
            regular = level.min() >= 0.0 and level.max() <= 100.0 and math.isfinite(xl.sum())
            if regular:  # inside the bath's range (no NaN) and finite (a finite sum)
                T[live] += h if lock else h[live]
                X[live] = xl
            else:
                irregular_step = True
                if common_w:
                    self._w_age[:], self._w_h[:], common_w = w_age, w_h, False
                if lock:  # from here on per env
                    lock, h = False, np.full(n, h)
                    t_end = np.full(n, te)
                    t_end_m = t_end - 1e-9
                    active = np.ones(n, dtype=bool)
                rows = self._all[live]
                out = ((level < 0.0) | (level > 100.0)) & np.isfinite(level)
                bath = np.full(n, -1)
                for j in rows[out].tolist():
                    sim = envs[j].sim  # left the bath's range: its own bisection, same W^-1
                    sim.use_jacobian(self._W[j], self._w_h[j], self._w_age[j] - 1)
                    xn[j], h[j], limit = sim.step_in_bath_range(X[j], U[j], P[j, nu], h[j])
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
        self._batch.out.trigger()  # every plant's x, u and NCR22_w are in the buffers
        tags, y, xdot, margins = self._out_rows  # STEP_TAGS, y, xdot, margins
        k = np.count_nonzero(pending)
        if k:
            score(None if k == n else pending, y)
        cost, grid = self._grid_costs(scored)
        r = values[sel, 1:].copy()
        load = self._D[sel].copy()
        margin = min_margins(margins[sel])
        code = termination_codes(tags[sel, self._i_level], xdot[sel], margin)
        if irregular_step:  # a reason found during the step comes first
            code = np.where(reason[sel] < 0, code, reason[sel])
        terminated = code >= 0
        truncated = ~terminated & (self._end_m[sel] <= T[sel])
        rewards = -first.reward_scale * cost[sel]
        meas = tags[:, self._i_measured] if every else tags[idx][:, self._i_measured]
        if first.observation_noise > 0:
            for q, j in enumerate(idx.tolist()):
                e = envs[j]
                meas[q] = meas[q] + e.observation_noise * e._noise_std * (
                    e.np_random.standard_normal(meas.shape[1])
                )
        obs = np.empty((meas.shape[0], self._obs.shape[1]), dtype=np.float32)
        k = meas.shape[1]
        obs[:, :k], obs[:, k : k + r.shape[1]] = meas, r
        if first.observe_load:
            obs[:, k + r.shape[1]] = load
        times = T[sel].copy()
        # the envs' own time and episode end (state, input and action are views), for
        # reset, snapshot and copies
        for j, tj in zip(idx.tolist(), times.tolist()):
            envs[j].t = tj
        ended = terminated | truncated
        for q in np.flatnonzero(ended).tolist():
            j = int(idx[q])
            self._done_mask[j] = True
            envs[j]._done = (
                f"terminated: {TERMINATION_REASONS[code[q]]}" if terminated[q] else "truncated"
            )
        info = {
            "idx": idx, "time": times, "cost_grid": self._grid_rows(idx, grid, every),
            "action_clipped": was_clipped, "applied_action": clipped.astype(np.float32),
            "setpoints": r, "load": load, "property_margin": margin, "code": code,
            "ended": bool(ended.any()),
        }  # fmt: skip
        return obs, rewards, terminated, truncated, info

    def _values(self, t: Any) -> np.ndarray:
        """The scenario values (n, 4) at t (n,) or one time t [s] for every env; the load
        column into the buffers (``_D`` for y and the outputs, ``_P`` for the ROS2 steps)
        when it has changed."""
        batch = self._instances
        values = batch.values_at(t)
        if batch.version != self._values_version:
            self._D[:] = values[:, 0]
            self._P[:, self._nu] = self._D
            self._values_version = batch.version
        return values

    def _grid_costs(self, scored: list[tuple]) -> tuple[np.ndarray, list[tuple]]:
        """The step's cost (n,) and its grid rows (envs or None: all, t, J (m, 4)) from the
        outputs y and set-points r kept at its grid instants (envs, t, y, r): the stage
        costs of all instants in one ``grid_stage_costs`` call, added instant by instant
        in time order, as the single env adds its rows."""
        n = self.num_envs
        cost = np.zeros(n)
        if not scored:
            return cost, []
        if len(scored) == 1:
            Ys, Rs = scored[0][2], scored[0][3]
        else:
            Ys = np.concatenate([s[2] for s in scored])
            Rs = np.concatenate([s[3] for s in scored])
        J = grid_stage_costs(Ys, Rs)
        row_costs = grid_row_costs(J)
        grid, start = [], 0
        for js, ts, Y, _r in scored:
            stop = start + Y.shape[0]
            if js is None:
                cost += row_costs[start:stop]
            else:
                cost[js] += row_costs[start:stop]
            grid.append((js, ts, J[start:stop]))
            start = stop
        return cost, grid

    def _grid_rows(self, idx: np.ndarray, grid: list[tuple], every: bool) -> list:
        """Each env's cost-grid rows [t, J_S1..J_S4] of the step (as the single env's):
        one (envs, instants, 5) array turned into lists at once when every instant scored
        every env, else env by env."""
        m = idx.size
        if every and all(js is None for js, _, _ in grid):
            rows = np.empty((m, len(grid), 5))
            for g, (_, ts, J) in enumerate(grid):
                rows[:, g, 0] = _rounded_times(ts)
                rows[:, g, 1:] = J
            return rows.tolist()
        where = np.full(self.num_envs, -1)
        where[idx] = np.arange(m)
        out: list[list[list[float]]] = [[] for _ in range(m)]
        for js, ts, J in grid:
            js = self._all if js is None else js
            times = np.broadcast_to(_rounded_times(ts), js.shape).tolist()
            for j, tj, Jrow in zip(js.tolist(), times, J.tolist()):
                out[where[j]].append([tj, *Jrow])
        return out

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

    def _array_infos_into(self, infos: dict[str, Any], info: dict[str, Any]) -> dict:
        """The "minimal" step infos of the envs ``info["idx"]`` (the arrays of
        ``_step_fast``) added into Gymnasium's dict of arrays and masks ``infos`` (which may
        hold the infos of envs reset in the same call): the arrays, dtypes and masks that
        ``_add_info`` gives one env at a time, without building each env's dict."""
        idx = info["idx"]
        if not idx.size:
            return infos
        reasons = [None if c < 0 else TERMINATION_REASONS[c] for c in info["code"].tolist()]
        r = info["setpoints"]
        setpoints = infos.get("setpoints", {})
        for i, k in enumerate(SETPOINT_NAMES):
            self._put(setpoints, k, r[:, i], idx, float)
        items = [
            ("time", info["time"], float), ("cost_grid", info["cost_grid"], object),
            ("action_clipped", info["action_clipped"], bool),
            ("applied_action", info["applied_action"], np.float32), ("setpoints", None, dict),
            ("load", info["load"], float), ("property_margin", info["property_margin"], float),
            ("termination_reason", reasons, object),
        ]  # fmt: skip
        for key, values, dtype in items:
            if dtype is dict:
                mask = infos.get("_setpoints", np.zeros(self.num_envs, dtype=np.bool_))
                mask[idx] = True
                infos["setpoints"], infos["_setpoints"] = setpoints, mask
            else:
                self._put(infos, key, values, idx, dtype)
        return infos

    def _put(
        self, infos: dict[str, Any], key: str, values: Any, idx: np.ndarray, dtype: Any
    ) -> None:
        """``_add_info``'s array and mask of ``key`` with the envs ``idx``'s values (rows)."""
        n = self.num_envs
        if key in infos:
            array = infos[key]
        elif dtype is object:
            array = np.full(n, fill_value=None, dtype=object)
        else:
            array = np.zeros((n, *np.shape(values)[1:]), dtype=dtype)
        if dtype is object:
            for j, v in zip(idx.tolist(), values):
                array[j] = v
        else:
            array[idx] = values
        mask = infos.get(f"_{key}", np.zeros(n, dtype=np.bool_))
        mask[idx] = True
        infos[key], infos[f"_{key}"] = array, mask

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
        # every mask True: one array per key (the rows of one allocation)
        masks = iter(np.ones((len(INFO_MINIMAL_KEYS) + len(SETPOINT_NAMES), n), dtype=np.bool_))
        grid = np.fromiter(info["cost_grid"], dtype=object, count=n)  # each env's list
        reasons = np.full(n, fill_value=None, dtype=object)
        code = info["code"]
        for j in np.flatnonzero(code >= 0).tolist():
            reasons[j] = TERMINATION_REASONS[code[j]]
        columns = info["setpoints"].T.copy()  # (3, n): each set-point's values
        setpoints: dict[str, Any] = {}
        for i, k in enumerate(SETPOINT_NAMES):
            setpoints[k], setpoints[f"_{k}"] = columns[i], next(masks)
        out = {
            "time": info["time"], "cost_grid": grid, "action_clipped": info["action_clipped"],
            "applied_action": info["applied_action"], "setpoints": setpoints,
            "load": info["load"], "property_margin": info["property_margin"],
            "termination_reason": reasons,
        }  # fmt: skip
        for k in list(out):
            out[f"_{k}"] = next(masks)
        return out

    def _step_batch(self, idx: np.ndarray, acts: np.ndarray) -> list[tuple]:
        """One control step of the envs ``idx``: rounds of sub-steps, each evaluated for
        all of them in mapped calls (or one by one when few take part)."""
        envs, nu = self.envs, self._nu
        X, P, H, U, D = self._X, self._P, self._H, self._U, self._D
        for j in idx:
            envs[j]._begin_step(acts[j])
        if not self.jacobian_across_steps:  # W^-1 at the new input (reset_jacobian)
            self._w_age[idx] = self._w_every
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
                    P[j, :nu] = e._u
                    P[j, nu] = e._load(e.t)
                    H[j] = h
            x_new = self._ros2_rows(np.array(live))
            need_y = np.zeros(self.num_envs, dtype=bool)
            for j in live:
                e = envs[j]
                xj, h, bath = x_new[j].copy(), float(H[j]), None
                level = e.sim.level(xj)
                if not (0.0 <= level <= 100.0 or not np.isfinite(level)):
                    e.sim.use_jacobian(self._W[j], self._w_h[j], self._w_age[j] - 1)
                    xj, h, bath = e.sim.step_in_bath_range(X[j], e._u, P[j, nu], h)
                need_y[j] = e._advance(xj, h, bath)
            if need_y.any():
                for j in np.flatnonzero(need_y):
                    e = envs[j]
                    X[j], U[j], D[j] = e._x, e._u, e._load(e.t)
                Y = self._y_rows(need_y)
                for j in np.flatnonzero(need_y):
                    envs[j]._add_grid_cost(Y[j].copy())
        for j in idx:
            e = envs[j]
            X[j], U[j], D[j] = e._x, e._u, e._load(e.t)
        self._batch.out.trigger()
        tags, y, _v, xdot, margins, resid, _e = self._out_rows
        return [
            envs[j]._end_step(tags[j], y[j], xdot[j], margins[j], float(resid[j, 0])) for j in idx
        ]

    def _ros2_rows(self, live: Any) -> np.ndarray:
        """States after one sub-step (n, n_x) (a buffer, valid in the rows of the envs
        ``live``: an index array or slice(None), all), with W^-1 re-evaluated for the envs
        whose reuse count is up or whose sub-step changed (as ``PlantSimulator.step``: one
        call gives their W^-1 and step), the others stepped with their W^-1; counts one use
        for every env stepping. The inputs are in the buffers (``_X``, ``_P``, ``_H``)."""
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
        self._mapped_or_single(rest, self._batch.step, self._batch.step1, self._Xs)
        if need is not None:
            self._Xs[need] = self._Xf[need]
        return self._Xs

    def _fresh_rows(self, need: Any) -> None:
        """The step with a fresh W^-1 for the envs ``need`` (index array or slice(None)):
        W^-1 into ``_W`` (the kept step's input), the states into ``_Xf``. One mapped call
        when they are at least half the batch (the others' W^-1 kept across it), else the
        single-plant call once per env."""
        b, n = self._batch, self.num_envs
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
                f.args[0][:], f.args[1][:], f.args[2][:] = self._X[j], self._P[j], self._H[j]
                f.trigger()
                self._W[j], self._Xf[j] = f.res[0], f.res[1]

    def _mapped_or_single(
        self, js: Any, mapped: Buffered, single: Buffered | None, rows: Any
    ) -> Any:
        """The first output of ``mapped`` (the kept-W^-1 step or y, whose inputs are in
        the shared buffers) as the (n, size) ``rows`` of its buffer, valid for the envs js
        (slice(None), an index array or a bool mask): one mapped call when they are at
        least half the batch (the other columns are computed and ignored), else the
        single-plant function once per env, written into the same rows."""
        n = self.num_envs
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
        envs of the bool mask ``need`` (None: all)."""
        b = self._batch
        return self._mapped_or_single(slice(None) if need is None else need, b.y, b.y1, self._Y)


def _rounded_times(t: np.ndarray | float) -> np.ndarray | float:
    """round(t, 9) of each time [s] (the single env's cost-grid time): t itself when every
    t is a whole number of seconds (round leaves those unchanged), else Python's round."""
    if not isinstance(t, np.ndarray):
        return round(t, 9)
    if (np.rint(t) == t).all():
        return t
    return np.array([round(v, 9) for v in t.tolist()])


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
