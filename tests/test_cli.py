"""The ``cryo-gym`` command line: the documented JSON contract and clear option errors."""

from __future__ import annotations

import json

import pytest

from cryo_gym.evaluation.cli import commands as cli
from cryo_gym.evaluation.cli import main
from cryo_gym.steady_state import STEADY_STATE_KEYS


def _json(capsys: pytest.CaptureFixture[str], argv: list[str]) -> dict:
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


def test_steady_state_json_has_the_documented_keys(capsys) -> None:
    argv = ["steady-state", "--cv155", "55", "--cv156", "50", "--hold-level", "--json"]
    rec = _json(capsys, argv)
    assert set(STEADY_STATE_KEYS) <= set(rec)
    for k in ("Feb150", "M_out", "TTb108", "TTb130", "LTB131", "PTb207", "PTb218", "W_T"):
        assert isinstance(rec[k], float)
    assert rec["CV155"] == 55.0 and rec["CV156"] == pytest.approx(50.0)
    assert rec["LTB131"] == pytest.approx(60.5)
    assert 1.0e5 < rec["PTb218"] < 1.3e5  # Pa, SI
    assert abs(rec["energy_balance_error"]) < 1e-3 * rec["W_T"]


def test_steady_state_with_load_solves_for_the_heater(capsys) -> None:
    base = _json(capsys, ["steady-state", "--json"])
    rec = _json(capsys, ["steady-state", "--load", str(base["Q_bath"] - 20.0), "--json"])
    assert rec["NCR22_a"] == pytest.approx(20.0, abs=1e-3)
    assert rec["solve_for"] == "heater"
    # the heater and the load are one heat input to the bath: 10 W of heater, 10 W less load
    held = _json(capsys, ["steady-state", "--heater", "10", "--json"])
    assert held["NCR22_w"] == pytest.approx(base["NCR22_w"] - 10.0, abs=1e-3)


@pytest.mark.parametrize(("load", "heater"), [("1000", "-587"), ("0", "412")])
def test_steady_state_outside_the_heater_range_exits_2(capsys, load: str, heater: str) -> None:
    assert main(["steady-state", "--load", load, "--json"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert "no steady state holds LTB131 at 60.5 % with the heater in [0, 55] W" in captured.err
    assert f"the heater would have to be {heater}" in captured.err


def test_steady_state_with_dp156_uses_the_pi_loop(capsys) -> None:
    rec = _json(capsys, ["steady-state", "--dp156", "0.7229", "--json"])
    assert rec["DeltaP156"] == pytest.approx(0.7229e5, rel=1e-6)
    assert rec["CV156"] == pytest.approx(50.0, abs=0.1)


def test_steady_state_table_output(capsys) -> None:
    assert main(["steady-state"]) == 0
    out = capsys.readouterr().out
    assert "TTb108 JT inlet" in out and " K" in out and "g/s" in out


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["steady-state", "--cv155", "140"], "--cv155 must be in [0, 100] %"),
        (["steady-state", "--dp156", "20"], "--dp156 must be in [0, 12] bar"),
        (["steady-state", "--level", "0"], "--level must be in [1, 99] %"),
        (["steady-state", "--heater", "-1", "--load", "400"], "--heater must be in [0, 55] W"),
        (["steady-state", "--hold-level", "--load", "400"], "--hold-level"),
        (["steady-state", "--solve-for", "cv155"], "needs --load"),
        (["bench-plant", "--runs", "0"], "--runs must be in [1, 50]"),
        # a step of 1e-320 s passed (0, 10] and never ended: the env's own lower bound now
        (["bench-plant", "--dt", "1e-320"], "--dt must be in [0.01, 10] s, got 9.99989e-321"),
        (["bench-env", "--dt", "0.001"], "--dt must be in [0.01, 600] s, got 0.001"),
        (["run", "--seed", "-1"], "--seed must be in [0, 9223372036854775807], got -1"),
        (["solver-benchmark", "--seed", "-1"], "--seed must be in [0, "),
        (["solver-benchmark", "--pg-tol", "2"], "--pg-tol must be in [0, 1], got 2"),
        (["solver-benchmark", "--clock-probe-s", "-1"], "--clock-probe-s must be in [0, 600]"),
        (["run", "--plot", "figure.pdf"], "--plot must name a .png file"),
    ],
)
def test_bad_options_name_the_option_and_its_range(capsys, argv, needle) -> None:
    assert main(argv) == 2
    assert needle in capsys.readouterr().err


