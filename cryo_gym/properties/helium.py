"""Helium-4 properties from tabulated CoolProp HEOS data, as CasADi cubic B-splines.

The tables are built offline by ``scripts/build_helium_tables.py`` and loaded lazily (once)
from the package data file ``cryo_gym/data/helium_tables.npz``. CoolProp is not needed at
run time.

Coordinates are phase-following (see ``docs/properties.md``):

* HP stream (supercritical): ``(ln P, h - h(P, T_low))`` with ``T_low`` = 3.5 K.
* LP stream (vapour): ``(ln P, h - h_V(P))`` starting on the saturated-vapour line, and
  continued below it into the wet region (two-phase mixture, quality >= WET_QUALITY_MIN).

Units are SI throughout: P in Pa, T in K, h and u in J/kg, rho in kg/m3, cp and s in J/kg/K.

Every public function accepts either numbers or CasADi symbols:

* Python / numpy scalars (and 1x1 DM) -> Python ``float`` (dicts of floats).
* numpy arrays (broadcast together)    -> numpy arrays of the broadcast shape.
* CasADi ``SX`` / ``MX`` (scalars, or vectors: evaluated element-wise) -> expressions of
  the same type (SX inlined with the "c" kernel, else call nodes of ``never_inline`` MX
  Functions; derivatives up to the second order with the default "c" kernel, of any order
  with "cell" and "bspline").

The splines are evaluated by one of three kernels (``kernel()``, environment variable
``CRYO_GYM_PROPERTY_KERNEL``): "c", a compiled C kernel (``kernel_c.py``, the default when a
C compiler exists), "cell", the same cell arithmetic in CasADi MX (``kernel.py``), or
"bspline", CasADi's ``Function.bspline``; all three give the same numbers to rounding.

Outside their domain the splines continue *linearly* (C1) for one grid span, and are zero
beyond that (the B-spline's own behaviour, which every kernel reproduces). Nothing is
clipped: use ``StreamTable.margin`` (< 0 outside) to detect out-of-domain queries. The
scalar float path uses a preallocated CasADi evaluation buffer (~2 us per call) and is not
thread-safe.
"""

from __future__ import annotations

import functools
import os
import subprocess
import warnings
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

import cryo_gym.properties.kernel_c as kernel_c
from cryo_gym.numerics.codegen import find_compiler
from cryo_gym.numerics.simd_map import register_lane_calls
from cryo_gym.properties.kernel import CubicTable
from cryo_gym.properties.kernel_lanes import HeliumLaneCalls

__all__ = [
    "MOLAR_MASS",
    "PROPS_KEYS",
    "R_SPECIFIC",
    "SATURATION_KEYS",
    "WET_QUALITY_MIN",
    "LowPressureTable",
    "StreamTable",
    "hp",
    "lp",
    "metadata",
    "saturation",
    "saturation_function",
    "saturation_margin",
]

MOLAR_MASS: float = 4.0026e-3
"""Molar mass of helium-4, kg/mol."""
R_SPECIFIC: float = 8.3144621 / MOLAR_MASS
"""Specific gas constant of helium-4, J/kg/K."""

PROPS_KEYS: tuple[str, ...] = ("T", "rho", "cp", "s", "gamma", "Z")
SATURATION_KEYS: tuple[str, ...] = ("T", "rho_L", "rho_V", "h_L", "h_V", "u_L", "u_V", "s_V")

NEWTON_STEPS = 2
"""Newton corrections of h_PT / h_Ps on the forward (P, h) table (see docs/properties.md)."""
_I_T, _I_CP, _I_S = (PROPS_KEYS.index(k) for k in ("T", "cp", "s"))

WET_QUALITY_MIN = 0.5
"""Lowest vapour quality of the LP table's wet continuation (its lower domain edge)."""
WET_CP = 1.0e9
"""cp [J/kg/K] reported in the wet region, where (dh/dT)_P is infinite."""

TABLES_ENV = "CRYO_GYM_HELIUM_TABLES"
"""Environment variable that overrides the path of the npz table file."""


