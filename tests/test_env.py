"""CryoColdBox-v0 and CryoColdBoxNormalized-v0: checkers, determinism, costs, scenarios,
errors, lifecycle, copies, rendering."""

from __future__ import annotations

import copy
import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest

import cryo_gym
from cryo_gym import costs
from cryo_gym.envs import NormalizedActions
from cryo_gym.parameters import PlantParams
from cryo_gym.scenarios import PRBS, Scenario, ScenarioError, get_scenario, reference_setpoints

# Both checkers recommend a [-1, 1] action Box; CryoColdBox-v0 keeps physical units by
# contract (CryoColdBoxNormalized-v0 is the [-1, 1] variant), so only that advice is let
# through for the physical env.
_ACTION_RANGE_ADVICE = r".*symmetric and normalized.*"


@pytest.fixture(scope="module")
def env() -> gym.Env:
    e = gym.make("CryoColdBox-v0", scenario="paper-pulses", dt=2.0)
    yield e
    e.close()


def _check_with_warnings_as_errors(env_id: str, check) -> None:
    e = gym.make(env_id, scenario="nominal", dt=2.0, observation_noise=1.0).unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        if env_id == "CryoColdBox-v0":
            warnings.filterwarnings("ignore", message=_ACTION_RANGE_ADVICE)
        check(e)
    e.close()


@pytest.mark.parametrize("env_id", ["CryoColdBox-v0", "CryoColdBoxNormalized-v0"])
def test_gymnasium_checker_passes_with_warnings_as_errors(env_id: str) -> None:
    from gymnasium.utils.env_checker import check_env

    _check_with_warnings_as_errors(env_id, lambda e: check_env(e, skip_render_check=True))


@pytest.mark.parametrize("env_id", ["CryoColdBox-v0", "CryoColdBoxNormalized-v0"])
def test_sb3_checker_passes_with_warnings_as_errors(env_id: str) -> None:
    # stable-baselines3 needs torch: not installed in CI's Python 3.10 run (docs/environment.md)
    checker = pytest.importorskip("stable_baselines3.common.env_checker")
    _check_with_warnings_as_errors(env_id, lambda e: checker.check_env(e, warn=True))


def test_reset_starts_at_a_steady_state_and_holding_it_costs_little(env) -> None:
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    names = env.unwrapped.observation_names
    assert names[:3] == ["LTB131", "TTb108", "TTb130"]
    assert obs[0] == pytest.approx(60.5, abs=1e-3)
    assert info["initial_state_note"] == "steady (heater holds the level)"
    obs2, r, term, trunc, info2 = env.step(info["initial_action"])
    assert not term and not trunc
    assert len(info2["cost_grid"]) == 2  # dt = 2 s, grid every 1 s
    assert r == pytest.approx(-sum(sum(row[1:]) for row in info2["cost_grid"]))
    assert -r < 1.0  # at the set-points
    assert obs2[0] == pytest.approx(60.5, abs=1e-3)  # the initial action holds the level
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


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"dt": -1.0}, r"dt must be in \[0.01, 600\] s \(e.g. 2\)"),
        ({"dt": True}, r"dt must be a real number .* got True \(bool\)"),
        ({"dt": "2"}, r"dt must be a real number .* got '2' \(str\)"),
        # the value quoted is bounded: a million-entry list is not printed whole
        ({"dt": list(range(10**6))}, r"got \[0, 1, 2, 3, 4, 5, \.\.\.\] \(list\)$"),
        ({"episode_length": 1.0}, r"episode_length must be in \[2, 1e\+06\] s"),
        ({"jacobian_every": 2.5}, r"jacobian_every must be an integer in \[1, 100000\]"),
        ({"jacobian_every": True}, r"jacobian_every must be an integer"),
        ({"render_window": -10}, r"render_window must be in \(0, 1e\+06\] s"),
        ({"render_mode": "window"}, r"render_mode must be None or one of"),
        ({"observe_load": "no"}, r"observe_load must be True or False, got 'no'"),
        ({"observation_noise": -1.0}, r"observation_noise must be in \[0, 10\]"),
        ({"reward_scale": 0.0}, r"reward_scale must be in \(0, 1e\+06\]"),
        ({"setpoints": {"TTb999": 4.0}}, r"setpoints: unknown names \['TTb999'\]"),
        ({"setpoints": {"TTb108": -3.0}}, r"setpoints.TTb108\[0\]: value -3 outside \[4.4, 8\] K"),
        ({"setpoints": {"TTb108": True}}, r"setpoints.TTb108: expected a number .* got True"),
        ({"setpoints": {"TTb108": "refrence"}}, r"setpoints.TTb108: .* got 'refrence'"),
        ({"setpoints": [60.5]}, r"setpoints must be a dict"),
        ({"initial_state": [1.0, 2.0]}, r"initial_state must be a finite state vector of"),
        ({"initial_state": {"state": [1.0]}}, r"initial_state: expected a state vector or"),
        ({"params": {"T_hp_in": 80.0}}, r"params must be a PlantParams"),
        ({"scenario": "no-such-scenario"}, r"unknown scenario"),
    ],
)
def test_bad_arguments_name_the_argument_and_its_range(kwargs: dict, needle: str) -> None:
    with pytest.raises(ValueError, match=needle):
        gym.make("CryoColdBox-v0", **kwargs)


