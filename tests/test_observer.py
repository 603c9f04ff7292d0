"""The state and heat-load estimator (cryo_gym.controllers.estimation) and the output-feedback
controllers: nothing but the observation reaches them, the load step is tracked without a
steady bias, no update emits a NaN, and the observe command and its record."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import cryo_gym  # noqa: F401  (registers CryoColdBox-v0)
from cryo_gym import jsonio
from cryo_gym.controllers import make_controller
from cryo_gym.controllers.estimation import (
    ESTIMATED_ORACLES,
    EKFSettings,
    EstimatedSnapshot,
    ExtendedKalmanFilter,
    Feedback,
    parse_mismatch,
)
from cryo_gym.controllers.registry import CONTROLLERS, MODEL_BASED
from cryo_gym.evaluation.cli import main
from cryo_gym.evaluation.observer import observe
from cryo_gym.evaluation.robustness import label, parse_run, run_options
from cryo_gym.parameters import PlantParams, scaled_params

ALLOWED_INFO = ("time", "applied_action", "initial_action")
ALLOWED_ENV = ("params", "plant", "dt")


class TruthGuard:
    """The env as an output-feedback controller may see it: its parameters, its plant (the
    model: names and functions, no state) and dt. ``snapshot()`` and every other attribute
    (the state, the load, the scenario, the simulator, ...) raise."""

    def __init__(self, env: Any) -> None:
        object.__setattr__(self, "_guarded", env)

    def snapshot(self) -> None:
        raise AssertionError("an output-feedback controller called env.snapshot()")

    def __getattr__(self, name: str) -> Any:
        if name in ALLOWED_ENV:
            return getattr(object.__getattribute__(self, "_guarded"), name)
        raise AssertionError(f"an output-feedback controller read env.{name}")


class GuardedInfo(dict):
    """A step's info of which only the applied action, the time and the initial action may
    be read (the true load, state and tags raise)."""

    def _check(self, key: Any) -> None:
        if key not in ALLOWED_INFO:
            raise AssertionError(f"an output-feedback controller read info[{key!r}]")

    def __getitem__(self, key: Any) -> Any:
        self._check(key)
        return super().__getitem__(key)

    def get(self, key: Any, default: Any = None) -> Any:
        self._check(key)
        return super().get(key, default)

    def __iter__(self) -> Any:
        raise AssertionError("an output-feedback controller iterated over info")

    def items(self) -> Any:
        raise AssertionError("an output-feedback controller iterated over info")

    def values(self) -> Any:
        raise AssertionError("an output-feedback controller iterated over info")


def _guarded_episode(name: str, steps: int, **kw: Any) -> tuple[Any, list[np.ndarray]]:
    """``steps`` control steps of controller ``name`` that sees only ``TruthGuard`` and
    ``GuardedInfo``; the env's snapshot is patched to raise as well."""
    ctrl = make_controller(name, **kw)
    env = gym.make("CryoColdBox-v0", scenario="load-step-up", dt=ctrl.period).unwrapped
    obs, info = env.reset(seed=0)

    def refuse() -> None:
        raise AssertionError("env.snapshot() called")

    env.snapshot = refuse  # type: ignore[method-assign]
    guard = TruthGuard(env)
    ctrl.reset(obs, GuardedInfo(info), guard)
    actions = []
    for _ in range(steps):
        a = ctrl.act(obs, GuardedInfo(info))
        assert np.isfinite(a).all()
        actions.append(a)
        obs, _r, term, trunc, info = env.step(a)
        assert not (term or trunc)
    return ctrl, actions


@pytest.mark.parametrize("name", ["nmpc-fg+ekf", "hier-fg+ekf", "hier-dnn+ekf"])
def test_output_feedback_controllers_read_nothing_but_the_observation(name: str) -> None:
    ctrl, _ = _guarded_episode(name, 5)
    assert ctrl.oracles == ESTIMATED_ORACLES
    assert ctrl.name == name
    stats = ctrl.observer_statistics()
    # the first act reads the reset observation, which the prior already used
    assert stats["observer"] == "ekf" and stats["updates"] == 4 and stats["failed_updates"] == 0


@pytest.mark.slow
@pytest.mark.parametrize("name", ["nmpc-ipopt+ekf", "hier-ipopt+ekf"])
def test_the_ipopt_controllers_with_the_observer_read_nothing_but_the_observation(
    name: str,
) -> None:
    ctrl, _ = _guarded_episode(name, 3)
    assert ctrl.oracles == ESTIMATED_ORACLES


