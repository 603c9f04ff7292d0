"""Tests of the helium tables and the aluminium heat capacity against CoolProp HEOS."""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from cryo_gym.properties import (
    MOLAR_MASS,
    PROPS_KEYS,
    R_SPECIFIC,
    SATURATION_KEYS,
    WET_QUALITY_MIN,
    cp_aluminium,
    hp,
    lp,
    metadata,
    saturation,
    saturation_margin,
)

CP = pytest.importorskip("CoolProp.CoolProp")
_AS = CP.AbstractState("HEOS", "Helium")
P_CRIT = 2.2832e5
T_HIGH = 85.0


# --------------------------------------------------------------------------------------
# HEOS reference helpers (single-phase, phase imposed so that saturated vapour works)
# --------------------------------------------------------------------------------------
def heos_PT(P: float, T: float) -> dict[str, float]:
    """HEOS h, rho, s, cp at (P, T) on the vapour / supercritical side."""
    _AS.specify_phase(CP.iphase_gas if P < P_CRIT else CP.iphase_supercritical)
    try:
        _AS.update(CP.PT_INPUTS, P, T)
        return {"h": _AS.hmass(), "rho": _AS.rhomass(), "s": _AS.smass(), "cp": _AS.cpmass()}
    finally:
        _AS.unspecify_phase()


def heos_PQ(P: float, Q: float) -> dict[str, float]:
    """HEOS h, T, rho, s of the two-phase mixture of vapour quality Q at P."""
    _AS.update(CP.PQ_INPUTS, P, Q)
    return {"h": _AS.hmass(), "T": _AS.T(), "rho": _AS.rhomass(), "s": _AS.smass()}


def heos_sat(P: float) -> dict[str, float]:
    """HEOS saturation properties at P."""
    _AS.update(CP.PQ_INPUTS, P, 0.0)
    liq = (_AS.T(), _AS.rhomass(), _AS.hmass(), _AS.umass())
    _AS.update(CP.PQ_INPUTS, P, 1.0)
    return {
        "T": liq[0],
        "rho_L": liq[1],
        "h_L": liq[2],
        "u_L": liq[3],
        "rho_V": _AS.rhomass(),
        "h_V": _AS.hmass(),
        "u_V": _AS.umass(),
        "s_V": _AS.smass(),
    }


def sample(table, n: int, rng, P_range=None, T_range=None):
    """Random (P, T) in the table domain (log-uniform P), with HEOS references."""
    lo, hi = P_range or (table.P_min, table.P_max)
    P = np.exp(rng.uniform(np.log(lo), np.log(hi), n))
    T_min = np.asarray(table.T_min(P)) + 1e-6
    T_lo = T_min if T_range is None else np.maximum(T_range[0], T_min)
    T_hi = T_HIGH if T_range is None else T_range[1]
    T = rng.uniform(T_lo, T_hi)
    ref = [heos_PT(p, t) for p, t in zip(P, T, strict=True)]
    ref = {k: np.array([r[k] for r in ref]) for k in ref[0]}
    return P, T, ref


TABLES = {"HP": hp, "LP": lp}
STRIPS = {"HP": (14e5, 17e5), "LP": (1.0e5, 1.4e5)}


# --------------------------------------------------------------------------------------
# Forward tables
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["HP", "LP"])
def test_props_strip_accuracy(name: str) -> None:
    """|dT| <= 0.01 K between 4 and 15 K on the main operating strip; rho within 0.2 %."""
    table = TABLES[name]()
    P, T, ref = sample(table, 400, np.random.default_rng(11), STRIPS[name], (4.0, 15.0))
    got = table.props(P, ref["h"])
    assert np.max(np.abs(got["T"] - T)) <= 0.01
    assert np.max(np.abs(got["rho"] / ref["rho"] - 1)) <= 2e-3
    assert np.max(np.abs(got["cp"] / ref["cp"] - 1)) <= 1e-2