def test_numpy_scalars_are_accepted_as_numbers() -> None:
    e = gym.make(
        "CryoColdBox-v0", scenario="nominal", dt=np.float32(2.0), episode_length=np.int64(4),
        jacobian_every=np.int64(2), observe_load=np.bool_(True), reward_scale=np.float64(0.5),
    ).unwrapped  # fmt: skip
    assert (e.dt, e.episode_length, e.reward_scale) == (2.0, 4.0, 0.5)
    assert isinstance(e.dt, float) and e.sim.jacobian_every == 2
    obs, info = e.reset(seed=0)
    assert obs.shape == (12,) and obs[11] == pytest.approx(407.39, rel=1e-6)


def test_setpoint_override_is_what_is_observed_and_scored() -> None:
    e = gym.make("CryoColdBox-v0", scenario="prbs", dt=2.0, setpoints={"TTb108": 5.3})
    obs, info = e.reset(seed=0)
    names = e.unwrapped.observation_names
    assert obs[names.index("TTb108_sp")] == pytest.approx(5.3)
    assert e.unwrapped.instance.setpoints["TTb108"] == [(0.0, 5.3)]  # its PRBS is dropped
    _, _, _, _, info = e.step(info["initial_action"])
    J = costs.stage_costs(info["tags"], {**info["setpoints"], "TTb108": 5.3})
    assert info["setpoints"]["TTb108"] == 5.3 and info["J_s"] == pytest.approx(J)
    # an override at the edge of its range is observed as given, not clipped
    e2 = gym.make("CryoColdBox-v0", scenario="nominal", setpoints={"TTb130": 14.0})
    obs2, _ = e2.reset(seed=0)
    assert obs2[e2.unwrapped.observation_names.index("TTb130_sp")] == pytest.approx(14.0)


def test_stepping_after_the_end_raises_until_reset() -> None:
    e = gym.make("CryoColdBox-v0", scenario="nominal", dt=5.0, episode_length=10.0)
    _, info = e.reset(seed=0)
    a = info["initial_action"]
    assert [e.step(a)[3] for _ in range(2)] == [False, True]
    t_end = e.unwrapped.t
    with pytest.raises(RuntimeError, match=r"episode has ended \(truncated\).*call reset") as exc:
        e.step(a)
    # gymnasium's own error for a step where a reset is due, so one except catches both
    assert isinstance(exc.value, gym.error.ResetNeeded)
    assert e.unwrapped.t == t_end  # nothing was integrated
    e.reset(seed=0)
    assert e.step(a)[3] is False


