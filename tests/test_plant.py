"""The coupled plant: reference operating point, balances, dynamics, integrator accuracy."""

from __future__ import annotations

import numpy as np
import pytest

from cryo_gym.disturbance import paper_pulses_load
from cryo_gym.parameters import BAR
from cryo_gym.plant import ColdBoxPlant
from cryo_gym.steady_state import SteadyState, SteadyStateError, solve_steady_state

# plant-model.md section 5 (CV155 55 %, CV156 50 %, level held)
REFERENCE_FLOWS = {"Feb150": 0.0695, "m_jt": 0.0395, "m_turbine": 0.0300}
REFERENCE_TEMPERATURES = {
    "TTb106": 20.65, "TTb130": 10.08, "T_NEF2_hot_out": 9.47, "TTb108": 5.23,
    "T_bath": 4.34, "TTb230": 7.80, "TTb231": 8.78, "TTb113": 16.48, "TTb114": 75.6,
}  # fmt: skip


def test_reference_operating_point(ref_ss: SteadyState) -> None:
    t = ref_ss.outputs.tags
    for k, v in REFERENCE_FLOWS.items():
        assert t[k] == pytest.approx(v, rel=0.03), k
    for k, v in REFERENCE_TEMPERATURES.items():
        # the cell-converged default: within 0.15 K of the reference's CoolProp re-solve
        # (the NEF2 hot and NEF1 cold outlets 0.13 K above it; docs/plant.md)
        assert t[k] == pytest.approx(v, abs=0.15), k
    assert t["TTb108"] == pytest.approx(5.23, abs=0.03)
    assert t["TTb130"] == pytest.approx(10.08, abs=0.03)
    assert t["T_bath"] == pytest.approx(4.34, abs=0.01)
    assert t["Q_bath"] == pytest.approx(414.0, rel=0.05)
    assert t["PTb207"] == pytest.approx(15.24 * BAR, abs=0.1 * BAR)
    assert t["P_bath"] == pytest.approx(1.126 * BAR, abs=0.01 * BAR)
    assert t["x_jt"] == pytest.approx(0.47, abs=0.03)
    assert t["W_T"] == pytest.approx(1500.0, rel=0.05)
    assert t["LTB131"] == pytest.approx(60.5, abs=1e-9)
    assert ref_ss.residual < 1e-8
    assert ref_ss.outputs.coupling_residual < 1e-9
    assert ref_ss.outputs.margin > 0


def test_steady_state_energy_balance_closes(ref_ss: SteadyState) -> None:
    t = ref_ss.outputs.tags
    lhs = t["W_T"] - t["Q_bath"]
    rhs = t["Feb150"] * (t["h_hp_in"] - t["h_lp_out"])
    assert abs(lhs - rhs) <= 1e-3 * t["W_T"]
    assert t["Feb150"] == pytest.approx(t["M_out"], rel=1e-9)  # no storage at steady state


def _energy_terms(plant: ColdBoxPlant, x: np.ndarray, u: np.ndarray, d: float) -> tuple:
    o = plant.outputs(x, u, [d])
    e, t = o.energy, o.tags
    stored = e["S1.stored"] + e["S2.stored"] + e["S3.stored"] + e["S4.stored"]
    boundary = t["Feb150"] * t["h_hp_in"] - t["M_out"] * t["h_lp_out"] + t["Q_bath"] - t["W_T"]
    mass_stored = sum(e.get(f"S{i}.mass_stored", 0.0) for i in (1, 2, 3, 4))
    return stored, boundary, mass_stored, t["Feb150"] - t["M_out"], t["W_T"]


def test_balances_hold_away_from_steady_state(plant_pi: ColdBoxPlant, ref_ss_pi) -> None:
    """Inventory and energy change only by the boundary flows, the heat and the work."""
    rng = np.random.default_rng(1)
    for _ in range(10):
        x = ref_ss_pi.x * (1 + 0.02 * rng.standard_normal(ref_ss_pi.x.size))
        u = np.array([rng.uniform(20, 90), rng.uniform(0, 55), rng.uniform(0.2, 5) * BAR])
        stored, boundary, m_stored, m_boundary, W_T = _energy_terms(plant_pi, x, u, 300.0)
        assert stored == pytest.approx(boundary, abs=1e-3 * W_T)
        assert m_stored == pytest.approx(m_boundary, abs=1e-9)


def test_pi_loop_reaches_the_same_point_as_the_direct_opening(ref_ss, ref_ss_pi) -> None:
    assert ref_ss_pi.outputs.tags["CV156"] == pytest.approx(50.0, abs=0.05)
    for k in ("TTb130", "TTb108", "Q_bath", "m_turbine"):
        assert ref_ss_pi.outputs.tags[k] == pytest.approx(ref_ss.outputs.tags[k], rel=1e-4)


def test_steady_state_solves_for_heater_and_cv155(plant_direct: ColdBoxPlant, ref_ss) -> None:
    load = ref_ss.outputs.tags["Q_bath"] - 30.0
    ss_h = solve_steady_state(
        plant_direct, {"CV155": 55.0, "CV156": 50.0}, load=load, solve_for="heater"
    )
    assert ss_h.u[1] == pytest.approx(30.0, abs=1e-3)  # the heater replaces the missing load
    ss_v = solve_steady_state(
        plant_direct, {"CV156": 50.0, "NCR22_a": 0.0}, load=380.0, solve_for="cv155"
    )
    assert ss_v.outputs.tags["Q_bath"] == pytest.approx(380.0)
    assert ss_v.outputs.tags["LTB131"] == pytest.approx(60.5)
    # round trip: at that opening, the load that holds the level is 380 W again
    back = solve_steady_state(plant_direct, {"CV155": float(ss_v.u[0]), "CV156": 50.0})
    assert back.outputs.tags["Q_bath"] == pytest.approx(380.0, rel=1e-6)