@pytest.mark.parametrize("name", ["HP", "LP"])
def test_props_domain_accuracy(name: str) -> None:
    """|dT| <= 0.05 K, rho and s within 0.2 % anywhere in the domain."""
    table = TABLES[name]()
    rng = np.random.default_rng(12)
    P, T, ref = sample(table, 1000, rng)
    # extra points close to the low-temperature edge and the low/high-P edges
    P2, T2, ref2 = sample(table, 300, rng, T_range=(0.0, 8.0))
    P, T = np.r_[P, P2], np.r_[T, T2]
    ref = {k: np.r_[ref[k], ref2[k]] for k in ref}
    got = table.props(P, ref["h"])
    assert np.max(np.abs(got["T"] - T)) <= 0.05
    assert np.max(np.abs(got["rho"] / ref["rho"] - 1)) <= 2e-3
    assert np.max(np.abs(got["s"] - ref["s"]) / np.abs(ref["s"])) <= 2e-3
    Z = P / (got["rho"] * R_SPECIFIC * got["T"])
    assert np.allclose(got["Z"], Z, rtol=2e-3)
    assert np.all(np.asarray(table.margin(P, ref["h"])) >= 0)


@pytest.mark.parametrize("name", ["HP", "LP"])
def test_h_PT_accuracy_and_consistency(name: str) -> None:
    """h_PT within 0.2 % of HEOS (|h| floored at 10 kJ/kg) and T(P, h_PT(P, T)) == T."""
    table = TABLES[name]()
    rng = np.random.default_rng(13)
    P, T, ref = sample(table, 800, rng)
    P2, T2, ref2 = sample(table, 400, rng, T_range=(0.0, 15.0))
    P, T = np.r_[P, P2], np.r_[T, T2]
    h_ref = np.r_[ref["h"], ref2["h"]]
    h = table.h_PT(P, T)
    assert np.max(np.abs(h - h_ref) / np.maximum(np.abs(h_ref), 1e4)) <= 2e-3
    assert np.max(np.abs(table.props(P, h)["T"] - T)) <= 1e-3


@pytest.mark.parametrize("name", ["HP", "LP"])
def test_domain_edges(name: str) -> None:
    """h_min / h_max / T_min / T_max agree with HEOS."""
    table = TABLES[name]()
    P = np.exp(np.linspace(np.log(table.P_min), np.log(table.P_max), 9))
    assert np.allclose(table.T_max(P), T_HIGH)
    if name == "HP":
        assert np.allclose(table.T_min(P), 3.5)
    else:
        assert np.allclose(table.T_min(P), [heos_sat(p)["T"] for p in P], atol=1e-6)
    if name == "HP":
        h_lo = [heos_PT(p, t)["h"] for p, t in zip(P, table.T_min(P) + 1e-9, strict=True)]
    else:  # the wet continuation ends at vapour quality WET_QUALITY_MIN
        h_lo = [heos_PQ(p, WET_QUALITY_MIN)["h"] for p in P]
    h_hi = [heos_PT(p, T_HIGH)["h"] for p in P]
    assert np.allclose(table.h_min(P), h_lo, atol=0.5)
    assert np.allclose(table.h_max(P), h_hi, rtol=1e-6)


# --------------------------------------------------------------------------------------
# h(P, s), isentropic expansion
# --------------------------------------------------------------------------------------
def test_h_Ps_consistency() -> None:
    """h_Ps matches HEOS h(P, s) and the forward table gives back s."""
    table = lp()
    P, _, ref = sample(table, 600, np.random.default_rng(14))
    h = table.h_Ps(P, ref["s"])
    assert np.max(np.abs(h / ref["h"] - 1)) <= 2e-3
    s_back = table.props(P, h)["s"]
    assert np.max(np.abs(s_back - ref["s"])) <= 1e-3 * np.max(ref["s"])