def test_reset_options_scenario_setpoints_initial_state() -> None:
    e = gym.make("CryoColdBox-v0", scenario="nominal", dt=2.0).unwrapped
    obs, info = e.reset(seed=0, options={"setpoints": {"LTB131": 62.0}})
    assert obs[8] == pytest.approx(62.0) and info["setpoints"]["LTB131"] == 62.0
    obs, info = e.reset(seed=0)  # options hold for one episode only
    assert obs[8] == pytest.approx(60.5)
    _, info = e.reset(seed=0, options={"scenario": "load-step-up"})
    assert info["scenario"] == "load-step-up" and e.episode_length == 900.0
    for _ in range(3):
        e.step(info["initial_action"])
    x = e.state
    obs_given, info = e.reset(seed=0, options={"initial_state": {"x": x, "action": [55, 10, 0.7]}})
    assert info["initial_state_note"] == "given" and np.array_equal(e.state, x)
    with pytest.raises(ValueError, match=r"reset options: unknown keys \['level'\]"):
        e.reset(options={"level": 60.0})
    with pytest.raises(ValueError, match=r"setpoints.LTB131\[0\]: value 99"):
        e.reset(options={"setpoints": {"LTB131": 99.0}})


def test_loads_the_plant_cannot_hold_warn_at_reset() -> None:
    e = gym.make("CryoColdBox-v0", scenario=Scenario("overload", 100.0, load=480.0))
    with pytest.warns(UserWarning, match=r"not steady: no input holds 480.0 W"):
        _, info = e.reset(seed=0)
    assert info["initial_state_note"].startswith("not steady")


def test_nan_action_in_an_async_vector_env_gives_the_single_env_error() -> None:
    a = np.tile([55.0, 10.0, 0.7], (2, 1)).astype(np.float32)
    a[1, 0] = np.nan
    single = gym.make("CryoColdBox-v0", scenario="nominal")
    single.reset(seed=0)
    with pytest.raises(ValueError) as err_single:
        single.step(a[1])
    assert str(err_single.value).startswith("action[0] (CV155, percent) is nan")
    venv = gym.make_vec("CryoColdBox-v0", num_envs=2, vectorization_mode="async",
                        scenario="nominal")  # fmt: skip
    venv.reset(seed=[0, 1])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Gymnasium logs the worker's traceback as warnings
        with pytest.raises(ValueError) as err_vec:
            venv.step(a)
        venv.close()
    assert str(err_vec.value) == str(err_single.value)
    assert venv.closed


def test_copy_and_pickle_continue_the_same_trajectory() -> None:
    e = gym.make("CryoColdBox-v0", scenario="prbs", dt=2.0, observation_noise=1.0).unwrapped
    _, info = e.reset(seed=5)
    a = info["initial_action"] + np.array([3.0, 5.0, 0.1], dtype=np.float32)
    for _ in range(3):
        e.step(a)
    copies = [copy.deepcopy(e), pickle.loads(pickle.dumps(e))]
    runs = [[env.step(a)[:2] for _ in range(5)] for env in (e, *copies)]
    for other in runs[1:]:
        for (o1, r1), (o2, r2) in zip(runs[0], other):
            assert np.array_equal(o1, o2) and r1 == r2
    wrapped = copy.deepcopy(gym.make("CryoColdBoxNormalized-v0", scenario="nominal"))
    assert wrapped.reset(seed=0)[0].shape == (11,)


@pytest.mark.parametrize(
    ("prbs", "needle"),
    [
        ({"signal": "load", "low": 300, "high": 400, "min_hold": 1e-7}, r"need 1 <= min_hold"),
        ({"signal": "load", "low": 300, "high": 400, "min_hold": 1e-3}, r"need 1 <= min_hold"),
        ({"signal": "load", "low": 300, "high": 400, "max_hold": float("inf")},
         r"prbs\[0\].max_hold: expected a finite real number"),
        ({"signal": "load", "low": 300, "high": 400, "min_hold": 300, "max_hold": 60},
         r"min_hold <= max_hold"),
        ({"signal": "level", "low": 1, "high": 2}, r"prbs\[0\].signal: 'level' is not load"),
        ({"signal": "load", "lo": 300, "high": 400}, r"prbs\[0\]: unknown fields \['lo'\]"),
        ({"signal": "load", "high": 400}, r"prbs\[0\]: missing \['low'\]"),
        ({"signal": "load", "low": "300", "high": 400}, r"prbs\[0\].low: expected a finite"),
        ("load 300 400", r"prbs\[0\]: expected a mapping \{signal"),
        (3, r"prbs\[0\]: expected a mapping"),
    ],
)  # fmt: skip
def test_bad_prbs_entries_are_rejected_at_definition(prbs, needle: str) -> None:
    with pytest.raises(ScenarioError, match=needle):
        Scenario("bad-prbs", 600.0, prbs=[prbs])


