"""Train an SB3 agent (PPO, SAC, TD3) on CryoColdBoxNormalized-v0: ``cryo-gym rl train``.

``train`` builds the training vector env (``cryo_gym.controllers.rl.vec``: the batched env by
default, or SB3's ``DummyVecEnv`` / ``SubprocVecEnv`` of single envs; optionally residual
actions around a PI), normalises observations with ``VecNormalize`` when the
hyperparameters say so, trains, and writes to ``out``:

- ``policy.npz`` (the policy's weights and constructor arguments) and, if the run
  normalises, ``vecnormalize.json`` (the statistics): what ``rl:DIR`` reads, no pickles;
- ``best/``: the same files (and ``config.json``) of the best policy on the validation
  episodes (``cryo_gym.controllers.rl.scenarios``, never a scoring scenario), an SB3
  ``EvalCallback``-style checkpoint, kept whenever an evaluation improves on it, and
  ``checkpoints/STEP/`` the same of every evaluated policy;
- ``model.zip`` and ``vecnormalize.pkl``: SB3's own files, to continue training with SB3
  (both hold pickles; ``rl:DIR`` reads them only with ``trust_pickle``, docs/rl.md);
- ``config.json``: algorithm, hyperparameters as read and their file, env keywords,
  scenarios, seed, timesteps, wall time, steps/s, versions, git commit;
- ``monitor/vec.monitor.csv``: one row per training episode (return, length, J_c_cl over the
  time survived, whether the plant left its domain, scenario);
- ``eval.csv``: J_c_cl of the deterministic policy on each validation scenario before
  training, every ``eval_freq`` steps and at the end, through the same runner as every
  controller, and the validation score (their mean; a policy that leaves the domain in one
  of them is never the best);
- ``learning_curves.png``: both curves, with the PI baseline's validation score;
- with ``tensorboard``: SB3's logs plus ``eval/J_c_cl`` (each validation scenario and their
  mean), ``eval/terminations``, ``eval/survived_s``, and per training episode
  ``episodes/J_c_cl``, ``episodes/survived_s`` and ``episodes/terminated``.
"""

from __future__ import annotations

import csv
import math
import platform
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cryo_gym.controllers.rl.curves import monitor_rows, plot_learning_curves
from cryo_gym.controllers.rl.hyperparams import Hyperparameters, check_algo, load_hyperparameters
from cryo_gym.controllers.rl.scenarios import (
    SCORING_SCENARIOS,
    TRAINING_SCENARIOS,
    VALIDATION_SCENARIOS,
    parse_episode,
)
from cryo_gym.controllers.rl.vec import VEC_ENVS, make_training_venv
from cryo_gym.extras import require

DEFAULT_SCENARIOS = TRAINING_SCENARIOS
BEST_DIR = "best"
CHECKPOINTS_DIR = "checkpoints"


def _versions() -> dict[str, str]:
    import casadi
    import gymnasium
    import stable_baselines3
    import torch

    import cryo_gym

    out = {
        "python": platform.python_version(),
        "cryo_gym": cryo_gym.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "torch": torch.__version__,
        "gymnasium": gymnasium.__version__,
        "numpy": np.__version__,
        "casadi": casadi.__version__,
    }
    try:
        root = Path(cryo_gym.__file__).resolve().parent.parent
        commit = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            check=False,
        ).stdout.strip()
        out["git_commit"] = commit or "unknown"
    except (OSError, subprocess.SubprocessError):
        out["git_commit"] = "unknown"
    return out


def _check_env_kwargs(env_kwargs: dict[str, Any]) -> None:
    import inspect

    from cryo_gym.envs import CryoColdBoxEnv

    allowed = set(inspect.signature(CryoColdBoxEnv.__init__).parameters) - {"self", "scenario"}
    bad = set(env_kwargs) - allowed
    if bad:
        raise ValueError(f"env_kwargs: unknown keys {sorted(bad)}; allowed {sorted(allowed)}")


def _initial_action(scenarios: Sequence[str], env_kwargs: dict[str, Any]) -> np.ndarray:
    """The mean starting steady-state input of the scenarios, rescaled to [-1, 1]^3."""
    from cryo_gym.envs import CryoColdBoxEnv

    acts = []
    for s in scenarios:
        env = CryoColdBoxEnv(s, **env_kwargs)
        _, info = env.reset(seed=0)
        lo, hi = env.action_space.low, env.action_space.high
        acts.append(2.0 * (info["initial_action"] - lo) / (hi - lo) - 1.0)
    return np.mean(acts, axis=0)


