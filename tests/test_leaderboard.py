"""The leaderboard: every (controller, scenario, seed) through the runner, one table."""

from __future__ import annotations

import io
import json

import pytest

from cryo_gym.controllers import DecentralizedPI, register_controller
from cryo_gym.controllers.registry import CONTROLLERS
from cryo_gym.evaluation import run_episode
from cryo_gym.evaluation.cli import main
from cryo_gym.evaluation.leaderboard import (
    default_controllers,
    markdown_table,
    oracles_label,
    plot_leaderboard,
    run_leaderboard,
)

DOCUMENTED = {
    "controller", "scenario", "seeds", "J_c_cl_mean", "J_c_cl_std", "terminated",
    "violation_time_s", "compute_time_s_max", "oracles", "J_s", "max_abs_error",
    "compute_time_s_median", "real_time_margin",
}  # fmt: skip


class _LoadOraclePI(DecentralizedPI):
    """A PI that declares it reads the true load (to check the oracles column)."""

    oracles = {"state": "measured", "load": "true"}


@pytest.fixture(scope="module")
def board(tmp_path_factory):
    register_controller("pi-load-oracle", lambda **kw: _LoadOraclePI(**kw))
    out = tmp_path_factory.mktemp("board")
    try:
        rec = run_leaderboard(["pi", "pi-load-oracle"], ["prbs"], [0, 1], workers=1,
                              out=out, episode_length=120.0)  # fmt: skip
    finally:
        CONTROLLERS.pop("pi-load-oracle")
    return rec, out


def test_rows_keys_and_files(board) -> None:
    rec, out = board
    assert [(r["controller"], r["scenario"]) for r in rec["rows"]] == [
        ("pi", "prbs"), ("pi-load-oracle", "prbs")
    ]  # fmt: skip
    for r in rec["rows"]:
        assert DOCUMENTED <= set(r)
        assert r["seeds"] == [0, 1]
    saved = json.loads((out / "leaderboard.json").read_text())
    assert saved["rows"] == json.loads(json.dumps(rec["rows"]))
    table = (out / "leaderboard.md").read_text()
    assert "| `pi` | prbs |" in table and "load: true" in table
    pi_oracles = DecentralizedPI().oracles
    assert (oracles_label(pi_oracles) + " |") in table.splitlines()[2]
    assert (out / "leaderboard.png").stat().st_size > 5000


def test_rows_are_the_runner_scores_over_seeds(board) -> None:
    """J_c_cl per seed is the runner's, mean/std are over the seeds (prbs draws a new
    profile per seed, so the spread is not zero)."""
    rec, _ = board
    row = rec["rows"][0]
    direct = [
        run_episode(DecentralizedPI(), "prbs", seed=s, episode_length=120.0).summary()
        for s in (0, 1)
    ]
    assert row["J_c_cl_per_seed"] == pytest.approx([d["J_c_cl"] for d in direct], rel=1e-12)
    assert row["J_c_cl_mean"] == pytest.approx(sum(d["J_c_cl"] for d in direct) / 2)
    assert row["J_c_cl_std"] > 0
    assert row["max_abs_error"]["LTB131"] == max(d["max_abs_error"]["LTB131"] for d in direct)
    assert row["real_time_margin"] == pytest.approx(2.0 / row["compute_time_s_max"])
    # the same controller law with an oracle label scores the same: same instance per seed
    assert rec["rows"][1]["J_c_cl_per_seed"] == pytest.approx(row["J_c_cl_per_seed"])
    assert rec["rows"][1]["oracles"] == {"state": "measured", "load": "true"}
    assert row["oracles"] == getattr(DecentralizedPI(), "oracles", {})


def test_every_controller_sees_the_same_instance_per_seed() -> None:
    a = run_episode(DecentralizedPI(), "prbs", seed=4, episode_length=600.0)
    b = run_episode(DecentralizedPI(pairing="classic"), "prbs", seed=4, episode_length=600.0)
    assert a.load.tolist() == b.load.tolist()
    assert a.setpoints["LTB131"].tolist() == b.setpoints["LTB131"].tolist()
    assert not (a.actions == b.actions).all()