def test_prbs_breakpoints_are_capped_by_the_hold_bounds() -> None:
    with pytest.raises(ScenarioError, match=r"need 10 <= min_hold"):  # 1e6 s / 1e5 holds
        Scenario("long", 1e6, prbs=[PRBS("load", 300.0, 400.0, 5.0, 10.0)])
    s = Scenario("fast", 3600.0, prbs=[PRBS("load", 300.0, 400.0, 1.0, 1.0)])
    load = s.instantiate(np.random.default_rng(0)).load
    assert len(load) == 3600 and {v for _, v in load} == {300.0, 400.0}


def test_reference_setpoints_come_from_the_given_plant() -> None:
    warm = PlantParams(T_hp_in=82.0)
    ref, ref_warm = reference_setpoints(), reference_setpoints(warm)
    assert ref_warm["TTb108"] != pytest.approx(ref["TTb108"], abs=1e-4)
    inst = get_scenario("nominal").instantiate(params=warm)
    assert inst.setpoint_at(0.0)["TTb108"] == ref_warm["TTb108"]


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
        ("duration: 100\nload: true\n", r"load: expected a number in \[0, 800\] W .* got True"),
        ("duration: true\n", r"duration: must be a number in \(0, 1e6\] s, got True"),
        ("duration: 100\nsetpoints: {TTb130: refrence}\n", r"setpoints.TTb130: expected 'ref"),
        (
            "duration: 100\nprbs: [{signal: load, low: 300, high: 400, min_hold: 1e-7}]\n",
            "min_hold",
        ),
        ("duration: 100\nprbs: {signal: load}\n", r"prbs: expected a list"),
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
    with pytest.raises(ScenarioError, match="unexpected keyword argument 'lod'"):
        cryo_gym.register_scenario("typo", duration=60.0, lod=400.0)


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


def test_normalized_env_maps_actions_observations_and_rewards() -> None:
    e = gym.make("CryoColdBoxNormalized-v0", scenario="nominal", dt=2.0)
    obs, info = e.reset(seed=0)
    assert e.action_space.low.tolist() == [-1.0] * 3 and e.action_space.high.tolist() == [1.0] * 3
    phys = e.unwrapped.physical
    np.testing.assert_allclose(obs * e.unwrapped.observation_scale + e.unwrapped.observation_center,
                               list(info["observation"].values()), rtol=1e-5)  # fmt: skip
    _, r, _, _, i = e.step(np.array([-1.0, 0.0, 1.0], dtype=np.float32))
    np.testing.assert_allclose(i["applied_action"], [0.0, 27.5, 12.0], rtol=1e-6)
    x = phys.reward_scale * sum(sum(row[1:]) for row in i["cost_grid"])
    assert r == pytest.approx(-x / (1 + x))  # the bounded transform of the scaled cost
    assert NormalizedActions(phys).action_space == e.action_space
    lin = gym.make("CryoColdBoxNormalized-v0", scenario="nominal", reward_transform="linear")
    lin.reset(seed=0)
    _, r, _, _, i = lin.step(np.array([-1.0, 0.0, 1.0], dtype=np.float32))
    assert r == pytest.approx(-x)