def _set_initial_action(model: Any, algo: str, a: np.ndarray) -> None:
    """Make the untrained policy's mean action ``a`` (in [-1, 1]^3): output bias, small
    output weights (tanh-squashed policies: bias atanh(a))."""
    import torch

    with torch.no_grad():
        if algo == "ppo":
            layer = model.policy.action_net
            target = torch.as_tensor(a, dtype=layer.bias.dtype)
        else:
            mu = model.actor.mu
            linear = [m for m in mu.modules() if isinstance(m, torch.nn.Linear)]
            layer = linear[-1]
            target = torch.atanh(torch.as_tensor(np.clip(a, -0.95, 0.95), dtype=layer.bias.dtype))
        layer.weight.mul_(0.01)
        layer.bias.copy_(target)
        if algo == "td3":
            model.actor_target.load_state_dict(model.actor.state_dict())


def _make_model(hp: Hyperparameters, venv: Any, seed: int, tensorboard_log: str | None) -> Any:
    import stable_baselines3 as sb3
    from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

    cls = {"ppo": sb3.PPO, "sac": sb3.SAC, "td3": sb3.TD3}[hp.algo]
    kwargs = dict(hp.algo_kwargs)
    if hp.noise_type is not None:
        if hp.algo == "ppo":
            raise ValueError(f"{hp.source}: noise_type is for sac/td3, not ppo")
        n = venv.action_space.shape[0]
        noise = NormalActionNoise if hp.noise_type == "normal" else OrnsteinUhlenbeckActionNoise
        kwargs["action_noise"] = noise(np.zeros(n), hp.noise_std * np.ones(n))
    try:
        return cls(
            hp.policy,
            venv,
            seed=seed,
            verbose=0,
            device="cpu",
            tensorboard_log=tensorboard_log,
            **kwargs,
        )
    except TypeError as err:
        raise ValueError(
            f"{hp.source}: hyperparameters not accepted by {cls.__name__}: {err}"
        ) from err


def _make_callback(
    total: int, progress: bool, evaluate: Any, eval_freq: int, max_wall_time: float | None
) -> Any:
    """Progress bar, periodic evaluation, the wall-time budget and the training episodes'
    TensorBoard scalars, as one SB3 callback. ``rollout_s``: the wall time of the rollouts
    (the envs, the wrappers and the policy's forward passes), less the evaluations run
    inside them; ``update_s``: the wall time between a rollout's end and the next one's
    start or the training's end (the algorithm's updates and logging)."""
    from stable_baselines3.common.callbacks import BaseCallback

    class Callback(BaseCallback):
        def _on_training_start(self) -> None:
            self.bar = None
            self.t0 = time.perf_counter()
            self.stopped_by_wall_time = False
            self.rollout_s = self.update_s = 0.0
            self.t_end: float | None = None
            self.in_rollout = False
            self.next_eval = eval_freq if eval_freq > 0 else math.inf
            if progress:
                from tqdm import tqdm

                self.bar = tqdm(total=total, unit="step", desc="training", file=sys.stderr)

        def _on_rollout_start(self) -> None:
            self.t_rollout = time.perf_counter()
            self.in_rollout = True
            if self.t_end is not None:
                self.update_s += self.t_rollout - self.t_end

        def _on_rollout_end(self) -> None:
            self.t_end = time.perf_counter()
            self.in_rollout = False
            self.rollout_s += self.t_end - self.t_rollout

        def _on_step(self) -> bool:
            if self.bar is not None:
                self.bar.update(min(self.num_timesteps, total) - self.bar.n)
            for info in self.locals.get("infos", ()):
                if "J_c_cl" in info and "episode" in info:
                    self.logger.record_mean("episodes/J_c_cl", float(info["J_c_cl"]))
                    self.logger.record_mean("episodes/survived_s", float(info["survived_s"]))
                    self.logger.record_mean(
                        "episodes/terminated", float(bool(info["terminated_early"]))
                    )
            if self.num_timesteps >= self.next_eval:
                t0 = time.perf_counter()
                evaluate(self.num_timesteps, self.logger)
                self.t_rollout += time.perf_counter() - t0  # not the rollout's time
                self.next_eval += eval_freq
            if max_wall_time is not None and time.perf_counter() - self.t0 > max_wall_time:
                self.stopped_by_wall_time = True
                return False
            return True

        def _on_training_end(self) -> None:
            now = time.perf_counter()
            if self.in_rollout:  # stopped inside a rollout (the wall-time budget): SB3
                self.rollout_s += now - self.t_rollout  # calls no rollout end then
            elif self.t_end is not None:
                self.update_s += now - self.t_end
            if self.bar is not None:
                self.bar.close()

    return Callback()


