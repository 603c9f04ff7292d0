"""The native batched env (cryo_gym.envs.vector): the same trajectories as single envs with
the same seeds, autoreset, per-env seeds and scenarios, bath termination per env, bad input."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import cryo_gym  # noqa: F401
from cryo_gym.envs.cold_box import (
    INFO_FULL_KEYS,
    INFO_MINIMAL_KEYS,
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
from cryo_gym.envs.control_step import rounded_times
from cryo_gym.envs.vector import CryoColdBoxVectorEnv
from cryo_gym.plant import DOMAIN_TOLERANCE
from cryo_gym.scenarios import SETPOINT_NAMES, Scenario
from cryo_gym.scenarios.batch import InstanceBatch

HOLD = np.array([55.0, 9.1, 0.7212])
# 800 W with the JT valve shut and the heater full: the bath empties within about 70 s
DRAIN = Scenario("drain", duration=5000.0, load=800.0)


def _singles(n: int, mode: AutoresetMode = AutoresetMode.NEXT_STEP, **kwargs) -> SyncVectorEnv:
    """K single envs in Gymnasium's own sync vector env (its autoreset is the reference)."""
    scenarios = kwargs.pop("scenario", "prbs")
    if not isinstance(scenarios, list):
        scenarios = [scenarios] * n
    return SyncVectorEnv(
        [lambda s=s: CryoColdBoxEnv(scenario=s, **kwargs) for s in scenarios],
        autoreset_mode=mode,
    )


