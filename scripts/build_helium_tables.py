"""Build the helium property tables used by ``cryo_gym.properties.helium``.

Uses CoolProp's HEOS helium equation of state (Ortiz-Vega et al. 2019) point by point,
which is accurate but slow (~200 us per (P, h) flash). It is only used here, offline; the
package itself only loads the resulting ``cryo_gym/data/helium_tables.npz``.

Tables (all in SI units: Pa, K, J/kg, kg/m3, J/kg/K):

* ``hp_props``: HP stream, (ln P, dh = h - h(P, T_LOW)) -> T, rho, cp, s, gamma, Z
* ``lp_props``: LP stream, (ln P, dh = h - h_V(P))      -> T, rho, cp, s, gamma, Z
  (the splines of these two interpolate 1/cp and 1/gamma, smoother near the critical point)
* ``hp_hPT``:   (ln P, T)                  -> h - h(P, T_LOW)
* ``lp_hPT``:   (ln P, dT = T - T_sat(P))  -> h - h_V(P)
* ``lp_hPs``:   (ln P, ds = s - s_V(P))    -> h - h_V(P)
* ``hp_edges``: ln P -> h(P, T_LOW), h(P, T_HIGH)
* ``lp_edges``: ln P -> h(P, T_HIGH), s(P, T_HIGH)
* ``sat``:      ln P -> T_sat, rho_L, rho_V, h_L, h_V, u_L, u_V, s_V

For every table the raw grids and values are stored, together with the knots and
coefficients of a cubic (C2) tensor-product interpolating B-spline (not-a-knot end
conditions) fitted with scipy. The spline is extended *linearly* (C1 seam at the grid edge)
over one grid span beyond each edge, because CasADi's B-spline evaluates to zero outside its
knot range. The package feeds those knots/coefficients to ``casadi.Function.bspline``.

Usage::

    python scripts/build_helium_tables.py [--out path]
"""

from __future__ import annotations

import argparse
import datetime
import sys
import time
from collections.abc import Callable, Iterable
from pathlib import Path

import CoolProp
import numpy as np
from CoolProp import CoolProp as CoolPropLib
from scipy.interpolate import BSpline, make_interp_spline, make_lsq_spline

try:
    from tqdm import tqdm
except ImportError:  # pragma: no cover - fallback progress printer
    tqdm = None

MOLAR_MASS = 4.0026e-3  # kg/mol
R_SPECIFIC = 8.3144621 / MOLAR_MASS  # J/kg/K

T_LOW_HP = 3.5  # K, lower temperature edge of the HP table
T_HIGH = 85.0  # K, upper temperature edge of all tables

# HP lower pressure bound. HEOS is single-phase above P_c = 2.2832 bar, and the forward
# (P, h) table stays within 6e-5 K down to 2.3 bar, but the pseudo-critical cp peak (FWHM
# 1 mK at 2.3 bar, 20 mK at 2.4 bar, 80 mK at 2.6 bar) makes h(P, T) nearly discontinuous:
# below ~2.45 bar h_PT misses 0.2 % in h and 1e-3 K in T-consistency. 2.5 bar meets both.
HP_P_MIN = 2.5e5  # Pa
HP_P_MAX = 20.0e5  # Pa
LP_P_MIN = 0.5e5  # Pa
LP_P_MAX = 2.2e5  # Pa

# Grid sizes: (n_lnP, n_offset). The inverse tables (h_PT, h_Ps) only provide the start of
# Newton corrections on the forward table (done in the package), so they can be coarser.
HP_SHAPE = (31, 161)
LP_SHAPE = (61, 121)
HP_T_SHAPE = (41, 241)
LP_T_SHAPE = (31, 161)
LP_S_SHAPE = (31, 121)
N_SAT = 241  # saturation grid; (N_SAT - 1) must be a multiple of (n_lnP - 1) of LP tables

# Exponential stretching of the offset coordinate (denser at low enthalpy / temperature)
BETA_H = 3.0
BETA_T = 5.0
BETA_S = 2.5

EXTENSION = 1.0  # linear extrapolation range beyond each grid edge, in grid spans