def test_isentropic_expansion() -> None:
    """HP (15 bar, 14 K) expanded isentropically to 1.2 bar, vs a HEOS (P, s) flash."""
    P_in, T_in, P_out = 15e5, 14.0, 1.2e5
    s_in = hp().props(P_in, hp().h_PT(P_in, T_in))["s"]
    _AS.update(CP.PT_INPUTS, P_in, T_in)
    assert s_in == pytest.approx(_AS.smass(), rel=1e-5)
    h_out = lp().h_Ps(P_out, s_in)
    _AS.update(CP.PSmass_INPUTS, P_out, s_in)
    assert h_out == pytest.approx(_AS.hmass(), rel=1e-4)
    assert lp().margin(P_out, h_out) > 0
    out = lp().props(P_out, h_out)
    assert out["T"] == pytest.approx(_AS.T(), abs=1e-3)
    assert out["s"] == pytest.approx(s_in, rel=1e-5)


# --------------------------------------------------------------------------------------
# Saturation
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("P", "T", "rho_L", "rho_V", "h_L", "h_V"),
    [
        (1.05e5, 4.262, 123.9, 17.55, 0.203e3, 20.54e3),
        (1.20e5, 4.409, 120.7, 20.30, 1.036e3, 20.37e3),
    ],
)
def test_saturation_check_values(P, T, rho_L, rho_V, h_L, h_V) -> None:
    sat = saturation(P)
    assert set(sat) == set(SATURATION_KEYS)
    assert all(isinstance(v, float) for v in sat.values())
    assert sat["T"] == pytest.approx(T, abs=1e-3)
    assert sat["rho_L"] == pytest.approx(rho_L, abs=0.1)
    assert sat["rho_V"] == pytest.approx(rho_V, abs=0.01)
    assert sat["h_L"] == pytest.approx(h_L, abs=1.0)
    assert sat["h_V"] == pytest.approx(h_V, abs=10.0)
    h_V, h_L = sat["h_V"], sat["h_L"]
    assert lp().h_min(P) == pytest.approx(h_V - (1 - WET_QUALITY_MIN) * (h_V - h_L), rel=1e-12)


def test_saturation_vs_heos() -> None:
    P = np.exp(np.random.default_rng(15).uniform(np.log(0.5e5), np.log(2.2e5), 200))
    got = saturation(P)
    ref = [heos_sat(p) for p in P]
    for key in SATURATION_KEYS:
        r = np.array([x[key] for x in ref])
        tol = 1e-4 * np.max(np.abs(r))
        assert np.max(np.abs(got[key] - r)) <= tol, key
    assert np.all(np.asarray(saturation_margin(P)) >= 0)


# --------------------------------------------------------------------------------------
# Domain margin, extrapolation
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["HP", "LP"])
def test_margin(name: str) -> None:
    table = TABLES[name]()
    P_mid = np.sqrt(table.P_min * table.P_max)
    h_lo, h_hi = table.h_min(P_mid), table.h_max(P_mid)
    span = h_hi - h_lo
    assert table.margin(P_mid, 0.5 * (h_lo + h_hi)) == pytest.approx(0.5, abs=1e-9)
    assert table.margin(P_mid, h_lo + 0.1 * span) == pytest.approx(0.1, abs=1e-9)
    assert table.margin(P_mid, h_lo - 0.01 * span) < 0
    assert table.margin(P_mid, h_hi + 0.01 * span) < 0
    assert table.margin(0.98 * table.P_min, 0.5 * (h_lo + h_hi)) < 0
    assert table.margin(1.02 * table.P_max, 0.5 * (h_lo + h_hi)) < 0
    assert table.margin(table.P_min * 1.001, h_lo + 0.5 * span) > 0
    # numpy: all random interior points positive
    rng = np.random.default_rng(16)
    P = np.exp(rng.uniform(np.log(table.P_min), np.log(table.P_max), 100))
    h = rng.uniform(table.h_min(P), table.h_max(P))
    assert np.all(table.margin(P, h) >= 0)
    assert saturation_margin(0.49e5) < 0 < saturation_margin(1.0e5)
    assert saturation_margin(2.21e5) < 0