# --------------------------------------------------------------------------------------
# Data loading and CasADi function construction
# --------------------------------------------------------------------------------------
@functools.cache
def _data() -> dict[str, np.ndarray]:
    """Arrays of the npz table file (loaded once)."""
    override = os.environ.get(TABLES_ENV)
    if override:
        with np.load(Path(override)) as z:
            return {k: z[k] for k in z.files}
    ref = resources.files("cryo_gym").joinpath("data").joinpath("helium_tables.npz")
    with ref.open("rb") as fh, np.load(fh) as z:
        return {k: z[k] for k in z.files}


def metadata() -> dict[str, Any]:
    """Build metadata of the loaded tables (CoolProp version, timestamp, bounds, ...)."""
    out: dict[str, Any] = {}
    for key, val in _data().items():
        if key.startswith("meta/"):
            out[key[5:]] = val.item() if val.ndim == 0 else val.tolist()
    return out


_INVERSE = {"none": lambda v: v, "inv": lambda v: 1 / v, "log": ca.exp}


KERNEL_ENV = "CRYO_GYM_PROPERTY_KERNEL"
"""Environment variable choosing the table evaluation: "c", "cell" or "bspline"."""
KERNELS: tuple[str, ...] = ("c", "cell", "bspline")


def kernel() -> str:
    """The table evaluation in use, from ``CRYO_GYM_PROPERTY_KERNEL``:

    * "c" (default when a C compiler exists): the compiled kernel of ``kernel_c.py``;
    * "cell": the same cell arithmetic in CasADi MX (``kernel.CubicTable``);
    * "bspline" (default without a compiler): CasADi's generic ``Function.bspline``.

    All three evaluate the same splines (equal to rounding, tested).
    """
    name = os.environ.get(KERNEL_ENV, "").strip().lower()
    if not name:
        return "c" if _c_library() is not None else "bspline"
    if name not in KERNELS:
        raise ValueError(f"{KERNEL_ENV} must be one of {KERNELS}, got {name!r}")
    return name


def _table_names() -> list[str]:
    return sorted(k[: -len("/coeffs")] for k in _data() if k.endswith("/coeffs"))


@functools.cache
def _cubic(name: str) -> CubicTable:
    d = _data()
    coeffs = d[f"{name}/coeffs"]
    ndim = coeffs.ndim - 1
    return CubicTable(
        name,
        [d[f"{name}/knots{i}"] for i in range(ndim)],
        coeffs,
        [d[f"{name}/grid{i}"] for i in range(ndim)],
    )


def kernel_tables() -> dict[str, tuple[CubicTable, np.ndarray]]:
    """Every table of the C kernel: name -> (``CubicTable``, coefficient array), what
    ``kernel_c.build`` compiles (and what ``kernel_lanes.HeliumLaneCalls`` evaluates in
    ``simd_map``'s lane libraries)."""
    return {n: (_cubic(n), _data()[f"{n}/coeffs"]) for n in _table_names()}


@functools.cache
def _c_library() -> Path | None:
    """The compiled kernel library of all tables (built once per machine), or None
    without a C compiler or if the build fails (with a warning)."""
    cc = find_compiler()
    if cc is None:
        return None
    try:
        lib = kernel_c.build(kernel_tables(), cc)
        # the lane libraries of the batched env evaluate the kernel's calls themselves
        register_lane_calls(HeliumLaneCalls(kernel_tables))
        return lib
    except (OSError, subprocess.CalledProcessError) as err:
        warnings.warn(
            f"building the helium property kernel failed ({err}); using CasADi B-splines",
            RuntimeWarning,
            stacklevel=2,
        )
        return None


@functools.cache
def _table(name: str, how: str) -> Callable[[ca.MX], ca.MX]:
    """Spline of table ``name`` evaluated by ``how`` ("cell" or "bspline").

    The spline interpolates transformed values (e.g. 1/cp); the inverse transforms are
    applied to its outputs.
    """
    d = _data()
    coeffs = d[f"{name}/coeffs"]
    ndim = coeffs.ndim - 1
    if how == "c":
        lib = _c_library()
        if lib is None:
            raise RuntimeError("the C property kernel needs a C compiler (set CC)")
        spline = kernel_c.CKernel(name, _cubic(name), lib)
    elif how == "cell":
        spline = _cubic(name)
    else:
        knots = [d[f"{name}/knots{i}"].tolist() for i in range(ndim)]
        flat = np.moveaxis(coeffs, -1, 0).ravel(order="F").tolist()
        spline = ca.Function.bspline(name, knots, flat, [3] * ndim, coeffs.shape[-1], {})
    transforms = [str(t) for t in d[f"{name}/transforms"]]
    if all(t == "none" for t in transforms):
        return spline

    def transformed(x: ca.MX) -> ca.MX:
        y = spline(x)
        return ca.vertcat(*[_INVERSE[t](y[i]) for i, t in enumerate(transforms)])

    return transformed


