"""rl-zoo3 reads the shipped hyperparameter files unchanged and trains on both env ids.

rl-zoo3 is the optional extra ``zoo`` (not in dev: CI's 3.10 / 3.13 runs have no torch):
without it these tests skip.
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

pytest.importorskip("rl_zoo3")

from cryo_gym.controllers.rl.hyperparams import default_file  # noqa: E402


def _zoo_hyperparameters(algo: str, env_id: str, tmp_path) -> dict:
    """The hyperparameters as rl-zoo3's ExperimentManager reads and preprocesses them
    (what ``ExperimentManager.setup_experiment`` does before building the model)."""
    import argparse

    from rl_zoo3.exp_manager import ExperimentManager

    import cryo_gym  # noqa: F401  (registers the ids, as --gym-packages cryo_gym does)

    manager = ExperimentManager(
        argparse.Namespace(), algo, env_id, str(tmp_path), config=str(default_file(algo))
    )
    hyperparams, _ = manager.read_hyperparameters()
    hyperparams, *_ = manager._preprocess_hyperparams(hyperparams)
    return manager, hyperparams


@pytest.mark.parametrize("algo", ["ppo", "sac", "td3"])
@pytest.mark.parametrize("env_id", ["CryoColdBoxNormalized-v0", "CryoColdBox-v0"])
def test_rl_zoo3_reads_the_shipped_files(algo: str, env_id: str, tmp_path) -> None:
    manager, hp = _zoo_hyperparameters(algo, env_id, tmp_path)
    # what rl-zoo3 hands the algorithm: SB3 keywords only (no cryo-gym extension)
    assert not {"termination_penalty", "residual", "init_action", "env_kwargs"} & set(hp)
    assert manager.env_kwargs["dt"] == 2.0 and manager.env_kwargs["reward_scale"] > 0


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ["CryoColdBoxNormalized-v0", "CryoColdBox-v0"])
def test_rl_zoo3_trains_4096_steps(env_id: str, tmp_path) -> None:
    """The documented command: python -m rl_zoo3.train --algo ppo --env ID
    --gym-packages cryo_gym -n 4096 --conf-file <shipped ppo.yml> (about 2 min each)."""
    cmd = [sys.executable, "-m", "rl_zoo3.train", "--algo", "ppo", "--env", env_id,
           "--gym-packages", "cryo_gym", "-n", "4096", "--conf-file", str(default_file("ppo")),
           "-f", str(tmp_path), "--seed", "0", "--eval-freq", "-1"]  # fmt: skip
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=1800, env=os.environ)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "total_timesteps      | 4096" in out.stdout
    assert "nan" not in out.stdout.lower()
