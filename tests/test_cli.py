"""The ``cryo-gym`` command line: the documented JSON contract and clear option errors."""

from __future__ import annotations

import json

import pytest

from cryo_gym.cli import STEADY_STATE_KEYS, main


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
    assert rec["m_total"] == pytest.approx(rec["m_jt"] + rec["m_turbine"], rel=1e-9)
    assert rec["Q_bath"] == pytest.approx(rec["NCR22_w"] + rec["NCR22_a"])
    assert 1.0e5 < rec["PTb218"] < 1.3e5  # Pa, SI
    assert abs(rec["energy_balance_error"]) < 1e-3 * rec["W_T"]


def test_steady_state_with_load_solves_for_the_heater(capsys) -> None:
    base = _json(capsys, ["steady-state", "--json"])
    rec = _json(capsys, ["steady-state", "--load", str(base["Q_bath"] - 20.0), "--json"])
    assert rec["NCR22_a"] == pytest.approx(20.0, abs=1e-3)
    assert rec["solve_for"] == "heater"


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
    ],
)
def test_bad_options_name_the_option_and_its_range(capsys, argv, needle) -> None:
    assert main(argv) == 2
    assert needle in capsys.readouterr().err


def test_bench_plant_json(capsys) -> None:
    rec = _json(capsys, ["bench-plant", "--seconds", "20", "--runs", "1", "--json"])
    assert rec["real_time_factor"] > 0
    assert rec["finite"] is True
    for k in ("step_ms", "rhs_us", "jacobian_and_inverse_us", "other_us"):
        assert rec[k] >= 0