def test_default_controllers_come_from_the_registry() -> None:
    names = default_controllers()
    assert names[:4] == ["pi", "pi-classic", "nmpc-fg", "nmpc-ipopt"]
    register_controller("my-controller", DecentralizedPI)
    try:
        assert default_controllers()[-1] == "my-controller"
    finally:
        CONTROLLERS.pop("my-controller")


def test_cli_json_in_a_process_pool(tmp_path, capsys) -> None:
    argv = ["leaderboard", "--controllers", "pi", "pi-classic", "--scenarios", "load-step-up",
            "--seeds", "0", "--episode-length", "60", "--workers", "2", "--out",
            str(tmp_path), "--json", "--no-progress"]  # fmt: skip
    assert main(argv) == 0
    rec = json.loads(capsys.readouterr().out)
    assert [r["controller"] for r in rec["rows"]] == ["pi", "pi-classic"]
    for r in rec["rows"]:
        assert DOCUMENTED <= set(r)
        assert r["terminated"] is False and not r["errors"]
    assert rec["rows"][0]["J_c_cl_mean"] == pytest.approx(
        run_episode(DecentralizedPI(), "load-step-up", seed=0, episode_length=60.0).summary()[
            "J_c_cl"
        ]
    )


def test_bad_arguments(tmp_path, capsys) -> None:
    base = ["leaderboard", "--out", str(tmp_path), "--no-progress", "--workers", "1"]
    assert main([*base, "--controllers", "no-such"]) == 2
    assert "unknown controller 'no-such'" in capsys.readouterr().err
    assert main([*base, "--controllers", "pi", "--scenarios", "no-such"]) == 2
    assert "unknown scenario 'no-such'" in capsys.readouterr().err
    assert main([*base, "--controllers", "pi", "--seeds", "-1"]) == 2
    assert "seeds must be" in capsys.readouterr().err
    assert main([*base, "--controllers", "pi", "--workers", "0"]) == 2
    assert "workers must be in [1, 64]" in capsys.readouterr().err
    assert main([*base, "--rl", str(tmp_path / "nowhere")]) == 2
    assert "no such folder" in capsys.readouterr().err
    assert main([*base, "--controllers", "pi", "pi"]) == 2
    assert "controllers: pi given more than once" in capsys.readouterr().err
    assert main([*base, "--controllers", "pi", "--seeds", "0", "0"]) == 2
    assert "seeds: 0 given more than once" in capsys.readouterr().err
    assert main([*base, "--controllers", "pi", "--episode-length", "-5"]) == 2
    assert "episode_length must be in" in capsys.readouterr().err
    # below the env's 0.01 s every episode failed and the figure raised at the end
    assert main([*base, "--controllers", "pi", "--dt", "1e-320"]) == 2
    assert "dt must be in [0.01, 600] s, got 1e-320" in capsys.readouterr().err


def test_run_leaderboard_refuses_seeds_and_names_of_the_wrong_type() -> None:
    """Through the Python API: a seed 1.5 or True is refused (not truncated to 1), and so is
    a controller or scenario that is not a name (not an AttributeError)."""
    from cryo_gym.evaluation.leaderboard import run_leaderboard

    kw = {"workers": 1, "out": None, "progress": False, "episode_length": 4}
    for seeds in ([1.5], [True], ["0"]):
        with pytest.raises(ValueError, match="seeds must be one or more integers"):
            run_leaderboard(["pi"], ["nominal"], seeds, **kw)
    with pytest.raises(ValueError, match="controllers must be names"):
        run_leaderboard([3], ["nominal"], [0], **kw)
    with pytest.raises(ValueError, match="scenarios must be names"):
        run_leaderboard(["pi"], [None], [0], **kw)


def test_an_unwritable_out_folder_is_refused_before_any_episode(tmp_path, capsys) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    argv = ["leaderboard", "--controllers", "pi", "--scenarios", "nominal", "--workers", "1",
            "--no-progress", "--out", str(blocker / "board")]  # fmt: skip
    assert main(argv) == 2
    assert "out: cannot write in" in capsys.readouterr().err


