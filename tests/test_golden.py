"""Golden tests: the published figures, recomputed and compared with the stored files of
tests/data/golden (written by scripts/update_golden.py; re-run it after an intended model
change and update the figures in the docs).

Tolerances catch a regression: the PI's J_c_cl within 1 %, the trajectory and the
reference operating point to far below any physical change (they only absorb the round-off
of another compiler or CPU).
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "tests" / "data" / "golden"
# absolute tolerances of the stored trajectory, SI (level in %)
TRAJECTORY_ATOL = {
    "LTB131": 1e-4, "TTb108": 1e-5, "TTb130": 1e-5, "TTb128": 1e-5,
    "M_out": 1e-8, "Feb150": 1e-8, "PTb207": 1.0, "PTb218": 0.1,
}  # fmt: skip


def _golden(name: str) -> dict:
    return json.loads((GOLDEN / name).read_text())


@pytest.fixture(scope="module")
def update_golden():
    spec = importlib.util.spec_from_file_location(
        "update_golden", ROOT / "scripts/update_golden.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def pi_now(update_golden) -> dict:
    return update_golden.pi_paper_pulses()


def test_pi_on_paper_pulses_matches_the_golden_j_c_cl_within_1_percent(pi_now) -> None:
    gold = _golden("pi_paper_pulses.json")
    assert pi_now["terminated"] is False and gold["terminated"] is False
    assert pi_now["J_c_cl"] == pytest.approx(gold["J_c_cl"], rel=0.01)
    for k in ("S1", "S4"):
        assert pi_now["J_s"][k] == pytest.approx(gold["J_s"][k], rel=0.01)
    assert pi_now["J_s"]["S3"] == pytest.approx(gold["J_s"]["S3"], rel=0.05, abs=5.0)
    for k, v in gold["max_abs_error"].items():
        assert pi_now["max_abs_error"][k] == pytest.approx(v, rel=0.01)
    assert pi_now["initial_heater_W"] == pytest.approx(gold["initial_heater_W"], abs=0.01)


def test_the_published_pi_figures_are_the_golden_ones() -> None:
    gold = _golden("pi_paper_pulses.json")
    J, Js = gold["J_c_cl"], gold["J_s"]
    readme = (ROOT / "README.md").read_text()
    evaluation = (ROOT / "docs" / "evaluation.md").read_text()
    environment = (ROOT / "docs" / "environment.md").read_text()
    assert (
        f"J_c_cl = {J:,.0f} (S1 {Js['S1']:,.0f}, S3 {Js['S3']:,.0f}, S4 {Js['S4']:,.0f})" in readme
    )
    assert (
        f"| `pi` | {J:,.0f} | {Js['S1']:,.0f} | {Js['S3']:,.0f} | {Js['S4']:,.0f} |" in evaluation
    )
    assert f"{gold['initial_heater_W']:.2f} W at 407.39 W" in environment


def test_reference_trajectory_matches_the_golden_one(update_golden) -> None:
    gold = _golden("reference_trajectory.json")
    now = update_golden.reference_trajectory()
    np.testing.assert_allclose(now["inputs"], gold["inputs"], rtol=1e-9)
    assert now["rows"]["t"] == gold["rows"]["t"]
    for k, atol in TRAJECTORY_ATOL.items():
        np.testing.assert_allclose(now["rows"][k], gold["rows"][k], rtol=0, atol=atol, err_msg=k)
    # the stored trajectory does move: the -225 W pulse at 180 s fills the bath
    level = np.array(gold["rows"]["LTB131"])
    assert level[-1] - level[18] > 100 * TRAJECTORY_ATOL["LTB131"]


def test_reference_operating_point_matches_the_golden_one(update_golden) -> None:
    gold = _golden("reference_operating_point.json")
    now = update_golden.reference_operating_point()
    assert set(now) == set(gold)
    for k, v in gold.items():
        atol = 1e-3 if k == "energy_balance_error" else 1e-9
        assert now[k] == pytest.approx(v, rel=1e-6, abs=atol), k
    readme = (ROOT / "README.md").read_text()
    flows = " / ".join(f"{gold[k] * 1e3:.2f}" for k in ("m_total", "m_jt", "m_turbine"))
    assert f"{gold['NCR22_w']:.1f} W held" in readme and f"flows {flows} g/s" in readme
