"""RL training with SB3: a short PPO run saved, reloaded and scored by the runner."""

from __future__ import annotations

import csv
import json
import pickle
import shutil

import numpy as np
import pytest

# The RL stack (SB3 and torch) is not installed in CI's Python 3.10 / 3.13 runs (.ci/run).
pytest.importorskip("stable_baselines3")

from cryo_gym.controllers import make_controller  # noqa: E402
from cryo_gym.controllers.rl.hyperparams import HyperparameterError, load_hyperparameters  # noqa: E402
from cryo_gym.controllers.rl.policy import PolicyLoadError  # noqa: E402
from cryo_gym.controllers.rl.train import train  # noqa: E402
from cryo_gym.envs import CryoColdBoxEnv  # noqa: E402
from cryo_gym.evaluation import run_episode  # noqa: E402
from cryo_gym.evaluation.cli import main  # noqa: E402
from cryo_gym.evaluation.runner import score  # noqa: E402

TINY_PPO = """
CryoColdBoxNormalized-v0:
  n_envs: 2
  n_timesteps: 256
  policy: 'MlpPolicy'
  normalize: "{'norm_obs': True, 'norm_reward': False}"
  n_steps: 64
  batch_size: 64
  n_epochs: 2
  learning_rate: lin_3e-4
  policy_kwargs: "dict(net_arch=[16, 16], activation_fn=nn.Tanh, log_std_init=-1.0)"
  env_kwargs:
    dt: 2.0
    reward_scale: !!float 1e-5
    episode_length: 120.0
cryo-gym:
  residual: pi
  residual_scale: [0.1, 0.1, 0.05]
"""


@pytest.fixture(scope="module")
def ppo_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("rl")
    hp = folder / "ppo.yml"
    hp.write_text(TINY_PPO)
    rec = train(
        "ppo",
        timesteps=256,
        seed=3,
        scenarios=["load-step-up", "prbs"],
        out=folder / "run",
        hyperparams=hp,
        progress=False,
        eval_freq=0,
        eval_scenarios=["rl-validation-pulses"],
        scorer=score,
    )
    return folder / "run", rec


def test_short_ppo_run_saves_what_it_documents(ppo_run) -> None:
    out, rec = ppo_run
    for name in ("policy.npz", "vecnormalize.json", "model.zip", "vecnormalize.pkl",
                 "config.json", "eval.csv", "learning_curves.png", "best/policy.npz",
                 "best/vecnormalize.json", "best/config.json"):  # fmt: skip
        assert (out / name).is_file(), name
    saved = json.loads((out / "config.json").read_text())
    assert saved["algo"] == "ppo" and saved["seed"] == 3
    assert saved["timesteps_done"] == 256  # 2 rollouts of 2 envs x 64 steps
    assert saved["scenarios"] == ["load-step-up", "prbs"]
    assert {"stable_baselines3", "torch", "gymnasium", "cryo_gym"} <= set(saved["versions"])
    assert saved["hyperparams"]["n_steps"] == 64
    assert saved["vec_env"] == "batched" and saved["residual"]["base"] == "pi"
    assert saved["observation_shape"] == [14]  # 11 observations and the PI's 3 actions
    # steps/s of the training alone: the final evaluation (after the learning loop) is not
    # in its time, which made it 6e10 steps/s when it was subtracted from the wall time
    assert 0 < saved["steps_per_s"] < 1e5
    assert saved["train_time_s"] < saved["wall_time_s"]
    # its split: rollouts and updates (test_training_time_split_leaves_out_the_evaluations)
    assert saved["rollout_time_s"] > 0 and saved["update_time_s"] > 0
    assert saved["rollout_time_s"] + saved["update_time_s"] <= saved["train_time_s"]
    # 120 s episodes of 60 steps: 256 steps over 2 envs hold at least 2 finished episodes
    # per env; env i runs scenario i
    with open(out / "monitor" / "vec.monitor.csv") as f:
        f.readline()
        episodes = list(csv.DictReader(f))
    assert len(episodes) >= 4
    assert {e["scenario"] for e in episodes} == {"load-step-up", "prbs"}
    assert all(float(e["J_c_cl"]) > 0 for e in episodes)


