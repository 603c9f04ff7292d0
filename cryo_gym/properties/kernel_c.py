"""The helium tables' cubic splines as a small compiled C kernel, exposed to CasADi.

``CubicTable`` (``kernel.py``) turns each B-spline into per-cell basis matrices and finds
the cell in closed form; in CasADi MX that costs about as much as ``Function.bspline``
because every coefficient is read through a bounds-checked parametric gather. Here the same
arithmetic is straight-line C over constant arrays: one function per table returns the m
values, their gradient and their Hessian in the table's coordinates, each only when asked
for (``res[i] != NULL``). The C source is generated from the tables (coefficients written as
exact hexadecimal floats), compiled once per machine into ``numerics.codegen.cache_dir()``
and loaded with ``casadi.external``.

Each table is three C functions in CasADi's external calling convention: the values
(``cryo_he_<table>``), their Jacobian (``jac_cryo_he_<table>``, m x n) and its Jacobian
(``jac_jac_cryo_he_<table>``, the Hessian, m n x n), which ``casadi.external`` picks up by
name, so CasADi's AD (forward, reverse, Jacobians) uses the analytic derivatives of the cell
polynomial; derivatives of third order are not provided (CasADi raises if asked). A
fourth entry, ``cryo_he_<table>_vj`` (``value_and_jacobian``), returns the values and the
Jacobian in one pass, bitwise the two calls' (the local NMPC's gradient calls it). The
property Functions built on this kernel are SX (``helium._function``), so that a caller's
SX graph holds the external calls themselves and ``ca.cse`` merges the calls of one point
(the edge spline of one pressure, shared by every property call at it). ``build``
registers the library with ``numerics.codegen`` (``register_linked_library``), so code
generated from graphs that call the kernel links it.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import casadi as ca
import numpy as np

from cryo_gym.numerics.codegen import (
    build_key,
    cache_dir,
    compile_library,
    discard,
    machine_flags,
    register_linked_library,
    text_source,
    verified,
)
from cryo_gym.properties.kernel import CubicTable, TableAxis

__all__ = [
    "COMMON_SOURCE",
    "CKernel",
    "axis_source",
    "build",
    "hex_floats",
    "libraries",
    "value_and_jacobian",
]

_LIBS: dict[str, Path] = {}
KERNEL_FLAGS = ["-O3", "-fPIC", "-shared", "-ffp-contract=off"]
"""Compiler flags of the kernel library (no fast-math: IEEE results, as the B-spline's),
with ``codegen.machine_flags`` added (the CPU's vector instructions, no fused
multiply-add: bitwise the same results, about 1.5x faster Jacobians on AVX2)."""
KERNEL_COMPILE_S_PER_MB = 2.0
"""Seconds of compilation per MB of the kernel's C (mostly constant tables, so much less
than ``codegen.COMPILE_S_PER_MB`` of code; 3.1 MB in about 6 s on a loaded 2-core machine):
the estimate of the build notice."""

COMMON_SOURCE = r"""
#include <math.h>
typedef long long int casadi_int;
typedef double casadi_real;
typedef struct {
  double lo, hi, scale, ext_lo, ext_hi, top;
  int uniform, n_cells;
  const double* rows;
  const double* nodes; /* grid nodes - lo (stretched axes) */
  const int* bucket;   /* cell of each bucket of width 1/scale (stretched axes) */
} cryo_axis;

/* local coordinate t and the row (centre, first basis index, M[16]) of the cell of x. On a
   uniform axis the cell is floor((x - lo) / d); on a stretched one a table of buckets no
   wider than the narrowest cell gives it up to one step, settled by one comparison. */
static inline __attribute__((always_inline)) const double* cryo_locate(
    const cryo_axis* a, double x, double* t) {
  int c, r;
  if (a->uniform) {
    double f = floor((x - a->lo) * a->scale);
    f = f < 0.0 ? 0.0 : (f > a->n_cells - 1 ? a->n_cells - 1 : f);
    c = (int)f;
  } else {
    double xc = x - a->lo;
    xc = xc < 0.0 ? 0.0 : (xc > a->top ? a->top : xc);
    c = a->bucket[(int)(xc * a->scale)];
    if (c < a->n_cells - 1 && xc >= a->nodes[c + 1]) ++c;
  }
  r = c + 1 + (x > a->hi) - (x < a->lo);
  *t = x - a->rows[18 * r];
  return a->rows + 18 * r;
}