def test_the_guard_catches_an_oracle_controller() -> None:
    """The guard works: the full-state controller fails under it."""
    with pytest.raises(AssertionError, match="snapshot"):
        _guarded_episode("nmpc-fg", 1)


def test_every_model_based_controller_has_an_observer_variant() -> None:
    for name in MODEL_BASED:
        assert f"{name}+ekf" in CONTROLLERS
    c = make_controller("nmpc-fg", observer="ekf")
    assert c.name == "nmpc-fg+ekf" and c.oracles == ESTIMATED_ORACLES
    assert make_controller("hier-fg").oracles["state"] == "true"
    with pytest.raises(ValueError, match="observer must be one of"):
        make_controller("hier-fg", observer="mhe")
    with pytest.raises(ValueError, match="need observer=ekf"):
        make_controller("nmpc-fg", ekf_q_load=1.0)
    with pytest.raises(ValueError, match="ekf_q_load must be in"):
        make_controller("nmpc-fg+ekf", ekf_q_load=-1.0)
    with pytest.raises(ValueError, match="unknown option"):
        make_controller("hier-fg+ekf", ekf_typo=1.0)


def test_mismatch_specs_and_scaled_parameters() -> None:
    assert parse_mismatch(0) == {} and parse_mismatch(None) == {}
    assert parse_mismatch(0.03) == {"UA": 0.03, "eta": 0.03, "Cv": 0.03}
    assert parse_mismatch("UA:0.03,eta:-0.02") == {"UA": 0.03, "eta": -0.02}
    for bad in ("UA:0.5", "xx:0.01", "UA=0.01", 0.3, True):
        with pytest.raises(ValueError, match="mismatch"):
            parse_mismatch(bad)
    p = PlantParams()
    q = scaled_params(p, {"UA": 0.03, "eta": -0.02, "Cv": 0.01})
    assert q.NEF2.UA == pytest.approx(1.03 * p.NEF2.UA)
    assert q.NEF34.UA == pytest.approx(1.03 * p.NEF34.UA)
    assert q.turbine.eta == pytest.approx(0.98 * p.turbine.eta)
    assert q.CV156.Cv_max == pytest.approx(1.01 * p.CV156.Cv_max)
    assert q.NEF2.V_hot == p.NEF2.V_hot and scaled_params(p, {}) == p


def test_settings_and_run_specs() -> None:
    assert set(EKFSettings.option_names()) >= {"ekf_q_load", "ekf_r", "ekf_q_state"}
    with pytest.raises(ValueError, match="ekf_r must be in"):
        EKFSettings(r=0.0)
    assert parse_run("hier-fg+ekf@2 mismatch=0.03") == ("hier-fg+ekf", 2.0)
    assert run_options("hier-fg+ekf@2 mismatch=0.03 ekf_q_load=5") == {
        "mismatch": 0.03, "ekf_q_load": 5,
    }  # fmt: skip
    assert label("hier-fg@2") == "hier-fg 2 s"
    with pytest.raises(ValueError, match="KEY=VALUE"):
        run_options("hier-fg@2 mismatch")


def _trace(scenario: str, noise: float = 0.0) -> dict[str, Any]:
    rec, _trace, _res = observe(make_controller("pi"), scenario, observation_noise=noise)
    return rec


@pytest.mark.parametrize("scenario", ["load-step-up", "load-step-down"])
def test_the_load_is_tracked_within_5_w_in_60_s_without_steady_bias(scenario: str) -> None:
    rec = _trace(scenario)
    (step,) = rec["load_steps"]
    assert abs(step["to_W"] - step["from_W"]) == pytest.approx(100.0)
    assert step["settle_s"] is not None and step["settle_s"] <= 60.0
    assert step["max_error_after_60s_W"] <= 5.0
    assert rec["steady_bias_max_abs_W"] < 0.1
    assert rec["estimator"]["failed_updates"] == 0
    assert rec["level_error_pct"]["rms"] < 0.05


def test_with_sensor_noise_the_estimate_has_no_steady_bias() -> None:
    rec = _trace("load-step-up", noise=1.0)
    assert rec["steady_bias_max_abs_W"] < 2.0
    assert rec["load_error_W"]["rms"] < 20.0
    assert rec["level_error_pct"]["rms"] < rec["measured_level_error_pct"]["rms"]
    assert 2.0 < rec["estimator"]["nis"]["mean"] < 16.0  # 8 for a consistent filter


