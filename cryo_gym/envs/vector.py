"""A native batched CryoColdBox: K plants stepped together in mapped compiled calls.

``gym.make_vec("CryoColdBox-v0", num_envs=K, vectorization_mode="vector_entry_point")``
builds ``CryoColdBoxVectorEnv``: Gymnasium's ``VectorEnv`` API over K cold boxes that are
the K rows of one ``ControlStep`` (``envs/control_step.py``), the control step the single
``CryoColdBoxEnv`` runs on its one row. The plant functions (W^-1, the ROS2 step, the
cost-grid outputs y and the end-of-step outputs) are evaluated for all K plants in one
call (``batch_plant``: ``simd_map``'s lane-parallel C of the same SX functions by default,
or CasADi's ``Function.map``; the same numbers), so every plant follows exactly (bitwise)
the trajectory of a single ``CryoColdBoxEnv`` with the same seed, scenario and actions.

The vector env holds K ``CryoColdBoxEnv`` objects, attached to the rows of its
``ControlStep``, for what happens once an episode (resets: scenario draw, starting steady
state, seeds, options) and for their snapshots. A step's observations, rewards, flags and
infos come from the ``ControlStep``'s arrays: Gymnasium's dict of arrays and masks built
straight from them ("minimal" infos), or, with ``info_level="full"`` and for the final
infos of ``SAME_STEP``, each env's info dict as the single env builds it (``step_info``).

Autoreset follows Gymnasium 1.x (``metadata["autoreset_mode"]``): ``NEXT_STEP`` (default,
as ``SyncVectorEnv``: the step after an episode ends resets that env, with reward 0),
``SAME_STEP`` (reset in the same step, ``infos["final_obs"]``/``infos["final_info"]``) or
``DISABLED`` (reset yourself with ``reset(options={"reset_mask": mask})``).

``CryoColdBoxNormalizedVectorEnv`` is the batched ``CryoColdBoxNormalized-v0``: this env in
Gymnasium's vector wrappers (``envs/wrappers.py``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv, VectorWrapper
from gymnasium.vector.utils import batch_space

from cryo_gym.envs.batch_plant import PARALLEL_MODES, STEP_TAGS, BatchPlant
from cryo_gym.envs.cold_box import INFO_MINIMAL_KEYS, CryoColdBoxEnv
from cryo_gym.envs.control_step import (
    ACTION_NAMES,
    TERMINATION_REASONS,
    ControlStep,
    StepResult,
    check_action,
    step_info,
)
from cryo_gym.envs.errors import ResetNeeded
from cryo_gym.envs.wrappers import (
    NORMALIZED_REWARD_SCALE,
    normalized_action,
    normalized_vector_env,
    observation_scaling,
)
from cryo_gym.fileio import quote
from cryo_gym.scenarios import SETPOINT_NAMES
from cryo_gym.validation import flag, integer

MAX_NUM_ENVS = 100_000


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
    ``kernel`` is the ``ControlStep`` whose rows the K envs are.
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
                f"autoreset_mode must be one of {modes}, got {quote(autoreset_mode)}"
            ) from err
        if parallel not in PARALLEL_MODES:
            raise ValueError(f"parallel must be one of {PARALLEL_MODES}, got {quote(parallel)}")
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
        settings = replace(
            first.settings, parallel=parallel, threads=threads,
            jacobian_across_steps=self.jacobian_across_steps,
        )  # fmt: skip
        self.kernel = ControlStep(first.plant, n, settings)
        for j, e in enumerate(self.envs):
            e.attach(self.kernel, j)
        self.metadata = {"autoreset_mode": self.autoreset_mode, "render_modes": []}
        self.render_mode = None
        self.single_observation_space = first.observation_space
        self.single_action_space = first.action_space
        self.observation_space = batch_space(first.observation_space, n)
        self.action_space = batch_space(first.action_space, n)
        self.observation_names = list(first.observation_names)
        self.tag_names = list(first.tag_names)
        self.parallel, self.threads, self.info_level = parallel, threads, info_level
        self._all = np.arange(n)
        self._obs = np.zeros((n, first.observation_space.shape[0]), dtype=np.float32)
        self._autoreset = np.zeros(n, dtype=bool)
        self._reset_done = False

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
            raise ValueError(f"seed must be None, an int or a list of {n} seeds, got {quote(seed)}")
        mask = np.ones(n, dtype=bool)
        if options is None or isinstance(options, Mapping):
            opts = dict(options or {})
            if "reset_mask" in opts:
                mask = self._reset_mask(opts.pop("reset_mask"))
            per_env: list[Any] = [opts or None] * n
        elif isinstance(options, Sequence) and not isinstance(options, str) and len(options) == n:
            per_env = list(options)
        else:
            raise ValueError(f"options must be a dict or a list of {n} dicts, got {quote(options)}")
        infos: dict[str, Any] = {}
        for j in np.flatnonzero(mask):
            self._obs[j], info = self.envs[j].reset(seed=seeds[j], options=per_env[j])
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
        n, kernel = self.num_envs, self.kernel
        if self.autoreset_mode == AutoresetMode.NEXT_STEP and self._autoreset.any():
            stepping = ~self._autoreset  # the others are reset; their actions are ignored
            idx = np.flatnonzero(stepping)
        else:
            stepping, idx = None, self._all  # every env steps
        every = stepping is None
        acts = self._check_actions(actions, idx, every)
        done = kernel.done if every else kernel.done[idx]
        for j in (idx[done] if done.any() else ())[:1]:
            raise ResetNeeded(
                f"env {j}: the episode has ended ({kernel.ended[j]}): reset it, e.g. "
                "reset(options={'reset_mask': mask}) (autoreset_mode DISABLED)"
            )
        infos: dict[str, Any] = {}
        if not every:
            for j in np.flatnonzero(~stepping):
                self._obs[j], info = self.envs[j].reset()
                infos = self._add_info(infos, info, j)
        step = kernel.step(idx, acts if every else acts[idx], every)
        same_step_end = self.autoreset_mode == AutoresetMode.SAME_STEP and step.ended
        minimal = self.info_level == "minimal"
        if every and minimal and not same_step_end:  # Gymnasium's infos from the arrays
            self._obs[:] = step.obs
            self._autoreset = step.terminated | step.truncated
            return step.obs, step.reward, step.terminated, step.truncated, self._infos(step)
        rewards, terms, truncs = np.zeros(n), np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
        self._obs[idx], rewards[idx] = step.obs, step.reward
        terms[idx], truncs[idx] = step.terminated, step.truncated
        self._autoreset = terms | truncs
        if minimal and not same_step_end:  # some envs were reset (NEXT_STEP), the others stepped
            return self._obs.copy(), rewards, terms, truncs, self._infos_into(infos, step)
        step_infos = []  # each env's info dict: "full" infos, or the final ones of SAME_STEP
        for q, j in enumerate(idx.tolist()):
            info = step_info(step, q)
            if same_step_end and (step.terminated[q] or step.truncated[q]):
                infos = self._add_info(infos, {"final_obs": step.obs[q], "final_info": info}, j)
                self._obs[j], info = self.envs[j].reset()
                infos = self._add_info(infos, info, j)
            else:
                step_infos.append((j, info))
        infos = self._merge_infos(infos, step_infos)
        return self._obs.copy(), rewards, terms, truncs, infos

    def close_extras(self, **kwargs: Any) -> None:
        for e in self.envs:
            e.close()

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        if not self.kernel.built:  # (the first env restored builds it)
            self.kernel.build(self.envs[0].plant)

    # -- helpers --------------------------------------------------------------------------
    def _reset_mask(self, mask: Any) -> np.ndarray:
        m = np.asarray(mask)
        if m.dtype != np.bool_ or m.shape != (self.num_envs,) or not m.any():
            raise ValueError(
                f"options['reset_mask'] must be a bool array of shape ({self.num_envs},) "
                f"with at least one True, got {quote(mask)}"
            )
        return m

    def _check_actions(self, actions: Any, idx: np.ndarray, every: bool) -> np.ndarray:
        """The (K, 3) actions as float64; a non-finite entry in a row of the envs ``idx``
        (those stepping; ``every``: all) raises ValueError naming the env and the entry."""
        n = self.num_envs
        try:
            raw_dtype = np.asarray(actions).dtype  # lists too: booleans would be 1 and 0
        except (TypeError, ValueError):
            raw_dtype = None
        if raw_dtype == np.bool_:
            raise ValueError(f"actions must be a ({n}, 3) array of numbers, got booleans")
        if raw_dtype is not None and np.issubdtype(raw_dtype, np.complexfloating):
            raise ValueError(f"actions must be a ({n}, 3) array of real numbers, got complex")
        try:
            a = np.asarray(actions, dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise ValueError(
                f"actions must be a ({n}, 3) array of {ACTION_NAMES}, got {quote(actions)}"
            ) from err
        if a.shape != (n, 3):
            raise ValueError(f"actions must have shape ({n}, 3) {ACTION_NAMES}, got {a.shape}")
        rows = a if every else a[idx]
        if not np.isfinite(rows).all():
            bad = ~np.isfinite(rows).all(axis=1)
            j = int(idx[np.flatnonzero(bad)[0]])
            try:
                check_action(a[j])
            except ValueError as err:
                raise ValueError(f"actions[{j}]: {err}") from None
        return a

    # -- infos: Gymnasium's dict of arrays and masks ----------------------------------------
    def _infos(self, step: StepResult) -> dict[str, Any]:
        """The "minimal" step infos of all envs (every env stepped), as the arrays
        ``_add_info`` would build from the single envs' infos."""
        n = self.num_envs
        # every mask True: one array per key (the rows of one allocation)
        masks = iter(np.ones((len(INFO_MINIMAL_KEYS) + len(SETPOINT_NAMES), n), dtype=np.bool_))
        grid = np.fromiter(step.cost_grid, dtype=object, count=n)  # each env's list
        reasons = np.full(n, fill_value=None, dtype=object)
        code = step.code
        for j in np.flatnonzero(code >= 0).tolist():
            reasons[j] = TERMINATION_REASONS[code[j]]
        columns = step.setpoints.T.copy()  # (3, n): each set-point's values
        setpoints: dict[str, Any] = {}
        for i, k in enumerate(SETPOINT_NAMES):
            setpoints[k], setpoints[f"_{k}"] = columns[i], next(masks)
        out = {
            "time": step.time, "cost_grid": grid, "action_clipped": step.action_clipped,
            "applied_action": step.applied_action, "setpoints": setpoints,
            "load": step.load, "property_margin": step.property_margin,
            "termination_reason": reasons,
        }  # fmt: skip
        for k in list(out):
            out[f"_{k}"] = next(masks)
        return out

    def _infos_into(self, infos: dict[str, Any], step: StepResult) -> dict[str, Any]:
        """The "minimal" step infos of the envs ``step.rows`` added into Gymnasium's dict
        of arrays and masks ``infos`` (which may hold the infos of envs reset in the same
        call): the arrays, dtypes and masks that ``_add_info`` gives one env at a time,
        without building each env's dict."""
        idx = step.rows
        if not idx.size:
            return infos
        reasons = [step.reason(q) for q in range(idx.size)]
        r = step.setpoints
        setpoints = infos.get("setpoints", {})
        for i, k in enumerate(SETPOINT_NAMES):
            self._put(setpoints, k, r[:, i], idx, float)
        items = [
            ("time", step.time, float), ("cost_grid", step.cost_grid, object),
            ("action_clipped", step.action_clipped, bool),
            ("applied_action", step.applied_action, np.float32), ("setpoints", None, dict),
            ("load", step.load, float), ("property_margin", step.property_margin, float),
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


class CryoColdBoxNormalizedVectorEnv(VectorWrapper):
    """The batched CryoColdBoxNormalized-v0: a ``CryoColdBoxVectorEnv`` (``unwrapped``;
    keywords as its, ``reward_scale`` default ``NORMALIZED_REWARD_SCALE``,
    ``reward_transform`` default ``"bounded"``, as the single one) in Gymnasium's
    vector wrappers for actions in [-1, 1]^3 and scaled observations
    (``envs/wrappers.py``, ``normalized_vector_env``): the same trajectories as K
    ``CryoColdBoxNormalizedEnv`` (tested). Infos are physical, plus
    ``initial_action_normalized`` at reset."""

    def __init__(
        self,
        num_envs: int = 1,
        reward_scale: float = NORMALIZED_REWARD_SCALE,
        reward_transform: str = "bounded",
        **kwargs: Any,
    ) -> None:
        physical = CryoColdBoxVectorEnv(
            num_envs, reward_scale=reward_scale, reward_transform=reward_transform, **kwargs
        )
        super().__init__(normalized_vector_env(physical))
        self.observation_center, self.observation_scale = observation_scaling(
            physical.observation_names
        )

    def reset(self, **kwargs: Any) -> tuple[np.ndarray, dict[str, Any]]:
        obs, infos = self.env.reset(**kwargs)
        return obs, self._with_normalized_initial_action(infos)

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """As ``CryoColdBoxVectorEnv.step`` with actions in [-1, 1]^3 (K x 3)."""
        obs, rewards, terms, truncs, infos = self.env.step(actions)
        return obs, rewards, terms, truncs, self._with_normalized_initial_action(infos)

    def _with_normalized_initial_action(self, infos: dict[str, Any]) -> dict[str, Any]:
        """The reset infos' ``initial_action`` also in [-1, 1]^3."""
        if "initial_action" in infos:
            space = self.unwrapped.single_action_space
            a0 = normalized_action(infos["initial_action"], space.low, space.high)
            infos["initial_action_normalized"] = a0
            infos["_initial_action_normalized"] = infos["_initial_action"].copy()
        return infos


__all__ = [
    "MAX_NUM_ENVS",
    "PARALLEL_MODES",
    "STEP_TAGS",
    "BatchPlant",
    "CryoColdBoxNormalizedVectorEnv",
    "CryoColdBoxVectorEnv",
]