def test_steady_state_bad_input_is_reported(plant_direct: ColdBoxPlant) -> None:
    with pytest.raises(ValueError, match="solve_for"):
        solve_steady_state(plant_direct, {"CV155": 55, "CV156": 50}, solve_for="level")
    with pytest.raises(ValueError, match="level"):
        solve_steady_state(plant_direct, {"CV155": 55, "CV156": 50}, level=120.0)
    with pytest.raises(ValueError, match="load"):
        solve_steady_state(plant_direct, {"CV155": 55, "CV156": 50}, solve_for="heater")
    with pytest.raises(SteadyStateError):  # 5 kW is far beyond what the JT cycle can lift
        solve_steady_state(
            plant_direct, {"CV156": 50}, load=5000.0, solve_for="cv155", n_homotopy=2
        )


def _run(plant: ColdBoxPlant, ss: SteadyState, seconds: int, dt: float = 1.0, **kw) -> dict:
    step = plant.step_function(dt, **kw)
    x = ss.x.copy()
    p = np.concatenate([ss.u, [0.0]])
    rows = {k: [] for k in ("t", "LTB131", "TTb106", "TTb108", "TTb130", "M_out", "margin")}
    for k in range(int(seconds / dt) + 1):
        p[-1] = paper_pulses_load(k * dt)
        o = plant.outputs(x, ss.u, [p[-1]])
        rows["t"].append(k * dt)
        rows["margin"].append(o.margin)
        for key in ("LTB131", "TTb106", "TTb108", "TTb130", "M_out"):
            rows[key].append(o.tags[key])
        x = step(x, p).full().ravel()
    return {k: np.array(v) for k, v in rows.items()}


@pytest.fixture(scope="module")
def pulses_run(plant_pi: ColdBoxPlant, ref_ss_pi: SteadyState) -> dict:
    return _run(plant_pi, ref_ss_pi, 900)


def test_reference_pulses_move_the_level_at_about_a_tenth_percent_per_second(pulses_run) -> None:
    r = pulses_run
    assert np.all(np.isfinite(r["LTB131"]))
    # %/s: the level rises as soon as 225 W of load disappear ...
    first = (r["t"] >= 181) & (r["t"] <= 211)
    slope = np.polyfit(r["t"][first], r["LTB131"][first], 1)[0]
    assert 0.03 < slope < 0.3
    # ... then slower, as the smaller gas return cools the JT stream less (TTb108 rises)
    late = (r["t"] >= 400) & (r["t"] < 540)
    late_slope = np.polyfit(r["t"][late], r["LTB131"][late], 1)[0]
    assert 0.003 < late_slope < slope
    before = r["t"] < 180  # the plant starts at a steady state holding 423 W, not 407 W
    assert np.ptp(r["LTB131"][before]) < 2.0


def test_exchangers_settle_over_minutes(pulses_run) -> None:
    r = pulses_run
    T = r["TTb106"]  # NEF34 hot outlet
    i0, i1, i2 = (np.searchsorted(r["t"], s) for s in (180, 200, 540))
    total = T[i2] - T[i0]
    assert abs(total) > 0.05  # it does move
    assert abs(T[i1] - T[i0]) < 0.5 * abs(total)  # ... but not within 20 s


def test_no_domain_exit_or_reverse_flow(pulses_run) -> None:
    assert np.all(pulses_run["margin"] > 0)
    assert np.all(pulses_run["M_out"] > 0)


def test_ros2_matches_cvodes(plant_pi_vm: ColdBoxPlant, ref_ss_pi: SteadyState) -> None:
    """Fixed-step ROS2 (1 s) against CVODES (tolerance 1e-9) after a 225 W load drop."""
    ros = plant_pi_vm.step_function(1.0)
    ref = plant_pi_vm.step_function(1.0, method="cvodes")
    p = np.concatenate([ref_ss_pi.u, [ref_ss_pi.d[0] - 225.0]])
    xa = xb = ref_ss_pi.x.copy()
    err_level, err_T = 0.0, 0.0
    for _ in range(60):
        xa = ros(xa, p).full().ravel()
        xb = ref(xb, p).full().ravel()
        ta = plant_pi_vm.outputs(xa, ref_ss_pi.u, p[-1:]).tags
        tb = plant_pi_vm.outputs(xb, ref_ss_pi.u, p[-1:]).tags
        err_level = max(err_level, abs(ta["LTB131"] - tb["LTB131"]))
        err_T = max(err_T, *(abs(ta[k] - tb[k]) for k in ("TTb108", "TTb130", "TTb106")))
    assert err_level < 0.02  # %
    assert err_T < 0.02  # K


def test_ros2_stages_are_solves_with_w(plant_pi, ref_ss_pi) -> None:
    """The fresh step with W kept as sparse QR factors is the ROS2 step written with dense
    numpy solves of W = I - gamma h J (to rounding), and the kept factors give the same
    step again with ``ros2_step_w``, away from the steady state (f(x0) != 0)."""
    import casadi as ca

    from cryo_gym.numerics.integrators import GAMMA

    nx, nu = len(plant_pi.state_names), len(plant_pi.input_names)
    xs, ps = ca.SX.sym("x", nx), ca.SX.sym("p", nu + 1)
    f0, J = plant_pi.ode_and_jacobian(xs, ps[:nu], ps[nu:])
    fj = ca.Function("fj", [xs, ps], [f0, J])
    x = ref_ss_pi.x.copy()
    p = np.concatenate([ref_ss_pi.u + np.array([8.0, 20.0, 0.3e5])[:nu], ref_ss_pi.d - 150.0])
    h = 1.0
    f, Jn = (np.asarray(a) for a in fj(x, p))
    W = np.eye(nx) - GAMMA * h * Jn
    k1 = np.linalg.solve(W, f.ravel())
    k2 = np.linalg.solve(W, np.asarray(fj(x + h * k1, p)[0]).ravel() - 2.0 * k1)
    x_np = x + h * (1.5 * k1 + 0.5 * k2)
    W_qr, xf = (np.asarray(a).ravel() for a in plant_pi.ros2_fresh()(x, p, h))
    scale = np.maximum(np.abs(x), 1.0)
    assert np.max(np.abs(x_np - x) / scale) > 1e-6  # a real step
    np.testing.assert_allclose(xf / scale, x_np / scale, rtol=0, atol=1e-10)
    again = np.asarray(plant_pi.ros2_step_w()(x, p, W_qr, h)).ravel()
    np.testing.assert_array_equal(again, xf)


