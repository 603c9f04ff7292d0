"""CryoColdBox-v0: checkers, determinism, costs, scenarios, errors, rendering."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import cryo_gym
from cryo_gym import costs
from cryo_gym.envs import NormalizedActions
from cryo_gym.scenarios import Scenario, ScenarioError, get_scenario


@pytest.fixture(scope="module")
def env() -> gym.Env:
    e = gym.make("CryoColdBox-v0", scenario="paper-pulses", dt=2.0)
    yield e
    e.close()


def test_gymnasium_and_sb3_checkers_pass() -> None:
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    e = gym.make("CryoColdBox-v0", scenario="nominal", dt=2.0, observation_noise=1.0)
    check_env(e.unwrapped, skip_render_check=True)
    sb3_check_env(e.unwrapped, warn=False)
    sb3_check_env(NormalizedActions(e.unwrapped), warn=False)


def test_reset_starts_at_a_steady_state_and_holding_it_costs_little(env) -> None:
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    names = env.unwrapped.observation_names
    assert names[:3] == ["LTB131", "TTb108", "TTb130"]
    assert obs[0] == pytest.approx(60.5, abs=1e-3)
    assert 0 <= info["initial_action"][1] <= 55  # the heater holds the level at 407.39 W
    obs2, r, term, trunc, info2 = env.step(info["initial_action"])
    assert not term and not trunc
    assert len(info2["cost_grid"]) == 2  # dt = 2 s, grid every 1 s
    assert r == pytest.approx(-sum(sum(row[1:]) for row in info2["cost_grid"]))
    assert -r < 1.0  # at the set-points
    assert set(info2["J_s"]) == {"S1", "S2", "S3", "S4"}
    for key in ("tags", "state", "M_out_violation", "coupling_residual", "property_margin"):
        assert key in info2


def test_same_seed_same_trajectory_bitwise() -> None:
    def run(seed: int) -> np.ndarray:
        e = gym.make("CryoColdBox-v0", scenario="prbs", dt=2.0, observation_noise=1.0)
        obs, info = e.reset(seed=seed)
        out = [obs]
        for _ in range(20):
            obs, *_ = e.step(info["initial_action"])
            out.append(obs)
        return np.array(out)

    a, b, c = run(3), run(3), run(4)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)  # the PRBS draw and the noise follow the seed


def test_bad_actions(env) -> None:
    _, info = env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action\[1\] \(NCR22_a, W\)"):
        env.step(np.array([55.0, np.nan, 0.7]))
    with pytest.raises(ValueError, match=r"action\[2\] \(DeltaP156, bar\)"):
        env.step(np.array([55.0, 0.0, np.inf]))
    _, _, _, _, info = env.step(np.array([150.0, 10.0, 0.7]))
    assert info["action_clipped"] and info["applied_action"][0] == 100.0


def test_bad_options() -> None:
    with pytest.raises(ValueError, match="dt"):
        gym.make("CryoColdBox-v0", dt=-1.0)
    with pytest.raises(ScenarioError, match="unknown scenario"):
        gym.make("CryoColdBox-v0", scenario="no-such-scenario")
    with pytest.raises(ValueError, match="setpoints"):
        gym.make("CryoColdBox-v0", setpoints={"TTb999": 4.0})


def test_truncation_at_the_end_of_the_episode() -> None:
    e = gym.make("CryoColdBox-v0", scenario="nominal", dt=5.0, episode_length=20.0)
    _, info = e.reset(seed=0)
    flags = [e.step(info["initial_action"])[3] for _ in range(4)]
    assert flags == [False, False, False, True]


def test_termination_when_the_bath_empties() -> None:
    e = gym.make("CryoColdBox-v0", scenario="nominal", dt=10.0)
    _, info = e.reset(seed=0)
    for _ in range(300):  # the JT valve nearly shut and full heater: the bath boils off
        _, _, term, trunc, info = e.step(np.array([38.0, 55.0, 0.7]))
        if term or trunc:
            break
    assert term and info["termination_reason"] in ("bath_empty", "property_domain")


def test_cost_grid_is_the_same_whatever_the_period() -> None:
    grids = {}
    for dt in (2.0, 0.7):
        e = gym.make("CryoColdBox-v0", scenario="nominal", dt=dt, episode_length=14.0)
        _, info = e.reset(seed=0)
        rows, done = [], False
        while not done:
            _, _, term, trunc, i = e.step(info["initial_action"])
            rows += i["cost_grid"]
            done = term or trunc
        grids[dt] = np.array(rows)
    assert np.allclose(grids[2.0][:, 0], np.arange(1, 15))
    assert np.allclose(grids[0.7][:, 0], np.arange(1, 15))
    np.testing.assert_allclose(grids[0.7][:, 1:], grids[2.0][:, 1:], rtol=1e-6, atol=1e-6)


def test_stage_costs_follow_the_paper() -> None:
    r = {"LTB131": 60.5, "TTb108": 5.0, "TTb130": 10.0}
    y = {"LTB131": 61.5, "TTb108": 5.1, "TTb130": 9.8, "M_out": 0.071}
    J = costs.stage_costs(y, r)
    assert J["S1"] == pytest.approx(1e3 * 1.0 + 1e3 * 0.01)
    assert J["S3"] == pytest.approx(1e10 * 0.001**2)
    assert J["S4"] == pytest.approx(1e3 * 0.04)
    assert costs.stage_costs({**y, "M_out": 0.069}, r)["S3"] == 0.0
    jc = costs.J_c_cl(np.array([[1.0, 0.0, 2.0, 3.0], [3.0, 0.0, 0.0, 1.0]]))
    assert jc["total"] == pytest.approx(5.0) and jc["S1"] == pytest.approx(2.0)


def test_users_scenario_in_python_and_as_a_file(tmp_path) -> None:
    cryo_gym.register_scenario(
        "test-step", duration=60.0, load=[[0, 407.39], [10, 300.0]], overwrite=True
    )
    assert "test-step" in cryo_gym.scenarios.list()
    e = gym.make("CryoColdBox-v0", scenario="test-step", dt=5.0)
    _, info = e.reset(seed=0)
    _, _, _, _, i1 = e.step(info["initial_action"])
    _, _, _, _, i2 = e.step(info["initial_action"])
    assert i1["load"] == pytest.approx(407.39) and i2["load"] == pytest.approx(300.0)
    path = tmp_path / "mine.yaml"
    path.write_text("duration: 30\nload: [[0, 407.39], [5, 350]]\nsetpoints: {LTB131: 61}\n")
    e2 = gym.make("CryoColdBox-v0", scenario=str(path), dt=5.0)
    obs, _ = e2.reset(seed=0)
    assert obs[8] == pytest.approx(61.0)
    toml = tmp_path / "mine.toml"
    toml.write_text("duration = 30\nload = 400.0\n[setpoints]\nTTb130 = 10.2\n")
    assert get_scenario(str(toml)).setpoints["TTb130"] == [(0.0, 10.2)]


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("load: 400\n", "duration"),
        ("duration: -5\n", "duration"),
        ("duration: 100\nload: [[0, 400], [50, -10]]\n", "outside"),
        ("duration: 100\nload: [[10, 400]]\n", "t = 0"),
        ("duration: 100\nsetpoints: {LTB999: 3}\n", "unknown names"),
        ("duration: 100\ncolour: red\n", "unknown fields"),
        ("duration: 100\nprbs: [{signal: load, low: 500, high: 100}]\n", "low < high"),
    ],
)
def test_bad_scenario_files_get_clear_errors(tmp_path, text: str, needle: str) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ScenarioError, match=needle):
        get_scenario(str(path))


def test_builtin_scenarios() -> None:
    names = cryo_gym.scenarios.list()
    for n in ("nominal", "paper-pulses", "load-step-up", "load-step-down", "prbs"):
        assert n in names
    inst = get_scenario("paper-pulses").instantiate()
    assert inst.load_at(200.0) == pytest.approx(182.39)
    assert inst.load_at(1300.0) == pytest.approx(357.39)
    assert inst.load_at(1400.0) == pytest.approx(407.39)
    with pytest.raises(ValueError, match="random"):
        get_scenario("prbs").instantiate()
    with pytest.raises(ScenarioError, match="already registered"):
        cryo_gym.register_scenario("nominal", Scenario("nominal", 10.0))


def test_render_rgb_array() -> None:
    e = gym.make("CryoColdBox-v0", scenario="nominal", dt=5.0, render_mode="rgb_array")
    _, info = e.reset(seed=0)
    for _ in range(3):
        e.step(info["initial_action"])
    img = e.render()
    assert img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8
    assert img.std() > 0
    e.close()


def test_make_vec_sync() -> None:
    venv = gym.make_vec("CryoColdBox-v0", num_envs=2, vectorization_mode="sync", scenario="prbs")
    obs, info = venv.reset(seed=[1, 2])
    assert obs.shape == (2, 11)
    obs, r, term, trunc, info = venv.step(np.tile([55.0, 10.0, 0.7], (2, 1)).astype(np.float32))
    assert r.shape == (2,) and obs.shape == (2, 11)
    venv.close()


def test_normalized_actions_map_to_the_ranges() -> None:
    e = NormalizedActions(gym.make("CryoColdBox-v0", scenario="nominal").unwrapped)
    np.testing.assert_allclose(e.action([-1, 0, 1]), [0.0, 27.5, 12.0])
    np.testing.assert_allclose(e.reverse_action(e.action([0.3, -0.2, 0.9])), [0.3, -0.2, 0.9],
                               rtol=1e-6)  # fmt: skip