@pytest.mark.parametrize("name", ["HP", "LP"])
def test_extrapolation_is_linear_not_clipped(name: str) -> None:
    """Just outside the domain the splines continue (no clipping, no zeros)."""
    table = TABLES[name]()
    P = np.sqrt(table.P_min * table.P_max)
    h_hi = table.h_max(P)
    assert table.props(P, h_hi)["T"] == pytest.approx(T_HIGH, abs=0.05)
    # beyond the grid edge (a few kJ/kg above h_max) the continuation is exactly linear
    T = [table.props(P, h_hi + d)["T"] for d in (5e4, 1e5, 1.5e5)]
    assert T_HIGH < T[0] < T[1] < T[2] < 150.0
    assert T[2] - T[1] == pytest.approx(T[1] - T[0], rel=1e-9)
    T_low = table.props(P, table.h_min(P) - 200.0)["T"]
    if name == "HP":
        assert 0 < T_low < table.T_min(P)
    else:  # below the wet edge the two-phase mixture continues at T_sat
        assert T_low == pytest.approx(table.T_min(P), abs=1e-9)
    assert table.props(1.05 * table.P_max, h_hi)["rho"] > table.props(P, h_hi)["rho"]


# --------------------------------------------------------------------------------------
# CasADi: symbolic calls, derivatives, numeric types
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["HP", "LP"])
def test_dT_dh_is_inverse_cp(name: str) -> None:
    table = TABLES[name]()
    Ps, hs = ca.SX.sym("P"), ca.SX.sym("h")
    props = table.props(Ps, hs)
    assert isinstance(props["T"], ca.SX)
    check = ca.Function("check", [Ps, hs], [ca.jacobian(props["T"], hs) * props["cp"]])
    rng = np.random.default_rng(17)
    P = np.exp(rng.uniform(np.log(table.P_min), np.log(table.P_max), 300))
    h_lo = table.h_min(P) if name == "HP" else saturation(P)["h_V"]  # single phase only
    h = rng.uniform(h_lo, table.h_max(P))
    ratio = np.asarray(check(ca.DM(P).T, ca.DM(h).T)).ravel()
    assert np.max(np.abs(ratio - 1)) <= 1e-2


def test_symbolic_and_numeric_agree() -> None:
    P, h, T = 15.5e5, 3.0e4, 9.0
    for sym in (ca.SX, ca.MX):
        Ps, hs, Ts = sym.sym("P"), sym.sym("h"), sym.sym("T")
        exprs = [*hp().props(Ps, hs).values(), hp().h_PT(Ps, Ts), hp().margin(Ps, hs)]
        exprs += [lp().h_Ps(Ps / 12, hs / 5), lp().T_min(Ps / 12), hp().T_min(Ps)]
        exprs += [saturation(Ps / 12)["rho_L"], saturation_margin(Ps / 12)]
        assert all(isinstance(e, sym) for e in exprs)
        f = ca.Function("f", [Ps, hs, Ts], exprs)
        num = [float(v) for v in f(P, h, T)]
        ref = [*hp().props(P, h).values(), hp().h_PT(P, T), hp().margin(P, h)]
        ref += [lp().h_Ps(P / 12, h / 5), lp().T_min(P / 12), hp().T_min(P)]
        ref += [saturation(P / 12)["rho_L"], saturation_margin(P / 12)]
        assert num == pytest.approx(ref, rel=1e-12)
        # gradients exist and are finite
        jac = ca.jacobian(ca.vertcat(*exprs[:7]), ca.vertcat(Ps, hs, Ts))
        assert np.all(np.isfinite(np.asarray(ca.Function("j", [Ps, hs, Ts], [jac])(P, h, T))))
    assert hp().h_PT(P, T) == pytest.approx(heos_PT(P, T)["h"], rel=1e-4)