def test_normalized_env_is_of_order_one_under_the_pi_baseline() -> None:
    from cryo_gym.controllers import DecentralizedPI

    e = gym.make("CryoColdBoxNormalized-v0", scenario="paper-pulses", dt=2.0)
    obs, info = e.reset(seed=0)
    phys = e.unwrapped.physical
    pi = DecentralizedPI()
    pi.reset(np.array(list(info["observation"].values())), info, phys)
    lo, hi = phys.action_space.low, phys.action_space.high
    rewards, scaled, done = [], [obs], False
    while not done:
        a = pi.act(np.array(list(info["observation"].values())), info)
        obs, r, term, trunc, info = e.step(
            (2 * (np.asarray(a) - lo) / (hi - lo) - 1).astype(np.float32)
        )
        rewards.append(r)
        scaled.append(obs)
        done = term or trunc
    assert not term
    assert -0.9 < np.mean(rewards) < -0.2  # the bounded -x / (1 + x) of x about 1 per step
    assert np.max(np.abs(scaled)) < 4.0


def test_an_initial_state_outside_the_domain_is_refused_naming_it() -> None:
    """A finite state vector the plant cannot start from (zeros: no pressure, no bath) is a
    clear ValueError through gym.make, reset(options=...) and the batched env; a state the
    env reached itself is accepted."""
    bad = np.zeros(23)
    with pytest.raises(ValueError, match="initial_state is not a state the plant can start"):
        gym.make("CryoColdBox-v0", initial_state=bad)
    env = gym.make("CryoColdBox-v0", scenario="nominal")
    env.reset(seed=0)
    good = env.unwrapped.state
    with pytest.raises(ValueError, match="helium properties outside their tables"):
        env.reset(options={"initial_state": bad})
    obs, _ = env.reset(options={"initial_state": good})
    assert env.observation_space.contains(obs)
    with pytest.raises(ValueError, match="initial_state is not a state"):
        gym.make_vec("CryoColdBox-v0", num_envs=2, vectorization_mode="vector_entry_point",
                     initial_state=bad)  # fmt: skip


@pytest.mark.parametrize(("length", "dt", "steps", "grid"), [(3.0, 2.0, 2, 3), (5.0, 2.0, 3, 5)])
def test_an_episode_length_not_a_multiple_of_dt_ends_exactly_at_it(length, dt, steps, grid):
    """The last control step is shorter: the episode simulates exactly episode_length s and
    scores exactly its cost-grid instants (single and batched env alike)."""
    env = gym.make("CryoColdBox-v0", scenario="nominal", episode_length=length, dt=dt)
    _, info = env.reset(seed=0)
    rows, times = [], []
    for k in range(steps):
        _, _, term, trunc, info = env.step(info["applied_action"] if k else info["initial_action"])
        rows += info["cost_grid"]
        times.append(info["time"])
    assert trunc and not term and times[-1] == length and len(rows) == grid
    v = gym.make_vec("CryoColdBox-v0", num_envs=2, vectorization_mode="vector_entry_point",
                     scenario="nominal", episode_length=length, dt=dt)  # fmt: skip
    _, vinfo = v.reset(seed=0)
    for _ in range(steps):
        _, _, _, vtrunc, vinfo = v.step(
            np.tile(vinfo.get("applied_action", vinfo.get("initial_action"))[0], (2, 1))
        )
    assert vtrunc.all() and (vinfo["time"] == length).all()


@pytest.mark.parametrize("action", [[True, False, True], np.array([True, False, True])])
def test_boolean_actions_are_refused(action) -> None:
    env = gym.make("CryoColdBox-v0", scenario="nominal")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="got booleans"):
        env.step(action)


def test_complex_actions_are_refused() -> None:
    """A complex action lost its imaginary part silently (numpy's cast to float)."""
    env = gym.make("CryoColdBox-v0", scenario="nominal")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action must be 3 real numbers"):
        env.step(np.array([50.0, 10.0, 0.7]) + 1j)


def _assert_finite(value, where: str) -> None:
    """Every number in ``value`` (dicts, lists, arrays, numbers) is finite."""
    if isinstance(value, dict):
        for k, v in value.items():
            _assert_finite(v, f"{where}.{k}")
    elif isinstance(value, (list, tuple)) or (
        isinstance(value, np.ndarray) and value.dtype == object
    ):
        for i, v in enumerate(value):
            _assert_finite(v, f"{where}[{i}]")
    elif isinstance(value, np.ndarray) and value.dtype.kind == "f":
        assert np.isfinite(value).all(), where
    elif isinstance(value, float):
        assert np.isfinite(value), f"{where} = {value}"


