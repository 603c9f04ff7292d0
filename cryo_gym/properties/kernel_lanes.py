"""The helium kernel's tables in lane form, for ``numerics.simd_map``'s lane libraries.

``simd_map`` translates an SX Function into C that evaluates L plants per vector
instruction; a call of the helium kernel (``cryo_he_<table>`` values, ``jac_cryo_he_<table>``
gradient, ``properties.kernel_c``) would otherwise leave the vector code for the kernel's
library once per lane. ``HeliumLaneCalls`` gives ``simd_map`` the C of the kernel's own
cell arithmetic for all L lanes of a call (every lane's cell and weights first, then the
sums over the cell's coefficients with two lanes interleaved): the same operations in the
same order on the same tables, so bitwise the kernel's numbers. It is registered with
``simd_map.register_lane_calls`` when the C kernel is built (``helium``), so the generic
translator never imports the helium model. The C is written against ``simd_map``'s lane
prelude (its vector type ``V``, the lane count ``L`` and the gather/scatter helpers).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from cryo_gym.properties.kernel_c import COMMON_SOURCE, axis_source, hex_floats

LANE_SOURCE = r"""
/* kernel_c's cryo_eval1 / cryo_eval2 (m <= 8) for the L lanes of one call: first each
   lane's cell and basis weights (cryo_locate, cryo_weights; status 1 for a NaN input, 2
   outside the linear continuation), then the sums over the cell's coefficients with the
   m outputs in one 8-wide vector, KP lanes interleaved so that their dependent add chains
   overlap. Per lane and output the same operations in the same order as cryo_eval
   (0.0 + w c, ...); level 0 values, 1 gradient, 2 both (a fused pair). */
typedef double K8 __attribute__((vector_size(64), aligned(8)));
#ifndef KP
#define KP 2
#endif
#define KRES (3 * 8 + 8)
/* column k of res[L][KRES] as a vector (one gather: not L scalar stores and a vector
   load, which would stall on the store forwarding) */
#if defined(__AVX512F__) && L == 8
#define KCOL(res, k) ((V)_mm512_i64gather_pd( \
  _mm512_set_epi64(7 * KRES, 6 * KRES, 5 * KRES, 4 * KRES, 3 * KRES, 2 * KRES, KRES, 0), \
  &(res)[0][k], 8))
#else
#define KCOL(res, k) ({ V _o; int _l; for (_l = 0; _l < L; ++_l) _o[_l] = (res)[_l][k]; _o; })
#endif

/* outputs of all lanes into the work vectors: status 1 NaN, 2 zeros; n_v values (level
   0), gradient entries (1) or values (2) to i_out; level 2 also n_g gradient entries to
   w[e], w[e + 1], ... */
static inline __attribute__((always_inline)) void kput(
    double res[L][KRES], const int* st, int n_v, int n_g, V* w, const int* i_out, int e) {
  int l, k;
  for (l = 0; l < L; ++l)
    if (st[l])
      for (k = 0; k < n_v + n_g; ++k) res[l][k] = st[l] == 1 ? NAN : 0.0;
  for (k = 0; k < n_v; ++k)
    if (i_out[k] >= 0) w[i_out[k]] = KCOL(res, k);
  for (k = 0; k < n_g; ++k) w[e + k] = KCOL(res, n_v + k);
}

static inline __attribute__((always_inline)) void kg1(
    const cryo_axis* a, const double* coef, const int m, const int level, V* w,
    const int* i_in, const int* i_out, const int e) {
  double u[L][4], du[L][4], res[L][KRES];
  int off[L], st[L], l, p, i;
  for (l = 0; l < L; ++l) {
    double x = w[i_in[0]][l], t, d2[4];
    const double* row;
    st[l] = x != x ? 1 : (x < a->ext_lo || x > a->ext_hi) ? 2 : 0;
    if (st[l]) {
      for (i = 0; i < 4; ++i) u[l][i] = du[l][i] = 0.0;
      off[l] = 0;
      continue;
    }
    row = cryo_locate(a, x, &t);
    off[l] = (int)row[1] * m;
    cryo_weights(row, t, level > 0, u[l], du[l], d2);
  }
  for (l = 0; l < L; l += KP) {
    K8 y[KP], dy[KP];
#pragma GCC unroll 8
    for (p = 0; p < KP; ++p) y[p] = dy[p] = (K8){0.};
#pragma GCC unroll 4
    for (i = 0; i < 4; ++i)
#pragma GCC unroll 8
      for (p = 0; p < KP; ++p) {
        K8 c = *(const K8*)(coef + off[l + p] + i * m);
        if (level != 1) y[p] = y[p] + u[l + p][i] * c;
        if (level > 0) dy[p] = dy[p] + du[l + p][i] * c;
      }
#pragma GCC unroll 8
    for (p = 0; p < KP; ++p) {
      if (level == 1) *(K8*)res[l + p] = dy[p];
      else *(K8*)res[l + p] = y[p];
      if (level == 2) *(K8*)(res[l + p] + m) = dy[p];
    }
  }
  kput(res, st, m, level == 2 ? m : 0, w, i_out, e);
}