def test_a_controller_that_fails_is_a_row_not_a_crash() -> None:
    def broken(**kw):
        raise RuntimeError("no trained weights")

    register_controller("broken", broken)
    try:
        rec = run_leaderboard(["pi", "broken"], ["nominal"], [0], workers=1, out=None,
                              episode_length=10.0)  # fmt: skip
    finally:
        CONTROLLERS.pop("broken")
    ok, bad = rec["rows"]
    assert not ok["errors"] and ok["J_c_cl_mean"] is not None
    assert bad["errors"] == {"0": "RuntimeError: no trained weights"}
    assert bad["J_c_cl_mean"] is None
    assert "| `broken` | nominal | failed: RuntimeError: no trained weights" in markdown_table(rec)
    fig = plot_leaderboard(rec)  # the failed row is marked, not a TypeError
    texts = [t.get_text() for t in fig.axes[0].texts]
    assert texts == ["failed"]
    # every row failed: the figure still comes out (no log axis without a positive bar)
    only_bad = {**rec, "controllers": ["broken"], "rows": [bad]}
    fig = plot_leaderboard(only_bad)
    fig.savefig(io.BytesIO(), format="png")
    assert fig.axes[0].get_yscale() == "linear"


def test_quick_and_rl_options_choose_the_runs(monkeypatch) -> None:
    import cryo_gym.evaluation.leaderboard as lb

    seen = {}

    def fake(controllers, scenarios, seeds, **kw):
        seen.update(controllers=controllers, scenarios=scenarios, seeds=seeds)
        return {"rows": []}

    monkeypatch.setattr(lb, "run_leaderboard", fake)
    assert main(["leaderboard", "--quick", "--rl", "runs/ppo", "--json"]) == 0
    assert seen["controllers"] == [*default_controllers(), "rl:runs/ppo"]
    assert (seen["scenarios"], seen["seeds"]) == (["paper-pulses", "load-step-up"], [0])
    assert main(["leaderboard", "--quick", "--seeds", "4", "5", "--json"]) == 0
    assert (seen["scenarios"], seen["seeds"]) == (["paper-pulses", "load-step-up"], [4, 5])
    assert main(["leaderboard", "--controllers", "pi", "--json"]) == 0
    assert (seen["controllers"], seen["scenarios"], seen["seeds"]) == (["pi"], None, None)


def test_an_empty_list_of_controllers_or_scenarios_is_refused(tmp_path) -> None:
    """An empty list ran the defaults without a word (probe set); None still does."""
    from cryo_gym.evaluation.leaderboard import run_leaderboard

    for kw in ({"controllers": []}, {"scenarios": []}):
        args = {"controllers": ["pi"], "scenarios": ["nominal"], **kw}
        with pytest.raises(ValueError, match="an empty list"):
            run_leaderboard(args["controllers"], args["scenarios"], [0], workers=1,
                            out=tmp_path, episode_length=4, progress=False)  # fmt: skip


def test_a_scenario_file_given_twice_by_two_paths_is_refused(tmp_path, capsys, monkeypatch) -> None:
    """short.yaml and ./short.yaml are one scenario (the probe set ran it twice); --address
    without --backend ray is refused naming --address."""
    from cryo_gym.evaluation.cli import main

    monkeypatch.chdir(tmp_path)
    (tmp_path / "short.yaml").write_text("duration: 4\nload: 400\n")
    argv = ["leaderboard", "--controllers", "pi", "--seeds", "0", "--workers", "1", "--out",
            "lb", "--no-progress"]  # fmt: skip
    assert main([*argv, "--scenarios", "short.yaml", "./short.yaml"]) == 2
    assert "given more than once" in capsys.readouterr().err
    assert main([*argv, "--scenarios", "short.yaml", "--address", "127.0.0.1:1"]) == 2
    assert "--address:" in capsys.readouterr().err


def test_make_controller_names_a_bad_name_or_period() -> None:
    """The probe set: None or 42 as a name was an AttributeError, period='abc' a TypeError,
    and period=inf was taken."""
    import numpy as np

    from cryo_gym.controllers import make_controller

    for name in (None, 42):
        with pytest.raises(ValueError, match="controller name must be a string"):
            make_controller(name)
    for period in ("abc", float("inf"), 0.0, -2.0, True):
        with pytest.raises(ValueError, match="period must be a finite number"):
            make_controller("pi", period=period)
    assert make_controller("pi", period=np.float64(2.0)).period == 2.0