def test_same_inputs_give_bitwise_identical_trajectories(plant_pi, ref_ss_pi) -> None:
    a = _run(plant_pi, ref_ss_pi, 30)
    b = _run(plant_pi, ref_ss_pi, 30)
    for k in a:
        assert np.array_equal(a[k], b[k])


def test_out_of_domain_states_are_detected(plant_pi: ColdBoxPlant, ref_ss_pi) -> None:
    x = ref_ss_pi.x.copy()
    i = plant_pi.state_names.index("h_buffer")
    x[i] = 2.0e6  # far above the 85 K edge of the HP table
    o = plant_pi.outputs(x, ref_ss_pi.u, ref_ss_pi.d)
    assert o.margin < 0
    bad = [k for k, m in plant_pi.margins(x, ref_ss_pi.u, ref_ss_pi.d).items() if not m >= 0]
    assert "buffer" in bad


def test_coupling_loop_blocks_are_the_pressure_flow_networks(plant_pi: ColdBoxPlant) -> None:
    names = [sorted(str(s) for s in b) for b in plant_pi.loop_blocks]
    assert any("P_C[2->1]" in b and "M_C[1->2]" in b for b in names)  # LP return line
    assert any("P_H[3->4]" in b and "M_H[4->3]" in b for b in names)  # HP supply line
    assert "T_C[1->2]" not in sum(names, [])  # temperatures read off states: substituted


def test_simulator_matches_the_plain_step_and_reuses_w(plant_pi: ColdBoxPlant, ref_ss_pi) -> None:
    from cryo_gym.simulator import PlantSimulator

    step = plant_pi.step_function(1.0)
    sim = PlantSimulator(plant_pi, 1.0)
    reuse = PlantSimulator(plant_pi, 1.0, jacobian_every=5)
    u = ref_ss_pi.u.copy()
    u[0] = 65.0
    xa = xb = xc = ref_ss_pi.x.copy()
    for _ in range(30):
        xa = step(xa, np.concatenate([u, [300.0]])).full().ravel()
        xb = sim.step(xb, u, 300.0)
        xc = reuse.step(xc, u, 300.0)
    np.testing.assert_allclose(xb, xa, rtol=1e-12)
    la = sim.outputs(xa, u, 300.0).tags["LTB131"]
    assert sim.outputs(xc, u, 300.0).tags["LTB131"] == pytest.approx(la, abs=0.02)
    assert sim.tags_array(xa, u, 300.0)[plant_pi.tag_names.index("LTB131")] == la
    with pytest.raises(ValueError, match="jacobian_every"):
        PlantSimulator(plant_pi, 1.0, jacobian_every=0)


def test_exchanger_cell_count_is_a_parameter_and_converged(ref_ss: SteadyState) -> None:
    """Convergence study key numbers (docs/plant.md): refining every exchanger from 3 to 4
    cells moves the held load by less than 0.05 % (the default 3 is within 0.1 % of the
    20-cell value of the previous law, 412.6 W) and TTb108, TTb130 by less than 5 mK."""
    from dataclasses import replace

    from cryo_gym.parameters import PlantParams

    base = PlantParams()
    params = PlantParams(**{k: replace(getattr(base, k), N=4) for k in ("NEF1", "NEF2", "NEF34")})
    plant = ColdBoxPlant(params, cv156_mode="direct", jit=False)
    assert "h_NEF34_cold_3" in plant.state_names and len(plant.state_names) == 29
    ss = solve_steady_state(plant, {"CV155": 55.0, "CV156": 50.0})
    q3, q4 = ref_ss.outputs.tags["Q_bath"], ss.outputs.tags["Q_bath"]
    assert abs(q3 / q4 - 1) < 5e-4
    assert q3 == pytest.approx(412.6, rel=1e-3)
    for k in ("TTb108", "TTb130"):
        assert ss.outputs.tags[k] == pytest.approx(ref_ss.outputs.tags[k], abs=5e-3), k


@pytest.mark.parametrize(
    ("law", "load", "ttb130"), [("eps_ntu", 416.47, 9.935), ("mean_temperature", 423.8, None)]
)
def test_previous_cell_laws_stay_selectable(law: str, load: float, ttb130) -> None:
    """``PlantParams(cell_law=...)`` selects the previous default (eps-NTU with pair
    secants) and the reference model's mean-temperature law: their published reference
    points (docs/plant.md, cell convergence), the same states; an unknown law is refused."""
    from cryo_gym.parameters import PlantParams

    plant = ColdBoxPlant(PlantParams(cell_law=law), cv156_mode="direct", jit=False)
    assert len(plant.state_names) == 23
    t = solve_steady_state(plant, {"CV155": 55.0, "CV156": 50.0}, level=60.5).outputs.tags
    assert t["Q_bath"] == pytest.approx(load, abs=0.05)
    if ttb130 is not None:
        assert t["TTb130"] == pytest.approx(ttb130, abs=5e-4)
    with pytest.raises(ValueError, match="cell_law"):
        ColdBoxPlant(PlantParams(cell_law="lmtd"), cv156_mode="direct", jit=False)


@pytest.mark.parametrize("mode", ["pi", "direct"])
def test_simulator_steps_both_cv156_modes(mode: str, plant_pi, plant_direct, ref_ss, ref_ss_pi):
    """Both CV156 modes step through PlantSimulator: the steady state is held, and opening
    CV156 (directly, or by asking for a smaller drop) raises the turbine flow."""
    from cryo_gym.simulator import PlantSimulator

    plant, ss = (plant_pi, ref_ss_pi) if mode == "pi" else (plant_direct, ref_ss)
    sim = PlantSimulator(plant, 1.0)
    x = ss.x.copy()
    for _ in range(20):
        x = sim.step(x, ss.u, ss.d)
    np.testing.assert_allclose(x, ss.x, rtol=1e-6, atol=1e-6)
    u = ss.u.copy()
    u[2] = 60.0 if mode == "direct" else 0.5 * u[2]
    for _ in range(60):
        x = sim.step(x, u, ss.d)
    m0 = ss.outputs.tags["m_turbine"]
    assert sim.outputs(x, u, ss.d).tags["m_turbine"] > 1.01 * m0
    if mode == "direct":  # the PI state is frozen
        assert x[plant.state_names.index("I156")] == ss.x[plant.state_names.index("I156")]