def test_a_failed_update_is_caught_and_never_emits_nan() -> None:
    env = gym.make("CryoColdBox-v0", scenario="nominal").unwrapped
    obs, info = env.reset(seed=0)
    ekf = ExtendedKalmanFilter(env.plant)
    snap = ekf.reset(obs, info)
    assert isinstance(snap, EstimatedSnapshot) and snap.estimated

    def finite(s: EstimatedSnapshot) -> bool:
        values = [*s.x, s.load, s.load_std, *s.coupling.values(), *s.covariance.ravel()]
        return all(math.isfinite(v) for v in values)

    a = info["initial_action"]
    obs, _r, _te, _tr, info = env.step(a)
    bad = obs.copy()
    bad[3] = np.nan  # a sensor gives no number
    s = ekf.update(bad, info)
    assert finite(s) and ekf.counts["non_finite_measurements"] == 1
    obs, _r, _te, _tr, info = env.step(a)
    wild = obs.copy()
    wild[:8] = 1e30  # an absurd measurement: singular or out-of-domain correction
    s = ekf.update(wild, info)
    assert finite(s) and ekf.counts["skipped_corrections"] == 1
    obs, _r, _te, _tr, info = env.step(a)
    crazy = dict(info, applied_action=np.array([np.inf, 0.0, 0.0]))  # prediction fails
    s = ekf.update(obs, crazy)
    assert finite(s) and ekf.counts["failed_predictions"] == 1
    obs, _r, _te, _tr, info = env.step(a)
    s = ekf.update(obs, info)  # and it carries on
    assert finite(s)
    stats = ekf.statistics()
    assert stats["updates"] == 4 and stats["failed_updates"] == 3
    assert abs(s.load - info["load"]) < 50.0


def test_feedback_without_observer_is_the_env_snapshot() -> None:
    fb = Feedback()
    env = gym.make("CryoColdBox-v0", scenario="nominal").unwrapped
    obs, info = env.reset(seed=0)
    assert fb.model(env) is env.plant
    s = fb.reset(obs, info, env)
    assert not isinstance(s, EstimatedSnapshot) and fb.statistics() == {}


def test_observe_command_json_and_figure(tmp_path: Any, capsys: Any) -> None:
    png = tmp_path / "obs" / "observer.png"
    code = main(["observe", "--scenario", "load-step-down", "--controller", "pi",
                 "--episode-length", "300", "--json", "--no-progress", "--plot", str(png),
                 "--observation-noise", "1"])  # fmt: skip
    assert code == 0
    rec = jsonio.loads_strict(capsys.readouterr().out)
    for key in ("load_error_W", "level_error_pct", "load_steps", "steady_bias_W",
                "update_time_us", "estimator", "J_c_cl", "mismatch", "settings"):  # fmt: skip
        assert key in rec
    assert rec["observation_noise"] == 1.0 and rec["plot"] == str(png)
    assert png.stat().st_size > 10_000


@pytest.mark.parametrize(
    "args, message",
    [
        (["--observer-option", "ekf_q_load=-1"], "ekf_q_load must be in"),
        (["--observer-option", "mismatch=0.5"], "mismatch"),
        (["--observation-noise", "11"], "--observation-noise must be in"),
        (["--plot", "/nonexistent-dir/sub/x.png"], "--plot"),
    ],
)
def test_observe_rejects_bad_options_before_running(args: list[str], message: str,
                                                    capsys: Any) -> None:  # fmt: skip
    assert main(["observe", "--no-progress", *args]) == 2
    assert message in capsys.readouterr().err


def test_the_leaderboard_lists_an_observer_variant_as_its_own_row() -> None:
    from cryo_gym.evaluation.leaderboard import markdown_table, run_leaderboard

    res = run_leaderboard(["nmpc-fg", "nmpc-fg+ekf"], ["nominal"], [0], workers=1, out=None,
                          episode_length=20.0)  # fmt: skip
    rows = {r["controller"]: r for r in res["rows"]}
    assert rows["nmpc-fg"]["oracles"]["state"] == "true"
    assert rows["nmpc-fg+ekf"]["oracles"] == ESTIMATED_ORACLES
    assert "coupling: estimated, load: estimated, state: estimated" in markdown_table(res)