/* basis values (and their first / second derivatives up to ``level``) at t */
static inline __attribute__((always_inline)) void cryo_weights(
    const double* M, double t, int level, double* w, double* dw, double* d2w) {
  int i;
  for (i = 0; i < 4; ++i) {
    w[i] = ((M[14 + i] * t + M[10 + i]) * t + M[6 + i]) * t + M[2 + i];
    if (level > 0) dw[i] = (3.0 * M[14 + i] * t + 2.0 * M[10 + i]) * t + M[6 + i];
    if (level > 1) d2w[i] = 6.0 * M[14 + i] * t + 2.0 * M[10 + i];
  }
}

/* value (level 0), gradient (1) or Hessian (2) of the m outputs at x, into out[]:
   1-D: out = d^level y / dx^level (m); 2-D level 1: [dy/dx0, dy/dx1] (2m), level 2:
   [d2/dx0dx0, d2/dx0dx1, d2/dx1dx1] (3m). Zero beyond the linear continuation, NaN for a
   NaN input. */
static inline __attribute__((always_inline)) void cryo_eval1(
    const cryo_axis* a, const double* coef, const int m, const double* x, int level,
    double* out) {
  double t, w[4], dw[4], d2w[4];
  const double *row, *wl;
  int i, k, f;
  if (x[0] != x[0]) { for (k = 0; k < m; ++k) out[k] = NAN; return; }
  if (x[0] < a->ext_lo || x[0] > a->ext_hi) { for (k = 0; k < m; ++k) out[k] = 0.0; return; }
  row = cryo_locate(a, x[0], &t);
  f = (int)row[1];
  cryo_weights(row, t, level, w, dw, d2w);
  wl = level == 0 ? w : level == 1 ? dw : d2w;
  for (k = 0; k < m; ++k) {
    double y = 0.0;
    for (i = 0; i < 4; ++i) y += wl[i] * coef[(f + i) * m + k];
    out[k] = y;
  }
}

static inline __attribute__((always_inline)) void cryo_eval2(
    const cryo_axis* a0, const cryo_axis* a1, const double* coef, const int n1, const int m,
    const double* x, int level, double* out) {
  double t0, t1, u[4], du[4], d2u[4], v[4], dv[4], d2v[4];
  const double *r0, *r1;
  int i, j, k, f0, f1, n_out = level == 0 ? m : level == 1 ? 2 * m : 3 * m;
  if (x[0] != x[0] || x[1] != x[1]) { for (k = 0; k < n_out; ++k) out[k] = NAN; return; }
  if (x[0] < a0->ext_lo || x[0] > a0->ext_hi || x[1] < a1->ext_lo || x[1] > a1->ext_hi) {
    for (k = 0; k < n_out; ++k) out[k] = 0.0;
    return;
  }
  r0 = cryo_locate(a0, x[0], &t0);
  r1 = cryo_locate(a1, x[1], &t1);
  f0 = (int)r0[1];
  f1 = (int)r1[1];
  cryo_weights(r0, t0, level, u, du, d2u);
  cryo_weights(r1, t1, level, v, dv, d2v);
  for (k = 0; k < n_out; ++k) out[k] = 0.0;
  for (i = 0; i < 4; ++i) {
    double s0[16], s1[16], s2[16];
    const double* c = coef + ((f0 + i) * n1 + f1) * m;
    for (k = 0; k < m; ++k) s0[k] = s1[k] = s2[k] = 0.0;
    for (j = 0; j < 4; ++j)
      for (k = 0; k < m; ++k) {
        double cc = c[j * m + k];
        s0[k] += v[j] * cc;
        if (level > 0) s1[k] += dv[j] * cc;
        if (level > 1) s2[k] += d2v[j] * cc;
      }
    for (k = 0; k < m; ++k) {
      if (level == 0) {
        out[k] += u[i] * s0[k];
      } else if (level == 1) {
        out[k] += du[i] * s0[k];
        out[m + k] += u[i] * s1[k];
      } else {
        out[k] += d2u[i] * s0[k];
        out[m + k] += du[i] * s1[k];
        out[2 * m + k] += u[i] * s2[k];
      }
    }
  }
}

/* the values (val, m) and the gradient (jac, as level 1 of cryo_eval1/2) in one pass: the
   cell, its weights and every coefficient read once; each number is the same sum in the
   same order as in the separate calls, so the same bits. val or jac may be NULL. */