def _grid_bounds(name: str, axis: int) -> tuple[float, float]:
    g = _data()[f"{name}/grid{axis}"]
    return float(g[0]), float(g[-1])


def _function(
    name: str, n_in: int, body: Callable[..., ca.MX], how: str = "bspline"
) -> ca.Function:
    """Scalar-input Function of ``body``. With the "c" kernel an SX Function (inlined into
    SX callers, so that their graphs see the kernel's external calls, whose duplicates
    ``ca.cse`` merges and whose derivatives are the kernel's own); otherwise an MX
    Function, never inlined (so that SX arguments work too)."""
    if how == "c":
        args = [ca.SX.sym(f"x{i}") for i in range(n_in)]
        return ca.Function(name, args, [body(*args)])
    args = [ca.MX.sym(f"x{i}") for i in range(n_in)]
    return ca.Function(name, args, [body(*args)], {"never_inline": True})


# --------------------------------------------------------------------------------------
# Numeric / symbolic dispatch
# --------------------------------------------------------------------------------------
_SYMBOLIC = (ca.SX, ca.MX)
_SCALARS = (float, int, np.floating, np.integer)
_FAST = frozenset((float, int, np.float64))


class _Evaluator:
    """Calls a scalar-input CasADi Function on floats, arrays or symbols."""

    def __init__(self, fun: ca.Function) -> None:
        self.fun = fun
        self.n_out = fun.size1_out(0)
        self._args = [np.zeros(1) for _ in range(fun.n_in())]
        self._res = np.zeros(self.n_out)
        self._buf, self._eval = fun.buffer()
        for i, a in enumerate(self._args):
            self._buf.set_arg(i, memoryview(a))
        self._buf.set_res(0, memoryview(self._res))

    def __call__(self, *args: Any) -> Any:
        """Return n_out floats, an (n_out, *shape) array, or n_out expressions."""
        fast = True
        for a in args:
            if type(a) not in _FAST:
                fast = False
                break
        if fast or all(isinstance(a, _SCALARS) for a in args):
            for buf, a in zip(self._args, args, strict=True):
                buf[0] = a
            self._eval()
            return self._res.tolist()
        if any(isinstance(a, _SYMBOLIC) for a in args):
            # column vectors are evaluated as rows (CasADi maps over columns)
            col = any(isinstance(a, _SYMBOLIC) and a.size2() == 1 < a.size1() for a in args)
            if col:
                args = tuple(a.T if isinstance(a, (*_SYMBOLIC, ca.DM)) else a for a in args)
            res = self.fun(*args)
            return [res[i, :].T if col else res[i, :] for i in range(self.n_out)]
        arrays = np.broadcast_arrays(*[np.asarray(a, dtype=float) for a in args])
        shape = arrays[0].shape
        if arrays[0].size == 1:
            return self(*[float(a.reshape(-1)[0]) for a in arrays])
        res = self.fun(*[ca.DM(a.reshape(1, -1)) for a in arrays])
        return np.asarray(res).reshape((self.n_out, *shape))


def _split(values: Any, keys: tuple[str, ...]) -> dict[str, Any]:
    return dict(zip(keys, values, strict=True))


def _scalar(values: Any) -> Any:
    return values[0]


def _fmin(*xs: ca.MX) -> ca.MX:
    out = xs[0]
    for x in xs[1:]:
        out = ca.fmin(out, x)
    return out


# --------------------------------------------------------------------------------------
# Saturation
# --------------------------------------------------------------------------------------
class _Saturation:
    """1-D saturation splines in ln P."""

    def __init__(self, how: str) -> None:
        self.spline = _table("sat", how)
        lo, hi = _grid_bounds("sat", 0)
        self.lnP_min, self.lnP_max = lo, hi
        self.P_min, self.P_max = float(np.exp(lo)), float(np.exp(hi))
        self.props = _Evaluator(
            _function("he_saturation", 1, lambda P: self.spline(ca.log(P)), how)
        )
        span = hi - lo

        def margin(P: ca.MX) -> ca.MX:
            lnP = ca.log(P)
            return ca.fmin((lnP - lo) / span, (hi - lnP) / span)

        self.margin = _Evaluator(_function("he_saturation_margin", 1, margin, how))


