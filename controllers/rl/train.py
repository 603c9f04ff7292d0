"""Train an SB3 agent (PPO, SAC, TD3) on CryoColdBox-v0: ``cryo-gym rl train``.

``train`` builds ``n_envs`` sub-envs (each a ``ScenarioCycle`` over the training
scenarios, with the termination penalty, actions in [-1, 1]^3 and a ``Monitor``) in SB3's
``DummyVecEnv`` (one process: the plant is fast and the machines are small), normalises
observations with ``VecNormalize`` when the hyperparameters say so, trains, and writes to
``out``:

- ``policy.npz`` (the policy's weights and constructor arguments) and, if the run
  normalises, ``vecnormalize.json`` (the statistics): what ``rl:DIR`` reads, no pickles;
- ``model.zip`` and ``vecnormalize.pkl``: SB3's own files, to continue training with SB3
  (both hold pickles; ``rl:DIR`` reads them only with ``trust_pickle``, docs/rl.md);
- ``config.json``: algorithm, hyperparameters as read and their file, env keywords,
  scenarios, seed, timesteps, wall time, versions of Python and the libraries, git commit;
- ``monitor/*.monitor.csv``: one row per training episode (return, length, J_c_cl over the
  time survived, whether the plant left its domain, scenario);
- ``eval.csv``: J_c_cl of the deterministic policy on ``eval_scenario`` before training,
  every ``eval_freq`` steps and at the end, through the same runner as every controller;
- ``learning_curves.png``: both curves, with the PI baseline's J_c_cl on ``eval_scenario``.
"""

from __future__ import annotations

import csv
import json
import math
import platform
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from controllers.rl.curves import monitor_rows, plot_learning_curves
from controllers.rl.hyperparams import Hyperparameters, check_algo, load_hyperparameters
from cryo_gym.extras import require

DEFAULT_SCENARIOS = ("prbs", "load-step-up", "load-step-down")
MONITOR_KEYS = ("J_c_cl", "survived_s", "terminated_early", "scenario")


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


def make_training_env(
    scenarios: Sequence[str],
    n_envs: int,
    env_kwargs: dict[str, Any],
    termination_cost: float,
    monitor_dir: Path | None,
) -> Any:
    """The DummyVecEnv of ``n_envs`` scenario cycles (module docstring), not normalised."""
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    from controllers.rl.wrappers import (
        EpisodeScore,
        ScenarioCycle,
        TerminationPenalty,
        rescale_actions,
    )
    from cryo_gym.envs import CryoColdBoxEnv

    def factory(i: int) -> Any:
        def make() -> Any:
            inner = [
                EpisodeScore(TerminationPenalty(CryoColdBoxEnv(s, **env_kwargs), termination_cost))
                for s in scenarios
            ]
            env = rescale_actions(ScenarioCycle(inner, offset=i))
            filename = None if monitor_dir is None else str(monitor_dir / str(i))
            return Monitor(env, filename=filename, info_keywords=MONITOR_KEYS)

        return make

    return DummyVecEnv([factory(i) for i in range(n_envs)])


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
    """Progress bar, periodic evaluation and the wall-time budget, as one SB3 callback."""
    from stable_baselines3.common.callbacks import BaseCallback

    class Callback(BaseCallback):
        def _on_training_start(self) -> None:
            self.bar = None
            self.t0 = time.perf_counter()
            self.stopped_by_wall_time = False
            self.next_eval = eval_freq if eval_freq > 0 else math.inf
            if progress:
                from tqdm import tqdm

                self.bar = tqdm(total=total, unit="step", desc="training", file=sys.stderr)

        def _on_step(self) -> bool:
            if self.bar is not None:
                self.bar.update(min(self.num_timesteps, total) - self.bar.n)
            if self.num_timesteps >= self.next_eval:
                evaluate(self.num_timesteps)
                self.next_eval += eval_freq
            if max_wall_time is not None and time.perf_counter() - self.t0 > max_wall_time:
                self.stopped_by_wall_time = True
                return False
            return True

        def _on_training_end(self) -> None:
            if self.bar is not None:
                self.bar.close()

    return Callback()