static inline __attribute__((always_inline)) void kg2(
    const cryo_axis* a0, const cryo_axis* a1, const double* coef, const int n1, const int m,
    const int level, V* w, const int* i_in, const int* i_out, const int e) {
  double u[L][4], du[L][4], v[L][4], dv[L][4], res[L][KRES];
  int off[L], st[L], l, p, i, j;
  for (l = 0; l < L; ++l) {
    double x0 = w[i_in[0]][l], x1 = w[i_in[1]][l], t0, t1, d2[4];
    const double *r0, *r1;
    st[l] = x0 != x0 || x1 != x1 ? 1
      : (x0 < a0->ext_lo || x0 > a0->ext_hi || x1 < a1->ext_lo || x1 > a1->ext_hi) ? 2 : 0;
    if (st[l]) {
      for (i = 0; i < 4; ++i) u[l][i] = du[l][i] = v[l][i] = dv[l][i] = 0.0;
      off[l] = 0;
      continue;
    }
    r0 = cryo_locate(a0, x0, &t0);
    r1 = cryo_locate(a1, x1, &t1);
    off[l] = ((int)r0[1] * n1 + (int)r1[1]) * m;
    cryo_weights(r0, t0, level > 0, u[l], du[l], d2);
    cryo_weights(r1, t1, level > 0, v[l], dv[l], d2);
  }
  for (l = 0; l < L; l += KP) {
    K8 y[KP], o0[KP], o1[KP];
#pragma GCC unroll 8
    for (p = 0; p < KP; ++p) y[p] = o0[p] = o1[p] = (K8){0.};
#pragma GCC unroll 4
    for (i = 0; i < 4; ++i) {
      K8 s0[KP], s1[KP];
#pragma GCC unroll 8
      for (p = 0; p < KP; ++p) s0[p] = s1[p] = (K8){0.};
#pragma GCC unroll 4
      for (j = 0; j < 4; ++j)
#pragma GCC unroll 8
        for (p = 0; p < KP; ++p) {
          K8 cc = *(const K8*)(coef + off[l + p] + (i * n1 + j) * m);
          s0[p] = s0[p] + v[l + p][j] * cc;
          if (level > 0) s1[p] = s1[p] + dv[l + p][j] * cc;
        }
#pragma GCC unroll 8
      for (p = 0; p < KP; ++p) {
        if (level != 1) y[p] = y[p] + u[l + p][i] * s0[p];
        if (level > 0) {
          o0[p] = o0[p] + du[l + p][i] * s0[p];
          o1[p] = o1[p] + u[l + p][i] * s1[p];
        }
      }
    }
#pragma GCC unroll 8
    for (p = 0; p < KP; ++p) {
      double* r = res[l + p];
      if (level == 1) {
        *(K8*)r = o0[p];
        *(K8*)(r + m) = o1[p];
      } else {
        *(K8*)r = y[p];
      }
      if (level == 2) {
        *(K8*)(r + m) = o0[p];
        *(K8*)(r + 2 * m) = o1[p];
      }
    }
  }
  kput(res, st, level == 1 ? 2 * m : m, level == 2 ? 2 * m : 0, w, i_out, e);
}
"""


def lane_kernel_source(tables: dict, used: set[tuple[str, int]]) -> str:
    """C of the lane kernels ``kv_<table>_<level>(w, i_in, i_out, e)``: per lane, the
    property kernel's own cell arithmetic (``kernel_c``'s ``cryo_locate`` /
    ``cryo_weights`` and the sums of ``cryo_eval1`` / ``cryo_eval2``, the same operations
    in the same order on the same tables; ``LANE_SOURCE``'s ``kg1`` / ``kg2`` for m <= 8, the
    kernel's own functions lane by lane above) on the table's inputs (the first ``ndim``
    call arguments; a gradient call's nominal outputs are not read), the outputs (values,
    or the m x ndim gradient column-major; level 2: values to ``i_out``, the gradient to
    the extra work vectors from ``e``) into the work vectors. All L lanes are evaluated
    (the idle ones repeat a plant)."""
    if not used:
        return ""
    out = [COMMON_SOURCE.replace("#include <math.h>", ""), LANE_SOURCE]
    for name in sorted({t for t, _ in used}):
        table, coeffs = tables[name]
        sym = f"cryo_t_{name}"
        # 8 zeros after the last row: the 8-wide loads of a row of m <= 8 stay inside
        padded = np.r_[np.asarray(coeffs, dtype=float).ravel(), np.zeros(8)]
        out.append(f"static const double {sym}_coef[] = {{\n  {hex_floats(padded)}\n}};\n")
        for a, ax in enumerate(table.axes):
            out.append(axis_source(f"{sym}_a{a}", ax))
    for name, level in sorted(used):
        table, coeffs = tables[name]
        sym = f"cryo_t_{name}"
        m, nd = table.m, table.ndim
        head = (
            f"static __attribute__((noinline)) void kv_{name}_{level}("
            f"V* w, const int* i_in, const int* i_out, int e) {{\n"
        )
        if m <= 8:  # all lanes at once (kg1 / kg2); level 2: a fused pair
            ev = (f"kg1(&{sym}_a0, {sym}_coef, {m}, {level}, w, i_in, i_out, e);" if nd == 1
                  else f"kg2(&{sym}_a0, &{sym}_a1, {sym}_coef, {coeffs.shape[1]}, {m}, "
                  f"{level}, w, i_in, i_out, e);")  # fmt: skip
            out.append(f"{head}  {ev}\n}}\n")
            continue
        n_y = m * (nd if level else 1)
        if nd == 1:
            ev = f"cryo_eval1(&{sym}_a0, {sym}_coef, {m}, x, {level}, y);"
        else:
            n1 = coeffs.shape[1]
            ev = f"cryo_eval2(&{sym}_a0, &{sym}_a1, {sym}_coef, {n1}, {m}, x, {level}, y);"
        loads = " ".join(f"x[{a}] = w[i_in[{a}]][l];" for a in range(nd))
        out.append(
            f"{head}  double x[{nd}], y[{3 * m + 8}];\n  int l, k;\n  (void)e;\n"
            f"  for (l = 0; l < L; ++l) {{\n    {loads}\n    {ev}\n"
            f"    for (k = 0; k < {n_y}; ++k)\n"
            f"      if (i_out[k] >= 0) w[i_out[k]][l] = y[k];\n  }}\n}}\n"
        )
    return "".join(out)


class HeliumLaneCalls:
    """``simd_map.LaneCalls`` of the helium C kernel: ``tables()`` gives the kernel's
    tables (name -> (``CubicTable``, coefficient array)), read when first needed."""

    key = LANE_SOURCE

    def __init__(self, tables: Callable[[], dict]) -> None:
        self._get_tables = tables
        self._tables: dict | None = None

    @property
    def tables(self) -> dict:
        if self._tables is None:
            self._tables = self._get_tables()
        return self._tables

    def which(self, name: str) -> tuple[str, int] | None:
        """(table, derivative level) of a call of the kernel's ``cryo_he_<table>``
        (values, 0) or ``jac_cryo_he_<table>`` (gradient, 1), None for any other call."""
        for pre, level in (("jac_cryo_he_", 1), ("cryo_he_", 0)):
            if name.startswith(pre) and name[len(pre) :] in self.tables:
                return name[len(pre) :], level
        return None

    def shape(self, table: str) -> tuple[int, int]:
        """(outputs m, inputs ndim) of ``table``."""
        t = self.tables[table][0]
        return t.m, t.ndim

    def source(self, used: set[tuple[str, int]]) -> str:
        """``lane_kernel_source`` of the pairs used."""
        return lane_kernel_source(self.tables, used)