static inline __attribute__((always_inline)) void cryo_vj1(
    const cryo_axis* a, const double* coef, const int m, const double* x, double* val,
    double* jac) {
  double t, w[4], dw[4], d2w[4];
  const double* row;
  int i, k, f;
  if (!val) { cryo_eval1(a, coef, m, x, 1, jac); return; }
  if (!jac) { cryo_eval1(a, coef, m, x, 0, val); return; }
  if (x[0] != x[0]) { for (k = 0; k < m; ++k) val[k] = jac[k] = NAN; return; }
  if (x[0] < a->ext_lo || x[0] > a->ext_hi) {
    for (k = 0; k < m; ++k) val[k] = jac[k] = 0.0;
    return;
  }
  row = cryo_locate(a, x[0], &t);
  f = (int)row[1];
  cryo_weights(row, t, 1, w, dw, d2w);
  for (k = 0; k < m; ++k) {
    double y = 0.0, dy = 0.0;
    for (i = 0; i < 4; ++i) {
      double c = coef[(f + i) * m + k];
      y += w[i] * c;
      dy += dw[i] * c;
    }
    val[k] = y;
    jac[k] = dy;
  }
}

static inline __attribute__((always_inline)) void cryo_vj2(
    const cryo_axis* a0, const cryo_axis* a1, const double* coef, const int n1, const int m,
    const double* x, double* val, double* jac) {
  double t0, t1, u[4], du[4], d2u[4], v[4], dv[4], d2v[4], y[16], d0[16], d1[16];
  const double *r0, *r1;
  int i, j, k, f0, f1;
  if (!val) { cryo_eval2(a0, a1, coef, n1, m, x, 1, jac); return; }
  if (!jac) { cryo_eval2(a0, a1, coef, n1, m, x, 0, val); return; }
  if (x[0] != x[0] || x[1] != x[1]) {
    for (k = 0; k < m; ++k) val[k] = jac[k] = jac[m + k] = NAN;
    return;
  }
  if (x[0] < a0->ext_lo || x[0] > a0->ext_hi || x[1] < a1->ext_lo || x[1] > a1->ext_hi) {
    for (k = 0; k < m; ++k) val[k] = jac[k] = jac[m + k] = 0.0;
    return;
  }
  r0 = cryo_locate(a0, x[0], &t0);
  r1 = cryo_locate(a1, x[1], &t1);
  f0 = (int)r0[1];
  f1 = (int)r1[1];
  cryo_weights(r0, t0, 1, u, du, d2u);
  cryo_weights(r1, t1, 1, v, dv, d2v);
  for (k = 0; k < m; ++k) y[k] = d0[k] = d1[k] = 0.0;
  for (i = 0; i < 4; ++i) {
    double s0[16], s1[16];
    const double* c = coef + ((f0 + i) * n1 + f1) * m;
    for (k = 0; k < m; ++k) s0[k] = s1[k] = 0.0;
    for (j = 0; j < 4; ++j)
      for (k = 0; k < m; ++k) {
        double cc = c[j * m + k];
        s0[k] += v[j] * cc;
        s1[k] += dv[j] * cc;
      }
    for (k = 0; k < m; ++k) {
      y[k] += u[i] * s0[k];
      d0[k] += du[i] * s0[k];
      d1[k] += u[i] * s1[k];
    }
  }
  for (k = 0; k < m; ++k) {
    val[k] = y[k];
    jac[k] = d0[k];
    jac[m + k] = d1[k];
  }
}
"""


def hex_floats(a: np.ndarray) -> str:
    vals = [float(v).hex() for v in np.asarray(a, dtype=float).ravel()]
    lines = [", ".join(vals[i : i + 8]) for i in range(0, len(vals), 8)]
    return ",\n  ".join(lines)


def _ints(a: np.ndarray) -> str:
    return ", ".join(str(int(v)) for v in a)


def _sparsity(n: int, m: int) -> np.ndarray:
    return np.r_[n, m, np.arange(m + 1) * n, np.tile(np.arange(n), m)]


def axis_source(sym: str, ax: TableAxis) -> str:
    n_cells = ax.n - 1
    top = ax.hi - ax.lo
    extra = ""
    if ax.beta == 0.0:
        scale = n_cells / top
        nodes = bucket = "0"
    else:
        nodes_rel = ax.grid - ax.lo
        width = float(np.min(np.diff(nodes_rel)))
        n_b = int(np.ceil(top / width)) + 1
        scale = (n_b - 1) / top  # bucket width top / (n_b - 1) <= the narrowest cell
        starts = np.arange(n_b + 1) / scale
        cells = np.clip(np.searchsorted(nodes_rel, starts, side="right") - 1, 0, n_cells - 1)
        extra = (
            f"static const double {sym}_nodes[] = {{\n  {hex_floats(nodes_rel)}\n}};\n"
            f"static const int {sym}_bucket[] = {{{_ints(cells)}}};\n"
        )
        nodes, bucket = f"{sym}_nodes", f"{sym}_bucket"
    return (
        f"static const double {sym}_rows[] = {{\n  {hex_floats(ax.rows)}\n}};\n{extra}"
        f"static const cryo_axis {sym} = {{{float(ax.lo).hex()}, {float(ax.hi).hex()}, "
        f"{float(scale).hex()}, {float(ax.ext_lo).hex()}, {float(ax.ext_hi).hex()}, "
        f"{float(top).hex()}, {int(ax.beta == 0.0)}, {n_cells}, {sym}_rows, {nodes}, "
        f"{bucket}}};\n"
    )


def _table_source(fname: str, table: CubicTable, coeffs: np.ndarray) -> str:
    sym = f"cryo_t_{table.name}"
    out = [f"static const double {sym}_coef[] = {{\n  {hex_floats(coeffs)}\n}};\n"]
    for a, ax in enumerate(table.axes):
        out.append(axis_source(f"{sym}_a{a}", ax))
    m, nd = table.m, table.ndim
    if nd == 2 and m > 16:
        raise ValueError(f"table {table.name}: the C kernel handles at most 16 outputs, got {m}")
    sp = {
        "x": _sparsity(nd, 1),
        "y": _sparsity(m, 1),
        "J": _sparsity(m, nd),
        "H": _sparsity(m * nd, nd),
        "Z": np.r_[m * nd, m, np.zeros(m + 1, dtype=int)],  # d J / d y_nominal = 0
    }
    for key, v in sp.items():
        out.append(f"static const casadi_int {sym}_{key}[] = {{{_ints(v)}}};\n")
    if nd == 1:
        ev = f"cryo_eval1(&{sym}_a0, {sym}_coef, {m}, arg[0], {{level}}, {{dst}});"
    else:
        n1 = coeffs.shape[1]
        ev = f"cryo_eval2(&{sym}_a0, &{sym}_a1, {sym}_coef, {n1}, {m}, arg[0], {{level}}, {{dst}});"
    if nd == 1:
        vj = f"cryo_vj1(&{sym}_a0, {sym}_coef, {m}, arg[0], res[0], res[1]);"
    else:
        vj = f"cryo_vj2(&{sym}_a0, &{sym}_a1, {sym}_coef, {n1}, {m}, arg[0], res[0], res[1]);"
    # the Hessian block (m nd x nd, column-major): row k + m a, column b: d2 y_k / dx_a dx_b
    if nd == 1:
        hess = f"  {ev.format(level=2, dst='res[0]')}\n"
    else:
        hess = (
            f"  double h[{3 * m}];\n  int k;\n  {ev.format(level=2, dst='h')}\n"
            f"  for (k = 0; k < {m}; ++k) {{\n"
            f"    res[0][k] = h[k]; res[0][{m} + k] = h[{m} + k];\n"
            f"    res[0][{2 * m} + k] = h[{m} + k]; res[0][{3 * m} + k] = h[{2 * m} + k];\n"
            f"  }}\n"
        )
    head = "const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem"
    unused = "  (void)iw; (void)w; (void)mem;\n"
    out.append(
        f"int {fname}_n_in(void) {{ return 1; }}\n"
        f"int {fname}_n_out(void) {{ return 1; }}\n"
        f"const casadi_int* {fname}_sparsity_in(casadi_int i) {{ (void)i; return {sym}_x; }}\n"
        f"const casadi_int* {fname}_sparsity_out(casadi_int i) {{ (void)i; return {sym}_y; }}\n"
        f"int {fname}({head}) {{\n{unused}"
        f"  if (res[0]) {ev.format(level=0, dst='res[0]')}\n  return 0;\n}}\n"
        f"int jac_{fname}_n_in(void) {{ return 2; }}\n"
        f"int jac_{fname}_n_out(void) {{ return 1; }}\n"
        f"const casadi_int* jac_{fname}_sparsity_in(casadi_int i) {{\n"
        f"  return i == 0 ? {sym}_x : {sym}_y;\n}}\n"
        f"const casadi_int* jac_{fname}_sparsity_out(casadi_int i) {{ (void)i; return {sym}_J; }}\n"
        f"int jac_{fname}({head}) {{\n{unused}"
        f"  if (res[0]) {ev.format(level=1, dst='res[0]')}\n  return 0;\n}}\n"
        f"int jac_jac_{fname}_n_in(void) {{ return 3; }}\n"
        f"int jac_jac_{fname}_n_out(void) {{ return 2; }}\n"
        f"const casadi_int* jac_jac_{fname}_sparsity_in(casadi_int i) {{\n"
        f"  return i == 0 ? {sym}_x : i == 1 ? {sym}_y : {sym}_J;\n}}\n"
        f"const casadi_int* jac_jac_{fname}_sparsity_out(casadi_int i) {{\n"
        f"  return i == 0 ? {sym}_H : {sym}_Z;\n}}\n"
        f"int jac_jac_{fname}({head}) {{\n{unused}"
        f"  if (!res[0]) return 0;\n{{\n{hess}}}\n  return 0;\n}}\n"
        f"int {fname}_vj_n_in(void) {{ return 1; }}\n"
        f"int {fname}_vj_n_out(void) {{ return 2; }}\n"
        f"const casadi_int* {fname}_vj_sparsity_in(casadi_int i) {{ (void)i; return {sym}_x; }}\n"
        f"const casadi_int* {fname}_vj_sparsity_out(casadi_int i) {{\n"
        f"  return i == 0 ? {sym}_y : {sym}_J;\n}}\n"
        f"int {fname}_vj({head}) {{\n{unused}"
        f"  if (res[0] || res[1]) {vj}\n  return 0;\n}}\n"
    )
    return "".join(out)


def build(tables: dict[str, tuple[CubicTable, np.ndarray]], compiler: str) -> Path:
    """Compile the kernel of ``tables`` (name -> (table, coefficient array)) into the
    cache, once per content (rebuilt if the cached library fails its seal,
    ``codegen.verified``); returns the library path."""
    parts = [COMMON_SOURCE]
    for name, (table, coeffs) in sorted(tables.items()):
        parts.append(_table_source(f"cryo_he_{name}", table, coeffs))
    src = "".join(parts)
    digest = hashlib.sha256((build_key(KERNEL_FLAGS, compiler) + src).encode()).hexdigest()[:16]
    lib = cache_dir() / f"cryo_he_kernel_{digest}.so"
    if not verified(lib):  # missing, or not as it was written (``codegen.verified``)
        discard(lib)
        flags = [*KERNEL_FLAGS, *machine_flags(compiler)]
        expected = len(src) / 1e6 * KERNEL_COMPILE_S_PER_MB
        compile_library(
            lib, text_source("cryo_he_kernel.c", src), flags, compiler, expected_s=expected
        )
    _LIBS[digest] = lib
    register_linked_library(lib)  # code generated from graphs that call the kernel links it
    return lib


def libraries() -> list[Path]:
    """Kernel libraries built in this process (generated code that calls them links them)."""
    return list(_LIBS.values())


_VJ: dict[str, tuple[Path, ca.Function]] = {}  # "cryo_he_<table>" -> (library, "_vj" entry)


def value_and_jacobian(name: str) -> ca.Function | None:
    """The kernel's combined entry ``cryo_he_<table>_vj``: x -> (y (m,), J (m x n)), the
    values and the Jacobian of the external ``name`` (``cryo_he_<table>``, a table of a
    ``CKernel`` built in this process) in one pass, bitwise those of ``cryo_he_<table>``
    and ``jac_cryo_he_<table>``; None for any other name. The entry is that of the one
    kernel library whose ``CKernel`` tables this process built (``CKernel`` refuses a
    second library for the same table)."""
    entry = _VJ.get(name)
    return None if entry is None else entry[1]


class CKernel:
    """A table evaluated by the compiled kernel: call with an MX vector (x_0[, x_1])."""

    def __init__(self, name: str, table: CubicTable, lib: Path) -> None:
        self.name = name
        self.m, self.ndim = table.m, table.ndim
        self.external = ca.external(f"cryo_he_{name}", str(lib))
        self.value_and_jacobian = ca.external(f"cryo_he_{name}_vj", str(lib))
        known = _VJ.setdefault(self.external.name(), (Path(lib), self.value_and_jacobian))
        if known[0] != Path(lib):
            raise RuntimeError(
                f"table {name!r}: a CKernel of {known[0]} exists in this process, not of {lib} "
                "(value_and_jacobian would mix the two libraries)"
            )

    def __call__(self, x: ca.MX) -> ca.MX:
        """The m values at x (MX): one call of the external."""
        return self.external(x)