def test_numeric_types() -> None:
    props = hp().props(15e5, 2.0e4)
    assert set(props) == set(PROPS_KEYS)
    assert all(type(v) is float for v in props.values())
    assert type(hp().h_PT(np.float64(15e5), np.float32(8.0))) is float
    assert type(lp().margin(1.2e5, ca.DM(3e4))) is float
    P = np.array([[14e5, 15e5], [16e5, 17e5]])
    arr = hp().props(P, 2.0e4)
    assert arr["T"].shape == (2, 2)
    assert arr["T"][1, 0] == pytest.approx(hp().props(16e5, 2.0e4)["T"], rel=1e-14)
    assert saturation(np.array([1.0e5, 1.2e5]))["T"].shape == (2,)
    assert R_SPECIFIC == 8.3144621 / 4.0026e-3
    assert MOLAR_MASS == 4.0026e-3
    assert hp().name == "HP" and lp().name == "LP"
    assert hp().P_min == pytest.approx(2.5e5) and hp().P_max == pytest.approx(20e5)
    assert lp().P_min == pytest.approx(0.5e5) and lp().P_max == pytest.approx(2.2e5)


def test_metadata_and_file_size() -> None:
    meta = metadata()
    assert meta["coolprop_version"] and meta["build_timestamp"]
    path = Path(__file__).resolve().parents[1] / "cryo_gym" / "data" / "helium_tables.npz"
    assert path.stat().st_size < 5e6


# --------------------------------------------------------------------------------------
# Aluminium
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize(("T", "cp"), [(4.5, 0.3), (10, 1.7), (20, 8.5), (40, 77), (80, 359)])
def test_cp_aluminium_reference(T: float, cp: float) -> None:
    assert cp_aluminium(T) == pytest.approx(cp, rel=0.2)


def test_cp_aluminium_types_and_continuation() -> None:
    assert type(cp_aluminium(10.0)) is float
    T = np.linspace(1.0, 400.0, 2000)
    cp = cp_aluminium(T)
    assert cp.shape == T.shape and np.all(cp > 0) and np.all(np.diff(cp) > 0)
    Ts = ca.SX.sym("T")
    f = ca.Function("f", [Ts], [cp_aluminium(Ts), ca.jacobian(cp_aluminium(Ts), Ts)])
    for t in (2.0, 3.999, 4.001, 50.0, 299.0, 320.0):
        val, der = f(t)
        assert float(val) == pytest.approx(cp_aluminium(t), rel=1e-12)
        assert np.isfinite(float(der)) and float(der) > 0
    # C1 at the 4 K floor
    assert cp_aluminium(4.0 - 1e-6) == pytest.approx(cp_aluminium(4.0 + 1e-6), rel=1e-5)


# --------------------------------------------------------------------------------------
# Dense sweep (slow; run with -m slow)
# --------------------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("name", ["HP", "LP"])
def test_dense_sweep(name: str) -> None:
    table = TABLES[name]()
    rng = np.random.default_rng(18)
    P, T, ref = sample(table, 20000, rng)
    got = table.props(P, ref["h"])
    assert np.max(np.abs(got["T"] - T)) <= 0.05
    assert np.max(np.abs(got["rho"] / ref["rho"] - 1)) <= 2e-3
    h = table.h_PT(P, T)
    assert np.max(np.abs(h - ref["h"]) / np.maximum(np.abs(ref["h"]), 1e4)) <= 2e-3
    assert np.max(np.abs(table.props(P, h)["T"] - T)) <= 1e-3


def test_lp_wet_continuation_matches_heos() -> None:
    """Below the saturated-vapour line the LP table is the two-phase mixture: T, rho, s and
    h(P, s) agree with HEOS at (P, quality) over the continuation (WET_QUALITY_MIN..1)."""
    table = lp()
    err = {"T": 0.0, "rho": 0.0, "s": 0.0, "h_Ps": 0.0}
    for P in np.exp(np.linspace(np.log(table.P_min), np.log(table.P_max), 7)):
        for q in np.linspace(WET_QUALITY_MIN, 0.999, 6):
            ref = heos_PQ(float(P), float(q))
            got = table.props(float(P), ref["h"])
            err["T"] = max(err["T"], abs(got["T"] - ref["T"]))
            err["rho"] = max(err["rho"], abs(got["rho"] / ref["rho"] - 1))
            err["s"] = max(err["s"], abs(got["s"] / ref["s"] - 1))
            err["h_Ps"] = max(err["h_Ps"], abs(table.h_Ps(float(P), ref["s"]) - ref["h"]))
            assert table.margin(float(P), ref["h"]) >= -1e-9
    assert err["T"] < 1e-4 and err["rho"] < 1e-4 and err["s"] < 1e-4, err
    assert err["h_Ps"] < 0.1, err  # J/kg: h = h_V - T_sat (s_V - s) in the dome
    # the margin turns negative below the continuation's lowest quality
    P = 1.1e5
    assert table.margin(P, heos_PQ(P, WET_QUALITY_MIN - 0.02)["h"]) < 0


