"""The helium tables' cubic splines as a small compiled C kernel, exposed to CasADi.

``CubicTable`` (``kernel.py``) turns each B-spline into per-cell basis matrices and finds
the cell in closed form; in CasADi MX that costs about as much as ``Function.bspline``
because every coefficient is read through a bounds-checked parametric gather. Here the same
arithmetic is straight-line C over constant arrays: one function per table returns the m
values, their gradient and their Hessian in the table's coordinates, each only when asked
for (``res[i] != NULL``). The C source is generated from the tables (coefficients written as
exact hexadecimal floats), compiled once per machine into ``codegen.cache_dir()`` and loaded
with ``casadi.external``.

CasADi differentiates it through a second-order Taylor form around the evaluation point:

    F(x) = y(x_s) + G(x_s) (x - x_s) + 1/2 (x - x_s)^T H(x_s) (x - x_s)

where y, G, H and x_s (a copy of x) are the outputs of one external call whose Jacobian is
declared structurally zero (a ``jac_`` function with empty sparsity). So F has the
kernel's value, gradient and Hessian at x (exact) without CasADi ever differentiating the
external; derivatives of third and higher order are zero. Code
generated from graphs that call the kernel links its library (``codegen`` does that).
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np

from cryo_gym.properties.kernel import CubicTable, TableAxis

__all__ = ["CKernel", "build", "libraries"]

_LIBS: dict[str, Path] = {}

_COMMON = r"""
#include <math.h>
typedef long long int casadi_int;
typedef double casadi_real;
typedef struct {
  double lo, hi, scale, k, ext_lo, ext_hi, top;
  int beta_zero, n_cells;
  const double* rows;
} cryo_axis;

/* local coordinate t and the row (centre, first basis index, M[16]) of the cell of x */
static const double* cryo_locate(const cryo_axis* a, double x, double* t) {
  double c;
  int r;
  if (a->beta_zero) {
    c = floor((x - a->lo) * a->scale);
  } else {
    double xc = x - a->lo;
    xc = xc < 0.0 ? 0.0 : (xc > a->top ? a->top : xc);
    c = floor(log1p(a->k * xc) * a->scale);
  }
  if (c < 0.0) c = 0.0;
  if (c > a->n_cells - 1) c = a->n_cells - 1;
  r = (int)c + 1 + (x > a->hi) - (x < a->lo);
  *t = x - a->rows[18 * r];
  return a->rows + 18 * r;
}

static void cryo_weights(const double* M, double t, double* w, double* dw, double* d2w) {
  int i;
  for (i = 0; i < 4; ++i) {
    w[i] = ((M[14 + i] * t + M[10 + i]) * t + M[6 + i]) * t + M[2 + i];
    dw[i] = (3.0 * M[14 + i] * t + 2.0 * M[10 + i]) * t + M[6 + i];
    d2w[i] = 6.0 * M[14 + i] * t + 2.0 * M[10 + i];
  }
}

static int cryo_fill(casadi_real** res, int n_out, const int* len, double v) {
  int o, i;
  for (o = 0; o < n_out; ++o)
    if (res[o]) for (i = 0; i < len[o]; ++i) res[o][i] = v;
  return 0;
}

/* 1-D table: res[0] y (m), res[1] dy/dx (m), res[2] d2y/dx2 (m) */
static inline __attribute__((always_inline)) int cryo_eval1(
    const cryo_axis* a, const double* coef, const int m, const casadi_real** arg,
    casadi_real** res) {
  double x = arg[0][0], t, w[4], dw[4], d2w[4];
  int len[3] = {m, m, m}, i, k, f;
  const double* row;
  if (x != x) return cryo_fill(res, 3, len, NAN);
  if (x < a->ext_lo || x > a->ext_hi) return cryo_fill(res, 3, len, 0.0);
  row = cryo_locate(a, x, &t);
  f = (int)row[1];
  cryo_weights(row, t, w, dw, d2w);
  for (k = 0; k < m; ++k) {
    double y = 0.0, g = 0.0, h = 0.0;
    for (i = 0; i < 4; ++i) {
      double c = coef[(f + i) * m + k];
      y += w[i] * c;
      g += dw[i] * c;
      h += d2w[i] * c;
    }
    if (res[0]) res[0][k] = y;
    if (res[1]) res[1][k] = g;
    if (res[2]) res[2][k] = h;
  }
  return 0;
}

/* 2-D table: res[0] y (m), res[1] gradient (m x 2, column-major), res[2] Hessian entries
   (m x 3: d2/dx0dx0, d2/dx0dx1, d2/dx1dx1); inlined with constant n1 and m */