def _worst_cross(tags: dict[str, float], params) -> float:
    """Smallest signed approach [K] over every facing cell pair: the hot outlet against the
    facing cold inlet and the cold outlet against the facing hot inlet, signed by the
    direction of the pair's inlet temperature difference (< 0: a cross)."""
    worst = np.inf
    for ex in ("NEF1", "NEF2", "NEF34"):
        n = getattr(params, ex).N
        for i in range(n):
            j = n - 1 - i
            th_in = tags[f"T_{ex}_hot_{i - 1}" if i else f"T_{ex}_hot_in"]
            tc_in = tags[f"T_{ex}_cold_{j - 1}" if j else f"T_{ex}_cold_in"]
            sign = 1.0 if th_in >= tc_in else -1.0
            worst = min(
                worst,
                sign * (tags[f"T_{ex}_hot_{i}"] - tc_in),
                sign * (th_in - tags[f"T_{ex}_cold_{j}"]),
            )
    return worst


def test_envelope_steady_states_without_temperature_cross(plant_direct, ref_ss) -> None:
    """Steady states exist from CV155 20 % to the largest opening that holds a positive load,
    hold the loads the plant physically holds at 25-35 % (about 168, 211, 235, 259 W), and no
    cell crosses by more than the few mK that a cell's isenthalpic pressure drop moves a
    stream at a pinch (the mean-temperature law crossed by 2.3 K at 30 %)."""
    expected = {35.0: 259.0, 32.5: 235.0, 30.0: 211.0, 25.0: 168.0}
    x0 = ref_ss.x
    for cv in (55.0, 50.0, 45.0, 40.0, 37.5, 35.0, 32.5, 30.0, 27.5, 25.0, 22.5, 20.0):
        ss = solve_steady_state(plant_direct, {"CV155": cv, "CV156": 50.0}, x0=x0)
        x0 = ss.x
        t = ss.outputs.tags
        assert ss.outputs.margin > 0 and t["Q_bath"] > 0, cv
        if cv in expected:
            assert t["Q_bath"] == pytest.approx(expected[cv], rel=0.03), cv
        assert _worst_cross(t, plant_direct.params) > -5e-3, cv
        # the NEF1 cold inlet is the bath vapour after the line drop (slightly wet)
        assert t["T_NEF1_cold_in"] < t["T_bath"] and 0.99 < t["x_NEF1_cold_in"] < 1.0
    # transients run at the envelope's low end: 300 s with 30 W more load at CV155 20 %
    from cryo_gym.simulator import PlantSimulator

    sim = PlantSimulator(plant_direct, 2.0)
    x = ss.x.copy()
    for _ in range(150):
        x = sim.step(x, ss.u, ss.d + 30.0)
        assert plant_direct.outputs(x, ss.u, ss.d + 30.0).margin > -1e-4
    assert sim.level(x) < ss.level - 0.5
    for cv in (60.0, 65.0):
        ss = solve_steady_state(plant_direct, {"CV155": cv, "CV156": 50.0}, x0=ref_ss.x)
        assert (
            ss.outputs.tags["Q_bath"] > 0 and _worst_cross(ss.outputs.tags, plant_direct.params) > 0
        )
    ss = solve_steady_state(plant_direct, {"CV155": 70.0, "CV156": 50.0}, x0=ref_ss.x)
    assert ss.outputs.tags["Q_bath"] < 0 and ss.info["warnings"]  # beyond the envelope


@pytest.mark.parametrize(
    ("cv155", "load", "reason"), [(55.0, 700.0, "bath_empty"), (55.0, 0.0, "bath_overfull")]
)
def test_simulator_stops_where_the_bath_empties_or_fills(plant_pi, ref_ss_pi, cv155, load, reason):
    """Valves held with too much (or no) load: the bath drains (or fills); the step that
    crosses the limit is cut where LTB131 reaches 0 (or 100) %, with the named reason, and
    no level outside [0, 100] % is ever returned."""
    from cryo_gym.simulator import PlantSimulator

    sim = PlantSimulator(plant_pi, 10.0)
    x, u, t, why = ref_ss_pi.x.copy(), ref_ss_pi.u.copy(), 0.0, None
    u[0] = cv155
    levels = []
    while why is None and t < 8000.0:
        x, h, why = sim.step_in_bath_range(x, u, load)
        t += h
        levels.append(sim.outputs(x, u, load).tags["LTB131"])
    assert why == reason
    assert min(levels) >= 0.0 and max(levels) <= 100.0
    assert levels[-1] == pytest.approx(0.0 if reason == "bath_empty" else 100.0, abs=1e-3)
    beyond = sim.level(sim.step(x, u, load, 10.0))  # the plain step goes on past the limit
    assert not 0.0 <= beyond <= 100.0


def test_environment_terminates_with_the_bath_reason() -> None:
    """The environment ends the episode with ``terminated`` and the named reason when the
    bath empties, and reports a level inside [0, 100] %."""
    import gymnasium as gym

    import cryo_gym  # noqa: F401

    env = gym.make("CryoColdBox-v0", scenario="nominal", dt=50.0)
    env.reset(seed=0)
    action = np.array([30.0, 55.0, 0.72], dtype=np.float32)  # JT nearly shut, heater full
    for _ in range(400):
        obs, _r, terminated, truncated, info = env.step(action)
        assert 0.0 <= info["tags"]["LTB131"] <= 100.0
        if terminated or truncated:
            break
    assert terminated and info["termination_reason"] == "bath_empty"
    assert info["tags"]["LTB131"] == pytest.approx(0.0, abs=1e-3) and obs[0] >= 0.0
    env.close()


