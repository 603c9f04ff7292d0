"""Run one closed-loop episode of any controller on any scenario, and score it.

``run_episode`` steps ``CryoColdBox-v0`` with the controller's actions at its control
period, records every tag, action, J_s on the 1 s cost grid and the wall time of each
control update, and returns an ``EpisodeResult`` whose ``summary()`` is the documented
JSON record of ``cryo-gym run --json``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from statistics import median
from typing import Any

import gymnasium as gym
import numpy as np

import cryo_gym  # noqa: F401  (registers CryoColdBox-v0)
from cryo_gym import costs
from cryo_gym.controllers.base import Controller

TRACKED = ("LTB131", "TTb108", "TTb130")
FAILED_UPDATE_SHARE = 0.1
"""A run whose controller failed more than this share of its control updates (its
``statistics()["failed_updates"]`` of ``["updates"]``: a local solve that gave no usable
answer, the plan held instead) is flagged ``controller_failed``: its J_c_cl scores the
fallback, not the controller. ``cryo-gym run`` then exits with status 1 and the
leaderboard marks the row."""
MAX_EPISODE_STEPS = 5_000_000
"""Control steps of one episode at most: the runner keeps every step's tags, actions and
costs (about 0.5 kB a step), so 5 million steps need a few GB."""


@dataclass
class EpisodeResult:
    """Trajectory and scores of one episode.

    t: (n,) s at each control step end; tags: name -> (n,) values (SI); actions: (n, 3);
    setpoints: name -> (n,); load: (n,) W; cost_grid: (N_sim, 5) rows (t, J_S1..J_S4);
    compute_time: (n,) s per control update; plus the run's settings.
    """

    controller: str
    scenario: str
    dt: float
    seed: int | None
    t: np.ndarray
    tags: dict[str, np.ndarray]
    actions: np.ndarray
    setpoints: dict[str, np.ndarray]
    load: np.ndarray
    cost_grid: np.ndarray
    compute_time: np.ndarray
    terminated: bool
    termination_reason: str | None
    wall_time: float
    extra: dict[str, Any] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        """The JSON record (keys documented in docs/evaluation.md); with ``observer`` the
        estimator's accounting when the controller reads an estimate."""
        rec = self._summary()
        if self.extra.get("observer"):
            rec["observer"] = self.extra["observer"]
        return rec

    def _summary(self) -> dict[str, Any]:
        J = costs.J_c_cl(self.cost_grid[:, 1:])
        over = np.maximum(self.tags["M_out"] - costs.M_OUT_MAX, 0.0)
        violated = over > 0
        stats = self.extra.get("statistics") or {}
        updates = int(stats.get("updates", len(self.t)))
        failed = int(stats.get("failed_updates", 0))
        return {
            "J_c_cl": J["total"],
            "J_s": {k: J[k] for k in costs.SUBSYSTEMS},
            "max_abs_error": {
                k: float(np.max(np.abs(self.tags[k] - self.setpoints[k]))) for k in TRACKED
            },
            "M_out_max": float(np.max(self.tags["M_out"])),
            "violation_time_s": float(np.sum(violated) * self.dt),
            "violation_max_kg_s": float(np.max(over)),
            "terminated": bool(self.terminated),
            "termination_reason": self.termination_reason,
            "compute_time_s": {
                "max": float(np.max(self.compute_time)),
                "median": float(median(self.compute_time.tolist())),
            },
            "env_steps_per_s": float(len(self.t) / self.wall_time),
            "controller": self.controller,
            "scenario": self.scenario,
            "dt": self.dt,
            "seed": self.seed,
            "simulated_s": float(self.t[-1]) if len(self.t) else 0.0,
            "n_cost_grid": int(self.cost_grid.shape[0]),
            "oracles": dict(self.extra.get("oracles", {})),
            "updates": updates,
            "failed_updates": failed,
            "controller_failed": bool(failed > FAILED_UPDATE_SHARE * max(updates, 1)),
        } | ({self.extra["statistics_key"]: stats} if stats else {})