PROPS = ("T", "rho", "cp", "s", "gamma", "Z")
SAT = ("T", "rho_L", "rho_V", "h_L", "h_V", "u_L", "u_V", "s_V")

# The spline of the props tables interpolates transformed values (the package applies the
# inverse): 1/cp and 1/gamma are far smoother than cp and gamma near the critical point.
PROPS_TRANSFORMS = ("none", "none", "inv", "none", "inv", "none")
_FORWARD = {"none": lambda v: v, "inv": lambda v: 1.0 / v, "log": np.log}

_AS = CoolPropLib.AbstractState("HEOS", "Helium")
FALLBACKS = {"Ph": 0, "Ps": 0}  # number of near-saturation fallbacks used


# --------------------------------------------------------------------------------------
# HEOS point evaluations
# --------------------------------------------------------------------------------------
def _state_values() -> list[float]:
    """T, rho, cp, s, gamma, Z of the current state of ``_AS``."""
    T = _AS.T()
    rho = _AS.rhomass()
    cp = _AS.cpmass()
    cv = _AS.cvmass()
    return [T, rho, cp, _AS.smass(), cp / cv, _AS.p() / (rho * R_SPECIFIC * T)]


def saturation_point(P: float) -> dict[str, float]:
    """Saturated liquid/vapour properties at pressure P (Pa) from HEOS."""
    _AS.update(CoolPropLib.PQ_INPUTS, P, 0.0)
    T, rho_L, h_L, u_L, s_L = _AS.T(), _AS.rhomass(), _AS.hmass(), _AS.umass(), _AS.smass()
    _AS.update(CoolPropLib.PQ_INPUTS, P, 1.0)
    return {
        "T": T,
        "rho_L": rho_L,
        "rho_V": _AS.rhomass(),
        "h_L": h_L,
        "h_V": _AS.hmass(),
        "u_L": u_L,
        "u_V": _AS.umass(),
        "s_L": s_L,
        "s_V": _AS.smass(),
    }


def saturated_vapour_state(P: float) -> list[float]:
    """Single-phase properties of the saturated vapour at P (Pa): T, rho, cp, s, gamma, Z."""
    sat = saturation_point(P)
    _AS.specify_phase(CoolPropLib.iphase_gas)
    try:
        _AS.update(CoolPropLib.DmassT_INPUTS, sat["rho_V"], sat["T"])
        return _state_values()
    finally:
        _AS.unspecify_phase()


def state_Ph(P: float, h: float) -> list[float]:
    """T, rho, cp, s, gamma, Z at (P Pa, h J/kg); robust next to the saturated-vapour line."""
    try:
        _AS.update(CoolPropLib.HmassP_INPUTS, h, P)
        if _AS.phase() != CoolPropLib.iphase_twophase:
            return _state_values()
    except ValueError:
        pass
    FALLBACKS["Ph"] += 1
    # Within ~1e-4 % of saturation the (P, h) flash can fail or land in the dome: impose
    # the single phase; on the saturated-vapour line itself use the (P, Q=1) state.
    gas = _AS.p_critical() > P
    _AS.specify_phase(CoolPropLib.iphase_gas if gas else CoolPropLib.iphase_supercritical)
    try:
        _AS.update(CoolPropLib.HmassP_INPUTS, h, P)
        return _state_values()
    except ValueError:
        if gas and abs(h / saturation_point(P)["h_V"] - 1) < 1e-5:
            return saturated_vapour_state(P)
        raise
    finally:
        _AS.unspecify_phase()


def state_PT(P: float, T: float) -> float:
    """h (J/kg) at (P Pa, T K) from HEOS."""
    _AS.update(CoolPropLib.PT_INPUTS, P, T)
    return _AS.hmass()