@pytest.mark.slow
def test_exchanger_inventory_option_conserves_helium(ref_ss_pi, monkeypatch) -> None:
    """With the cells' helium inventory on, the exchangers hold about 4.6 kg at the reference
    point (CoolProp: 4.6 kg), the steady state is the default's, and in a CV155 step the
    helium held by the plant changes by the integral of Feb150 - M_out (the pressure terms
    neglected in the cells' mass balance leave well under 2 %); the stored energy matches
    the boundary terms at every instant. The steady state of this option needs third
    derivatives of the properties: the B-spline kernel (the compiled one says so, below)."""
    from cryo_gym.parameters import PlantParams
    from cryo_gym.properties.helium import KERNEL_ENV, kernel
    from cryo_gym.simulator import PlantSimulator

    if kernel() == "c":
        with pytest.raises(RuntimeError, match="third derivatives.*bspline"):
            solve_steady_state(
                ColdBoxPlant(PlantParams(exchanger_inventory=True), cv156_mode="pi", jit=False),
                {"CV155": 55.0, "DeltaP156": float(ref_ss_pi.u[2])},
            )
    monkeypatch.setenv(KERNEL_ENV, "bspline")
    plant = ColdBoxPlant(PlantParams(exchanger_inventory=True), cv156_mode="pi", jit=False)
    ss = solve_steady_state(plant, {"CV155": 55.0, "DeltaP156": float(ref_ss_pi.u[2])})
    t = ss.outputs.tags
    assert t["Q_bath"] == pytest.approx(ref_ss_pi.outputs.tags["Q_bath"], rel=1e-3)
    held = ("M_NEF1", "M_NEF2", "M_NEF34", "M_bath", "M_buffer")
    assert t["M_NEF1"] + t["M_NEF2"] + t["M_NEF34"] == pytest.approx(4.6, rel=0.03)
    sim = PlantSimulator(plant, 2.0)
    x, u, d = ss.x.copy(), ss.u.copy(), 350.0
    u[0] = 45.0
    o = sim.outputs(x, u, d)
    m0, net, gap = sum(o.tags[k] for k in held), [o.tags["Feb150"] - o.tags["M_out"]], []
    for _ in range(200):
        x = sim.step(x, u, d)
        o = sim.outputs(x, u, d)
        net.append(o.tags["Feb150"] - o.tags["M_out"])
        stored, boundary, m_stored, m_boundary, W_T = _energy_terms(plant, x, u, d)
        gap.append(abs(stored - boundary) / W_T)
        # the flows close through the Newton-solved HP loop, which now holds the exchanger
        # equations: its residual (reported) leaves up to ~0.2 % between sent and received
        assert o.coupling_residual < 1e-3
        assert m_stored == pytest.approx(m_boundary, rel=5e-3, abs=1e-6)
    change = sum(o.tags[k] for k in held) - m0
    assert abs(change) > 0.3  # the step moves helium into the plant
    assert change == pytest.approx(np.trapezoid(net, dx=2.0), rel=0.02)
    assert max(gap) < 1e-3


@pytest.mark.parametrize(("cv155", "dps"), [(55.0, (0.05, 0.72, 4.0, 12.0)), (20.0, (0.05, 4.0))])
def test_steady_states_over_the_deltap156_and_heater_ranges(plant_pi, cv155, dps) -> None:
    """Steady states exist over DeltaP156's and the heater's ranges (0.05-12 bar at the
    reference opening, to 4 bar at CV155 20 %; 0-55 W); at the reference opening a larger
    drop (less turbine flow) holds less load (at 20 % the JT flow, not the turbine, limits)."""
    loads = []
    for dp in dps:
        for heater in (0.0, 55.0):
            inputs = {"CV155": cv155, "DeltaP156": dp * BAR, "NCR22_a": heater}
            ss = solve_steady_state(plant_pi, inputs)
            assert ss.outputs.margin > 0 and ss.residual < 1e-8
            if heater == 0.0:
                loads.append(float(ss.d[0]))
    if cv155 == 55.0:
        assert loads == sorted(loads, reverse=True)


def test_property_kernels_give_the_same_trajectory(plant_pi_vm, ref_ss_pi, monkeypatch) -> None:
    """The plant with the compiled property kernel (default) and with CasADi's B-splines
    (the same splines) follows the same 60 s of the reference load profile after a CV155
    step: states within 1e-9 relative, far inside the ROS2-vs-CVODES table."""
    from cryo_gym.properties import helium

    if helium.kernel() == "bspline":
        pytest.skip("no C compiler: the default kernel is the B-spline")
    monkeypatch.setenv(helium.KERNEL_ENV, "bspline")
    old = ColdBoxPlant(cv156_mode="pi", jit=False)
    monkeypatch.delenv(helium.KERNEL_ENV)
    u = ref_ss_pi.u.copy()
    u[0] += 8.0  # CV155 +8 %
    loads = paper_pulses_load(np.arange(60.0))
    xa = xb = ref_ss_pi.x.copy()
    step_a, step_b = plant_pi_vm.step_function(1.0), old.step_function(1.0)
    worst = 0.0
    for load in loads:
        p = np.concatenate([u, [load]])
        xa = step_a(xa, p).full().ravel()
        xb = step_b(xb, p).full().ravel()
        worst = max(worst, float(np.max(np.abs(xa - xb) / np.maximum(np.abs(xb), 1.0))))
    assert np.max(np.abs(xb - ref_ss_pi.x) / np.maximum(np.abs(ref_ss_pi.x), 1.0)) > 1e-4
    assert worst <= 1e-9


def _call_counts(f) -> dict[str, int]:
    from cryo_gym.evaluation.bench.plant import property_calls

    return property_calls(f)