def _saturation(how: str | None = None) -> _Saturation:
    return _saturation_of(how or kernel())


@functools.cache
def _saturation_of(how: str) -> _Saturation:
    return _Saturation(how)


def saturation(P: Any) -> dict[str, Any]:
    """Saturation properties at pressure P (Pa).

    Keys: "T" (K), "rho_L", "rho_V" (kg/m3), "h_L", "h_V", "u_L", "u_V" (J/kg),
    "s_V" (J/kg/K). Valid for P in [0.5e5, 2.2e5] Pa (see ``saturation_margin``).
    """
    return _split(_saturation().props(P), SATURATION_KEYS)


def saturation_function(how: str | None = None) -> ca.Function:
    """The CasADi Function P [Pa] -> the ``SATURATION_KEYS`` properties (one vector, in that
    order) that ``saturation`` evaluates, of kernel ``how`` (default the active one), for
    callers that map or compile it themselves (the batched env's bath levels)."""
    return _saturation(how).props.fun


def saturation_margin(P: Any) -> Any:
    """Dimensionless domain margin of the saturation splines: >= 0 inside [P_min, P_max].

    min((ln P - ln P_min), (ln P_max - ln P)) / (ln P_max - ln P_min).
    """
    return _scalar(_saturation().margin(P))


# --------------------------------------------------------------------------------------
# Stream tables
# --------------------------------------------------------------------------------------
class StreamTable:
    """Single-phase helium table of one stream side ("HP" or "LP").

    Attributes:
        name: "HP" or "LP".
        P_min, P_max: pressure domain, Pa.
        functions: the underlying CasADi Functions (scalar inputs), e.g. for code generation.
    """

    name: str
    P_min: float
    P_max: float

    def __init__(self, name: str, how: str | None = None) -> None:
        self.name = name
        self.kernel = how or kernel()
        if self.kernel not in KERNELS:
            raise ValueError(f"how must be one of {KERNELS}, got {self.kernel!r}")
        self.functions: dict[str, ca.Function] = {}
        self._eval: dict[str, _Evaluator] = {}
        self._setup()
        for key, fun in self.functions.items():
            self._eval[key] = _Evaluator(fun)

    # -- table-specific definitions (overridden by LowPressureTable) --------------------
    def _setup(self) -> None:
        if self.name != "HP":
            raise ValueError("construct the stream tables with hp() and lp()")
        props = _table("hp_props", self.kernel)
        hpt = _table("hp_hPT", self.kernel)
        edges = _table("hp_edges", self.kernel)
        lo, hi = _grid_bounds("hp_props", 0)
        self.P_min, self.P_max = float(np.exp(lo)), float(np.exp(hi))
        T_low = float(_data()["meta/T_low_hp"])
        T_high = float(_data()["meta/T_high"])

        def h_edges(P: ca.MX) -> ca.MX:
            return edges(ca.log(P))

        def f_props(P: ca.MX, h: ca.MX) -> ca.MX:
            lnP = ca.log(P)
            return props(ca.vertcat(lnP, h - edges(lnP)[0]))

        def f_h_PT(P: ca.MX, T: ca.MX) -> ca.MX:
            lnP = ca.log(P)
            h_lo = edges(lnP)[0]
            h = h_lo + hpt(ca.vertcat(lnP, T))
            for _ in range(NEWTON_STEPS):
                y = props(ca.vertcat(lnP, h - h_lo))
                h = h + y[_I_CP] * (T - y[_I_T])
            return h

        self._define(lo, hi, f_props, f_h_PT, h_edges, lambda P: T_low + 0 * P, T_high)

    def _define(
        self,
        lo: float,
        hi: float,
        f_props: Callable[[ca.MX, ca.MX], ca.MX],
        f_h_PT: Callable[[ca.MX, ca.MX], ca.MX],
        h_edges: Callable[[ca.MX], ca.MX],
        f_T_min: Callable[[ca.MX], ca.MX],
        T_high: float,
    ) -> None:
        span = hi - lo
        tag = f"he_{self.name.lower()}"
        k = self.kernel

        def margin(P: ca.MX, h: ca.MX) -> ca.MX:
            lnP = ca.log(P)
            e = h_edges(P)
            dh = e[1] - e[0]
            return _fmin((lnP - lo) / span, (hi - lnP) / span, (h - e[0]) / dh, (e[1] - h) / dh)

        self.functions["props"] = _function(f"{tag}_props", 2, f_props, k)
        self.functions["h_PT"] = _function(f"{tag}_h_PT", 2, f_h_PT, k)
        self.functions["h_min"] = _function(f"{tag}_h_min", 1, lambda P: h_edges(P)[0], k)
        self.functions["h_max"] = _function(f"{tag}_h_max", 1, lambda P: h_edges(P)[1], k)
        self.functions["T_min"] = _function(f"{tag}_T_min", 1, f_T_min, k)
        self.functions["T_max"] = _function(f"{tag}_T_max", 1, lambda P: T_high + 0 * P, k)
        self.functions["margin"] = _function(f"{tag}_margin", 2, margin, k)
        sym = ca.SX if k == "c" else ca.MX
        Ps, hs = sym.sym("P"), sym.sym("h")
        rho = f_props(Ps, hs)[PROPS_KEYS.index("rho")]
        opts = {} if k == "c" else {"never_inline": True}
        self.functions["drho_dh"] = ca.Function(
            f"{tag}_drho_dh", [Ps, hs], [ca.jacobian(rho, hs)], opts
        )

    # -- public API ----------------------------------------------------------------------
    def props(self, P: Any, h: Any) -> dict[str, Any]:
        """Properties at pressure P (Pa) and specific enthalpy h (J/kg).

        Keys: "T" (K), "rho" (kg/m3), "cp" (J/kg/K), "s" (J/kg/K), "gamma" (cp/cv, -),
        "Z" (P / (rho R_SPECIFIC T), -).
        """
        return _split(self._eval["props"](P, h), PROPS_KEYS)

    def h_PT(self, P: Any, T: Any) -> Any:
        """Specific enthalpy (J/kg) at pressure P (Pa) and temperature T (K)."""
        return _scalar(self._eval["h_PT"](P, T))

    def T_min(self, P: Any) -> Any:
        """Lower temperature edge of the domain at P (K)."""
        return _scalar(self._eval["T_min"](P))

    def T_max(self, P: Any) -> Any:
        """Upper temperature edge of the domain at P (K)."""
        return _scalar(self._eval["T_max"](P))

    def h_min(self, P: Any) -> Any:
        """Lower enthalpy edge of the domain at P (J/kg), h(P, T_min(P))."""
        return _scalar(self._eval["h_min"](P))

    def h_max(self, P: Any) -> Any:
        """Upper enthalpy edge of the domain at P (J/kg), h(P, T_max(P))."""
        return _scalar(self._eval["h_max"](P))

    def drho_dh(self, P: Any, h: Any) -> Any:
        """(d rho / d h) at constant P [kg/m3 per J/kg], the derivative of the table."""
        return _scalar(self._eval["drho_dh"](P, h))

    def margin(self, P: Any, h: Any) -> Any:
        """Dimensionless domain margin: >= 0 inside the (P, h) domain, < 0 outside.

        Minimum over the four edges of distance / edge span, with the P edges measured in
        ln P and the h edges in h relative to h_max(P) - h_min(P).
        """
        return _scalar(self._eval["margin"](P, h))

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r}, P=[{self.P_min:g}, {self.P_max:g}] Pa)"