def test_plot_into_an_unwritable_place_exits_2_before_running(capsys, tmp_path) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    argv = ["run", "--scenario", "nominal", "--no-progress", "--plot"]
    assert main([*argv, str(blocker / "x.png")]) == 2
    assert "is not a directory" in capsys.readouterr().err
    assert main([*argv, str(tmp_path / "a" / "b" / "x.png")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert not (tmp_path / "a").exists()  # nothing created
    assert main([*argv, str(tmp_path)]) == 2
    assert main([*argv, "/proc/cryo-gym-test/x.png"]) == 2
    assert "cannot create directory" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == [blocker]


def test_bench_plant_json(capsys) -> None:
    rec = _json(capsys, ["bench-plant", "--seconds", "20", "--runs", "1", "--json"])
    assert rec["finite"] is True
    for k in ("real_time_factor", "step_ms", "rhs_us", "jacobian_and_inverse_us", "other_us"):
        assert isinstance(rec[k], float)
    kc = rec["kernel_cost"]
    assert set(kc["bspline"]) == {"value_ns", "jacobian_ns"}
    if rec["property_kernel"] == "c":  # the NMPC gradient's two forms beside CasADi's
        assert set(kc["c"]) == {"value_ns", "jacobian_ns", "jacobian_sites_ns",
                                "jacobian_combined_ns"}  # fmt: skip


def test_the_docstring_lists_every_subcommand() -> None:
    names = set(cli.COMMANDS) | set(cli.FORWARDED)
    assert {"run", "solver-benchmark", "bench-env", "steady-state", "bench-plant"} <= names
    listed = {line.split()[0] for line in cli.__doc__.split("Subcommands:")[1].split("\n\n")[0]
              .strip().splitlines()}  # fmt: skip
    assert listed == names


def test_bench_env_json_keeps_its_keys_and_adds_the_batched_env(capsys) -> None:
    argv = ["bench-env", "--steps", "10", "--runs", "1", "--n-envs", "1,3", "--sync-envs", "2"]
    rec = _json(capsys, [*argv, "--json"])
    for k in ("steps_per_s", "vector_steps_per_s", "real_time_factor", "n_envs", "dt", "steps",
              "runs", "steps_per_s_runs"):  # fmt: skip
        assert k in rec
    assert rec["n_envs"] == 2 and rec["parallel"] == "simd"  # the default map
    assert [b["n_envs"] for b in rec["batched"]] == [1, 3]
    keys = {"env_steps_per_s", "env_steps_per_s_per_env", "speedup_over_single"}
    assert all(keys <= set(b) for b in rec["batched"])


@pytest.mark.parametrize("value", ["0", "1,x", "5000", ""])
def test_bench_env_rejects_bad_batch_sizes(capsys, value: str) -> None:
    assert main(["bench-env", "--n-envs", value]) == 2
    assert "--n-envs" in capsys.readouterr().err


def test_a_command_that_needs_a_missing_extra_names_it(monkeypatch, capsys) -> None:
    """Without stable-baselines3, ``rl train`` exits 2 and says which extra installs it."""
    import importlib

    import cryo_gym.extras as extras

    real = importlib.import_module

    def no_sb3(name, *args, **kwargs):
        if name.split(".")[0] == "stable_baselines3":
            raise ImportError(f"No module named {name!r}")
        return real(name, *args, **kwargs)

    monkeypatch.setattr(extras.importlib, "import_module", no_sb3)
    assert main(["rl", "train", "--algo", "ppo", "--timesteps", "10", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "rl train needs stable_baselines3" in err and "cryo-gym[rl]" in err