def test_site_jacobian_equals_casadi_ad_with_fewer_kernel_calls() -> None:
    """The chain rule through the call sites gives CasADi AD's Jacobian of a graph of
    property calls (nested: h_PT feeds props; d rho/dh, a derivative inside the graph) to
    rounding, with each kernel call differentiated once (no per-direction forward calls)."""
    import casadi as ca

    from cryo_gym.numerics.site_jacobian import site_jacobian
    from cryo_gym.properties import helium

    if helium.kernel() != "c":
        pytest.skip("the call-site structure is the compiled kernel's")
    HP, LP = helium.hp(), helium.lp()
    x = ca.SX.sym("x", 3)  # P [Pa], h [J/kg], T [K]
    P, h, T = x[0], x[1], x[2]
    h_lp = LP.functions["h_PT"](0.07 * P, T)
    e = ca.vertcat(
        HP.functions["props"](P, h),
        HP.functions["drho_dh"](P, h),
        LP.functions["props"](0.07 * P, h_lp + 1e-3 * h),
        helium._saturation().props.fun(0.07 * P),
    )
    f = ca.Function("f", [x], [ca.cse(e)])
    J_sites = site_jacobian(f, [0])[0][0]
    J_ad = ca.jacobian(f(x), x)
    g = ca.Function("g", [x], [J_sites, J_ad])
    for point in ([15.5e5, 3.0e4, 10.0], [14.8e5, 6.0e4, 6.5]):
        a, b = (np.asarray(m) for m in g(point))
        scale = np.maximum(np.max(np.abs(b), axis=1, keepdims=True), 1e-300)
        assert np.max(np.abs(a - b) / scale) < 1e-12
        assert np.abs(b).max() > 0
    calls = _call_counts(ca.Function("j", [x], [J_sites]))
    assert not any(n.startswith("fwd") for n in calls), calls
    assert sum(calls.values()) < sum(_call_counts(ca.Function("j", [x], [J_ad])).values())


def test_plant_derivatives_by_sites_equal_the_previous_ad_build(plant_pi_vm, ref_ss_pi) -> None:
    """derivatives="sites" (default) and "ad" (the previous build) give the same
    right-hand side, Jacobian and tags to rounding at a state away from the steady state,
    and the sites build makes fewer property calls in each."""
    old = ColdBoxPlant(cv156_mode="pi", jit=False, derivatives="ad")
    rng = np.random.default_rng(3)
    x = ref_ss_pi.x * (1.0 + 0.01 * rng.standard_normal(ref_ss_pi.x.size))
    u, d = ref_ss_pi.u + np.array([5.0, 10.0, 0.2e5]), [390.0]
    f_new, f_old = (np.asarray(p.ode(x, u, d)).ravel() for p in (plant_pi_vm, old))
    np.testing.assert_allclose(f_new, f_old, rtol=1e-13, atol=1e-13 * np.abs(f_old).max())
    J_new, J_old = (np.asarray(p.ode_jacobian(x, u, d)) for p in (plant_pi_vm, old))
    scale = np.max(np.abs(J_old), axis=1, keepdims=True)
    assert np.max(np.abs(J_new - J_old) / scale) < 1e-11
    for name in ("ode", "ode_jacobian", "output_function"):
        n_new = sum(_call_counts(getattr(plant_pi_vm, name)).values())
        n_old = sum(_call_counts(getattr(old, name)).values())
        assert n_new < n_old, name
    o_new, o_old = plant_pi_vm.outputs(x, u, d), old.outputs(x, u, d)
    for k, v in o_old.tags.items():
        assert o_new.tags[k] == pytest.approx(v, rel=1e-13, abs=1e-300), k


def test_fused_step_is_bitwise_the_two_halves(plant_pi, ref_ss_pi) -> None:
    """The step with a fresh W^-1 in one call (default) and W^-1 then the step (fused=
    False) give bitwise the same states, with W^-1 every step and every 3 steps."""
    from cryo_gym.simulator import PlantSimulator

    u = ref_ss_pi.u.copy()
    u[0] += 8.0
    for every in (1, 3):
        a = PlantSimulator(plant_pi, 1.0, jacobian_every=every)
        b = PlantSimulator(plant_pi, 1.0, jacobian_every=every, fused=False)
        xa = xb = ref_ss_pi.x.copy()
        for load in paper_pulses_load(np.arange(12.0)):
            xa, xb = a.step(xa, u, load), b.step(xb, u, load)
            np.testing.assert_array_equal(xa, xb)
        assert np.max(np.abs(xa - ref_ss_pi.x) / np.maximum(np.abs(ref_ss_pi.x), 1.0)) > 1e-5


def test_derivative_wrappers_become_shared_jacobian_calls() -> None:
    """forward_calls_to_jacobians: the forward (d rho/dh) and reverse (a gradient)
    wrappers of the kernel become its Jacobian calls, merged with the value calls at the
    same point; the values stay those of CasADi's wrappers to rounding."""
    import casadi as ca

    from cryo_gym.numerics.site_jacobian import forward_calls_to_jacobians
    from cryo_gym.properties import helium

    if helium.kernel() != "c":
        pytest.skip("the wrappers are the compiled kernel's")
    HP, LP = helium.hp(), helium.lp()
    x = ca.SX.sym("x", 2)  # P [Pa], h [J/kg]
    rho_h = LP.functions["drho_dh"](0.07 * x[0], 0.5 * x[1])
    cost = ca.sumsqr(HP.functions["props"](x[0], x[1])) + rho_h
    f = ca.Function("f", [x], [ca.vertcat(HP.functions["drho_dh"](x[0], x[1]), rho_h,
                                          ca.gradient(cost, x))])  # fmt: skip
    g = forward_calls_to_jacobians(f)
    g = ca.Function("g", [x], [ca.cse(g(x))])
    before, after = _call_counts(f), _call_counts(g)
    assert any(n.startswith(("fwd1_", "adj1_")) for n in before), before
    assert not any(n.startswith(("fwd1_", "adj1_")) for n in after), after
    for point in ([15.5e5, 3.0e4], [15.0e5, 5.0e4]):
        a, b = (np.asarray(h(point)).ravel() for h in (f, g))
        np.testing.assert_allclose(b, a, rtol=1e-13)
        assert np.all(np.abs(a) > 0)