def state_Ps(P: float, s: float) -> float:
    """h (J/kg) at (P Pa, s J/kg/K) from HEOS (vapour side)."""
    try:
        _AS.update(CoolPropLib.PSmass_INPUTS, P, s)
        if _AS.phase() != CoolPropLib.iphase_twophase:
            return _AS.hmass()
    except ValueError:
        pass
    FALLBACKS["Ps"] += 1
    sat = saturation_point(P)
    if abs(s - sat["s_V"]) < 1e-6 * max(1.0, abs(sat["s_V"])):
        return sat["h_V"]
    _AS.specify_phase(CoolPropLib.iphase_gas)
    try:
        _AS.update(CoolPropLib.PSmass_INPUTS, P, s)
        return _AS.hmass()
    finally:
        _AS.unspecify_phase()


# --------------------------------------------------------------------------------------
# Grids and B-spline fitting
# --------------------------------------------------------------------------------------
def stretched_grid(upper: float, n: int, beta: float) -> np.ndarray:
    """Grid on [0, upper] with n points, exponentially denser near 0 (beta=0: uniform)."""
    xi = np.linspace(0.0, 1.0, n)
    if beta == 0.0:
        return upper * xi
    return upper * np.expm1(beta * xi) / np.expm1(beta)


def log_grid(p_min: float, p_max: float, n: int) -> np.ndarray:
    """ln P grid, uniform, n points on [ln p_min, ln p_max]."""
    return np.linspace(np.log(p_min), np.log(p_max), n)