# --------------------------------------------------------------------------------------
# Table kernels: the compiled C kernel and the MX cell kernel against CasADi's B-splines
# --------------------------------------------------------------------------------------
def _kernel_functions(name: str, how: str) -> ca.Function:
    """(x) -> (values, Jacobian, Hessian of output sum weights) of raw table ``name``."""
    from cryo_gym.properties import helium

    nd = helium._data()[f"{name}/coeffs"].ndim - 1
    x = ca.SX.sym("x", nd)
    mx = ca.MX.sym("x", nd)
    raw = ca.Function(
        f"raw_{name}_{how}", [mx], [helium._table(name, how)(mx)], {"never_inline": True}
    )
    y = raw(x)
    J = ca.jacobian(y, x)
    w = ca.DM(np.linspace(1.0, 2.0, y.numel()))  # a weighted sum: one Hessian for all outputs
    H = ca.hessian(ca.dot(w, y), x)[0]
    return ca.Function(f"k_{name}_{how}", [x], [y, J, H])


def _table_points(
    name: str, rng: np.random.Generator, n: int, n_inside: int, reach: float
) -> np.ndarray:
    """(n_dim, n) points of raw table ``name``: per axis uniform over the grid widened by
    ``reach`` spans on each side (the linear continuation, one span, and beyond it), the
    first ``n_inside`` inside the grid."""
    from cryo_gym.properties import helium

    d = helium._data()
    cols = []
    for a in range(d[f"{name}/coeffs"].ndim - 1):
        g = d[f"{name}/grid{a}"]
        lo, hi = float(g[0]), float(g[-1])
        cols.append(rng.uniform(lo - reach * (hi - lo), hi + reach * (hi - lo), n))
        cols[-1][:n_inside] = rng.uniform(lo, hi, n_inside)
    return np.array(cols)


@pytest.mark.parametrize("how", ["c", "cell"])
@pytest.mark.parametrize(
    "name", ["hp_props", "lp_props", "hp_hPT", "lp_hPT", "lp_hPs", "hp_edges", "lp_edges", "sat"]
)
def test_kernels_reproduce_the_bspline_tables(name: str, how: str) -> None:
    """Values, first and second derivatives equal CasADi's B-spline of the same knots and
    coefficients to rounding: inside the grid, in the linear continuation (one domain span
    beyond each edge) and beyond it (zero)."""
    from cryo_gym.properties import helium

    if how == "c" and helium._c_library() is None:
        pytest.skip("no C compiler")
    d = helium._data()
    nd = d[f"{name}/coeffs"].ndim - 1
    X = _table_points(name, np.random.default_rng(7), 600, 300, 1.3)  # half inside the grid
    if nd == 2:
        X[:, :300] = X[:, :300][:, np.argsort(X[0, :300])]
    n = X.shape[1]

    def run(how: str) -> list[np.ndarray]:  # each (rows, points, cols)
        out = _kernel_functions(name, how).map(n)(X)
        return [np.asarray(v).reshape(v.shape[0], n, -1) for v in out]

    new, old = run(how), run("bspline")
    for a, b, tol in zip(new, old, (1e-12, 1e-10, 1e-8), strict=True):
        finite = np.isfinite(b)
        assert np.array_equal(finite, np.isfinite(a))
        a, b = np.where(finite, a, 0.0), np.where(finite, b, 0.0)
        scale = np.max(np.abs(b), axis=1, keepdims=True)
        assert np.max(np.abs(a - b) / np.maximum(scale, 1e-300)) <= tol
    beyond = np.any([np.abs(X[a] - 0.5 * (d[f"{name}/grid{a}"][0] + d[f"{name}/grid{a}"][-1]))
                     > 1.5 * (d[f"{name}/grid{a}"][-1] - d[f"{name}/grid{a}"][0])
                     for a in range(nd)], axis=0)  # fmt: skip
    far = new[0][:, beyond]
    assert np.any(beyond) and np.all((far == 0.0) | np.isinf(far))  # 0, or 1/0 for 1/cp
    assert np.all(np.isfinite(new[0][:, :300]))