def test_site_gradient_through_a_forward_derivative_equals_casadis() -> None:
    """site_gradient of a cost that holds a forward derivative of a property call with a
    seed that depends on the variables (its reverse wrapper returns the seed's adjoint
    after an output with no nonzeros): CasADi's gradient to rounding, with no derivative
    wrappers left and no more value calls than the cost's own."""
    import casadi as ca

    from cryo_gym.numerics.site_jacobian import site_gradient
    from cryo_gym.properties import helium

    if helium.kernel() != "c":
        pytest.skip("the wrappers are the compiled kernel's")
    HP = helium.hp()
    x, q = ca.SX.sym("x", 2), ca.SX.sym("q")  # P [Pa], h [J/kg]; a weight
    y = HP.functions["props"](x[0], x[1])
    e = ca.jtimes(y, x, ca.vertcat(1e-5 * x[0], 1e-4 * x[1]))
    f = ca.Function("f", [x, q], [q * ca.sumsqr(e) + ca.sumsqr(y)])
    g = site_gradient(f, (0, 1))
    ref = ca.Function("r", [x, q], [f(x, q), ca.gradient(f(x, q), x), ca.gradient(f(x, q), q)])
    for point in ([15.5e5, 3.0e4], [15.0e5, 5.0e4]):
        for a, b in zip(g(point, 2.0), ref(point, 2.0), strict=True):
            a, b = np.asarray(a).ravel(), np.asarray(b).ravel()
            np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-15 * np.abs(b).max())
            assert np.abs(b).max() > 0
    calls, cost_calls = _call_counts(g), _call_counts(f)
    assert not any(n.startswith(("fwd1_", "adj1_")) for n in calls), calls
    values = [n for n in cost_calls if not n.startswith(("jac_", "fwd1_"))]
    assert values and all(calls[n] == cost_calls[n] for n in values), (calls, cost_calls)
    assert g.name_out() == ["J", "grad_i0", "grad_i1"]
    with pytest.raises(ValueError, match="wrt"):
        site_gradient(f, (2,))


def test_merged_value_and_jacobian_calls_give_the_same_bits_with_one_call_per_point() -> None:
    """``site_gradient(..., value_and_jacobian=kernel_c.value_and_jacobian)``: every kernel
    point whose Jacobian the gradient needs is one combined call (no separate value or
    Jacobian call left there), a point of the parameters alone keeps its value call, and
    the cost and gradient are bitwise those of the separate calls."""
    import casadi as ca

    from cryo_gym.numerics.site_jacobian import merge_value_jacobian_calls, site_gradient
    from cryo_gym.properties import helium, kernel_c

    if helium.kernel() != "c":
        pytest.skip("the combined entry is the compiled kernel's")
    HP = helium.hp()
    x, q = ca.SX.sym("x", 2), ca.SX.sym("q", 2)  # (P [Pa], h [J/kg]): decisions, parameters
    yx = ca.vertcat(*HP.props(x[0], x[1]).values())
    yq = ca.vertcat(*HP.props(q[0], q[1]).values())
    f = ca.Function("f", [x, q], [ca.sumsqr(yx * 1e-3) + ca.dot(yq, yx) * 1e-6])
    plain = site_gradient(f, (0,))
    merged = site_gradient(f, (0,), value_and_jacobian=kernel_c.value_and_jacobian)
    before, after = _call_counts(plain), _call_counts(merged)
    assert before == {"cryo_he_hp_edges": 2, "cryo_he_hp_props": 2, "jac_cryo_he_hp_edges": 1,
                      "jac_cryo_he_hp_props": 1}, before  # fmt: skip
    assert after == {"cryo_he_hp_edges": 1, "cryo_he_hp_props": 1, "cryo_he_hp_edges_vj": 1,
                     "cryo_he_hp_props_vj": 1}, after  # fmt: skip
    for point, par in (([15.5e5, 3.0e4], [15.0e5, 5.0e4]), ([4.0e5, 1.2e4], [9.0e5, 2.0e4])):
        for a, b in zip(merged(point, par), plain(point, par), strict=True):
            assert _bits(a).tolist() == _bits(b).tolist()
    untouched = merge_value_jacobian_calls(plain, lambda name: None)  # nothing to combine
    assert _call_counts(untouched) == before
    point, par = [15.5e5, 3.0e4], [15.0e5, 5.0e4]
    for a, b in zip(untouched(point, par), plain(point, par), strict=True):
        assert _bits(a).tolist() == _bits(b).tolist()
    with pytest.raises(ValueError, match="value and Jacobian"):  # a wrong combined entry
        merge_value_jacobian_calls(plain, lambda name: kernel_c.value_and_jacobian(
            "cryo_he_hp_edges" if name == "cryo_he_hp_props" else name))  # fmt: skip
    a = ca.MX.sym("a")
    with pytest.raises(TypeError, match="SX Function"):
        merge_value_jacobian_calls(ca.Function("m", [a], [2 * a]), kernel_c.value_and_jacobian)


def _bits(a: object) -> np.ndarray:
    return np.asarray(a, dtype=float).ravel().view(np.int64)