def _extension_matrix(t: np.ndarray, k: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Knots and matrix mapping clamped-spline coefficients to linearly extended ones.

    The extended spline equals the original on [a, b] and continues linearly (value and
    slope of the end point) on [a - L, a] and [b, b + L], L = EXTENSION * (b - a).
    """
    n = len(t) - k - 1
    a, b = t[k], t[n]
    span = EXTENSION * (b - a)
    t_new = np.r_[[a - span] * (k + 1), [a] * (k - 1), t[k + 1 : n], [b] * (k - 1)]
    t_new = np.r_[t_new, [b + span] * (k + 1)]
    breaks = np.unique(t_new)
    xs = np.concatenate(
        [np.linspace(lo, hi, 2 * k + 2) for lo, hi in zip(breaks[:-1], breaks[1:], strict=True)]
    )
    basis = BSpline(t, np.eye(n), k, extrapolate=True)
    dbasis = basis.derivative()
    ys = basis(np.clip(xs, a, b))
    left, right = xs < a, xs > b
    ys[left] += dbasis(a)[None, :] * (xs[left] - a)[:, None]
    ys[right] += dbasis(b)[None, :] * (xs[right] - b)[:, None]
    fit = make_lsq_spline(xs, ys, t_new, k=k)
    err = np.max(np.abs(fit(xs) - ys))
    if err > 1e-9:
        raise RuntimeError(f"spline extension not exact (max error {err:g})")
    return t_new, fit.c


def fit_bspline(grids: Iterable[np.ndarray], values: np.ndarray) -> tuple[list, np.ndarray]:
    """Interpolating cubic tensor B-spline, linearly extended; returns (knots, coeffs).

    ``values`` has shape (n_0, ..., n_{d-1}, m); coeffs has the same layout.
    """
    coeffs = np.asarray(values, dtype=float)
    knots = []
    for axis, grid in enumerate(grids):
        spl = make_interp_spline(grid, coeffs, k=3, axis=axis)
        c = np.moveaxis(spl.c, 0, axis)
        t_new, mat = _extension_matrix(spl.t)
        coeffs = np.moveaxis(np.tensordot(mat, c, axes=(1, axis)), 0, axis)
        knots.append(t_new)
    return knots, coeffs


# --------------------------------------------------------------------------------------
# Table builders
# --------------------------------------------------------------------------------------
def _progress(iterable: Iterable, desc: str, total: int) -> Iterable:
    if tqdm is not None:
        return tqdm(iterable, desc=desc, total=total, file=sys.stdout, leave=True)

    def gen():
        t0 = time.perf_counter()
        for i, item in enumerate(iterable):
            if i % max(1, total // 10) == 0:
                print(f"  {desc}: {i}/{total}  ({time.perf_counter() - t0:.1f} s)", flush=True)
            yield item
        print(f"  {desc}: done ({time.perf_counter() - t0:.1f} s)", flush=True)

    return gen()


def _table_2d(
    desc: str,
    lnP: np.ndarray,
    offset: np.ndarray,
    point: Callable[[int, float, float], list[float] | float],
) -> np.ndarray:
    """Evaluate ``point(i, P, y)`` on the grid (P = exp(lnP[i]))."""
    out = []
    for i in _progress(range(len(lnP)), desc, len(lnP)):
        P = float(np.exp(lnP[i]))
        out.append([point(i, P, float(y)) for y in offset])
    return np.asarray(out, dtype=float)


def build(out: Path) -> dict[str, np.ndarray]:
    """Build all tables and write them to ``out`` (npz). Returns the stored arrays."""
    t_start = time.perf_counter()
    data: dict[str, np.ndarray] = {}

    def store(
        name: str,
        grids: list[np.ndarray],
        values: np.ndarray,
        names: tuple,
        transforms: tuple | None = None,
    ) -> None:
        if values.ndim == len(grids):
            values = values[..., None]
        transforms = transforms or ("none",) * values.shape[-1]
        fitted = np.stack([_FORWARD[t](values[..., i]) for i, t in enumerate(transforms)], axis=-1)
        knots, coeffs = fit_bspline(grids, fitted)
        data[f"{name}/transforms"] = np.array(transforms)
        for i, g in enumerate(grids):
            data[f"{name}/grid{i}"] = g
            data[f"{name}/knots{i}"] = knots[i]
        data[f"{name}/values"] = values
        data[f"{name}/coeffs"] = coeffs
        data[f"{name}/names"] = np.array(names)

    # ---- saturation (1-D) -------------------------------------------------------------
    lnP_sat = log_grid(LP_P_MIN, LP_P_MAX, N_SAT)
    sat = [saturation_point(float(np.exp(x))) for x in _progress(lnP_sat, "saturation", N_SAT)]
    sat_vals = np.array([[s[k] for k in SAT] for s in sat])
    store("sat", [lnP_sat], sat_vals, SAT)

    # ---- HP -----------------------------------------------------------------------------
    lnP_hp = log_grid(HP_P_MIN, HP_P_MAX, HP_SHAPE[0])
    h_lo = np.array([state_PT(float(np.exp(x)), T_LOW_HP) for x in lnP_hp])
    h_hi = np.array([state_PT(float(np.exp(x)), T_HIGH) for x in lnP_hp])
    store("hp_edges", [lnP_hp], np.stack([h_lo, h_hi], axis=-1), ("h_min", "h_max"))
    dh_hp = stretched_grid(float(np.max(h_hi - h_lo)), HP_SHAPE[1], BETA_H)
    vals = _table_2d("HP props", lnP_hp, dh_hp, lambda i, P, y: state_Ph(P, h_lo[i] + y))
    store("hp_props", [lnP_hp, dh_hp], vals, PROPS, PROPS_TRANSFORMS)

    lnP_hpT = log_grid(HP_P_MIN, HP_P_MAX, HP_T_SHAPE[0])
    T_hp = T_LOW_HP + stretched_grid(T_HIGH - T_LOW_HP, HP_T_SHAPE[1], BETA_T)
    # h(P, T) - h(P, T_LOW): T_LOW itself is the first grid point (offset 0 exactly)
    vals = _table_2d(
        "HP h(P,T)",
        lnP_hpT,
        T_hp,
        lambda i, P, T: state_PT(P, T) - state_PT(P, T_LOW_HP) if T > T_LOW_HP else 0.0,
    )
    store("hp_hPT", [lnP_hpT, T_hp], vals, ("dh",))

    # ---- LP -----------------------------------------------------------------------------
    lnP_lp = log_grid(LP_P_MIN, LP_P_MAX, LP_SHAPE[0])
    for shape in (LP_SHAPE, LP_T_SHAPE, LP_S_SHAPE):
        if (N_SAT - 1) % (shape[0] - 1):
            raise ValueError("saturation grid must contain the LP pressure nodes")
    sat_at = [saturation_point(float(np.exp(x))) for x in lnP_lp]
    h85 = []
    s85 = []
    for x in lnP_lp:
        _AS.update(CoolPropLib.PT_INPUTS, float(np.exp(x)), T_HIGH)
        h85.append(_AS.hmass())
        s85.append(_AS.smass())
    h85 = np.array(h85)
    s85 = np.array(s85)
    store("lp_edges", [lnP_lp], np.stack([h85, s85], axis=-1), ("h_max", "s_max"))
    hV = np.array([sp["h_V"] for sp in sat_at])
    sV = np.array([sp["s_V"] for sp in sat_at])
    TV = np.array([sp["T"] for sp in sat_at])
    dh_lp = stretched_grid(float(np.max(h85 - hV)), LP_SHAPE[1], BETA_H)

    def lp_point(i: int, P: float, y: float) -> list[float]:
        if y == 0.0:
            return saturated_vapour_state(P)
        return state_Ph(P, hV[i] + y)

    vals = _table_2d("LP props", lnP_lp, dh_lp, lp_point)
    store("lp_props", [lnP_lp, dh_lp], vals, PROPS, PROPS_TRANSFORMS)

    lnP_lpT = log_grid(LP_P_MIN, LP_P_MAX, LP_T_SHAPE[0])
    dT_lp = stretched_grid(float(T_HIGH - np.min(TV)), LP_T_SHAPE[1], BETA_T)

    def lpT_point(i: int, P: float, y: float) -> float:
        sp = saturation_point(P)
        if y == 0.0:
            return 0.0
        _AS.specify_phase(CoolPropLib.iphase_gas)
        try:
            _AS.update(CoolPropLib.PT_INPUTS, P, sp["T"] + y)
            return _AS.hmass() - sp["h_V"]
        finally:
            _AS.unspecify_phase()

    vals = _table_2d("LP h(P,T)", lnP_lpT, dT_lp, lpT_point)
    store("lp_hPT", [lnP_lpT, dT_lp], vals, ("dh",))

    lnP_lps = log_grid(LP_P_MIN, LP_P_MAX, LP_S_SHAPE[0])
    ds_lp = stretched_grid(float(np.max(s85 - sV)), LP_S_SHAPE[1], BETA_S)

    def lps_point(i: int, P: float, y: float) -> float:
        sp = saturation_point(P)
        if y == 0.0:
            return 0.0
        return state_Ps(P, sp["s_V"] + y) - sp["h_V"]

    vals = _table_2d("LP h(P,s)", lnP_lps, ds_lp, lps_point)
    store("lp_hPs", [lnP_lps, ds_lp], vals, ("dh",))

    # ---- metadata -----------------------------------------------------------------------
    data["meta/coolprop_version"] = np.array(CoolProp.__version__)
    data["meta/backend"] = np.array("HEOS::Helium")
    data["meta/build_timestamp"] = np.array(
        datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    )
    data["meta/R_specific"] = np.array(R_SPECIFIC)
    data["meta/molar_mass"] = np.array(MOLAR_MASS)
    data["meta/T_low_hp"] = np.array(T_LOW_HP)
    data["meta/T_high"] = np.array(T_HIGH)
    data["meta/hp_P_bounds"] = np.array([HP_P_MIN, HP_P_MAX])
    data["meta/lp_P_bounds"] = np.array([LP_P_MIN, LP_P_MAX])
    data["meta/sat_P_bounds"] = np.array([LP_P_MIN, LP_P_MAX])
    data["meta/extension"] = np.array(EXTENSION)

    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out, **data)
    size = out.stat().st_size
    print(f"near-saturation fallbacks: {FALLBACKS}")
    print(f"wrote {out} ({size / 1024:.0f} kB) in {time.perf_counter() - t_start:.1f} s")
    return data


def main(argv: list[str] | None = None) -> None:
    """Command-line entry point."""
    default = Path(__file__).resolve().parents[1] / "cryo_gym" / "data" / "helium_tables.npz"
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=default, help=f"output npz (default {default})")
    args = parser.parse_args(argv)
    build(args.out)


if __name__ == "__main__":
    main()