def _actions(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.tile(HOLD, (n, 1)) + rng.normal(0.0, 1.0, (n, 3)) * [4.0, 4.0, 0.1]


def _assert_same_step(a: tuple, b: tuple, k: int) -> None:
    for q, name in enumerate(("obs", "reward", "terminated", "truncated")):
        np.testing.assert_array_equal(a[q], b[q], err_msg=f"{name} differs at step {k}")


def _assert_same_info(a: dict, b: dict) -> None:
    """Gymnasium's dict of arrays and masks, key by key (also the reset infos)."""
    assert a.keys() == b.keys()
    for key, va in a.items():
        vb = b[key]
        if isinstance(va, dict):
            _assert_same_info(va, vb)
        elif va.dtype == object:
            assert [str(x) for x in va] == [str(x) for x in vb], key
        else:
            assert va.dtype == vb.dtype, key
            np.testing.assert_array_equal(va, vb, err_msg=key)


def test_make_vec_builds_the_native_env_with_its_spaces() -> None:
    v = gym.make_vec("CryoColdBox-v0", num_envs=3, vectorization_mode="vector_entry_point")
    assert isinstance(v.unwrapped, CryoColdBoxVectorEnv) and v.num_envs == 3
    assert v.observation_space.shape == (3, 11) and v.action_space.shape == (3, 3)
    assert v.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    obs, info = v.reset(seed=0)
    assert obs.shape == (3, 11) and v.observation_space.contains(obs)
    assert info["initial_action"].shape == (3, 3) and list(info["scenario"]) == ["paper-pulses"] * 3
    v.close()


@pytest.mark.parametrize("parallel", ["serial", "thread", "simd"])
def test_same_trajectories_as_single_envs_through_autoresets(parallel: str) -> None:
    """Bitwise: noisy observations, PRBS scenarios, random actions, 3 autoresets."""
    n, kw = 3, {"dt": 2.0, "episode_length": 40.0, "observation_noise": 1.0}
    v = CryoColdBoxVectorEnv(n, scenario="prbs", parallel=parallel, **kw)
    s = _singles(n, info_level="minimal", **kw)
    o1, i1 = v.reset(seed=11)
    if parallel == "simd":  # the lane libraries, not the serial fallback
        assert v.kernel.batch.fresh.f.is_a("External") and v.kernel.batch.step.f.is_a("External")
    o2, i2 = s.reset(seed=11)
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(i1["initial_action"], i2["initial_action"])
    rng = np.random.default_rng(0)
    resets = 0
    for k in range(70):
        a = _actions(rng, n)
        r1, r2 = v.step(a), s.step(a)
        _assert_same_step(r1, r2, k)
        _assert_same_info(r1[4], r2[4])
        resets += int(np.sum(r1[3]))
    assert resets == 3 * n  # 20 steps per episode: truncations at steps 20, 41, 62
    v.close()
    s.close()


@pytest.mark.parametrize("dt", [0.7, 2.5])
def test_same_trajectories_with_a_period_off_the_cost_grid(dt: float) -> None:
    """Sub-steps stop at the 1 s grid (dt 2.5 s: 1, 1, 0.5 s then 0.5, 1, 1 s, W^-1
    re-evaluated when the sub-step changes), and after a reset of one env the envs'
    sub-step sequences differ (some rounds step only part of the batch)."""
    n, kw = 3, {"dt": dt, "episode_length": 10.0, "scenario": ["prbs", "nominal", "prbs"]}
    v = CryoColdBoxVectorEnv(n, **kw)
    s = _singles(n, info_level="minimal", **kw)
    v.reset(seed=[5, 6, 7], options=[None, {"setpoints": {"LTB131": 62.0}}, None])
    s.reset(seed=[5, 6, 7])
    s.envs[1].reset(seed=6, options={"setpoints": {"LTB131": 62.0}})
    rng = np.random.default_rng(1)
    partial = 0
    for k in range(25):
        if k == 3:  # reset env 0 alone: from then on it is out of phase with the others
            mask = np.array([True, False, False])
            v.reset(seed=[3, None, None], options={"reset_mask": mask})
            s.reset(seed=[3, None, None], options={"reset_mask": mask})
        a = _actions(rng, n)
        r1, r2 = v.step(a), s.step(a)
        _assert_same_step(r1, r2, k)
        _assert_same_info(r1[4], r2[4])  # also in steps where some envs are reset
        partial += int(0 < r1[4]["_cost_grid"].sum() < n)
    assert partial > 0  # steps in which some envs were reset (NEXT_STEP) and others stepped
    v.close()
    s.close()


def test_bath_dry_out_ends_one_env_only_as_in_a_single_env() -> None:
    n, kw = 3, {"dt": 10.0, "scenario": ["nominal", DRAIN, "nominal"]}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # no input holds 800 W: "not steady" at reset
        v = CryoColdBoxVectorEnv(n, autoreset_mode="SameStep", **kw)
        s = _singles(n, mode=AutoresetMode.SAME_STEP, info_level="minimal", **kw)
        v.reset(seed=0)
        s.reset(seed=0)
        a = np.tile(HOLD, (n, 1))
        a[1] = [0.0, 55.0, 0.7]
        ended = None
        for k in range(12):
            r1, r2 = v.step(a), s.step(a)
            _assert_same_step(r1, r2, k)
            if r1[2].any():
                ended = (k, r1)
                break
    assert ended is not None, "the drained bath did not empty"
    _, (obs, _r, term, trunc, info) = ended
    assert term.tolist() == [False, True, False] and not trunc.any()
    assert info["final_info"]["termination_reason"][1] == "bath_empty"
    assert info["final_obs"][1][0] == pytest.approx(0.0, abs=1e-3)  # stopped where it empties
    np.testing.assert_array_equal(info["final_obs"][1], r2[4]["final_obs"][1])
    assert obs[1][0] > 10.0  # already reset in the same step: the bath is full again
    v.close()
    s.close()


def test_seeds_per_env_and_reset_options_per_env() -> None:
    v = CryoColdBoxVectorEnv(3, scenario="prbs", observation_noise=1.0)
    o_int, _ = v.reset(seed=4)
    o_list, _ = v.reset(seed=[4, 5, 6])
    np.testing.assert_array_equal(o_int, o_list)  # an int seed s gives env j the seed s + j
    assert not np.array_equal(o_list[0], o_list[1])  # different draws per env
    o_same, _ = v.reset(seed=[9, 9, 9])
    np.testing.assert_array_equal(o_same[0], o_same[2])
    _, info = v.reset(seed=0, options=[{"scenario": "nominal"}, None, {"scenario": "load-step-up"}])
    assert list(info["scenario"]) == ["nominal", "prbs", "load-step-up"]
    assert v.envs[2].episode_length == 900.0
    v.close()


def test_bad_input_is_named() -> None:
    v = CryoColdBoxVectorEnv(2, scenario="nominal")
    with pytest.raises(RuntimeError, match="reset"):
        v.step(np.tile(HOLD, (2, 1)))
    v.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(2, 3\)"):
        v.step(HOLD)
    bad = np.tile(HOLD, (2, 1))
    bad[1, 2] = np.nan
    with pytest.raises(ValueError, match=r"actions\[1\]: action\[2\] \(DeltaP156"):
        v.step(bad)
    # booleans as a nested list (not only a bool array) and complex numbers are refused
    with pytest.raises(ValueError, match="got booleans"):
        v.step([[True, False, True]] * 2)
    with pytest.raises(ValueError, match="real numbers, got complex"):
        v.step(np.tile(HOLD, (2, 1)) + 1j)
    obs, *_ = v.step(np.tile(HOLD, (2, 1)))  # nothing was stepped by the failed calls
    assert v.envs[0].t == 2.0 and v.envs[1].t == 2.0
    with pytest.raises(ValueError, match="seed"):
        v.reset(seed=[1, 2, 3])
    with pytest.raises(ValueError, match="options"):
        v.reset(options=[{}, {}, {}])
    with pytest.raises(ValueError, match="reset_mask"):
        v.reset(options={"reset_mask": np.array([False, False])})
    with pytest.raises(ValueError, match="unknown keys"):
        v.reset(options={"scenaro": "nominal"})
    for kwargs, msg in [
        ({"num_envs": 0}, "num_envs"),
        ({"num_envs": 2, "parallel": "gpu"}, "parallel"),
        ({"num_envs": 2, "autoreset_mode": "sometimes"}, "autoreset_mode"),
        ({"num_envs": 2, "scenario": ["nominal"]}, "one scenario per env"),
        ({"num_envs": 2, "render_mode": "rgb_array"}, "render_mode"),
        ({"num_envs": 2, "dt": -1.0}, "dt must be"),
        ({"num_envs": 2, "max_episode_steps": 10}, "episode_length"),
        ({"num_envs": 2, "info_level": "some"}, "info_level must be"),
    ]:
        with pytest.raises(ValueError, match=msg):
            CryoColdBoxVectorEnv(**kwargs)
    v.close()


def test_info_levels_of_the_single_env() -> None:
    full = CryoColdBoxEnv(scenario="nominal")
    mini = CryoColdBoxEnv(scenario="nominal", info_level="minimal")
    for e in (full, mini):
        e.reset(seed=0)
    r_full, r_mini = full.step(HOLD), mini.step(HOLD)
    assert set(r_mini[4]) == set(INFO_MINIMAL_KEYS)
    assert set(r_full[4]) == set(INFO_MINIMAL_KEYS) | set(INFO_FULL_KEYS)
    np.testing.assert_array_equal(r_full[0], r_mini[0])
    assert r_full[1] == r_mini[1] and r_full[4]["cost_grid"] == r_mini[4]["cost_grid"]
    assert len(r_full[4]["tags"]) == len(full.tag_names)
    assert mini.snapshot().tags == r_full[4]["tags"]  # all tags on request
    with pytest.raises(ValueError, match="info_level must be one of"):
        CryoColdBoxEnv(info_level="all")


def test_simulator_use_jacobian_continues_as_its_own_w_inverse() -> None:
    """PlantSimulator.use_jacobian (the batched env hands W^-1 to a plant's simulator for
    a bath-limit bisection): the step equals one with W^-1 evaluated by the simulator."""
    from cryo_gym.simulator import PlantSimulator

    e = CryoColdBoxEnv(scenario="nominal")
    e.reset(seed=0)
    x, u, d = e.state, e.snapshot().u, 407.39
    own = PlantSimulator(e.plant, 1.0, jacobian_every=2)
    x1 = own.step(x, u, d)
    x2 = own.step(x1, u, d)  # the second step reuses W^-1 from x
    winv = e.plant.ros2_functions()[0]
    W = np.asarray(winv(x, np.r_[u, d], 1.0))
    given = PlantSimulator(e.plant, 1.0, jacobian_every=2)
    given.use_jacobian(W, 1.0, 1)
    np.testing.assert_array_equal(given.step(x1, u, d), x2)


def test_sb3_adapter_matches_dummy_vec_env_of_single_envs() -> None:
    vec_env = pytest.importorskip("stable_baselines3.common.vec_env")
    from cryo_gym.envs.sb3 import CryoColdBoxSB3VecEnv

    n, kw = 2, {"scenario": "prbs", "dt": 2.0, "episode_length": 20.0, "info_level": "minimal"}
    ours = CryoColdBoxSB3VecEnv(n, **kw)
    ref = vec_env.DummyVecEnv([lambda: CryoColdBoxEnv(**kw) for _ in range(n)])
    ours.seed(3)
    ref.seed(3)
    np.testing.assert_array_equal(ours.reset(), ref.reset())
    rng = np.random.default_rng(2)
    for k in range(25):  # an episode is 10 steps: two resets
        a = _actions(rng, n).astype(np.float32)
        ours.step_async(a)
        ref.step_async(a)
        (o1, r1, d1, i1), (o2, r2, d2, i2) = ours.step_wait(), ref.step_wait()
        for x, y in ((o1, o2), (r1, r2), (d1, d2)):
            np.testing.assert_array_equal(x, y, err_msg=f"step {k}")
        for a1, a2 in zip(i1, i2):
            assert a1["TimeLimit.truncated"] == a2["TimeLimit.truncated"]
            assert a1["cost_grid"] == a2["cost_grid"]
            if "terminal_observation" in a2:
                np.testing.assert_array_equal(
                    a1["terminal_observation"], a2["terminal_observation"]
                )
    assert ours.get_attr("dt") == [2.0, 2.0]
    ours.close()
    ref.close()


def test_normalized_batched_env_matches_single_normalized_envs() -> None:
    from cryo_gym.envs.wrappers import CryoColdBoxNormalizedEnv

    n, kw = 2, {"scenario": "prbs", "dt": 2.0, "episode_length": 20.0, "info_level": "minimal"}
    v = gym.make_vec(
        "CryoColdBoxNormalized-v0", num_envs=n, vectorization_mode="vector_entry_point", **kw
    )
    s = SyncVectorEnv([lambda: CryoColdBoxNormalizedEnv(**kw) for _ in range(n)])
    assert v.single_action_space == s.single_action_space
    assert v.single_observation_space == s.single_observation_space
    (o1, i1), (o2, i2) = v.reset(seed=8), s.reset(seed=8)
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(i1["initial_action_normalized"], i2["initial_action_normalized"])
    rng = np.random.default_rng(4)
    for k in range(25):
        a = rng.uniform(-1.0, 1.0, (n, 3)).astype(np.float32)
        _assert_same_step(v.step(a), s.step(a), k)
    v.close()
    s.close()


def test_disabled_autoreset_needs_a_reset_mask() -> None:
    v = CryoColdBoxVectorEnv(2, scenario="nominal", dt=5.0, episode_length=10.0,
                             autoreset_mode=AutoresetMode.DISABLED)  # fmt: skip
    v.reset(seed=0)
    a = np.tile(HOLD, (2, 1))
    v.step(a)
    _, _, _, trunc, _ = v.step(a)
    assert trunc.all()
    with pytest.raises(RuntimeError, match="env 0: the episode has ended"):
        v.step(a)
    v.reset(options={"reset_mask": np.array([True, True])})
    assert v.envs[0].t == 0.0 and v.envs[1].t == 0.0
    v.step(a)
    v.close()


def test_pickled_and_copied_batched_envs_continue_the_same_trajectories() -> None:
    import copy
    import pickle

    v = CryoColdBoxVectorEnv(2, scenario="prbs", observation_noise=1.0)
    _, info = v.reset(seed=0)
    a = info["initial_action"]
    for _ in range(3):
        v.step(a)
    copies = [pickle.loads(pickle.dumps(v)), copy.deepcopy(v)]
    for k in range(4):
        ref = v.step(a)
        for c in copies:
            _assert_same_step(c.step(a), ref, k)


def test_full_infos_match_those_of_single_envs() -> None:
    kw = {"scenario": "prbs", "episode_length": 10.0}
    v = CryoColdBoxVectorEnv(2, info_level="full", **kw)
    s = _singles(2, **kw)  # single envs' default info_level is "full"
    (_, i1), (_, i2) = v.reset(seed=0), s.reset(seed=0)
    _assert_same_info(i1, i2)
    for k in range(7):  # through an autoreset (5 steps per episode)
        r1, r2 = v.step(i1["initial_action"]), s.step(i1["initial_action"])
        _assert_same_step(r1, r2, k)
        _assert_same_info(r1[4], r2[4])
    assert len(r1[4]["tags"]) == 2 * len(v.tag_names)  # each tag and its mask


@pytest.mark.parametrize("n", [1, 4])
def test_same_step_autoreset_clipping_load_and_scale_as_single_envs(n: int) -> None:
    """The batched env of one plant and of four against single envs: out-of-range actions
    (clipped), the load observed, a reward scale, noise, SAME_STEP resets with their final
    infos."""
    kw = {"dt": 1.5, "episode_length": 6.0, "observation_noise": 2.0, "observe_load": True,
          "reward_scale": 3.0, "scenario": "prbs"}  # fmt: skip
    v = CryoColdBoxVectorEnv(n, autoreset_mode="SameStep", **kw)
    assert v.kernel.n == n and all(e.kernel is v.kernel for e in v.envs)
    s = _singles(n, mode=AutoresetMode.SAME_STEP, info_level="minimal", **kw)
    (o1, _), (o2, _) = v.reset(seed=21), s.reset(seed=21)
    np.testing.assert_array_equal(o1, o2)
    rng = np.random.default_rng(2)
    clipped = finals = 0
    for k in range(9):  # episodes of 4 steps: reset within steps 3 and 7
        a = _actions(rng, n) * [3.0, 8.0, 20.0]
        r1, r2 = v.step(a), s.step(a)
        _assert_same_step(r1, r2, k)
        _assert_same_info(r1[4], r2[4])
        info = r1[4].get("final_info", r1[4])  # the step's info of an env reset (SAME_STEP)
        clipped += int(info["action_clipped"].sum())
        finals += int("final_info" in r1[4])
    assert clipped > 0 and finals == 2
    v.close()
    s.close()


def test_batched_scenario_lookups_are_each_instances_own() -> None:
    """InstanceBatch against ScenarioInstance.load_at / setpoint_at: PRBS instances (many
    breakpoints), growing times in uneven steps, and a new instance for one env."""
    prbs = [
        {"signal": "load", "low": 200.0, "high": 450.0, "min_hold": 1.0, "max_hold": 20.0},
        {"signal": "TTb130", "low": 8.0, "high": 10.0, "min_hold": 5.0},
    ]
    sc = Scenario("mixed", duration=2000.0, load=400.0, prbs=prbs)
    rng = np.random.default_rng(3)
    inst = [sc.instantiate(rng) for _ in range(5)]
    batch = InstanceBatch(5)
    for j, i in enumerate(inst):
        batch.set(j, i)
    t = np.zeros(5)
    for step in range(400):
        if step == 200:  # env 2 starts a new episode: its time starts again at 0
            inst[2] = sc.instantiate(rng)
            batch.set(2, inst[2])
            t[2] = 0.0
        want_load = [i.load_at(float(tj)) for i, tj in zip(inst, t)]
        want_sp = [[i.setpoint_at(float(tj))[k] for k in SETPOINT_NAMES] for i, tj in zip(inst, t)]
        np.testing.assert_array_equal(batch.load_at(t), want_load)
        np.testing.assert_array_equal(batch.setpoints_at(t), want_sp)
        t = t + rng.choice([0.5, 1.0, 2.5, 7.0], size=5)


def test_step_bookkeeping_array_functions() -> None:
    """Known values of the array functions the single and the batched env share."""
    # dt 2.5 s from t = 0 and from t = 2.5 s: sub-steps 1, 1, 0.5 and 0.5, 1, 1 s
    t, t_end, hs = np.array([0.0, 2.5]), np.array([2.5, 5.0]), []
    while (t < t_end - 1e-9).any():
        h = substep_lengths(t, t_end, 1.0)
        hs.append(h.tolist())
        t = t + h
    assert hs == [[1.0, 0.5], [1.0, 1.0], [0.5, 1.0]]
    assert on_cost_grid(np.array([1.0, 2.0 - 1e-12, 2.5, 0.999])).tolist() == [
        True, True, False, False,
    ]  # fmt: skip
    y = np.array([[60.0, 5.0, 0.08, 10.0], [61.5, 5.1, 0.05, 9.0]])
    r = np.array([[60.5, 5.0, 10.0], [60.5, 5.0, 10.0]])
    J = grid_stage_costs(y, r)
    np.testing.assert_allclose(J[0], [250.0, 0.0, 1e6, 0.0], rtol=1e-12)
    np.testing.assert_allclose(J[1], [1e3 + 10.0, 0.0, 0.0, 1e3], rtol=1e-12)
    np.testing.assert_allclose(grid_row_costs(J), [250.0 + 1e6, 2010.0], rtol=1e-12)
    margins = np.array([[0.3, 0.1], [np.nan, 0.2], [0.5, -0.01]])
    assert min_margins(margins).tolist() == [0.1, -np.inf, -0.01]
    xdot = np.zeros((5, 3))
    xdot[0, 1] = np.nan
    codes = termination_codes(
        np.array([50.0, 50.0, 0.0, 100.0, 50.0]), xdot, np.array([0.1, -1.0, 0.1, 0.1, 0.1])
    )
    assert codes.tolist() == [0, 1, 2, 3, -1]
    assert [TERMINATION_REASONS[c] for c in codes[:4]] == [
        "integrator_failure", "property_domain", "bath_empty", "bath_overfull",
    ]  # fmt: skip
    # every plant inside (the shortcut without the row-wise selection), and its edges: a
    # margin of exactly -DOMAIN_TOLERANCE is inside, a level of 0 or 100 % is not, a NaN
    # level is no reason; one plant (the single env's row) as any row of a batch
    levels = np.array([0.5, 99.9, 50.0, 0.0, 100.0, np.nan])
    margins = np.array([0.0, -DOMAIN_TOLERANCE, 0.1, 0.1, 0.1, 0.1])
    assert termination_codes(levels[:3], np.zeros((3, 3)), margins[:3]).tolist() == [-1] * 3
    codes = termination_codes(levels, np.zeros((6, 3)), margins)
    assert codes.tolist() == [-1, -1, -1, 2, 3, -1]
    for q, code in enumerate(codes):
        one = termination_codes(levels[q : q + 1], np.zeros((1, 3)), margins[q : q + 1])
        assert one.tolist() == [code]
    # cost-grid times as the single env rounds them, whole seconds or not
    for t in (np.array([1.0, 2.0, 3.0]), np.array([0.9999999999999999, 2.0000000000000004, 7.5])):
        assert rounded_times(t).tolist() == [round(v, 9) for v in t.tolist()]
    assert rounded_times(0.9999999999999999) == 1.0
    a = np.array([[120.0, -3.0, 0.5], [50.0, 10.0, 13.0]])
    np.testing.assert_array_equal(clip_action(a), [[100.0, 0.0, 0.5], [50.0, 10.0, 12.0]])
    np.testing.assert_array_equal(plant_input(clip_action(a))[:, 2], [0.5e5, 12e5])


CALLS_2 = {"fresh": 1, "step": 1, "y": 0, "out": 1, "sat": 0}
CALLS_2_5 = {"fresh": 2, "step": 1, "y": 0, "out": 1, "sat": 0}


@pytest.mark.parametrize(("dt", "calls"), [(2.0, CALLS_2), (2.5, CALLS_2_5)])
def test_compiled_calls_per_batch_step(dt: float, calls: dict) -> None:
    """bench-env's time split counts the batch's compiled calls: one mapped call per
    sub-step for all envs, a step with a fresh W^-1 ("fresh") once per control step and
    again when the sub-step changes (dt 2.5 s: 1, 1, 0.5 s), the others with the kept W^-1
    ("step"); y at the grid instants inside the step comes with the next sub-step's call
    (no call of y), y at the step's end with the end-of-step outputs ("out"), and the bath
    level after each sub-step with that sub-step's call (no saturation call, "sat")."""
    from cryo_gym.evaluation.bench.plant import batched_time_split

    v = CryoColdBoxVectorEnv(4, scenario="nominal", dt=dt)
    v.reset(seed=0)
    split = batched_time_split(v, 4, 4, HOLD)
    assert {k: split["plant_calls_per_batch_step"].get(k, 0) for k in calls} == calls
    v.close()


def test_jacobian_across_steps_is_opt_in_and_within_the_accuracy_table() -> None:
    """W^-1 kept over 4 sub-steps (2 control steps of 2 s): half the W^-1 evaluations,
    a different trajectory, within the ROS2 errors of W^-1 reuse (docs/plant.md table)."""
    from cryo_gym.evaluation.bench.plant import batched_time_split

    kw = {"scenario": "paper-pulses", "dt": 2.0, "episode_length": 400.0}
    ref = CryoColdBoxVectorEnv(3, **kw)
    fast = CryoColdBoxVectorEnv(3, jacobian_across_steps=True, jacobian_every=4, **kw)
    split = batched_time_split(fast, 3, 4, HOLD)
    assert split["plant_calls_per_batch_step"]["fresh"] == 0.5
    (o1, _), (o2, _) = ref.reset(seed=0), fast.reset(seed=0)
    np.testing.assert_array_equal(o1, o2)
    rng = np.random.default_rng(4)
    worst = np.zeros(3)
    for _ in range(100):  # through the 180 s load step
        a = _actions(rng, 3)
        o1, o2 = ref.step(a)[0], fast.step(a)[0]
        worst = np.maximum(worst, np.abs(o1[:, :3] - o2[:, :3]).max(axis=0))
    assert worst.max() > 0.0  # not the single env's trajectory
    assert worst[0] < 0.3 and worst[1] < 0.12 and worst[2] < 0.05, worst  # %, K, K
    with pytest.raises(ValueError, match="jacobian_across_steps"):
        CryoColdBoxVectorEnv(2, jacobian_across_steps="yes")


def test_property_domain_and_integrator_failure_end_one_env_each_as_single_envs() -> None:
    """Envs 1 and 2 are put off the tables (enthalpies x 0.05) and at a buffer pressure the
    integrator cannot follow (x 10) after their reset (an initial_state there is refused):
    each ends after one step with the single env's reason, rewards and observations (the
    array path's termination codes)."""
    e = CryoColdBoxEnv(scenario="nominal")
    e.reset(seed=0)
    x, names = e.state, e.state_names
    off_tables, diverging = x.copy(), x.copy()
    off_tables[[i for i, k in enumerate(names) if k.startswith("h_")]] *= 0.05
    diverging[names.index("P_buffer")] *= 10.0
    states = {1: off_tables, 2: diverging}
    v = CryoColdBoxVectorEnv(3, scenario="nominal", autoreset_mode="SameStep")
    s = _singles(3, mode=AutoresetMode.SAME_STEP, scenario="nominal", info_level="minimal")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        v.reset(seed=0)
        s.reset(seed=0)
        for j, xj in states.items():  # the plants' state rows, written in place
            single, batched = s.envs[j].unwrapped, v.unwrapped.envs[j]
            single.kernel.X[single._row] = xj  # noqa: SLF001
            batched.kernel.X[batched._row] = xj  # noqa: SLF001
        a = np.tile(HOLD, (3, 1))
        r1, r2 = v.step(a), s.step(a)
    _assert_same_step(r1, r2, 0)
    assert r1[2].tolist() == [False, True, True]
    assert list(r1[4]["final_info"]["termination_reason"])[1:] == [
        "property_domain", "integrator_failure",
    ]  # fmt: skip
    _assert_same_info(r1[4]["final_info"], r2[4]["final_info"])
    v.close()
    s.close()


def test_a_termination_in_a_step_of_every_env_gives_the_single_envs_infos() -> None:
    """NEXT_STEP (default): env 1's bath empties in a step that every env takes (its infos
    built from the arrays; the bisection happens while the envs are in lockstep), env 1 is
    reset at the next step and then steps out of phase with the others: rewards,
    observations and infos as K single envs."""
    n, kw = 3, {"dt": 10.0, "scenario": ["nominal", DRAIN, "nominal"]}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # no input holds 800 W: "not steady" at reset
        v = CryoColdBoxVectorEnv(n, **kw)
        s = _singles(n, info_level="minimal", **kw)
        v.reset(seed=0)
        s.reset(seed=0)
        a = np.tile(HOLD, (n, 1))
        a[1] = [0.0, 55.0, 0.7]
        ended = []
        for k in range(14):
            r1, r2 = v.step(a), s.step(a)
            _assert_same_step(r1, r2, k)
            _assert_same_info(r1[4], r2[4])
            if r1[2].any():
                ended.append((k, list(r1[4]["termination_reason"])))
    assert ended and ended[0][1] == [None, "bath_empty", None], ended
    assert v.envs[1].t != v.envs[0].t  # env 1 restarted: no longer in lockstep
    v.close()
    s.close()


def test_cost_grid_times_off_whole_seconds_as_the_single_env() -> None:
    """dt 0.1 s: ten sub-steps of 0.1 s add up to 0.9999999999999999 s, a grid instant
    that the single env records as round(t, 9) = 1.0; in lockstep and, after env 1 is
    reset alone, out of phase."""
    n, kw = 3, {"dt": 0.1, "episode_length": 4.0, "scenario": "prbs"}
    v = CryoColdBoxVectorEnv(n, **kw)
    s = _singles(n, info_level="minimal", **kw)
    v.reset(seed=2)
    s.reset(seed=2)
    rng = np.random.default_rng(5)
    off_whole = 0
    for k in range(34):
        if k == 13:
            mask = np.array([False, True, False])
            v.reset(seed=[None, 7, None], options={"reset_mask": mask})
            s.reset(seed=[None, 7, None], options={"reset_mask": mask})
        a = _actions(rng, n)
        r1, r2 = v.step(a), s.step(a)
        _assert_same_step(r1, r2, k)
        _assert_same_info(r1[4], r2[4])
        off_whole += sum(e.t != round(e.t) and abs(e.t - round(e.t)) < 1e-9 for e in v.envs)
    assert off_whole > 0  # grid instants that are not whole numbers of seconds
    v.close()
    s.close()


def test_the_envs_own_state_follows_the_array_steps() -> None:
    """The sub-envs' state, input, time and snapshot (kept as views of the batch's rows)
    are those of single envs stepped alike, through an autoreset; a state read before a
    step is a copy that the step leaves alone."""
    n, kw = 2, {"scenario": "prbs", "dt": 2.0, "episode_length": 8.0}
    v = CryoColdBoxVectorEnv(n, **kw)
    s = _singles(n, info_level="minimal", **kw)
    v.reset(seed=1)
    s.reset(seed=1)
    rng = np.random.default_rng(6)
    for _ in range(6):  # 4 steps per episode: an autoreset at the fifth
        before = v.envs[0].state
        a = _actions(rng, n)
        v.step(a)
        s.step(a)
        assert not np.array_equal(before, v.envs[0].state)
        for e, f in zip(v.envs, s.envs):
            assert e.t == f.t
            np.testing.assert_array_equal(e.state, f.state)
            se, sf = e.snapshot(), f.snapshot()
            np.testing.assert_array_equal(se.u, sf.u)
            assert se.tags == sf.tags and se.setpoints == sf.setpoints
    v.close()
    s.close()


def test_batched_scenario_lookups_at_one_common_time() -> None:
    """InstanceBatch.values_at with one time for every env (the batched env in lockstep)
    and instances set with their first lookup done at once, against each instance's own
    lookups; one env's new instance in the middle."""
    prbs = [{"signal": "load", "low": 200.0, "high": 450.0, "min_hold": 1.0, "max_hold": 9.0}]
    sc = Scenario("loads", duration=2000.0, load=400.0, prbs=prbs)
    rng = np.random.default_rng(8)
    inst = [sc.instantiate(rng) for _ in range(4)]
    batch = InstanceBatch(4)
    for j, i in enumerate(inst):
        batch.set(j, i, 0.0)
    t = 0.0
    for step in range(300):
        if step == 150:
            inst[1] = sc.instantiate(rng)
            batch.set(1, inst[1], t)
        values = batch.values_at(t)
        np.testing.assert_array_equal(values[:, 0], [i.load_at(t) for i in inst])
        want = [[i.setpoint_at(t)[k] for k in SETPOINT_NAMES] for i in inst]
        np.testing.assert_array_equal(values[:, 1:], want)
        t += float(rng.choice([0.5, 1.0, 2.5]))


def test_single_and_batched_envs_run_one_control_step(monkeypatch) -> None:
    """Both envs are rows of a ControlStep (the single env one plant, the batched env K),
    so a rule changed in envs/control_step.py changes both alike: here the stage costs
    (doubled) and the termination checks (every plant 'overfull')."""
    from cryo_gym.envs import control_step
    from cryo_gym.envs.control_step import ControlStep

    kw = {"scenario": "nominal", "dt": 2.0}
    single = CryoColdBoxEnv(info_level="minimal", **kw)
    batched = {n: CryoColdBoxVectorEnv(n, **kw) for n in (1, 3)}
    _, info = single.reset(seed=0)
    a = info["initial_action"]
    assert isinstance(single.kernel, ControlStep) and single.kernel.n == 1
    for n, v in batched.items():
        assert isinstance(v.kernel, ControlStep) and v.kernel.n == n
        assert all(e.kernel is v.kernel for e in v.envs)
        v.reset(seed=0)
    before = [single.step(a)[1], *(v.step(np.tile(a, (n, 1)))[1][0] for n, v in batched.items())]
    doubled = control_step.stage_costs
    monkeypatch.setattr(
        control_step, "stage_costs", lambda y, r: tuple(2.0 * J for J in doubled(y, r))
    )
    after = [single.step(a), *(v.step(np.tile(a, (n, 1))) for n, v in batched.items())]
    assert before[0] == before[1] == before[2] < 0.0
    for r in after:  # the same doubling of the same costs (the state has moved on a step)
        assert np.all(r[1] == after[0][1]) and np.all(r[1] < 1.5 * before[0])
    overfull = TERMINATION_REASONS.index("bath_overfull")
    monkeypatch.setattr(
        control_step, "termination_codes", lambda level, xdot, margin: np.full(level.size, overfull)
    )
    ended = [single.step(a), *(v.step(np.tile(a, (n, 1))) for n, v in batched.items())]
    assert ended[0][2] and ended[0][4]["termination_reason"] == "bath_overfull"
    for r in ended[1:]:
        assert r[2].all() and set(r[4]["termination_reason"]) == {"bath_overfull"}
