"""Each component law against hand-computed values and its own balances."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from cryo_gym.components.bath import bath, mass_from_level, vapour_fraction
from cryo_gym.components.exchanger import counterflow_exchanger
from cryo_gym.components.mixer import mix
from cryo_gym.components.pi_loop import pi_opening
from cryo_gym.components.smooth import positive_part, smax, smin, smin_c1
from cryo_gym.components.stream import DomainChecks, Stream
from cryo_gym.components.turbine import critical_ratio, turbine
from cryo_gym.components.valve import flow_coefficient, valve_flow
from cryo_gym.components.volume import density_derivatives, volume_ph
from cryo_gym.parameters import BAR, DEFAULT_PARAMS, ExchangerParams, TurbineParams
from cryo_gym.properties import R_SPECIFIC, hp, lp, saturation

P = DEFAULT_PARAMS


def f(v: object) -> float:
    return float(v)


def test_smooth_helpers_bound_the_exact_functions() -> None:
    assert f(smax(3.0, 1.0, 1e-3)) == pytest.approx(3.0, abs=1e-3)
    assert f(smin(3.0, 1.0, 1e-3)) == pytest.approx(1.0, abs=1e-3)
    assert 0.0 < f(positive_part(-50.0, 0.1)) < 1e-4  # strictly positive, never 0
    assert f(smin_c1(3.0, 1.0, 0.1)) == 1.0 and f(smin_c1(1.0, 3.0, 0.1)) == 1.0
    assert f(smin_c1(1.0, 1.0, 0.1)) == pytest.approx(1.0 - 0.025)
    assert f(positive_part(2.0, 0.01)) == pytest.approx(2.0, abs=1e-4)
    assert f(positive_part(0.0, 0.01)) == pytest.approx(0.005)
    assert f(positive_part(-1e6, 1e-5)) > 0.0


def test_valve_flow_coefficient_ends_of_the_characteristic() -> None:
    assert f(flow_coefficient(P.CV155, 0.0)) == pytest.approx(0.0, abs=1e-12)
    assert f(flow_coefficient(P.CV155, 100.0)) == pytest.approx(0.55)
    # equal-percentage-like: Cv_max/Rv (Rv^x - (1 - x)) at 55 %
    assert f(flow_coefficient(P.CV155, 55.0)) == pytest.approx(0.055 * (10**0.55 - 0.45))


def test_valve_subsonic_flow_matches_hand_computation() -> None:
    # CV156 at 50 %, 15.96 -> 15.24 bar, rho 38 kg/m3, gamma 1.6: X = 0.0451 < Xc = 0.983
    P_in, P_out, rho, gam = 15.96 * BAR, 15.24 * BAR, 38.0, 1.6
    x = 0.5
    Cv = 3.1703 / 12.2188 * (math.exp(x * math.log(12.2188)) - (1 - x))
    X = (P_in - P_out) / P_in
    Xc = gam * 0.86 / 1.4
    Y = 1 - X / (3 * Xc)
    hand = 2.4e-5 * math.sqrt(1e5) * Cv * Y * math.sqrt(rho * X * P_in / 1e5)
    assert f(valve_flow(P.CV156, 50.0, P_in, P_out, rho, gam)) == pytest.approx(hand, rel=1e-4)


def test_valve_chokes_at_Xc_with_Y_two_thirds() -> None:
    P_in, rho, gam = 16 * BAR, 140.0, 1.2  # Xc = 0.737
    Xc = gam * 0.86 / 1.4
    Cv = f(flow_coefficient(P.CV155, 55.0))
    choked = 2.4e-5 * math.sqrt(1e5) * Cv * (2 / 3) * math.sqrt(rho * Xc * 16.0)
    for P_out in (3.0 * BAR, 1.2 * BAR, 0.5 * BAR):  # X = 0.81 .. 0.97 > Xc
        m = f(valve_flow(P.CV155, 55.0, P_in, P_out, rho, gam))
        assert m == pytest.approx(choked, rel=2e-3)
    # below the choke the flow still rises with the drop
    m_sub = [f(valve_flow(P.CV155, 55.0, P_in, po * BAR, rho, gam)) for po in (12, 10, 8)]
    assert m_sub[0] < m_sub[1] < m_sub[2] < choked * (1 + 2e-3)


def test_valve_no_flow_for_reverse_pressure() -> None:
    m_fwd = f(valve_flow(P.CV156, 50.0, 16 * BAR, 15 * BAR, 38.0, 1.6))
    m_rev = f(valve_flow(P.CV156, 50.0, 15 * BAR, 16 * BAR, 38.0, 1.6))
    assert 0.0 <= m_rev < 1e-3 * m_fwd


def test_turbine_with_unit_efficiency_is_isentropic() -> None:
    HP, LP = hp(), lp()
    P_in, T_in, P_out = 15.24 * BAR, 20.65, 1.12 * BAR
    h_in = f(HP.h_PT(P_in, T_in))
    props = {k: f(v) for k, v in HP.props(P_in, h_in).items()}
    res = turbine(TurbineParams(eta=1.0), P_in, h_in, props, P_out, LP)
    s_out = f(LP.props(P_out, f(res.h_out))["s"])
    assert s_out == pytest.approx(props["s"], abs=0.5)  # J/kg/K, of about 1.2e4
    assert f(res.W) == pytest.approx(f(res.m) * (h_in - f(res.h_out)))
    # eta = 0.75 extracts three quarters of the isentropic drop
    res75 = turbine(TurbineParams(eta=0.75), P_in, h_in, props, P_out, LP)
    assert h_in - f(res75.h_out) == pytest.approx(0.75 * (h_in - f(res.h_out)), rel=1e-9)


def test_turbine_choked_nozzle_flow() -> None:
    HP, LP = hp(), lp()
    P_in, T_in = 15.24 * BAR, 20.65
    h_in = f(HP.h_PT(P_in, T_in))
    pr = {k: f(v) for k, v in HP.props(P_in, h_in).items()}
    g = pr["gamma"]
    C = math.sqrt(g * (2 / (g + 1)) ** ((g + 1) / (g - 1)))
    hand = C * P_in * 5.4278e-6 / math.sqrt(pr["Z"] * R_SPECIFIC * pr["T"])
    for P_out in (1.0 * BAR, 1.2 * BAR, 3.0 * BAR):  # all below the critical ratio
        m = f(turbine(P.turbine, P_in, h_in, pr, P_out, LP).m)
        assert m == pytest.approx(hand, rel=1e-3)
    assert f(critical_ratio(5 / 3)) == pytest.approx((0.75) ** 2.5)
    # about 30 g/s at the reference turbine inlet, as in the reference operating point
    assert 0.027 < hand < 0.033


def test_volume_balances_are_the_transformed_mass_and_energy_balances() -> None:
    HP = hp()
    V, Pv, hv = 0.05, 15.0 * BAR, f(HP.h_PT(15.0 * BAR, 21.0))
    m_in, h_in, m_out = 0.033, f(HP.h_PT(15.9 * BAR, 20.5)), 0.030
    Pdot, hdot, M = (f(v) for v in volume_ph(V, Pv, hv, m_in, h_in, m_out, HP))
    rho, rho_P, rho_h = (f(v) for v in density_derivatives(HP)(Pv, hv))
    assert M == pytest.approx(rho * V)
    # dM/dt = m_in - m_out
    assert V * (rho_P * Pdot + rho_h * hdot) == pytest.approx(m_in - m_out, rel=1e-9)
    # dU/dt = m_in h_in - m_out h, with U = M h - P V
    dU = V * (rho_P * Pdot + rho_h * hdot) * hv + rho * V * hdot - V * Pdot
    assert dU == pytest.approx(m_in * h_in - m_out * hv, rel=1e-9)
    # at rest
    Pdot0, hdot0, _ = volume_ph(V, Pv, hv, 0.03, hv, 0.03, HP)
    assert abs(f(Pdot0)) < 1e-9 and abs(f(hdot0)) < 1e-9


def test_bath_level_round_trip_and_balances() -> None:
    V, Pb = P.V_bath, 1.126 * BAR
    M = f(mass_from_level(V, Pb, 60.5))
    assert (1 - f(vapour_fraction(V, Pb, M))) * 100 == pytest.approx(60.5)
    sat = {k: f(v) for k, v in saturation(Pb).items()}
    m, h_in = 0.04, 9.9e3
    Q_hold = m * (sat["h_V"] - h_in)  # the heat that evaporates exactly what comes in
    b = bath(V, Pb, M, m, h_in, m, Q_hold)
    assert abs(f(b.Mdot)) < 1e-15
    assert abs(f(b.Pdot)) < 1e-6
    assert f(b.LTB131) == pytest.approx(60.5)
    # 225 W less load: liquid accumulates at about 0.1 %/s of level
    b2 = bath(V, Pb, M, m, h_in, m, Q_hold - 225.0)
    assert f(b2.Pdot) < 0  # the vessel cools and its pressure falls
    # geometric level is the liquid volume share: below the mass share at this density
    assert 0 < f(b.level_geometric) < f(b.LTB131)


def test_bath_energy_rate_is_the_balance() -> None:
    V, Pb = P.V_bath, 1.2 * BAR
    M = f(mass_from_level(V, Pb, 50.0))
    b = bath(V, Pb, M, 0.03, 8e3, 0.05, 300.0)
    sat_hV = f(saturation(Pb)["h_V"])
    assert f(b.E_rate) == pytest.approx(0.03 * 8e3 - 0.05 * sat_hV + 300.0)
    assert f(b.Mdot) == pytest.approx(-0.02)


def _exchanger_example(UA: float) -> tuple[object, float, float, float, float]:
    HP, LP = hp(), lp()
    ex = ExchangerParams("X", 0.02, 0.03, 100.0, 0.6 * BAR, 0.35 * BAR, UA, 0.04, 0.07)
    hot_in = Stream(15.95 * BAR, f(HP.h_PT(15.95 * BAR, 20.0)), 20.0, 0.04)
    cold_in = Stream(1.10 * BAR, f(LP.h_PT(1.10 * BAR, 9.0)), 9.0, 0.07)
    h_hot = [f(HP.h_PT(15.95 * BAR, T)) for T in (16.0, 13.0, 10.0)]
    h_cold = [f(LP.h_PT(1.09 * BAR, T)) for T in (11.0, 14.0, 17.0)]
    res = counterflow_exchanger(ex, h_hot, h_cold, hot_in, cold_in, HP, LP, DomainChecks())
    return res, hot_in.h, cold_in.h, h_hot[-1], h_cold[-1]


def test_exchanger_heat_leaves_hot_and_enters_cold() -> None:
    res, h_hi, h_ci, h_ho, h_co = _exchanger_example(1580.5)
    stored = sum(f(e) for e in res.E_rate_hot) + sum(f(e) for e in res.E_rate_cold)
    through = 0.04 * (h_hi - h_ho) + 0.07 * (h_ci - h_co)
    assert stored == pytest.approx(through, rel=1e-9, abs=1e-9)  # exchanged heat cancels
    assert all(f(q) < 0 for q in res.Q_hot)  # the hot stream is warmer everywhere here
    # pressure drop K m per stream
    assert f(res.hot_out.P) == pytest.approx(15.95 * BAR - 0.6 * BAR * 0.04)
    assert f(res.cold_out.P) == pytest.approx(1.10 * BAR - 0.35 * BAR * 0.07)


def test_exchanger_without_conductance_only_transports() -> None:
    res, *_ = _exchanger_example(0.0)
    assert all(abs(f(q)) < 1e-12 for q in res.Q_hot)


def test_mixer_conserves_energy() -> None:
    m, h = mix(0.04, 25e3, 0.03, 55e3)
    assert f(m) == pytest.approx(0.07)
    assert f(m) * f(h) == pytest.approx(0.04 * 25e3 + 0.03 * 55e3, rel=1e-6)


def test_pi_loop_opens_when_the_drop_is_too_large_and_stops_winding() -> None:
    p = P.pi156
    o, Idot = (f(v) for v in pi_opening(p, 50.0, 1.0 * BAR, 0.7 * BAR))
    assert o > 50.0 and Idot > 0
    # saturated open with a persistent error: back-calculation holds the integral near 100 %
    o_sat, Idot_sat = (f(v) for v in pi_opening(p, 140.0, 1.0 * BAR, 0.7 * BAR))
    assert o_sat == pytest.approx(100.0, abs=0.5)
    assert Idot_sat < 0


def test_laws_accept_casadi_symbols() -> None:
    x = ca.SX.sym("x")
    m = valve_flow(P.CV155, x, 16 * BAR, 1.1 * BAR, 140.0, 1.4)
    g = ca.Function("g", [x], [ca.jacobian(m, x)])
    assert float(g(55.0)) > 0
    assert np.isfinite(float(g(0.0)))


class _ConstantCp:
    """A property table with constant cp (h = cp T): the case in which every eps-NTU chain
    is the exact counter-flow exchanger."""

    def __init__(self, cp: float) -> None:
        self.cp = cp

    def props(self, P: object, h: object) -> dict[str, object]:
        T = h / self.cp
        return {"T": T, "rho": P / (R_SPECIFIC * T), "cp": self.cp + 0.0 * h, "s": 0.0 * h,
                "gamma": 1.667 + 0.0 * h, "Z": 1.0 + 0.0 * h}  # fmt: skip

    def margin(self, P: object, h: object) -> object:
        return 1.0 + 0.0 * h

    def h_PT(self, P: object, T: object) -> object:
        return self.cp * T


def _steady_exchanger(
    ex: ExchangerParams, hot_in: Stream, cold_in: Stream, HP: object, LP: object, law: str
) -> dict[str, object]:
    """Steady state of exchanger ``ex`` alone (inlets fixed): the cell states that zero every
    cell's storage rate, by Newton from a linear temperature profile; returns the numeric
    ExchangerResult fields and the states."""
    N = ex.N
    hs, cs = ca.SX.sym("h", N), ca.SX.sym("c", N)
    scale = 1e4
    res = counterflow_exchanger(
        ex, ca.vertsplit(hs * scale), ca.vertsplit(cs * scale), hot_in, cold_in, HP, LP,
        DomainChecks(), cell_law=law,
    )  # fmt: skip
    w = ca.vertcat(hs, cs)
    g = ca.Function("g", [w], [ca.vertcat(*res.E_rate_hot, *res.E_rate_cold) / 100.0])
    T_h, T_c = float(hot_in.T), float(cold_in.T)
    steps = [(i + 1) / N for i in range(N)]
    guess = [f(HP.h_PT(hot_in.P, T_h + (T_c + 1.0 - T_h) * s)) / scale for s in steps]
    guess += [f(LP.h_PT(cold_in.P, T_c + (T_h - 1.0 - T_c) * s)) / scale for s in steps]
    rf = ca.rootfinder("rf", "newton", g, {"abstol": 1e-11, "max_iter": 100})
    sol = rf(ca.DM(guess))
    names = ("T_hot", "T_cold", "Q_hot", "E_rate_hot", "E_rate_cold")
    outs = ca.Function("o", [w], [ca.vertcat(*getattr(res, n)) for n in names])(sol)
    out = {n: np.asarray(v).ravel() for n, v in zip(names, outs)}
    out["h_hot"], out["h_cold"] = (np.asarray(sol).ravel()[k * N : (k + 1) * N] * scale
                                   for k in (0, 1))  # fmt: skip
    return out


def _nef(name: str, N: int) -> ExchangerParams:
    from dataclasses import replace

    return replace(getattr(P, name), N=N)


def _reference_inlets(name: str) -> tuple[Stream, Stream]:
    """Inlets of NEF34 and NEF1 at the reference operating point (docs/plant.md)."""
    HP, LP = hp(), lp()
    if name == "NEF34":
        hot = Stream(16.0 * BAR, f(HP.h_PT(16.0 * BAR, 78.0)), 78.0, 0.0697)
        cold = Stream(1.074 * BAR, f(LP.h_PT(1.074 * BAR, 16.3)), 16.3, 0.0697)
    else:  # NEF1: the bath's saturated vapour after the line drop
        h_V = f(saturation(1.126 * BAR)["h_V"])
        cold = Stream(1.112 * BAR, h_V, f(LP.props(1.112 * BAR, h_V)["T"]), 0.0394)
        hot = Stream(15.93 * BAR, f(HP.h_PT(15.93 * BAR, 9.35)), 9.35, 0.0394)
    return hot, cold


def test_profile_law_is_the_secant_law_for_constant_cp() -> None:
    """With constant cp the cell's own secant is the pair secant and the temperature
    difference is linear along the pair (F = 1): the two eps-NTU laws give the same heat at
    any cell states, not only at a steady state."""
    HPc, LPc = _ConstantCp(5200.0), _ConstantCp(5250.0)
    ex = ExchangerParams("X", 0.02, 0.03, 100.0, 0.6 * BAR, 0.35 * BAR, 1580.5, 0.04, 0.07)
    rng = np.random.default_rng(1)
    for _ in range(5):
        hot_in = Stream(16 * BAR, 5200.0 * 20.0, 20.0, 0.04)
        cold_in = Stream(1.1 * BAR, 5250.0 * 9.0, 9.0, 0.07)
        h_hot = list(5200.0 * rng.uniform(9.5, 19.5, 3))
        h_cold = list(5250.0 * rng.uniform(9.5, 19.5, 3))
        q = {law: [f(v) for v in counterflow_exchanger(
                ex, h_hot, h_cold, hot_in, cold_in, HPc, LPc, DomainChecks(), cell_law=law
            ).Q_hot] for law in ("eps_ntu_profile", "eps_ntu")}  # fmt: skip
        np.testing.assert_allclose(q["eps_ntu_profile"], q["eps_ntu"], rtol=1e-12, atol=1e-9)


def test_constant_cp_chain_is_the_exact_counterflow_exchanger_for_any_cell_count() -> None:
    """Constant cp, unbalanced flows: 1 and 3 cells of the profile law both reach the
    effectiveness of the whole counter-flow exchanger, eps = (1 - e) / (1 - Cr e),
    e = exp(-NTU (1 - Cr))."""
    HPc, LPc = _ConstantCp(5200.0), _ConstantCp(5250.0)
    m_h, m_c, UA = 0.04, 0.07, 1580.5
    hot_in = Stream(16 * BAR, 5200.0 * 20.0, 20.0, m_h)
    cold_in = Stream(1.1 * BAR, 5250.0 * 9.0, 9.0, m_c)
    C_h, C_c = m_h * 5200.0, m_c * 5250.0
    Cr, NTU = C_h / C_c, UA / C_h
    e = math.exp(-NTU * (1 - Cr))
    eps = (1 - e) / (1 - Cr * e)
    for N in (1, 3):
        ex = ExchangerParams("X", 0.02, 0.03, 100.0, 0.6 * BAR, 0.35 * BAR, UA, m_h, m_c, N)
        s = _steady_exchanger(ex, hot_in, cold_in, HPc, LPc, "eps_ntu_profile")
        assert s["T_hot"][-1] == pytest.approx(20.0 - eps * 11.0, abs=1e-9), N
        assert s["T_cold"][-1] == pytest.approx(9.0 + eps * Cr * 11.0, abs=1e-9), N


@pytest.mark.parametrize("name", ["NEF34", "NEF1"])
def test_profile_law_steady_state_balances_and_does_not_cross(name: str) -> None:
    """Helium, reference inlets: at the steady state every cell stores nothing, the heat
    the hot side gives is what the cold side takes (m_h dh_h = m_c dh_c = sum Q), and no
    cell pair crosses (hot outlet above the facing cold inlet, cold outlet below the facing
    hot inlet)."""
    HP, LP = hp(), lp()
    hot_in, cold_in = _reference_inlets(name)
    s = _steady_exchanger(_nef(name, 3), hot_in, cold_in, HP, LP, "eps_ntu_profile")
    assert np.max(np.abs(np.concatenate([s["E_rate_hot"], s["E_rate_cold"]]))) < 1e-6
    q_hot = hot_in.m * (hot_in.h - s["h_hot"][-1])
    q_cold = cold_in.m * (s["h_cold"][-1] - cold_in.h)
    assert q_hot == pytest.approx(q_cold, rel=1e-9)
    assert -np.sum(s["Q_hot"]) == pytest.approx(q_hot, rel=1e-9)
    T_h = np.concatenate([[hot_in.T], s["T_hot"]])
    T_c = np.concatenate([[cold_in.T], s["T_cold"]])
    for i in range(3):
        j = 2 - i
        assert T_h[i + 1] > T_c[j] and T_c[j + 1] < T_h[i]  # outlets against facing inlets


@pytest.mark.parametrize("name", ["NEF34", "NEF1"])
def test_profile_law_is_converged_at_three_cells(name: str) -> None:
    """Helium, reference inlets: 3 cells of the profile law reach the outlets of 40 cells
    within 3 mK, where 3 cells of the previous law are 25-125 mK off; the previous law
    refined to 40 cells reaches the same outlets (within 2 mK, converging more slowly;
    docs/plant.md, cell convergence)."""
    HP, LP = hp(), lp()
    hot_in, cold_in = _reference_inlets(name)
    fine = {law: _steady_exchanger(_nef(name, 40), hot_in, cold_in, HP, LP, law)
            for law in ("eps_ntu_profile", "eps_ntu")}  # fmt: skip
    ref = fine["eps_ntu_profile"]
    for k in ("T_hot", "T_cold"):
        assert fine["eps_ntu"][k][-1] == pytest.approx(ref[k][-1], abs=2e-3), k
    new = _steady_exchanger(_nef(name, 3), hot_in, cold_in, HP, LP, "eps_ntu_profile")
    old = _steady_exchanger(_nef(name, 3), hot_in, cold_in, HP, LP, "eps_ntu")
    for k in ("T_hot", "T_cold"):
        assert new[k][-1] == pytest.approx(ref[k][-1], abs=3e-3), k
        assert abs(old[k][-1] - ref[k][-1]) > 0.02, k


def test_unknown_cell_law_is_refused() -> None:
    res, *_ = _exchanger_example(1580.5)
    HP, LP = hp(), lp()
    ex = ExchangerParams("X", 0.02, 0.03, 100.0, 0.6 * BAR, 0.35 * BAR, 1.0, 0.04, 0.07)
    hot_in = Stream(15.95 * BAR, f(HP.h_PT(15.95 * BAR, 20.0)), 20.0, 0.04)
    cold_in = Stream(1.10 * BAR, f(LP.h_PT(1.10 * BAR, 9.0)), 9.0, 0.07)
    with pytest.raises(ValueError, match="cell_law"):
        counterflow_exchanger(ex, [res.hot_out.h] * 3, [res.cold_out.h] * 3, hot_in, cold_in,
                              HP, LP, DomainChecks(), cell_law="lmtd")  # fmt: skip


def test_profile_law_heat_does_not_depend_on_the_storage_state() -> None:
    """The profile factor takes each cell's mean-state temperature, which the "outlet"
    storage option evaluates for it: the heat of every pair is the same with either."""
    HP, LP = hp(), lp()
    hot_in, cold_in = _reference_inlets("NEF34")
    h_hot = [f(HP.h_PT(15.99 * BAR, T)) for T in (60.0, 40.0, 20.6)]
    h_cold = [f(LP.h_PT(1.07 * BAR, T)) for T in (38.0, 58.0, 75.5)]
    q = {
        st: [f(v) for v in counterflow_exchanger(
            _nef("NEF34", 3), h_hot, h_cold, hot_in, cold_in, HP, LP, DomainChecks(),
            storage_state=st, cell_law="eps_ntu_profile").Q_hot]
        for st in ("mean", "outlet")
    }  # fmt: skip
    assert q["mean"] == q["outlet"]