@pytest.mark.parametrize("how", ["c", "cell", "bspline"])
def test_kernel_derivatives_against_heos(how: str) -> None:
    """The kernels' first derivatives of the HP and LP tables against HEOS: dT/dh|P = 1/cp
    within 8e-4 (docs/properties.md) and drho/dh|P within 1e-2 relative."""
    from cryo_gym.properties import helium

    if how == "c" and helium._c_library() is None:
        pytest.skip("no C compiler")
    rng = np.random.default_rng(23)
    for table in (helium.hp(how), helium.lp(how)):
        Ps, hs = ca.SX.sym("P"), ca.SX.sym("h")
        props = table.props(Ps, hs)
        f = ca.Function("d", [Ps, hs], [ca.jacobian(props["T"], hs), table.drho_dh(Ps, hs)])
        P, T, ref = sample(table, 40, rng, T_range=(4.5, 40.0))
        dTdh, drho = (np.asarray(v).ravel() for v in f.map(40)(P, ref["h"]))
        _AS_ref = []
        for p, t in zip(P, T, strict=True):
            _AS.specify_phase(CP.iphase_gas if p < P_CRIT else CP.iphase_supercritical)
            _AS.update(CP.PT_INPUTS, p, t)
            _AS_ref.append(_AS.first_partial_deriv(CP.iDmass, CP.iHmass, CP.iP))
            _AS.unspecify_phase()
        assert np.max(np.abs(dTdh * ref["cp"] - 1.0)) <= 8e-4
        assert np.max(np.abs(drho / np.array(_AS_ref) - 1.0)) <= 1e-2


@pytest.mark.parametrize(
    "name", ["hp_props", "lp_props", "hp_hPT", "lp_hPT", "lp_hPs", "hp_edges", "lp_edges", "sat"]
)
def test_kernel_value_and_jacobian_entry_gives_the_bits_of_the_two_calls(name: str) -> None:
    """``cryo_he_<table>_vj`` (one pass for the values and the Jacobian, what the NMPC's
    gradient calls) returns bitwise ``cryo_he_<table>`` and ``jac_cryo_he_<table>``, inside
    the grid, in the linear continuation, beyond it and at NaN; also when compiled code asks
    it for one of its two outputs only."""
    from cryo_gym.numerics import codegen
    from cryo_gym.properties import helium, kernel_c

    lib = helium._c_library()
    if lib is None:
        pytest.skip("no C compiler")
    nd = helium._data()[f"{name}/coeffs"].ndim - 1
    X = _table_points(name, np.random.default_rng(5), 300, 150, 1.3)
    for a in range(nd):
        X[a, -1 - a] = np.nan
    K = ca.external(f"cryo_he_{name}", str(lib))
    helium._table(name, "c")  # the table's CKernel, which registers its combined entry
    vj = kernel_c.value_and_jacobian(f"cryo_he_{name}")
    assert vj is not None and vj.name() == f"cryo_he_{name}_vj"
    x1, x2 = ca.MX.sym("x1", nd), ca.MX.sym("x2", nd)
    # one call site reads the values only, the other the Jacobian only (MX: the generated
    # code passes NULL for the output nobody reads)
    one_each = ca.Function(f"vj_one_each_{name}", [x1, x2], [vj(x1)[0], vj(x2)[1]])
    compiled = codegen.compiled(one_each, True)
    assert compiled is not one_each
    for p in X.T:
        y = np.asarray(K(p)).ravel()
        J = np.asarray(K.jacobian()(p, y)).ravel()
        got = [*vj(p), *compiled(p, p)]
        for a, want in zip(got, (y, J, y, J), strict=True):
            a = np.asarray(a).ravel()
            assert a.view(np.int64).tolist() == want.view(np.int64).tolist(), (name, p)
    assert kernel_c.value_and_jacobian("cryo_he_no_such_table") is None