static inline __attribute__((always_inline)) int cryo_eval2(
    const cryo_axis* a0, const cryo_axis* a1, const double* coef, const int n1, const int m,
    const casadi_real** arg, casadi_real** res) {
  double x0 = arg[0][0], x1 = arg[0][1], t0, t1;
  double u[4], du[4], d2u[4], v[4], dv[4], d2v[4];
  double y[16], g0[16], g1[16], h00[16], h01[16], h11[16];
  int len[3] = {m, 2 * m, 3 * m}, i, j, k, f0, f1;
  const double *r0, *r1;
  if (x0 != x0 || x1 != x1) return cryo_fill(res, 3, len, NAN);
  if (x0 < a0->ext_lo || x0 > a0->ext_hi || x1 < a1->ext_lo || x1 > a1->ext_hi)
    return cryo_fill(res, 3, len, 0.0);
  r0 = cryo_locate(a0, x0, &t0);
  r1 = cryo_locate(a1, x1, &t1);
  f0 = (int)r0[1];
  f1 = (int)r1[1];
  cryo_weights(r0, t0, u, du, d2u);
  cryo_weights(r1, t1, v, dv, d2v);
  for (k = 0; k < m; ++k) y[k] = g0[k] = g1[k] = h00[k] = h01[k] = h11[k] = 0.0;
  for (i = 0; i < 4; ++i) {
    double s0[16], s1[16], s2[16];
    const double* c = coef + ((f0 + i) * n1 + f1) * m;
    for (k = 0; k < m; ++k) s0[k] = s1[k] = s2[k] = 0.0;
    for (j = 0; j < 4; ++j)
      for (k = 0; k < m; ++k) {
        double cc = c[j * m + k];
        s0[k] += v[j] * cc;
        s1[k] += dv[j] * cc;
        s2[k] += d2v[j] * cc;
      }
    for (k = 0; k < m; ++k) {
      y[k] += u[i] * s0[k];
      g0[k] += du[i] * s0[k];
      g1[k] += u[i] * s1[k];
      h00[k] += d2u[i] * s0[k];
      h01[k] += du[i] * s1[k];
      h11[k] += u[i] * s2[k];
    }
  }
  for (k = 0; k < m; ++k) {
    if (res[0]) res[0][k] = y[k];
    if (res[1]) { res[1][k] = g0[k]; res[1][m + k] = g1[k]; }
    if (res[2]) { res[2][k] = h00[k]; res[2][m + k] = h01[k]; res[2][2 * m + k] = h11[k]; }
  }
  return 0;
}
"""


def _hex(a: np.ndarray) -> str:
    vals = [float(v).hex() for v in np.asarray(a, dtype=float).ravel()]
    lines = [", ".join(vals[i : i + 8]) for i in range(0, len(vals), 8)]
    return ",\n  ".join(lines)


def _ints(a: np.ndarray) -> str:
    return ", ".join(str(int(v)) for v in a)


def _sparsity(n: int, m: int) -> np.ndarray:
    return np.r_[n, m, np.arange(m + 1) * n, np.tile(np.arange(n), m)]


def _axis_source(sym: str, ax: TableAxis) -> str:
    n_cells = ax.n - 1
    if ax.beta == 0.0:
        scale, k = n_cells / (ax.hi - ax.lo), 0.0
    else:
        scale, k = n_cells / ax.beta, float(np.expm1(ax.beta) / (ax.hi - ax.lo))
    return (
        f"static const double {sym}_rows[] = {{\n  {_hex(ax.rows)}\n}};\n"
        f"static const cryo_axis {sym} = {{{float(ax.lo).hex()}, {float(ax.hi).hex()}, "
        f"{float(scale).hex()}, {float(k).hex()}, {float(ax.ext_lo).hex()}, "
        f"{float(ax.ext_hi).hex()}, {float(ax.hi - ax.lo).hex()}, {int(ax.beta == 0.0)}, "
        f"{n_cells}, {sym}_rows}};\n"
    )


def _table_source(fname: str, table: CubicTable, coeffs: np.ndarray) -> str:
    sym = f"cryo_t_{table.name}"
    out = [f"static const double {sym}_coef[] = {{\n  {_hex(coeffs)}\n}};\n"]
    for a, ax in enumerate(table.axes):
        out.append(_axis_source(f"{sym}_a{a}", ax))
    m, nd = table.m, table.ndim
    nh = nd * (nd + 1) // 2
    sp_in = _sparsity(nd, 1)
    outs = [_sparsity(m, 1), _sparsity(m, nd), _sparsity(m, nh), _sparsity(nd, 1)]
    # the Jacobian blocks of the four outputs: structurally zero (see CKernel)
    zeros = [np.r_[n, nd, np.zeros(nd + 1, dtype=int)] for n in (m, m * nd, m * nh, nd)]
    out.append(f"static const casadi_int {sym}_sin[] = {{{_ints(sp_in)}}};\n")
    for i, sp in enumerate(outs):
        out.append(f"static const casadi_int {sym}_s{i}[] = {{{_ints(sp)}}};\n")
    for i, sp in enumerate(zeros):
        out.append(f"static const casadi_int {sym}_z{i}[] = {{{_ints(sp)}}};\n")
    if nd == 1:
        call = f"cryo_eval1(&{sym}_a0, {sym}_coef, {m}, arg, res)"
    else:
        n1 = coeffs.shape[1]
        call = f"cryo_eval2(&{sym}_a0, &{sym}_a1, {sym}_coef, {n1}, {m}, arg, res)"
    sel = "i == 0 ? {p}0 : i == 1 ? {p}1 : i == 2 ? {p}2 : {p}3"
    out.append(
        f"int {fname}_n_in(void) {{ return 1; }}\n"
        f"int {fname}_n_out(void) {{ return 4; }}\n"
        f"const casadi_int* {fname}_sparsity_in(casadi_int i) {{ (void)i; return {sym}_sin; }}\n"
        f"const casadi_int* {fname}_sparsity_out(casadi_int i) {{\n"
        f"  return {sel.format(p=sym + '_s')};\n}}\n"
        f"int {fname}(const casadi_real** arg, casadi_real** res, casadi_int* iw, "
        f"casadi_real* w, int mem) {{\n  (void)iw; (void)w; (void)mem;\n"
        f"  if (res[3]) {{ int a; for (a = 0; a < {nd}; ++a) res[3][a] = arg[0][a]; }}\n"
        f"  return {call};\n}}\n"
        f"int jac_{fname}_n_in(void) {{ return 5; }}\n"
        f"int jac_{fname}_n_out(void) {{ return 4; }}\n"
        f"const casadi_int* jac_{fname}_sparsity_in(casadi_int i) {{\n"
        f"  return i == 0 ? {sym}_sin : i == 1 ? {sym}_s0 : i == 2 ? {sym}_s1 : "
        f"i == 3 ? {sym}_s2 : {sym}_s3;\n}}\n"
        f"const casadi_int* jac_{fname}_sparsity_out(casadi_int i) {{\n"
        f"  return {sel.format(p=sym + '_z')};\n}}\n"
        f"int jac_{fname}(const casadi_real** arg, casadi_real** res, casadi_int* iw, "
        f"casadi_real* w, int mem) {{\n"
        f"  (void)arg; (void)res; (void)iw; (void)w; (void)mem;\n  return 0;\n}}\n"
    )
    return "".join(out)


def build(tables: dict[str, tuple[CubicTable, np.ndarray]], compiler: str) -> Path:
    """Compile the kernel of ``tables`` (name -> (table, coefficient array)) into the
    cache, once per content; returns the library path."""
    from cryo_gym.codegen import cache_dir

    parts = [_COMMON]
    for name, (table, coeffs) in sorted(tables.items()):
        parts.append(_table_source(f"cryo_he_{name}", table, coeffs))
    src = "".join(parts)
    digest = hashlib.sha256(src.encode()).hexdigest()[:16]
    lib = cache_dir() / f"cryo_he_kernel_{digest}.so"
    if not lib.exists():
        with tempfile.TemporaryDirectory() as tmp:
            c_file = Path(tmp) / "cryo_he_kernel.c"
            c_file.write_text(src)
            tmp_lib = Path(tmp) / lib.name
            subprocess.run(
                [compiler, "-O2", "-fPIC", "-shared", str(c_file), "-o", str(tmp_lib), "-lm"],
                check=True,
                capture_output=True,
            )
            os.replace(tmp_lib, lib)
    _LIBS[digest] = lib
    return lib


def libraries() -> list[Path]:
    """Kernel libraries built in this process (generated code that calls them links them)."""
    return list(_LIBS.values())


class CKernel:
    """A table evaluated by the compiled kernel: call with an MX vector (x_0[, x_1])."""

    def __init__(self, name: str, table: CubicTable, lib: Path) -> None:
        self.name = name
        self.m, self.ndim = table.m, table.ndim
        self.external = ca.external(f"cryo_he_{name}", str(lib))

    def __call__(self, x: ca.MX) -> ca.MX:
        """The m values, as the second-order Taylor form at x_s (see module doc)."""
        y, G, H, x_s = self.external(x)
        d = x - x_s
        if self.ndim == 1:
            return y + (G + 0.5 * H * d) * d
        d0, d1 = d[0], d[1]
        quad = 0.5 * H[:, 0] * (d0 * d0) + H[:, 1] * (d0 * d1) + 0.5 * H[:, 2] * (d1 * d1)
        return y + G[:, 0] * d0 + G[:, 1] * d1 + quad