def score(controller: Controller, scenario: Any, seed: int | None = 0) -> dict[str, Any]:
    """The summary of one episode of ``controller`` on ``scenario`` at its period (the
    ``Scorer`` that RL training evaluates its policies with)."""
    return run_episode(controller, scenario, seed=seed).summary()


def run_episode(
    controller: Controller,
    scenario: Any = "paper-pulses",
    dt: float | None = None,
    seed: int | None = 0,
    progress: bool = False,
    env: gym.Env | None = None,
    **env_kwargs: Any,
) -> EpisodeResult:
    """One episode of ``controller`` (dt defaults to its period) on ``scenario``.

    ``env``: a CryoColdBox-v0, possibly wrapped (then ``scenario``, ``dt`` and
    ``env_kwargs`` are its own). Without it the runner makes one, with the controller's
    ``env_kwargs`` under ``env_kwargs``, and passes it through the controller's
    ``wrap_env(env)`` (e.g. the RL policies' training wrappers). The recorded tags, actions
    and costs always come from the plant env's ``info``.
    """
    if env is None:
        dt = float(controller.period if dt is None else dt)
        kwargs = {**controller.env_kwargs, **env_kwargs}
        env = gym.make("CryoColdBox-v0", scenario=scenario, dt=dt, **kwargs).unwrapped
        env = controller.wrap_env(env)
    base = env.unwrapped
    if dt is not None and abs(float(dt) - base.dt) > 1e-9:
        raise ValueError(f"dt = {dt:g} s differs from the given env's dt = {base.dt:g} s")
    dt = float(base.dt)
    n_planned = base.episode_length / dt
    if n_planned > MAX_EPISODE_STEPS:
        raise ValueError(
            f"episode_length / dt = {base.episode_length:g} s / {dt:g} s = {n_planned:,.0f} "
            f"control steps; at most {MAX_EPISODE_STEPS:,} per episode (the runner records "
            "every step): a shorter episode_length or a longer dt"
        )
    controller.period = dt
    obs, info = env.reset(seed=seed)
    controller.reset(obs, info, base)
    n_steps = int(np.ceil(base.episode_length / dt - 1e-9))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_steps, desc=f"{controller.name} on {base.scenario.name}", unit="step")
    rows: dict[str, list[float]] = {n: [] for n in base.tag_names}
    t_list, acts, loads, grid, ctime, margins = [], [], [], [], [], []
    sps: dict[str, list[float]] = {k: [] for k in TRACKED}
    terminated, reason = False, None
    t0 = time.perf_counter()
    while True:
        tc = time.perf_counter()
        action = controller.act(obs, info)
        ctime.append(time.perf_counter() - tc)
        obs, _r, terminated, truncated, info = env.step(action)
        t_list.append(info["time"])
        acts.append(info["applied_action"])
        loads.append(info["load"])
        margins.append(info["property_margin"])
        grid.extend(info["cost_grid"])
        for n in base.tag_names:
            rows[n].append(info["tags"][n])
        for k in TRACKED:
            sps[k].append(info["setpoints"][k])
        if bar is not None:
            bar.update(1)
        if terminated or truncated:
            reason = info["termination_reason"]
            break
    wall = time.perf_counter() - t0
    if bar is not None:
        bar.close()
    env.close()
    return EpisodeResult(
        controller=controller.name,
        scenario=base.scenario.name,
        dt=dt,
        seed=seed,
        t=np.array(t_list),
        tags={k: np.array(v) for k, v in rows.items()},
        actions=np.array(acts, dtype=float),
        setpoints={k: np.array(v) for k, v in sps.items()},
        load=np.array(loads),
        cost_grid=np.array(grid, dtype=float).reshape(-1, 5),
        compute_time=np.array(ctime),
        terminated=terminated,
        termination_reason=reason,
        wall_time=wall,
        extra={
            "property_margin": np.array(margins),
            "oracles": dict(controller.oracles),
            # the controller's own accounting (e.g. the coordinator's real-time accounting),
            # recorded under its statistics_key ("hierarchy" for the hierarchies)
            "statistics": controller.statistics(),
            "statistics_key": controller.statistics_key,
            # the estimator's accounting when the controller reads an estimate
            "observer": getattr(controller, "observer_statistics", dict)(),
        },
    )
