"""The PI baseline and the closed-loop runner."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cryo_gym.controllers import DecentralizedPI, make_controller
from cryo_gym.evaluation import plot_episode, run_episode
from cryo_gym.evaluation.cli import main
from cryo_gym.plant import in_domain

RUN_KEYS = {
    "J_c_cl", "J_s", "max_abs_error", "M_out_max", "violation_time_s", "terminated",
    "compute_time_s", "env_steps_per_s", "controller", "scenario", "dt", "seed",
}  # fmt: skip


@pytest.fixture(scope="module")
def pi_run():
    return run_episode(DecentralizedPI(), "paper-pulses", dt=2.0, seed=0)


def test_pi_holds_the_plant_through_the_paper_pulses(pi_run) -> None:
    s = pi_run.summary()
    assert not s["terminated"]
    assert s["max_abs_error"]["LTB131"] < 10.0  # % (the heater has 55 W against 225 W pulses)
    assert s["J_c_cl"] < 3e4
    assert s["n_cost_grid"] == 1500


@pytest.mark.parametrize("pairing", ["mid-range", "classic"])
def test_pi_bank_gives_each_pis_numbers_to_the_bit(pairing: str) -> None:
    """PIBank (the residual policies' K PIs in one batch) against K DecentralizedPI, over
    random observations with saturating errors, row resets and partial row updates."""
    from cryo_gym.controllers.pi import OBS, PIBank

    K, rng = 5, np.random.default_rng(3)
    pis = [DecentralizedPI(period=2.0, pairing=pairing) for _ in range(K)]
    bank = PIBank(DecentralizedPI(period=2.0, pairing=pairing), K)
    # LTB131, TTb108, TTb130, M_out, PTb207, PTb218, TTb128, Feb150 and the set-points
    center = np.array([60, 5.2, 10.0, 0.07, 1.2e5, 1.5e6, 13.0, 0.07, 60, 5.2, 10.0])
    assert center.size == len(OBS)
    for j in range(K):
        info = {"initial_action": rng.uniform([40, 0, 0], [70, 55, 6])}
        pis[j].reset(None, info)
        bank.reset(j, info)
    for step in range(60):
        obs = center * (1 + rng.normal(0, 0.05 if step % 7 else 0.5, (K, len(OBS))))
        rows = np.flatnonzero(rng.random(K) < 0.8)
        got = bank.act(obs[rows], rows)
        want = np.array([pis[j].act(obs[j], {}) for j in rows]).reshape(-1, 3)
        assert got.dtype == np.float32 and np.array_equal(got, want), step
        if step == 30:  # a row starts again mid-sequence
            pis[2].reset(None, {})
            bank.reset(2, {})
    lo = [lp.lo for lp in (pis[0].jt, pis[0].level, pis[0].brayton)]
    assert np.any(bank.u == lo) or np.any(bank.u == [100.0, 55.0, 12.0])  # some saturate


def test_residual_pis_update_rows_by_mask_as_one_by_one() -> None:
    """ResidualPI.update_rows (the batched training path, a mask of the envs that go on)
    gives the rows' PI actions of update(j) one by one, and leaves the other rows alone."""
    pytest.importorskip("stable_baselines3")
    from cryo_gym.controllers.rl.residual import ResidualPI
    from cryo_gym.controllers.rl.vec import observation_names
    from cryo_gym.envs.wrappers import observation_scaling

    center, scale = observation_scaling(observation_names({}))
    rng = np.random.default_rng(5)
    batch, single = (ResidualPI(4, "pi", [0.1, 0.2, 0.5], 2.0, center, scale) for _ in "ab")
    obs0 = rng.normal(0, 0.3, (4, center.size)).astype(np.float32)
    for j in range(4):
        batch.reset(j, obs0[j], {})
        single.reset(j, obs0[j], {})
    for _ in range(20):
        obs = rng.normal(0, 0.3, (4, center.size)).astype(np.float32)
        going = rng.random(4) < 0.7
        before = batch.pi_action.copy()
        batch.update_rows(going, obs[going])
        for j in np.flatnonzero(going):
            single.update(j, obs[j])
        assert np.array_equal(batch.pi_action, single.pi_action)
        assert np.array_equal(batch.pi_action[~going], before[~going])


def test_pi_beats_holding_the_initial_inputs(pi_run) -> None:
    class Hold(DecentralizedPI):
        name = "hold"

        def act(self, obs, info):
            return self.a0

        def reset(self, obs, info, env=None):
            self.a0 = np.asarray(info["initial_action"])

    hold = run_episode(Hold(), "paper-pulses", dt=2.0, seed=0).summary()
    assert pi_run.summary()["J_c_cl"] < 0.5 * hold["J_c_cl"]


def test_summary_keys_and_plot(pi_run, tmp_path) -> None:
    s = pi_run.summary()
    assert RUN_KEYS <= set(s)
    assert set(s["J_s"]) == {"S1", "S2", "S3", "S4"}
    assert set(s["compute_time_s"]) == {"max", "median"}
    fig = plot_episode(pi_run, tmp_path / "pi.png")
    assert fig.get_suptitle().endswith(f"J_c_cl = {s['J_c_cl']:,.0f}")
    assert (tmp_path / "pi.png").stat().st_size > 10_000
    with pytest.raises(FileNotFoundError):  # plot_episode creates no directory
        plot_episode(pi_run, tmp_path / "missing" / "pi.png")


def test_cli_run_json_and_errors(capsys, tmp_path) -> None:
    argv = ["run", "--controller", "pi", "--scenario", "nominal", "--episode-length", "60",
            "--json", "--no-progress", "--plot", str(tmp_path / "out" / "p.png")]  # fmt: skip
    assert main(argv) == 0
    rec = json.loads(capsys.readouterr().out)
    assert RUN_KEYS <= set(rec) and rec["scenario"] == "nominal" and rec["dt"] == 2.0
    assert (tmp_path / "out" / "p.png").stat().st_size > 10_000  # its one directory created
    scen = tmp_path / "s.yaml"
    scen.write_text("duration: 20\nload: [[0, 407.39], [10, 380]]\n")
    assert main(["run", "--scenario", str(scen), "--json", "--no-progress"]) == 0
    assert json.loads(capsys.readouterr().out)["scenario"] == "s"
    assert main(["run", "--controller", "nope"]) == 2
    assert "known" in capsys.readouterr().err
    assert main(["run", "--scenario", "nope"]) == 2
    assert "unknown scenario" in capsys.readouterr().err
    assert main(["run", "--dt", "0"]) == 2
    assert main(["run", "--option", "pairing"]) == 2
    assert main(["run", "--option", "pairing=diagonal"]) == 2
    assert "pairing" in capsys.readouterr().err
    argv = ["run", "--option", "pairing=classic", "--scenario", "nominal", "--episode-length",
            "10", "--json", "--no-progress"]  # fmt: skip
    assert main(argv) == 0
    assert json.loads(capsys.readouterr().out)["controller"] == "pi-classic"


def test_controller_registry() -> None:
    assert make_controller("pi-classic").pairing == "classic"
    with pytest.raises(ValueError, match="pairing"):
        DecentralizedPI(pairing="diagonal")


def test_an_hour_under_the_pi_baseline_stays_in_the_domain() -> None:
    """One hour of simulated time (the reference profile, then the baseline load): no NaN,
    no property-domain exit, no termination."""
    res = run_episode(DecentralizedPI(), "paper-pulses", dt=2.0, seed=0, episode_length=3600.0)
    assert not res.terminated and res.t[-1] == pytest.approx(3600.0)
    for k in ("LTB131", "TTb108", "TTb130", "M_out"):
        assert np.all(np.isfinite(res.tags[k]))
    assert all(in_domain(m) for m in res.extra["property_margin"])
    assert np.all(res.tags["m_jt"] > 0) and np.all(res.tags["m_turbine"] > 0)
    # The level stays in a band around its 60.5 % set-point. Not at the set-point: on the
    # plant's second-pass model the PI's DeltaP156 mid-range loop limit-cycles at constant
    # load (DeltaP156 between 0 and 12 bar, the level between about 53 and 61 %), a known
    # defect of the baseline's tuning (docs/evaluation.md).
    level = np.asarray(res.tags["LTB131"])
    assert 50.0 < level.min() and level.max() < 72.0


def test_robustness_shifts_the_load_and_reports_every_copy(pi_run, tmp_path) -> None:
    """The benchmark's copy at offset 0 is the scenario itself (the PI's J_c_cl of the
    paper-pulses run), the shifted copies move the whole load profile and the PI's cost
    with it, and bad specs are refused by name."""
    from cryo_gym.evaluation import robustness as rob
    from cryo_gym.scenarios import get_scenario

    base = get_scenario("paper-pulses")
    up = rob.shifted(base, 1.0)
    assert [w for _, w in up.load] == pytest.approx([w + 1.0 for _, w in base.load])
    assert up.duration == base.duration and up.name != base.name
    res = rob.robustness("paper-pulses", ("pi@2",), (0.0, 1.0), jobs=1)
    j0, j1 = (r["J_c_cl"] for r in res["runs"])
    assert j0 == pytest.approx(pi_run.summary()["J_c_cl"], rel=1e-12)
    assert j1 != pytest.approx(j0, rel=1e-6)
    assert res["summary"]["pi 2 s"]["n_terminated"] == 0
    assert "| pi 2 s |" in rob.table(res)
    for bad in ("pi", "pi@0", "pi@x", "@2"):
        with pytest.raises(ValueError, match="name@period"):
            rob.parse_run(bad)


class _Failing(DecentralizedPI):
    """A PI that reports every second update as failed (the plan held instead)."""

    name = "failing"

    def reset(self, obs, info, env=None):
        super().reset(obs, info, env)
        self.n = 0

    def act(self, obs, info):
        self.n += 1
        return super().act(obs, info)

    def statistics(self):
        return {"updates": self.n, "failed_updates": self.n // 2}


def test_a_run_whose_controller_failed_is_flagged_and_exits_1(capsys) -> None:
    from cryo_gym.controllers import register_controller
    from cryo_gym.controllers.registry import CONTROLLERS
    from cryo_gym.evaluation.runner import FAILED_UPDATE_SHARE

    s = run_episode(_Failing(), "nominal", episode_length=20.0).summary()
    assert (s["updates"], s["failed_updates"]) == (10, 5)
    assert s["controller_failed"] and 5 > FAILED_UPDATE_SHARE * 10
    assert s["statistics"] == {"updates": 10, "failed_updates": 5}
    ok = run_episode(DecentralizedPI(), "nominal", episode_length=20.0).summary()
    assert (ok["failed_updates"], ok["controller_failed"]) == (0, False)
    register_controller("failing", lambda **kw: _Failing(**kw))
    try:
        code = main(["run", "--controller", "failing", "--scenario", "nominal",
                     "--episode-length", "20", "--json", "--no-progress"])  # fmt: skip
    finally:
        CONTROLLERS.pop("failing")
    out = capsys.readouterr()
    assert code == 1 and json.loads(out.out)["controller_failed"] is True
    assert "the controller failed 5 of 10 updates" in out.err


@pytest.mark.parametrize(
    ("option", "needle"),
    [
        ("N=2.5", "N (moves per horizon) must be an integer in [1, 100], got 2.5"),
        ("N=abc", "N (moves per horizon) must be an integer in [1, 100], got 'abc'"),
        ("N=400", "must be an integer in [1, 100], got 400"),
        ("step=inf", "step (prediction move) must be in (0, 600] s"),
        ("solver=newton", "solver must be one of"),
    ],
)
def test_nmpc_options_are_range_checked(capsys, option: str, needle: str) -> None:
    argv = ["run", "--controller", "nmpc-fg", "--option", option, "--episode-length", "4"]
    assert main([*argv, "--no-progress"]) == 2
    assert needle in capsys.readouterr().err


def test_every_json_output_is_strict(capsys) -> None:
    """NaN and Infinity are not JSON: every --json record parses with a strict parser (a
    non-finite value is written as null)."""
    from cryo_gym import jsonio

    runs = [
        ["run", "--controller", "pi", "--scenario", "nominal", "--episode-length", "10"],
        ["run", "--controller", "hier-dnn", "--scenario", "nominal", "--episode-length", "6"],
        ["steady-state"],
    ]
    for argv in runs:
        assert main([*argv, "--json", *(["--no-progress"] if argv[0] == "run" else [])]) == 0
        jsonio.loads_strict(capsys.readouterr().out)
    assert (
        jsonio.dumps({"a": float("nan"), "b": [float("inf"), 1.0]})
        == '{"a": null, "b": [null, 1.0]}'
    )
    with pytest.raises(ValueError, match="not strict JSON"):
        jsonio.loads_strict('{"a": NaN}')


def test_an_episode_of_more_control_steps_than_the_runner_records_is_refused(capsys) -> None:
    """dt 0.01 s over 1e6 s would be 1e8 recorded steps (tens of GB): refused at once,
    naming episode_length and dt; the leaderboard names its own --out."""
    from cryo_gym.evaluation.cli import main
    from cryo_gym.evaluation.runner import MAX_EPISODE_STEPS

    assert main(["run", "--dt", "0.01", "--episode-length", "1e6", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "episode_length / dt" in err and f"{MAX_EPISODE_STEPS:,}" in err


def test_the_leaderboard_names_its_out_option(tmp_path, capsys) -> None:
    from cryo_gym.evaluation.cli import main

    (tmp_path / "f").write_text("x")
    argv = ["leaderboard", "--controllers", "pi", "--quick", "--out", str(tmp_path / "f" / "x")]
    assert main(argv) == 2
    assert "--out:" in capsys.readouterr().err