def test_training_time_split_leaves_out_the_evaluations(tmp_path) -> None:
    """rollout_time_s and update_time_s: the evaluations run inside a rollout (here 1 s
    each) are in neither, and a run stopped by its wall-time budget inside its first
    rollout has that rollout's time as rollout time, no update time."""
    import time

    hp = tmp_path / "ppo.yml"
    hp.write_text(TINY_PPO)
    row = {"J_c_cl": 1.0, "terminated": False, "termination_reason": None,
           "simulated_s": 120.0, "violation_time_s": 0.0}  # fmt: skip

    def slow_scorer(policy, scenario, seed=0):
        time.sleep(1.0)
        return row

    common = dict(timesteps=256, seed=0, scenarios=["prbs"], hyperparams=hp, progress=False,
                  eval_scenarios=["rl-validation-pulses"], scorer=slow_scorer)  # fmt: skip
    rec = train("ppo", out=tmp_path / "a", eval_freq=64, **common)
    assert rec["eval_wall_time_s"] >= 4.0  # evaluations at 64, 128, 192 and 256 steps, at least
    assert rec["rollout_time_s"] > 0 and rec["update_time_s"] > 0
    assert rec["rollout_time_s"] + rec["update_time_s"] <= rec["train_time_s"]
    stopped = train("ppo", out=tmp_path / "b", eval_freq=0, max_wall_time=1e-6, **common)
    assert stopped["stopped_by_wall_time"] and stopped["timesteps_done"] < 256
    assert stopped["rollout_time_s"] > 0 and stopped["update_time_s"] == 0.0


def test_reloaded_policy_scores_like_the_trained_one(ppo_run) -> None:
    """rl:DIR through the runner gives exactly the J_c_cl measured in memory at the end
    of training (same model, same frozen statistics, same wrappers)."""
    out, rec = ppo_run
    policy = make_controller(f"rl:{out}", period=2.0)
    result = run_episode(policy, "rl-validation-pulses", seed=0)
    final = rec["final_eval"]["rows"][0]["J_c_cl"]
    assert result.summary()["J_c_cl"] == pytest.approx(final, rel=1e-12)
    assert policy.oracles == {"state": "measured", "load": "none"}


def test_runner_applies_the_training_wrappers(ppo_run) -> None:
    """The first applied action is the PI's plus the residual scale times the model's
    output on the normalised observation with the PI's action appended, mapped from
    [-1, 1] to the physical ranges."""
    from cryo_gym.controllers import DecentralizedPI
    from cryo_gym.envs.wrappers import observation_scaling

    out, _ = ppo_run
    policy = make_controller(f"rl:{out}")
    result = run_episode(policy, "load-step-up", seed=0, episode_length=10.0)
    env = CryoColdBoxEnv("load-step-up", dt=2.0)
    obs, info = env.reset(seed=0)
    lo, hi = env.action_space.low, env.action_space.high
    pi = DecentralizedPI()
    center, scale = observation_scaling(env.observation_names)
    scaled = ((obs - center) / scale).astype(np.float32)
    pi.reset(center + scale * scaled.astype(float), info)
    a_pi = 2 * (pi.act(center + scale * scaled.astype(float), {}) - lo) / (hi - lo) - 1
    stats = json.loads((out / "vecnormalize.json").read_text())
    with open(out / "vecnormalize.pkl", "rb") as f:  # SB3's own file, written by this test
        rms = pickle.load(f).obs_rms
    assert stats["mean"] == rms.mean.tolist() and stats["var"] == rms.var.tolist()
    mean, var = np.array(stats["mean"]), np.array(stats["var"])
    o = np.concatenate([scaled, a_pi.astype(np.float32)])
    z = np.clip((o - mean) / np.sqrt(var + 1e-8), -10, 10).astype(np.float32)
    r, _ = policy.model.predict(z, deterministic=True)
    a = np.clip(a_pi + np.array([0.1, 0.1, 0.05]) * np.clip(r, -1, 1), -1, 1)
    physical = np.clip(lo + (a + 1) / 2 * (hi - lo), lo, hi)
    np.testing.assert_allclose(result.actions[0], physical, rtol=1e-5, atol=1e-5)