Scorer = Callable[[Any, str], Mapping[str, Any]]
"""(controller, scenario name) -> the summary of one seed-0 episode with at least the keys
J_c_cl, terminated, termination_reason, simulated_s and violation_time_s
(``evaluation.runner.EpisodeResult.summary``): how training scores its policies."""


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
    eval_scenario: str = "paper-pulses",
    eval_freq: int | None = None,
    threads: int = 1,
    max_wall_time: float | None = None,
    scorer: Scorer | None = None,
) -> dict[str, Any]:
    """Train ``algo`` and save it to ``out`` (module docstring); returns the config record.

    timesteps / n_envs override the hyperparameter file's n_timesteps / n_envs; eval_freq
    (env steps, default timesteps / 10; 0: only at the end) scores the policy on
    eval_scenario with ``scorer`` (the command line passes ``evaluation.runner.score``;
    None: no evaluation episodes, ``final_eval`` and ``eval_pi_J_c_cl`` are None);
    threads: torch CPU threads; max_wall_time [s]: stop (and save) after this much wall
    time even if fewer than timesteps steps are done (recorded in config.json).
    """
    require("stable_baselines3", "rl train")  # fail early, naming the extra, if missing
    import torch
    from stable_baselines3.common.vec_env import VecNormalize

    from controllers.pi import DecentralizedPI
    from controllers.rl.policy import (
        CONFIG_FILE,
        MODEL_FILE,
        NORMALIZATION_FILE,
        RLPolicy,
        save_pickle_free,
    )
    from cryo_gym.scenarios import get_scenario

    check_algo(algo)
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
    names = [get_scenario(s).name for s in scenarios]  # ScenarioError (a ValueError) if bad
    eval_name = get_scenario(eval_scenario).name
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

    out = Path(out)
    (out / "monitor").mkdir(parents=True, exist_ok=True)
    for old in (out / "monitor").glob("*.monitor.csv"):
        old.unlink()
    if tensorboard:
        tb_dir = str(out / "tensorboard")
    torch.set_num_threads(int(threads))

    venv = make_training_env(names, hp.n_envs, env_kwargs, hp.termination_cost, out / "monitor")
    venv.seed(seed)
    vec_normalize = None
    if hp.normalize is not None:
        gamma = float(hp.algo_kwargs.get("gamma", 0.99))
        venv = vec_normalize = VecNormalize(venv, **{"gamma": gamma, **hp.normalize})
    model = _make_model(hp, venv, seed, tb_dir)
    if hp.init_action == "steady":
        _set_initial_action(model, algo, _initial_action(names, env_kwargs))

    record: dict[str, Any] = {
        "algo": algo,
        "hyperparams_file": hp.source,
        "hyperparams": hp.raw,
        "n_timesteps": hp.n_timesteps,
        "n_envs": hp.n_envs,
        "seed": seed,
        "scenarios": names,
        "env_kwargs": env_kwargs,
        "termination_cost": hp.termination_cost,
        "init_action": hp.init_action,
        "normalize": hp.normalize,
        "observation_shape": list(venv.observation_space.shape),
        "eval_scenario": eval_name,
        "versions": _versions(),
        "command": sys.argv,
    }

    record["eval_pi_J_c_cl"] = None
    if scorer is not None:
        pi = scorer(DecentralizedPI(period=env_kwargs["dt"]), eval_name)
        record["eval_pi_J_c_cl"] = pi["J_c_cl"]
    eval_rows: list[dict[str, Any]] = []
    t_start = time.perf_counter()
    eval_time = [0.0]

    def evaluate(step: int) -> None:
        if scorer is None:
            return
        t0 = time.perf_counter()
        policy = RLPolicy.from_parts(f"{algo}@{step}", model, vec_normalize, record)
        s = scorer(policy, eval_name)
        eval_time[0] += time.perf_counter() - t0
        eval_rows.append(
            {
                "timesteps": step,
                "wall_s": round(time.perf_counter() - t_start, 2),
                "J_c_cl": s["J_c_cl"],
                "terminated": s["terminated"],
                "termination_reason": s["termination_reason"],
                "survived_s": s["simulated_s"],
                "violation_time_s": s["violation_time_s"],
            }
        )

    callback = _make_callback(hp.n_timesteps, progress, evaluate, eval_freq, max_wall_time)
    if eval_freq > 0:
        evaluate(0)  # the untrained policy (with init_action steady: about the held start)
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
    record |= {
        "timesteps_done": int(model.num_timesteps),
        "max_wall_time_s": max_wall_time,
        "stopped_by_wall_time": bool(callback.stopped_by_wall_time),
        "wall_time_s": wall,
        "eval_wall_time_s": eval_time[0],
        "train_time_s": train_s,
        "steps_per_s": model.num_timesteps / train_s if train_s > 0 else None,
        "n_episodes": len(episodes),
        "n_episodes_terminated": int(sum(bool(e["terminated_early"]) for e in episodes)),
        "final_eval": eval_rows[-1] if eval_rows else None,
        "best_eval_J_c_cl": min(r["J_c_cl"] for r in eval_rows if not r["terminated"])
        if any(not r["terminated"] for r in eval_rows)
        else None,
    }
    (out / CONFIG_FILE).write_text(json.dumps(record, indent=2, default=str))
    curves = out / "learning_curves.png"
    plot_learning_curves(out, curves)
    record["learning_curves"] = str(curves)
    return record


__all__ = ["DEFAULT_SCENARIOS", "Scorer", "make_training_env", "train"]