def test_observer_table_puts_each_episode_in_its_condition() -> None:
    """scripts/observer_table.py: a controller with oracles reads no observation (its noisy
    episodes are its noiseless ones, one column), the PI's noise column is its own, the
    estimator and the mismatch get their columns, terminations are flagged."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "scripts" / "observer_table.py"
    spec = importlib.util.spec_from_file_location("observer_table", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)

    def run(ctrl: str, J: float, offset: float = 0.0, terminated: bool = False, **opt):
        oracles = {} if ctrl.startswith("pi") or "+ekf" in ctrl else {"state": "true"}
        return {"controller": ctrl, "options": opt, "seed": 0, "offset_W": offset,
                "J_c_cl": J, "terminated": terminated, "period": 2.0,
                "oracles": oracles}  # fmt: skip

    quiet = {
        "scenario": "s",
        "observation_noise": 0.0,
        "runs": [
            run("pi", 100.0),
            run("hier-fg", 10.0, -1),
            run("hier-fg", 30.0, 1),
            run("hier-fg+ekf", 20.0, terminated=True),
            run("hier-fg", 50.0, mismatch="0.03"),
        ],
    }
    noisy = {"scenario": "s", "observation_noise": 1.0, "runs": [
        run("pi", 200.0), run("hier-fg", 10.0, -1), run("hier-fg+ekf", 40.0)]}  # fmt: skip
    lines = mod.table([quiet, noisy]).splitlines()
    head = [h.strip() for h in lines[0].strip("|").split("|")]
    assert head == [
        "controller",
        "oracles, noise none, mismatch none",
        "ekf, noise none, mismatch none",
        "oracles, noise 1x, mismatch none",
        "ekf, noise 1x, mismatch none",
        "oracles, noise none, mismatch 0.03",
    ]
    rows = {r.split("|")[1].strip(): [c.strip() for c in r.strip("|").split("|")[1:]]
            for r in lines[2:]}  # fmt: skip
    assert rows["`pi@2`"] == ["100", "", "200", "", ""]
    # hier-fg's noisy oracle episode at -1 W is the same episode: counted once
    assert rows["`hier-fg@2`"] == ["20 (10-30, 2)", "20, **1 terminated**", "", "40", "50"]
    with pytest.raises(SystemExit, match="several scenarios"):
        mod.table([quiet, {**noisy, "scenario": "t"}])
    # two runs of one controller at other periods are two rows, not one
    other = {**quiet, "runs": [{**run("hier-dnn", 5.0), "period": 0.7}, run("hier-dnn", 9.0)]}
    rows = {r.split("|")[1].strip() for r in mod.table([other]).splitlines()[2:]}
    assert rows == {"`hier-dnn@0.7`", "`hier-dnn@2`"}
    clash = {**quiet, "runs": [run("hier-fg", 1.0), run("hier-fg", 2.0)]}
    with pytest.raises(SystemExit, match="two episodes of hier-fg@2"):
        mod.table([clash])


def test_observer_suite_table_pairs_oracles_and_estimator_per_scenario() -> None:
    """The --suite form: a row per scenario, each controller's oracles / ekf medians, the
    better PI; noisy and mismatched episodes are left out, terminations flagged."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "scripts" / "observer_table.py"
    spec = importlib.util.spec_from_file_location("observer_table", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)

    def run(ctrl: str, sc: str, J: float, seed: int = 0, terminated: bool = False, **opt):
        oracles = {} if ctrl.startswith("pi") or "+ekf" in ctrl else {"state": "true"}
        return {"controller": ctrl, "options": opt, "scenario": sc, "seed": seed,
                "offset_W": 0.0, "J_c_cl": J, "terminated": terminated, "period": 2.0,
                "oracles": oracles}  # fmt: skip

    quiet = {
        "suite": True,
        "observation_noise": 0.0,
        "runs": [
            run("pi", "a", 100.0),
            run("pi-classic", "a", 80.0),
            run("hier-fg", "a", 10.0),
            run("hier-fg+ekf", "a", 12.0),
            run("hier-fg+ekf", "a", 30.0, seed=1),
            run("hier-fg+ekf", "a", 40.0, seed=2, terminated=True),
            run("hier-fg", "a", 99.0, seed=5, mismatch="0.03"),
            run("pi", "b", 7.0),
            run("hier-fg+ekf", "b", 1.0),
        ],
    }
    noisy = {"suite": True, "observation_noise": 1.0, "runs": [run("pi", "b", 1.0)]}  # fmt: skip
    lines = mod.suite_table([quiet, noisy]).splitlines()
    assert lines[0] == "| scenario | `hier-fg@2` oracles / ekf | better PI |"
    assert lines[2] == "| a | 10 / 30 (**1 term.**) | 80 |"
    assert lines[3] == "| b | - / 1 | 7 |"  # the noisy PI episode is not the baseline