@pytest.mark.parametrize("env_id", ["CryoColdBox-v0", "CryoColdBoxNormalized-v0"])
def test_random_actions_never_give_a_non_finite_value(env_id: str) -> None:
    """Soak: 2,000 steps of clipped-Gaussian and uniform actions on the [-1, 1] scale
    (mapped onto the physical ranges for CryoColdBox-v0), dozens of episodes ending in
    every way: every observation, reward and info value finite, the rewards of the
    normalised env in (-1, 0]."""
    e = gym.make(env_id, scenario="prbs")
    lo, hi = e.action_space.low, e.action_space.high
    rng = np.random.default_rng(0)
    obs, info = e.reset(seed=0)
    _assert_finite(info, "reset info")
    ends = 0
    for k in range(2000):
        u = np.clip(rng.normal(0.0, 1.0, 3), -1, 1) if k % 2 else rng.uniform(-1, 1, 3)
        obs, r, term, trunc, info = e.step((lo + (u + 1) / 2 * (hi - lo)).astype(np.float32))
        _assert_finite(obs, "obs")
        _assert_finite(float(r), "reward")
        _assert_finite(info, "info")
        if env_id == "CryoColdBoxNormalized-v0":
            assert -1.0 < r <= 0.0
        if term or trunc:
            ends += term
            obs, info = e.reset()
    assert ends >= 10  # the soak reaches the domain's edges
    e.close()


@pytest.mark.parametrize("mode", ["NextStep", "SameStep"])
def test_random_actions_never_give_a_non_finite_value_in_the_batched_envs(mode: str) -> None:
    from cryo_gym.envs.vector import CryoColdBoxNormalizedVectorEnv, CryoColdBoxVectorEnv

    rng = np.random.default_rng(1)
    for venv in (
        CryoColdBoxNormalizedVectorEnv(8, scenario="prbs", autoreset_mode=mode),
        CryoColdBoxVectorEnv(4, scenario="prbs", autoreset_mode=mode, info_level="full"),
    ):
        lo, hi = venv.single_action_space.low, venv.single_action_space.high
        obs, info = venv.reset(seed=1)
        ends = 0
        for _ in range(250):
            u = np.clip(rng.normal(0.0, 1.0, (venv.num_envs, 3)), -1, 1)
            obs, r, term, trunc, info = venv.step(lo + (u + 1) / 2 * (hi - lo))
            _assert_finite(obs, "obs")
            _assert_finite(r, "reward")
            _assert_finite(info, "infos")
            ends += int(term.sum())
        assert ends >= 5
        venv.close()


def test_non_finite_end_of_step_outputs_give_the_last_finite_ones() -> None:
    """Rule 6 of the control step, forced: NaN tags, a NaN cost-grid instant and an
    out-of-table margin become the last finite tags, a dropped instant (the reward from
    the others) and OUT_OF_TABLES_MARGIN."""
    from cryo_gym.envs.control_step import OUT_OF_TABLES_MARGIN

    e = gym.make("CryoColdBox-v0", scenario="nominal").unwrapped
    e.reset(seed=0)
    e.step([55.0, 16.0, 0.72])
    kernel = e.kernel
    last = kernel._last_tags[0].copy()
    tags = np.full((1, last.size), np.nan)
    grid = [[[1.0, 1.0, 0.0, 2.0, 3.0], [2.0, np.nan, 0.0, 0.0, 1.0]]]
    cost = np.array([np.nan])
    out_tags, margin = kernel._finite_results(
        np.array([0]), slice(None), cost, grid, tags, np.array([-np.inf]), None
    )
    np.testing.assert_array_equal(out_tags[0], last)
    assert grid == [[[1.0, 1.0, 0.0, 2.0, 3.0]]] and cost.tolist() == [6.0]
    assert margin.tolist() == [OUT_OF_TABLES_MARGIN]