Scorer = Callable[..., Mapping[str, Any]]
"""(controller, scenario name, seed=0) -> the summary of one episode with at least the
keys J_c_cl, terminated, termination_reason, simulated_s and violation_time_s
(``cryo_gym.evaluation.runner.score``): how training scores its policies."""


def validation_score(rows: Sequence[Mapping[str, Any]]) -> float:
    """The mean J_c_cl of one evaluation's validation episodes; inf if one left the
    domain (such a policy is never the best)."""
    if any(r["terminated"] for r in rows):
        return math.inf
    return float(np.mean([r["J_c_cl"] for r in rows]))


def train(
    algo: str,
    timesteps: int | None = None,
    seed: int = 0,
    n_envs: int | None = None,
    scenarios: Sequence[str] = DEFAULT_SCENARIOS,
    out: str | Path = "runs/rl",
    hyperparams: str | Path | None = None,
    tensorboard: bool = False,
    progress: bool = True,
    eval_scenarios: Sequence[str] = VALIDATION_SCENARIOS,
    eval_freq: int | None = None,
    threads: int = 1,
    max_wall_time: float | None = None,
    scorer: Scorer | None = None,
    vec_env: str = "batched",
) -> dict[str, Any]:
    """Train ``algo`` and save it to ``out`` (module docstring); returns the config record.

    timesteps / n_envs override the hyperparameter file's n_timesteps / n_envs; eval_freq
    (env steps, default timesteps / 10; 0: only at the end) scores the policy on
    eval_scenarios (seed 0; never a scoring scenario: ValueError) with ``scorer`` (the
    command line passes ``cryo_gym.evaluation.runner.score``; None: no evaluation episodes and no
    best-policy checkpoint); threads: torch CPU threads; max_wall_time [s]: stop (and
    save) after this much wall time even if fewer than timesteps steps are done;
    vec_env: ``batched`` | ``dummy`` | ``subproc`` (``cryo_gym.controllers.rl.vec``).
    """
    require("stable_baselines3", "rl train")  # fail early, naming the extra, if missing
    import torch
    from stable_baselines3.common.vec_env import VecNormalize

    from cryo_gym.controllers.pi import DecentralizedPI
    from cryo_gym.controllers.rl.policy import (
        CONFIG_FILE,
        MODEL_FILE,
        NORMALIZATION_FILE,
        RLPolicy,
        save_pickle_free,
    )
    from cryo_gym.scenarios import get_scenario

    check_algo(algo)
    if vec_env not in VEC_ENVS:
        raise ValueError(f"vec_env must be one of {list(VEC_ENVS)}, got {vec_env!r}")
    hp = load_hyperparameters(algo, hyperparams)
    if timesteps is not None:
        if not 1 <= timesteps <= 10**9:
            raise ValueError(f"timesteps must be in [1, 1e9], got {timesteps}")
        hp.n_timesteps = int(timesteps)
    if n_envs is not None:
        if not 1 <= n_envs <= 64:
            raise ValueError(f"n_envs must be in [1, 64], got {n_envs}")
        hp.n_envs = int(n_envs)
    if not scenarios:
        raise ValueError("scenarios: give at least one")
    found = [get_scenario(s) for s in scenarios]  # ScenarioError (a ValueError) if bad
    names = [s.name for s in found]  # for the record; the envs take what was given (a file
    specs = [str(s) for s in scenarios]  # path is not a registered name)
    episodes_spec = [parse_episode(s) for s in eval_scenarios]
    episodes_spec = [(get_scenario(n).name, seed) for n, seed in episodes_spec]
    eval_names = [n if seed == 0 and "@" not in spec else f"{n}@{seed}"
                  for (n, seed), spec in zip(episodes_spec, eval_scenarios)]  # fmt: skip
    scoring = sorted({n for n, _ in episodes_spec} & set(SCORING_SCENARIOS))
    if scoring:
        raise ValueError(
            f"eval scenarios {scoring} are scoring scenarios: a policy is never selected on "
            f"them (validation scenarios: {list(VALIDATION_SCENARIOS)})"
        )
    if eval_freq is None:
        eval_freq = max(hp.n_timesteps // 10, 1)
    if eval_freq < 0:
        raise ValueError(f"eval_freq must be >= 0 steps, got {eval_freq}")
    if max_wall_time is not None and not max_wall_time > 0:
        raise ValueError(f"max_wall_time must be > 0 s, got {max_wall_time}")
    if not 1 <= threads <= 64:
        raise ValueError(f"threads must be in [1, 64], got {threads}")
    tb_dir = None
    if tensorboard:
        import importlib.util

        if importlib.util.find_spec("tensorboard") is None:
            raise ValueError(
                "tensorboard logs need the tensorboard package: pip install 'cryo-gym[tensorboard]'"
            )
    env_kwargs = {"dt": 2.0, **hp.env_kwargs}
    _check_env_kwargs(env_kwargs)
    dt = float(env_kwargs["dt"])
    gamma = float(hp.algo_kwargs.get("gamma", 0.99))
    horizon = hp.termination_horizon
    if horizon is None:
        horizon = 1.0 / (1.0 - gamma) if gamma < 1 else math.inf
    length = env_kwargs.get("episode_length")
    lengths = {s.name: float(length if length is not None else s.duration) for s in found}
    residual = None if hp.residual is None else {"base": hp.residual, "scale": hp.residual_scale}

    out = Path(out)
    (out / "monitor").mkdir(parents=True, exist_ok=True)
    for old in (out / "monitor").glob("*.monitor.csv"):
        old.unlink()
    if tensorboard:
        tb_dir = str(out / "tensorboard")
    torch.set_num_threads(int(threads))

    venv, _ = make_training_venv(
        vec_env, specs, hp.n_envs, env_kwargs, lengths, hp.termination_penalty, horizon,
        residual, out / "monitor",
    )  # fmt: skip
    venv.seed(seed)
    vec_normalize = None
    if hp.normalize is not None:
        venv = vec_normalize = VecNormalize(venv, **{"gamma": gamma, **hp.normalize})
    model = _make_model(hp, venv, seed, tb_dir)
    if hp.init_action == "steady":
        _set_initial_action(model, algo, _initial_action(specs, env_kwargs))
    elif residual is not None:  # the untrained mean residual is 0: the PI itself
        _set_initial_action(model, algo, np.zeros(3))

    record: dict[str, Any] = {
        "algo": algo,
        "env_id": "CryoColdBoxNormalized-v0",
        "hyperparams_file": hp.source,
        "hyperparams": hp.raw,
        "extensions": hp.extensions,
        "n_timesteps": hp.n_timesteps,
        "n_envs": hp.n_envs,
        "vec_env": vec_env,
        "seed": seed,
        "scenarios": names,
        "env_kwargs": env_kwargs,
        "residual": residual,
        "termination_penalty": hp.termination_penalty,
        "termination_horizon": horizon,
        "init_action": hp.init_action,
        "normalize": hp.normalize,
        "observation_shape": list(venv.observation_space.shape),
        "eval_scenarios": eval_names,
        "oracles": {"state": "measured",
                    "load": "true" if env_kwargs.get("observe_load") else "none"},
        "versions": _versions(),
        "command": sys.argv,
    }  # fmt: skip

    record["eval_pi"] = None
    if scorer is not None:
        pi = DecentralizedPI(period=dt)
        rows = [scorer(pi, name, seed=seed) for name, seed in episodes_spec]
        record["eval_pi"] = {
            "controller": "pi",
            "J_c_cl": {n: r["J_c_cl"] for n, r in zip(eval_names, rows)},
            "score": validation_score(rows),
        }
    eval_rows: list[dict[str, Any]] = []
    best: dict[str, Any] = {"score": math.inf, "timesteps": None}
    t_start = time.perf_counter()
    eval_time = [0.0]

    def evaluate(step: int, logger: Any = None) -> None:
        if scorer is None:
            return
        t0 = time.perf_counter()
        policy = RLPolicy.from_parts(f"{algo}@{step}", model, vec_normalize, record)
        rows = []
        for name, (scenario, seed) in zip(eval_names, episodes_spec):
            s = scorer(policy, scenario, seed=seed)
            rows.append(
                {
                    "timesteps": step,
                    "wall_s": round(time.perf_counter() - t_start, 2),
                    "scenario": name,
                    "J_c_cl": s["J_c_cl"],
                    "terminated": s["terminated"],
                    "termination_reason": s["termination_reason"],
                    "survived_s": s["simulated_s"],
                    "violation_time_s": s["violation_time_s"],
                }
            )
        score = validation_score(rows)
        for r in rows:
            r["score"] = score
        eval_rows.extend(rows)
        # every evaluated policy is kept (checkpoints/STEP, about 100 kB each), the best
        # also as best/
        folders = [out / CHECKPOINTS_DIR / str(step)]
        if score < best["score"]:
            best.update(score=score, timesteps=step)
            folders.append(out / BEST_DIR)
        for folder in folders:
            folder.mkdir(parents=True, exist_ok=True)
            save_pickle_free(folder, model.policy, vec_normalize)
            (folder / CONFIG_FILE).write_text(
                dumps({**record, "timesteps_done": step, "validation_score": score,
                       "validation": rows})
            )  # fmt: skip
        if logger is not None:
            for r in rows:
                logger.record(f"eval/J_c_cl/{r['scenario']}", r["J_c_cl"])
            logger.record("eval/J_c_cl/mean", float(np.mean([r["J_c_cl"] for r in rows])))
            logger.record("eval/terminations", sum(bool(r["terminated"]) for r in rows))
            logger.record("eval/survived_s", float(np.mean([r["survived_s"] for r in rows])))
            logger.record("eval/best_score", best["score"])
        eval_time[0] += time.perf_counter() - t0

    callback = _make_callback(hp.n_timesteps, progress, evaluate, eval_freq, max_wall_time)
    if eval_freq > 0:
        evaluate(0)  # the untrained policy (with a residual: the PI itself)
    model.learn(total_timesteps=hp.n_timesteps, callback=callback, tb_log_name=algo)
    # the training's own time: the learning loop, less the evaluations run inside it
    train_s = time.perf_counter() - t_start - eval_time[0]
    if scorer is not None and (not eval_rows or eval_rows[-1]["timesteps"] != model.num_timesteps):
        evaluate(model.num_timesteps)
    wall = time.perf_counter() - t_start

    model.save(out / MODEL_FILE)
    if vec_normalize is not None:
        vec_normalize.save(str(out / NORMALIZATION_FILE))
    save_pickle_free(out, model.policy, vec_normalize)
    venv.close()
    if eval_rows:
        with (out / "eval.csv").open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(eval_rows[0]))
            writer.writeheader()
            writer.writerows(eval_rows)
    episodes = monitor_rows(out / "monitor")
    last = (
        [r for r in eval_rows if r["timesteps"] == eval_rows[-1]["timesteps"]] if eval_rows else []
    )
    record |= {
        "timesteps_done": int(model.num_timesteps),
        "max_wall_time_s": max_wall_time,
        "stopped_by_wall_time": bool(callback.stopped_by_wall_time),
        "wall_time_s": wall,
        "eval_wall_time_s": eval_time[0],
        "train_time_s": train_s,
        "steps_per_s": model.num_timesteps / train_s if train_s > 0 else None,
        # of train_time_s: the rollouts (envs, wrappers, forward passes) and the
        # algorithm's updates (the rest: the set-up before the first rollout, the envs' reset)
        "rollout_time_s": callback.rollout_s,
        "update_time_s": callback.update_s,
        "n_episodes": len(episodes),
        "n_episodes_terminated": int(sum(_truthy(e["terminated_early"]) for e in episodes)),
        "final_eval": {"score": validation_score(last), "rows": last} if last else None,
        "best_eval": None if best["timesteps"] is None else {
            "score": best["score"], "timesteps": best["timesteps"], "folder": BEST_DIR},
    }  # fmt: skip
    (out / CONFIG_FILE).write_text(dumps(record))
    curves = out / "learning_curves.png"
    plot_learning_curves(out, curves)
    record["learning_curves"] = str(curves)
    return record


def _truthy(v: Any) -> bool:
    return v in (True, "True", "true", "1", 1)


def dumps(record: dict[str, Any]) -> str:
    """A record as strict JSON (infinities as null)."""
    from cryo_gym.jsonio import dumps as strict

    return strict(record, indent=2, default=str)


__all__ = ["BEST_DIR", "DEFAULT_SCENARIOS", "Scorer", "train", "validation_score"]