class LowPressureTable(StreamTable):
    """LP (vapour) table. Below the saturated-vapour line it continues into the wet region
    as the exact two-phase mixture of the saturation splines (lever rule), down to vapour
    quality ``WET_QUALITY_MIN`` (the lower domain edge; ``T_min`` stays T_sat)."""

    def _setup(self) -> None:
        props = _table("lp_props", self.kernel)
        hpt = _table("lp_hPT", self.kernel)
        hps = _table("lp_hPs", self.kernel)
        edges = _table("lp_edges", self.kernel)
        sat = _saturation(self.kernel).spline
        i_T, i_hV, i_sV = (SATURATION_KEYS.index(k) for k in ("T", "h_V", "s_V"))
        lo, hi = _grid_bounds("lp_props", 0)
        self.P_min, self.P_max = float(np.exp(lo)), float(np.exp(hi))
        T_high = float(_data()["meta/T_high"])

        i_hL, i_rL, i_rV = (SATURATION_KEYS.index(k) for k in ("h_L", "rho_L", "rho_V"))

        def h_edges(P: ca.MX) -> ca.MX:
            lnP = ca.log(P)
            s = sat(lnP)
            h_low = s[i_hV] - (1.0 - WET_QUALITY_MIN) * (s[i_hV] - s[i_hL])
            return ca.vertcat(h_low, edges(lnP)[0])

        def f_props(P: ca.MX, h: ca.MX) -> ca.MX:
            lnP = ca.log(P)
            s = sat(lnP)
            dry = props(ca.vertcat(lnP, h - s[i_hV]))
            # wet continuation (h below h_V): the two-phase mixture of quality x at P,
            # T = T_sat, 1/rho by the lever rule, s = s_V + (h - h_V) / T_sat (dh = T ds at
            # constant P and T); cp is infinite there (WET_CP stands for it), gamma and the
            # ideal-gas factor Z continue the saturated vapour's (gamma) and follow rho (Z)
            x = (h - s[i_hL]) / (s[i_hV] - s[i_hL])
            rho = 1.0 / (x / s[i_rV] + (1.0 - x) / s[i_rL])
            T = s[i_T]
            wet = ca.vertcat(
                T,
                rho,
                WET_CP,
                s[i_sV] + (h - s[i_hV]) / T,
                dry[PROPS_KEYS.index("gamma")],
                P / (rho * R_SPECIFIC * T),
            )
            return ca.if_else(h < s[i_hV], wet, dry)

        def f_h_PT(P: ca.MX, T: ca.MX) -> ca.MX:
            lnP = ca.log(P)
            s = sat(lnP)
            h = s[i_hV] + hpt(ca.vertcat(lnP, T - s[i_T]))
            for _ in range(NEWTON_STEPS):
                y = props(ca.vertcat(lnP, h - s[i_hV]))
                h = h + y[_I_CP] * (T - y[_I_T])
            return h

        def f_h_Ps(P: ca.MX, s_in: ca.MX) -> ca.MX:
            lnP = ca.log(P)
            s = sat(lnP)
            h = s[i_hV] + hps(ca.vertcat(lnP, s_in - s[i_sV]))
            for _ in range(NEWTON_STEPS):
                y = props(ca.vertcat(lnP, h - s[i_hV]))
                h = h + y[_I_T] * (s_in - y[_I_S])  # (dh/ds)_P = T
            # below s_V the state is wet: dh = T_sat ds along the isobar, exactly
            return ca.if_else(s_in < s[i_sV], s[i_hV] + s[i_T] * (s_in - s[i_sV]), h)

        self._define(lo, hi, f_props, f_h_PT, h_edges, lambda P: sat(ca.log(P))[i_T], T_high)
        self.functions["h_Ps"] = _function("he_lp_h_Ps", 2, f_h_Ps, self.kernel)

    def h_Ps(self, P: Any, s: Any) -> Any:
        """Specific enthalpy (J/kg) at pressure P (Pa) and specific entropy s (J/kg/K).

        Used for the isentropic turbine outlet; superheated vapour for s >= s_V(P), and the
        wet continuation (h_V - T_sat (s_V - s), exact in the dome) below it.
        """
        return _scalar(self._eval["h_Ps"](P, s))


def hp(how: str | None = None) -> StreamTable:
    """The HP-stream table (supercritical helium), built on first call; ``how``: the
    evaluation ("cell" or "bspline", default ``kernel()``)."""
    return _stream("HP", how or kernel())


def lp(how: str | None = None) -> LowPressureTable:
    """The LP-stream table (superheated vapour), built on first call; ``how`` as in
    ``hp``."""
    return _stream("LP", how or kernel())  # type: ignore[return-value]


@functools.cache
def _stream(name: str, how: str) -> StreamTable:
    if how not in KERNELS:
        raise ValueError(f"how must be one of {KERNELS}, got {how!r}")
    return StreamTable(name, how) if name == "HP" else LowPressureTable(name, how)