def test_c_kernel_propagates_nan_and_rejects_a_bad_kernel_name(monkeypatch) -> None:
    from cryo_gym.properties import helium

    if helium._c_library() is None:
        pytest.skip("no C compiler")
    vals = helium.hp("c").props(float("nan"), 3.0e4)
    assert all(np.isnan(v) for v in vals.values())
    monkeypatch.setenv(helium.KERNEL_ENV, "spline")
    with pytest.raises(ValueError, match="CRYO_GYM_PROPERTY_KERNEL"):
        helium.kernel()
    with pytest.raises(ValueError, match="how must be one of"):
        helium.hp("fast")


def test_machine_flags_give_the_bits_of_the_baseline_build(monkeypatch) -> None:
    """The kernel and a graph calling it, compiled for this CPU (``codegen.machine_flags``:
    vector instructions, no fused multiply-add) and for the baseline x86-64: bitwise the
    same values, Jacobians and Hessians (inside the grids, in the linear continuation and
    beyond), so golden data and chaotic trajectories do not depend on the build."""
    from cryo_gym.numerics import codegen
    from cryo_gym.properties import helium, kernel_c

    native = helium._c_library()
    if native is None or not codegen.machine_flags():
        pytest.skip("no C compiler or no machine flags on this platform")
    monkeypatch.setattr(kernel_c, "_LIBS", dict(kernel_c._LIBS))  # the session links native
    tables = helium.kernel_tables()
    monkeypatch.setenv(codegen.NATIVE_ENV, "0")
    assert codegen.machine_flags() == []
    base = kernel_c.build(tables, codegen.find_compiler())
    assert base != native
    kernel_c._LIBS.pop(next(k for k, v in kernel_c._LIBS.items() if v == base))  # link native
    rng = np.random.default_rng(11)
    for name in tables:
        X = _table_points(name, rng, 200, 120, 1.2)
        outs = []
        for lib in (native, base):
            ev = [ca.external(f"{p}cryo_he_{name}", str(lib)) for p in ("", "jac_", "jac_jac_")]
            vj = ca.external(f"cryo_he_{name}_vj", str(lib))
            rows = []
            for x in X.T:
                y = ev[0](x)
                J = ev[1](x, y)
                H = ev[2](x, y, J)[0]
                rows.append(np.concatenate([np.asarray(v).ravel() for v in (y, J, H, *vj(x))]))
            outs.append(np.array(rows))
        assert np.array_equal(outs[0].view(np.int64), outs[1].view(np.int64)), name
    # a graph with the kernel's calls and libm's (log, exp, pow), both builds on one kernel
    P, h = ca.SX.sym("P"), ca.SX.sym("h")
    props = helium.hp("c").props(P, h)
    y = ca.vertcat(*props.values())
    f = ca.Function("machine_flags_probe", [P, h], [y, ca.jacobian(y, ca.vertcat(P, h))])
    P_s, h_s = rng.uniform(3e5, 1.8e6, 50), rng.uniform(1.5e4, 9e4, 50)
    base_f = codegen.compiled(f, True, flags=["-O1", "-fPIC", "-shared"])
    monkeypatch.setenv(codegen.NATIVE_ENV, "1")
    native_f = codegen.compiled(f, True, flags=["-O1", "-fPIC", "-shared"])
    assert codegen.machine_flags() and base_f is not f and native_f is not f
    a = [np.asarray(v) for v in native_f.map(50)(P_s, h_s)]
    b = [np.asarray(v) for v in base_f.map(50)(P_s, h_s)]
    assert all(
        np.array_equal(u.view(np.int64), w.view(np.int64)) for u, w in zip(a, b, strict=True)
    )