def test_batched_and_dummy_training_envs_give_the_same_episodes() -> None:
    """The training vector env over the batched env and over SB3's DummyVecEnv: the same
    observations (with the PI's actions), rewards and episode ends for the same actions,
    a termination charged the penalty."""
    from cryo_gym.controllers.rl.vec import make_training_venv

    kw = {"dt": 10.0, "reward_scale": 5e-6}
    lengths = {"nominal": 1500.0, "prbs": 3600.0}
    res = {"base": "pi", "scale": [1.0, 1.0, 1.0]}
    runs = []
    for vec_env in ("batched", "dummy"):
        venv, _ = make_training_venv(vec_env, ["nominal", "prbs"], 2, kw, lengths, 1.0, 100.0,
                                     res, None)  # fmt: skip
        venv.seed(4)
        steps = [venv.reset()]
        for k in range(12):  # CV155 open, heater off in env 0: its bath empties
            act = np.array([[1.0, -1.0, -1.0], [0.1 * (k % 3 - 1)] * 3], dtype=np.float32)
            obs, r, done, infos = venv.step(act)
            steps.append((obs, r, done, [i.get("termination_penalty") for i in infos]))
        runs.append(steps)
        venv.close()
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    for (o1, r1, d1, p1), (o2, r2, d2, p2) in zip(runs[0][1:], runs[1][1:]):
        np.testing.assert_allclose(o1, o2, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(r1, r2, rtol=1e-6)
        assert d1.tolist() == d2.tolist() and p1 == p2
    penalties = [p[0] for _, _, _, p in runs[0][1:] if p[0] is not None]
    assert penalties and set(penalties) == {100.0}  # min(steps left, horizon) x 1.0


def test_run_cli_with_rl_controller(ppo_run, capsys) -> None:
    out, _ = ppo_run
    argv = [
        "run",
        "--controller",
        f"rl:{out}",
        "--scenario",
        "nominal",
        "--episode-length",
        "20",
        "--json",
        "--no-progress",
    ]
    assert main(argv) == 0
    rec = json.loads(capsys.readouterr().out)
    assert rec["controller"] == f"rl:{out}" and rec["n_cost_grid"] == 20


def test_bad_arguments_give_clear_errors(ppo_run, tmp_path, capsys) -> None:
    out, _ = ppo_run
    with pytest.raises(ValueError, match="algo must be one of"):
        train("dqn", out=tmp_path / "x")
    with pytest.raises(SystemExit) as exc:
        main(["rl", "train", "--algo", "dqn"])
    assert exc.value.code == 2
    assert "invalid choice: 'dqn'" in capsys.readouterr().err
    # missing policy files
    broken = tmp_path / "broken"
    shutil.copytree(out, broken)
    (broken / "model.zip").unlink()
    (broken / "policy.npz").unlink()
    with pytest.raises(PolicyLoadError, match=r"missing policy.npz \(and model.zip\)"):
        make_controller(f"rl:{broken}")
    assert main(["run", "--controller", f"rl:{broken}", "--no-progress"]) == 2
    assert "missing policy.npz" in capsys.readouterr().err
    with pytest.raises(PolicyLoadError, match="no such folder"):
        make_controller(f"rl:{tmp_path / 'nowhere'}")
    # a model trained on 11 observations (+3), asked to run on 12 (observe_load=True)
    with pytest.raises(ValueError, match=r"shape \(14,\), the env gives \(15,\)"):
        run_episode(make_controller(f"rl:{out}"), "nominal", observe_load=True)
    with pytest.raises(ValueError, match="trained at dt = 2 s"):
        run_episode(make_controller(f"rl:{out}"), "nominal", dt=5.0)
    with pytest.raises(ValueError, match="trained at dt = 2 s"):
        make_controller(f"rl:{out}", period=1.0)
    # bad training options
    import importlib.util

    if importlib.util.find_spec("tensorboard") is None:
        assert main(["rl", "train", "--algo", "ppo", "--tensorboard", "--out", str(tmp_path)]) == 2
        assert "pip install 'cryo-gym[tensorboard]'" in capsys.readouterr().err
    with pytest.raises(ValueError, match="timesteps must be in"):
        train("ppo", timesteps=0, out=tmp_path / "x")
    with pytest.raises(ValueError, match="unknown scenario"):
        train("ppo", timesteps=10, scenarios=["no-such-scenario"], out=tmp_path / "x")
    with pytest.raises(ValueError, match="scoring scenarios: a policy is never selected"):
        train("ppo", timesteps=10, eval_scenarios=["paper-pulses"], out=tmp_path / "x")
    with pytest.raises(ValueError, match="vec_env must be one of"):
        train("ppo", timesteps=10, vec_env="ray", out=tmp_path / "x")


def test_hyperparameter_files(tmp_path) -> None:
    """The shipped files: rl-zoo3 sections for both ids with rl-zoo3's keys only (no
    cryo-gym key that rl-zoo3 would pass to the algorithm), cryo-gym's extensions in
    their own section."""
    import yaml

    from cryo_gym.controllers.rl.hyperparams import default_file

    for algo in ("ppo", "sac", "td3"):
        hp = load_hyperparameters(algo)
        assert hp.normalize == {"norm_obs": True, "norm_reward": False}
        assert hp.env_kwargs["reward_scale"] > 0
        assert hp.residual == "pi" and hp.init_action == "zero"
        data = yaml.safe_load(default_file(algo).read_text())  # as rl-zoo3 reads it
        assert {"CryoColdBoxNormalized-v0", "CryoColdBox-v0", "cryo-gym"} <= set(data)
        for env_id in ("CryoColdBoxNormalized-v0", "CryoColdBox-v0"):
            section = data[env_id]
            assert "n_timesteps" in section and "env_kwargs" in section
            assert not {"termination_cost", "termination_penalty", "init_action",
                        "residual"} & set(section)  # fmt: skip
    import torch.nn as nn

    ppo = load_hyperparameters("ppo")
    assert ppo.algo_kwargs["policy_kwargs"]["activation_fn"] is nn.Tanh
    evil = tmp_path / "evil.yml"
    evil.write_text("CryoColdBox-v0:\n  policy_kwargs: \"__import__('os').getcwd()\"\n")
    with pytest.raises(HyperparameterError, match="cannot read policy_kwargs"):
        load_hyperparameters("ppo", evil)
    unknown = tmp_path / "unknown.yml"
    unknown.write_text("CryoColdBoxNormalized-v0:\n  n_steps: 64\n  not_a_ppo_option: 1\n")
    with pytest.raises(ValueError, match="not accepted by PPO.*not_a_ppo_option"):
        train("ppo", timesteps=10, hyperparams=unknown, out=tmp_path / "u", progress=False)
    with pytest.raises(HyperparameterError, match="does not exist"):
        load_hyperparameters("sac", tmp_path / "missing.yml")
    moved = tmp_path / "moved.yml"
    moved.write_text("CryoColdBoxNormalized-v0:\n  termination_cost: 1\n")
    with pytest.raises(HyperparameterError, match="goes into the section 'cryo-gym'"):
        load_hyperparameters("ppo", moved)
    ext = tmp_path / "ext.yml"
    ext.write_text("A-v0:\n  n_steps: 64\ncryo-gym:\n  residual: pid\n")
    with pytest.raises(HyperparameterError, match="residual must be one of"):
        load_hyperparameters("ppo", ext)


# -- no code run from a policy folder ---------------------------------------------------
class _Payload:
    """Unpickled, it creates the folder ``marker`` (what a planted pickle could do)."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        import os

        return (os.mkdir, (self.marker,))


def _plant(folder, marker) -> None:
    """Payloads in both of SB3's pickles: vecnormalize.pkl, and model.zip's data JSON (an
    entry that SB3's load deserialises with cloudpickle)."""
    import base64
    import zipfile

    (folder / "vecnormalize.pkl").write_bytes(pickle.dumps(_Payload(str(marker))))
    zpath = folder / "model.zip"
    with zipfile.ZipFile(zpath) as z:
        members = {n: z.read(n) for n in z.namelist()}
    data = json.loads(members["data"])
    blob = base64.b64encode(pickle.dumps(_Payload(str(marker) + "-zip"))).decode()
    data["policy_class"] = {":type:": "<class 'type'>", ":serialized:": blob}
    members["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(zpath, "w") as z:
        for n, b in members.items():
            z.writestr(n, b)


def test_policy_folders_load_without_pickles_and_planted_ones_do_not_run(
    ppo_run, tmp_path, capsys
) -> None:
    """rl:DIR reads policy.npz and vecnormalize.json only; SB3's pickles, even with a
    payload planted in them, are never opened (run, leaderboard's validation, Python)
    unless trust_pickle is given; a folder with only pickles is refused."""
    out, rec = ppo_run
    marker = tmp_path / "payload-ran"
    planted = tmp_path / "planted"
    shutil.copytree(out, planted)
    _plant(planted, marker)
    # the pickle-free files present: the policy loads and scores as trained; no payload ran
    policy = make_controller(f"rl:{planted}", period=2.0)
    result = run_episode(policy, "rl-validation-pulses", seed=0)
    final = rec["final_eval"]["rows"][0]["J_c_cl"]
    assert result.summary()["J_c_cl"] == pytest.approx(final, rel=1e-12)
    argv = ["run", "--controller", f"rl:{planted}", "--scenario", "nominal",
            "--episode-length", "4", "--no-progress", "--json"]  # fmt: skip
    assert main(argv) == 0
    capsys.readouterr()
    # only the pickles (a folder of an older cryo-gym): refused before anything is read
    old = tmp_path / "old"
    shutil.copytree(planted, old)
    (old / "policy.npz").unlink()
    (old / "vecnormalize.json").unlink()
    with pytest.raises(PolicyLoadError, match="hold pickles.*--trust-pickle"):
        make_controller(f"rl:{old}")
    assert main(["run", "--controller", f"rl:{old}", "--no-progress"]) == 2
    assert "--trust-pickle" in capsys.readouterr().err
    lb = ["leaderboard", "--controllers", "pi", "--rl", str(old), "--scenarios", "nominal",
          "--seeds", "0", "--episode-length", "4", "--workers", "1",
          "--out", str(tmp_path / "lb"), "--no-progress"]  # fmt: skip
    assert main(lb) == 2
    assert "--trust-pickle" in capsys.readouterr().err
    assert not marker.exists() and not (tmp_path / "payload-ran-zip").exists()
    assert main(["run", "--controller", "pi", "--trust-pickle", "--no-progress"]) == 2
    assert "rl:DIR only" in capsys.readouterr().err
    # the positive control: trusted, the planted pickles do run (and break the load)
    with pytest.raises(PolicyLoadError, match="model.zip is not a readable SB3 model"):
        make_controller(f"rl:{old}", trust_pickle=True)
    assert (tmp_path / "payload-ran-zip").is_dir()
    (old / "policy.npz").write_bytes((out / "policy.npz").read_bytes())
    with pytest.raises(PolicyLoadError, match="vecnormalize.pkl does not hold a VecNormalize"):
        make_controller(f"rl:{old}", trust_pickle=True)
    assert marker.is_dir()


def test_old_folders_load_with_trust_pickle_and_convert(ppo_run, tmp_path) -> None:
    """A folder with SB3's files only loads with trust_pickle=True, acts like the
    pickle-free one, and write_pickle_free gives it the pickle-free files."""
    out, _ = ppo_run
    old = tmp_path / "old"
    shutil.copytree(out, old)
    (old / "policy.npz").unlink()
    (old / "vecnormalize.json").unlink()
    trusted = make_controller(f"rl:{old}", trust_pickle=True)
    safe = make_controller(f"rl:{out}")
    obs = np.random.default_rng(0).normal(size=(8, 14)).astype(np.float32)

    def act(p):
        z = p.vec_normalize.normalize_obs(obs)
        return p.model.predict(np.asarray(z, np.float32), deterministic=True)[0]

    assert np.array_equal(act(trusted), act(safe))
    trusted.write_pickle_free()
    converted = make_controller(f"rl:{old}")
    assert np.array_equal(act(converted), act(safe))
    assert json.loads((old / "vecnormalize.json").read_text()) == json.loads(
        (out / "vecnormalize.json").read_text()
    )


def test_malformed_policy_folders_name_the_file(ppo_run, tmp_path, capsys) -> None:
    out, _ = ppo_run

    def broken(name: str, edit) -> str:
        folder = tmp_path / name
        shutil.copytree(out, folder)
        edit(folder)
        return f"rl:{folder}"

    cases = [
        ("list", lambda f: (f / "config.json").write_text("[1, 2]"), "config.json must hold"),
        ("latin", lambda f: (f / "config.json").write_bytes(b'{"a": "\xe9"}'), "not UTF-8"),
        ("dt", lambda f: (f / "config.json").write_text(
            json.dumps({**json.loads((out / "config.json").read_text()),
                        "env_kwargs": {"dt": "abc"}})), "env_kwargs.dt must be a number"),
        ("npz", lambda f: (f / "policy.npz").write_bytes((out / "policy.npz").read_bytes()[:500]),
         "policy.npz: not a readable policy file"),
        ("stats", lambda f: (f / "vecnormalize.json").write_text('{"format": "cryo'),
         "vecnormalize.json: not a readable statistics file"),
        ("shape", lambda f: (f / "vecnormalize.json").write_text(json.dumps(
            {**json.loads((out / "vecnormalize.json").read_text()), "mean": [0.0]})),
         "mean and var must be"),
    ]  # fmt: skip
    for name, edit, message in cases:
        spec = broken(name, edit)
        with pytest.raises(PolicyLoadError, match=message):
            make_controller(spec)
        assert main(["run", "--controller", spec, "--no-progress"]) == 2, name
        assert message.split(":")[0] in capsys.readouterr().err
    # SB3's files, trusted but damaged
    for name, file in (("zip", "model.zip"), ("pkl", "vecnormalize.pkl")):

        def truncate(f, file=file):
            (f / "policy.npz").unlink()
            (f / "vecnormalize.json").unlink()
            (f / file).write_bytes((out / file).read_bytes()[:100])

        spec = broken(name, truncate)
        with pytest.raises(PolicyLoadError, match=f"{file} is not a readable"):
            make_controller(spec, trust_pickle=True)


def test_hyperparameter_file_errors_name_the_field(tmp_path) -> None:
    cases = {
        "lr": ("CryoColdBox-v0:\n  learning_rate: lin_abc\n", "learning_rate must be a number"),
        "std": ("CryoColdBox-v0:\n  noise_std: big\n", "noise_std must be a number"),
        "dup": ("CryoColdBox-v0:\n  n_envs: 2\n  n_envs: 4\n", "line 3.*duplicate key 'n_envs'"),
        "env": ("CryoColdBox-v0:\n  env_kwargs: [1]\n", "env_kwargs must be a mapping"),
    }
    for name, (text, message) in cases.items():
        path = tmp_path / f"{name}.yml"
        path.write_text(text)
        with pytest.raises(HyperparameterError, match=message):
            load_hyperparameters("ppo", path)
    (tmp_path / "bin.yml").write_bytes(b"\xff\xfe\x00\x01")
    with pytest.raises(HyperparameterError, match="bin.yml.*binary"):
        load_hyperparameters("ppo", tmp_path / "bin.yml")


def test_shipped_policies_load_by_name_without_pickles() -> None:
    """rl:ppo: package data (a few hundred kB at most, no pickle), loadable by
    name, residual policies around the PI with its oracles, named by their shipped name."""
    from cryo_gym.controllers.rl.policy import SHIPPED_POLICIES, shipped_folder

    for name in SHIPPED_POLICIES:
        folder = shipped_folder(name)
        assert folder is not None, name
        assert sorted(p.name for p in folder.iterdir()) == [
            "config.json", "policy.npz", "vecnormalize.json"]  # fmt: skip
        assert sum(p.stat().st_size for p in folder.iterdir()) < 500_000
        record = json.loads((folder / "config.json").read_text())
        assert record["shipped_name"] == name and record["residual"]["base"] == "pi"
        assert "/work" not in json.dumps(record["command"])
        policy = make_controller(f"rl:{name}")
        assert policy.name == f"rl:{name}"
        assert policy.oracles == {"state": "measured", "load": "none"}
        s = run_episode(policy, "load-step-down", seed=0, episode_length=60.0).summary()
        assert not s["terminated"] and s["J_c_cl"] > 0


def test_training_on_a_scenario_file(ppo_run, tmp_path) -> None:
    """``rl train --scenario FILE``: the envs read the file (its name is not registered);
    the record names the scenario by the file's ``name``."""
    path = tmp_path / "my-day.yaml"
    path.write_text("name: my-day\nduration: 60\nload: 380\n")
    rec = train("ppo", timesteps=64, seed=1, scenarios=[str(path)], out=tmp_path / "run",
                hyperparams=ppo_run[0].parent / "ppo.yml", progress=False, eval_freq=0,
                eval_scenarios=["rl-validation-pulses"], scorer=score)  # fmt: skip
    assert rec["scenarios"] == ["my-day"]
    assert rec["timesteps_done"] >= 64


@pytest.mark.parametrize(
    ("text", "named"),
    [("sac:\n  n_steps: 64\n", "named after an algorithm"),
     ("CryoColdBoxNormalized-v0:\n  learning_rate: .nan\n", "learning_rate"),
     ("CryoColdBoxNormalized-v0:\n  n_steps: -5\n", "n_steps"),
     ("CryoColdBoxNormalized-v0:\n  gamma: .inf\n", "gamma")],
)  # fmt: skip
def test_hyperparameter_values_sb3_would_reject_late_are_refused_naming_them(
    tmp_path, text, named
) -> None:
    """The probe set: an algorithm-named section was read as the env's, a NaN learning rate
    reached SB3's own message, a negative n_steps its AssertionError."""
    from cryo_gym.controllers.rl.hyperparams import HyperparameterError, load_hyperparameters

    path = tmp_path / "hp.yml"
    path.write_text(text)
    with pytest.raises(HyperparameterError, match=named):
        load_hyperparameters("ppo", path)
