"""Each subsystem alone against the coupled plant (the coordinator's interface)."""

from __future__ import annotations

import numpy as np
import pytest

from cryo_gym.parameters import BAR
from cryo_gym.plant import ColdBoxPlant
from cryo_gym.steady_state import SteadyState
from cryo_gym.subsystems import S4BraytonBranch, Signal

SUBSYSTEM_INPUTS = {"S1": ["NCR22_a", "CV155"], "S2": [], "S3": [], "S4": ["DeltaP156"]}


def _u_for(name: str, plant: ColdBoxPlant, u: np.ndarray) -> np.ndarray:
    return np.array([u[plant.input_names.index(n)] for n in SUBSYSTEM_INPUTS[name]])


def test_signal_names_follow_the_papers_table_1(plant_pi: ColdBoxPlant) -> None:
    s = plant_pi.subsystems
    assert [str(x) for x in s["S1"].v_out_signals] == ["M_H[1->2]", "M_C[1->2]", "T_C[1->2]"]
    assert [str(x) for x in s["S4"].v_out_signals] == ["M_C[4->2]", "T_C[4->2]", "M_H[4->3]"]
    assert [str(x) for x in s["S3"].v_out_signals] == [
        "T_H[3->2]", "P_H[3->2]", "P_C[3->2]", "T_H[3->4]", "P_H[3->4]",
    ]  # fmt: skip
    assert [str(x) for x in s["S2"].v_out_signals][-1] == "P_C[2->4]"
    # every signal sent is received by its destination, and nothing else is received
    sent = {x for sub in s.values() for x in sub.v_out_signals}
    received = {x for sub in s.values() for x in sub.v_in_signals}
    assert sent == received
    assert s["S1"].output_names == ["LTB131", "TTb108"]
    assert s["S4"].output_names == ["TTb130"] and s["S3"].output_names == ["M_out"]
    assert Signal("S2", "S1", "T_H").unit == "K"


def test_closing_the_coupling_is_a_fixed_point(plant_pi: ColdBoxPlant, ref_ss_pi) -> None:
    """At any state, each subsystem fed the coupled plant's incoming signals sends back
    exactly the coupled plant's outgoing signals and the same state derivatives."""
    rng = np.random.default_rng(3)
    x = ref_ss_pi.x * (1 + 0.01 * rng.standard_normal(ref_ss_pi.x.size))
    u = np.array([62.0, 20.0, 1.5 * BAR])
    o = plant_pi.outputs(x, u, [300.0])
    xs = plant_pi.subsystem_states(x)
    i = 0
    for name, sub in plant_pi.subsystems.items():
        v_in = [o.v[str(sig)] for sig in sub.v_in_signals]
        d = [300.0] if sub.disturbance_names else []
        r = sub.evaluate(xs[name], _u_for(name, plant_pi, u), v_in, d)
        v_out = [o.v[str(sig)] for sig in sub.v_out_signals]
        np.testing.assert_allclose(r["v_out"], v_out, rtol=1e-10, atol=1e-12)
        n = len(sub.state_names)
        np.testing.assert_allclose(r["xdot"], o.xdot[i : i + n], rtol=1e-8, atol=1e-10)
        i += n


def _coupled_run(plant: ColdBoxPlant, ss: SteadyState, dt: float, seconds: float) -> dict:
    u = ss.u.copy()
    u[0] = 60.0  # a JT valve step ...
    load = ss.d[0] - 150.0  # ... and a load step, so that every subsystem moves
    step = plant.step_function(dt)
    xs, vs = [ss.x.copy()], []
    for _ in range(int(round(seconds / dt))):
        vs.append(plant.outputs(xs[-1], u, [load]).v)
        xs.append(step(xs[-1], np.concatenate([u, [load]])).full().ravel())
    return {"x": np.array(xs), "v": vs, "u": u, "load": load}


@pytest.fixture(scope="module")
def coupled_runs(plant_pi_vm: ColdBoxPlant, ref_ss_pi: SteadyState) -> dict:
    return {dt: _coupled_run(plant_pi_vm, ref_ss_pi, dt, 10.0) for dt in (0.5, 0.25)}


@pytest.mark.parametrize("name", ["S1", "S2", "S3", "S4"])
def test_each_subsystem_alone_reproduces_the_coupled_trajectory(
    plant_pi_vm: ColdBoxPlant, coupled_runs: dict, name: str
) -> None:
    """Fed the coupled run's incoming profile (held over each step), a subsystem simulated
    alone follows the coupled trajectory, and the gap closes with the step (zero-order
    hold of the coupling, first order in dt)."""
    sub = plant_pi_vm.subsystems[name]
    errors = []
    for dt in (0.5, 0.25):
        run = coupled_runs[dt]
        sl = slice(*_state_slice(plant_pi_vm, name))
        n = len(run["v"])
        v_in = np.array([[v[str(sig)] for sig in sub.v_in_signals] for v in run["v"]])
        u = np.tile(_u_for(name, plant_pi_vm, run["u"]), (n, 1))
        d = np.full((n, len(sub.disturbance_names)), run["load"])
        traj = sub.simulate(run["x"][0, sl], u, v_in, dt, d_profile=d)
        scale = np.where(np.abs(run["x"][0, sl]) > 0, np.abs(run["x"][0, sl]), 1.0)
        moved = np.max(np.abs(run["x"][:, sl] - run["x"][0, sl]) / scale)
        errors.append(np.max(np.abs(traj.x - run["x"][:, sl]) / scale) / max(moved, 1e-12))
        v_out = np.array([[v[str(sig)] for sig in sub.v_out_signals] for v in run["v"]])
        np.testing.assert_allclose(traj.v_out[0], v_out[0], rtol=1e-9)
    assert errors[0] < 0.1  # relative to how far the states moved
    assert errors[1] < 0.75 * errors[0] or errors[1] < 1e-6


def _state_slice(plant: ColdBoxPlant, name: str) -> tuple[int, int]:
    i = 0
    for n, sub in plant.subsystems.items():
        if n == name:
            return i, i + len(sub.state_names)
        i += len(sub.state_names)
    raise KeyError(name)


def test_subsystem_simulate_checks_shapes(plant_pi: ColdBoxPlant) -> None:
    sub = plant_pi.subsystems["S4"]
    with pytest.raises(ValueError, match="v_in_profile"):
        sub.simulate(np.zeros(3), np.zeros((5, 1)), np.zeros((5, 2)), 1.0)
    with pytest.raises(ValueError, match="cv156_mode"):
        S4BraytonBranch(cv156_mode="manual")