def test_step_outputs_are_bitwise_those_of_the_full_output_function(
    plant_pi, plant_pi_vm, ref_ss_pi
) -> None:
    """``step_output_function`` (what the end of a step reads) gives bitwise the full output
    function's named tags (in the order asked), y, xdot and margins, compiled, in the
    virtual machine and in ``simd_map``'s lanes, at states away from the steady state, far
    outside the tables and with a NaN query, and it leaves out the work that only the other
    outputs (v, coupling residual, energy, the other tags) need."""
    from cryo_gym.numerics.simd_map import simd_map

    tags = ["TTb108", "LTB131", "M_out", "PTb207"]
    rng = np.random.default_rng(11)
    x0, u0 = ref_ss_pi.x, ref_ss_pi.u
    i_P = plant_pi.state_names.index("P_bath")  # a negative bath pressure: log(P) is NaN
    xs = [x0 * (1.0 + 0.01 * rng.standard_normal(x0.size)) for _ in range(5)]
    xs += [x0 * 1.5, np.where(np.arange(x0.size) == i_P, -1.0, x0)]  # outside; NaN
    us = [u0 + np.array([5.0, 10.0, 0.2e5]) * rng.standard_normal(3) for _ in xs]
    ds = [[390.0 + 20.0 * k] for k in range(len(xs))]
    rows = [plant_pi.tag_names.index(k) for k in tags]
    nan_seen = False
    for plant in (plant_pi, plant_pi_vm):
        full, step = plant.fast_outputs, plant.fast_step_outputs(tags)
        assert step.name_out() == ["tags", "y", "xdot", "margins"]
        for x, u, d in zip(xs, us, ds):
            f = full(x, u, d)
            s = step(x, u, d)
            np.testing.assert_array_equal(_bits(s[0]), _bits(f[0])[rows])
            for a, b in ((1, 1), (2, 3), (3, 4)):
                np.testing.assert_array_equal(_bits(s[a]), _bits(f[b]))
            nan_seen |= bool(np.isnan(np.asarray(s[3])).any())
    assert nan_seen  # the out-of-domain state reaches the margins as NaN
    n = len(xs)
    X, U, D = (np.column_stack(v) for v in (xs, us, ds))
    lane_fn = simd_map(plant_pi.step_output_function(tags), n)
    assert lane_fn.is_a("External")  # the lane library, not the serial fallback
    lanes = lane_fn(X, U, D)
    serial = plant_pi.fast_outputs.map(n, "serial")(X, U, D)
    np.testing.assert_array_equal(
        _bits(np.asarray(lanes[0]).T), _bits(np.asarray(serial[0]).T[:, rows])
    )
    for a, b in ((1, 1), (2, 3), (3, 4)):
        np.testing.assert_array_equal(_bits(lanes[a]), _bits(serial[b]))
    f, g = plant_pi.output_function, plant_pi.step_output_function(tags)
    assert g.n_instructions() < f.n_instructions()
    with pytest.raises(ValueError, match="tags must be"):
        plant_pi.step_output_function(["LTB999"])
    with pytest.raises(ValueError, match="tags must be"):
        plant_pi.step_output_function([])


def test_batch_steps_are_bitwise_the_separate_steps_y_and_level(
    plant_pi, plant_pi_vm, ref_ss_pi
) -> None:
    """The ROS2 steps that also give y at their start state and LTB131 at their end state
    (``symbolic_batch_steps``, the batched env's array step) give bitwise the W_qr and xf
    of the separate steps, the y of ``y_function`` at x0 and the level of the simulator's
    own lookup at xf (``PlantSimulator.level``: the saturation call and
    ``liquid_level``), compiled, in the virtual machine and in ``simd_map``'s lanes; y
    adds no instruction to the step, not its own ~3,000 (its property calls and
    arithmetic are those of the step's first right-hand side)."""
    from cryo_gym.numerics.simd_map import simd_map
    from cryo_gym.simulator import PlantSimulator

    rng = np.random.default_rng(12)
    x0, u0 = ref_ss_pi.x, ref_ss_pi.u
    n, nu = 4, len(plant_pi.input_names)
    X = np.column_stack([x0 * (1.0 + 0.01 * rng.standard_normal(x0.size)) for _ in range(n)])
    U = np.column_stack([u0 + np.array([5.0, 10.0, 0.2e5]) * rng.standard_normal(3)] * n)
    P = np.vstack([U, 380.0 + 10.0 * np.arange(n)])
    H = np.array([[1.0, 0.5, 1.0, 0.25]])
    sim = PlantSimulator(plant_pi)
    for plant in (plant_pi, plant_pi_vm):
        fresh_b, step_b = plant.fast_batch_steps()
        W, xf = plant.ros2_fresh().map(n)(X, P, H)
        xs = plant.ros2_step_w().map(n)(X, P, W, H)
        y = plant.fast_y.map(n)(X, P[:nu], P[nu:])
        lf = [sim.level(c) for c in np.asarray(xf).T]
        ls = [sim.level(c) for c in np.asarray(xs).T]
        maps = [(fresh_b.map(n), step_b.map(n))]
        if plant is plant_pi:
            lane_fns = tuple(simd_map(f, n) for f in plant.symbolic_batch_steps())
            assert all(g.is_a("External") for g in lane_fns)  # not the serial fallback
            maps.append(lane_fns)
        for fm, sm in maps:
            W1, xf1, y1, lf1 = fm(X, P, H)
            xs1, y2, ls1 = sm(X, P, W, H)
            pairs = ((W1, W), (xf1, xf), (y1, y), (xs1, xs), (y2, y), (lf1, lf), (ls1, ls))
            for a, b in pairs:
                np.testing.assert_array_equal(_bits(a), _bits(b))
    n_y = plant_pi.y_function.n_instructions()  # about 3,000 on its own
    for f, g in zip(plant_pi.symbolic_batch_steps(), plant_pi.symbolic_steps()):
        assert f.n_instructions() < g.n_instructions() + n_y // 100


@pytest.mark.slow
def test_default_exchanger_law_meets_the_envelope_targets_against_20_cells() -> None:
    """The convergence study's grid (scripts/exchanger_convergence.py: CV155 25-65 % x CV156
    30-70 %, level held; about 15 s): the default plant's steady states are within 2 % (or
    3 W) of the 20-cell previous law on Q held, 0.05 K on TTb108 and TTb130, 0.5 % on M_out,
    where the previous default (3 cells) is not."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "scripts" / "exchanger_convergence.py"
    spec = importlib.util.spec_from_file_location("exchanger_convergence", path)
    study = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(study)
    ref = study.grid(*study.REFERENCE)
    default = study.compare(study.grid("eps_ntu_profile", 3), ref)
    assert default["targets_met"], default["worst"]
    assert max(default["worst"][q]["fraction"] for q in study.TOLERANCES) < 0.2
    previous = study.compare(study.grid("eps_ntu", 3), ref)
    assert not previous["targets_met"]
