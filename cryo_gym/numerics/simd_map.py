"""Lane-parallel (SIMD) C for ``Function.map``: K evaluations of one SX Function, L lanes
(plants) per vector instruction.

``f.map(n, "serial")`` is a C loop calling f's scalar code n times. ``simd_map(f, n)``
translates the SX instruction list of ``f`` (``Function.instruction_*``, as
``site_jacobian._replay`` walks it) into C in which every work variable is a vector of L
doubles (GCC vector extensions, ``LANES`` = 8: one AVX-512 register), so that each
instruction is evaluated for L plants at once. The result is compiled once per machine
into ``codegen.cache_dir()`` and loaded with ``casadi.external``, with exactly the
signature of ``f.map(n)``: input / output i is dense (rows_i, n cols_i), column-major,
plant j's block at columns [j cols_i, (j + 1) cols_i); the last block of L lanes is
partial when n % L != 0 (its idle lanes repeat the last plant and are not written).

Bitwise the numbers of the serial map (CasADi's own generated C, ``codegen.OPT_FLAGS``):
per lane the same IEEE operations in the same order. + - * / (and sq, twice, inv as CasADi
writes them: x*x, 2.*x, 1./x), negation, fabs, comparisons and logic (1.0 / 0.0),
if_else_zero (x ? y : 0) and sign are exact in vector form; sqrt is the correctly rounded
vector square root; fmin / fmax are glibc x86_64's (``minsd`` / ``maxsd`` for ordered
pairs, the other argument for one quiet NaN, x + y otherwise) in vector form there, the
libm call per lane elsewhere; every other function CasADi generates as a libm call (log,
exp, expm1, pow, floor, ...) is called per lane, the same libm function (vector libm
versions such as libmvec's are not bitwise the scalar ones).
No -ffast-math and -ffp-contract=off (an FMA contraction would change bits); -O3 plus
``codegen.machine_flags()`` (-march=native on x86-64 unless ``CRYO_GYM_NATIVE=0``, which
builds the same C for the baseline instruction set: same numbers, slower), part of the
cache key as for every library (``codegen.build_key``); not -fno-math-errno (GCC then
treats fmin / fmax as commutative and swaps their arguments). fmin / fmax of two zeros of
opposite sign is the one case where the sign of the result is not pinned down: IEEE leaves
it open and GCC may swap the arguments of the libm call in CasADi's code too. The other is
the sign bit of the NaN that two NaN operands of a commutative operation give (x86 returns
the first operand's NaN; GCC may swap the operands, in CasADi's code as here): a plant
whose step went NaN may get NaNs of the other sign; every number that is not a NaN is
bitwise equal.

Calls (OP_CALL) that a registered ``LaneCalls`` handles (``register_lane_calls``; the
helium kernel registers its values and gradients ``cryo_he_<table>``,
``jac_cryo_he_<table>`` through ``properties.kernel_lanes`` when it is built) are evaluated
in the lane library with the provider's lane C (the kernel's own cell arithmetic for all
lanes of a call, the outputs gathered into the work vectors; a value call and a later
gradient call at the same point at once, ``_fused_pairs``); any other call of an external
Function (e.g. the kernel's Hessian entry) calls it lane by lane, its library linked as
``codegen`` links it. This module knows nothing of helium.

If a Function holds an operation or a call this translator does not handle, or the C
compiler is missing or fails, ``simd_map`` warns and returns the serial map of the
fallback Function (the compiled scalar one).
"""

from __future__ import annotations

import hashlib
import subprocess
import warnings
from pathlib import Path
from typing import Any, Protocol

import casadi as ca

from cryo_gym.numerics.codegen import (
    cache_dir,
    compile_library,
    discard,
    find_compiler,
    function_key,
    jit_enabled,
    library_key,
    linked_kernels,
    load_external,
    machine_flags,
    text_source,
    verified,
)

__all__ = [
    "LANES",
    "SIMD_FLAGS",
    "TRANSLATOR_VERSION",
    "LaneCalls",
    "lane_calls",
    "register_lane_calls",
    "simd_map",
    "translate",
]

LANES = 8
"""Doubles per vector (8: one AVX-512 register; the compiler splits it on narrower units)."""
TRANSLATOR_VERSION = 7
"""Version of the generated C, part of every lane library's cache key (with this module's
own source digest): a change of the C rebuilds the libraries."""
SIMD_FLAGS = ["-O3", "-fPIC", "-shared", "-ffp-contract=off"]
"""Compiler flags of the lane libraries (``codegen.machine_flags()`` are added): no
fast-math, no FMA contraction (bitwise the scalar code's IEEE results; -O3 only adds loop and
inlining transformations, 3-4 % faster than -O2 here, -O1 4x slower). Not -fno-math-errno:
with it GCC treats fmin / fmax as commutative and swaps their arguments, which changes the
sign of fmin(0, -0)."""
SIMD_COMPILE_S = (1.5, 4.5e-4)
"""Compile time of a lane library [s]: a + b x (instructions of the Function), for the build
notice (``codegen.compile_library``); its C is mostly the lane kernels' tables, so its size
says little (the batched env's fresh step, 35k instructions: 12 s on an idle 2-core machine;
its y, 3k instructions in 2.9 MB of C: 1.6 s)."""
_LANE_CHOICES = (2, 4, 8, 16, 32, 64)
"""Lane counts the generated C handles (GCC vectors are powers of two; the kernels
interleave two lanes)."""
_SOURCE_DIGEST = hashlib.sha256(Path(__file__).read_bytes()).hexdigest()
"""This module's own source, part of every cache key: a change of the generated C rebuilds
the libraries even where ``TRANSLATOR_VERSION`` was not bumped."""
CHUNK = 1500
"""Instructions per generated C function (keeps the compile time linear)."""

# CasADi's generated C of the operations that are plain C arithmetic on doubles (a, b the
# arguments): the same expressions on vectors give the same IEEE results lane by lane.
_ARITH = {
    ca.OP_ADD: "{a} + {b}",
    ca.OP_SUB: "{a} - {b}",
    ca.OP_MUL: "{a} * {b}",
    ca.OP_DIV: "{a} / {b}",
    ca.OP_NEG: "-{a}",
    ca.OP_SQ: "{a} * {a}",
    ca.OP_TWICE: "2. * {a}",
    ca.OP_INV: "1. / {a}",
    ca.OP_ASSIGN: "{a}",
    ca.OP_LT: "B({a} < {b})",
    ca.OP_LE: "B({a} <= {b})",
    ca.OP_EQ: "B({a} == {b})",
    ca.OP_NE: "B({a} != {b})",
    ca.OP_NOT: "B({a} == 0.)",
    ca.OP_AND: "B(({a} != 0.) & ({b} != 0.))",
    ca.OP_OR: "B(({a} != 0.) | ({b} != 0.))",
    ca.OP_IF_ELSE_ZERO: "IFZ({a}, {b})",
    ca.OP_FABS: "FABS({a})",
    ca.OP_SIGN: "SIGN({a})",
    ca.OP_SQRT: "VSQRT({a})",
}
_UNARY = {
    ca.OP_NEG, ca.OP_SQ, ca.OP_TWICE, ca.OP_INV, ca.OP_ASSIGN, ca.OP_NOT, ca.OP_FABS,
    ca.OP_SIGN, ca.OP_SQRT,
}  # fmt: skip
# operations CasADi generates as a call of a libm function (casadi_fmin etc. are fmin...)
_LIBM1 = {
    ca.OP_EXP: "exp", ca.OP_LOG: "log", ca.OP_EXPM1: "expm1", ca.OP_LOG1P: "log1p",
    ca.OP_SIN: "sin", ca.OP_COS: "cos", ca.OP_TAN: "tan", ca.OP_ASIN: "asin",
    ca.OP_ACOS: "acos", ca.OP_ATAN: "atan", ca.OP_SINH: "sinh", ca.OP_COSH: "cosh",
    ca.OP_TANH: "tanh", ca.OP_ASINH: "asinh", ca.OP_ACOSH: "acosh", ca.OP_ATANH: "atanh",
    ca.OP_FLOOR: "floor", ca.OP_CEIL: "ceil", ca.OP_ERF: "erf",
}  # fmt: skip
_LIBM2 = {
    ca.OP_POW: "pow", ca.OP_CONSTPOW: "pow", ca.OP_FMIN: "FMIN", ca.OP_FMAX: "FMAX",
    ca.OP_ATAN2: "atan2", ca.OP_FMOD: "fmod", ca.OP_COPYSIGN: "copysign",
}  # fmt: skip


def _prelude(lanes: int) -> str:
    ones = ",".join(["c"] * lanes)
    return f"""
#include <math.h>
#include <string.h>
typedef long long int casadi_int;
typedef double casadi_real;
#define L {lanes}
typedef double V __attribute__((vector_size({8 * lanes})));
typedef long long M __attribute__((vector_size({8 * lanes})));
typedef int (*cfun)(const casadi_real**, casadi_real**, casadi_int*, casadi_real*, int);
#define S(c) ((V){{{ones}}})
#define MS(c) ((M){{{ones}}})
/* a comparison's lane mask (-1 / 0) as 1.0 / 0.0 */
#define B(m) ((V)((M)(m) & MS(0x3ff0000000000000LL)))
/* x ? y : 0 (x NaN counts as true, as in C) */
#define IFZ(x, y) ((V)((M)((x) != 0.) & (M)(y)))
#define FABS(x) ((V)((M)(x) & MS(0x7fffffffffffffffLL)))
/* casadi_sign: x < 0 ? -1 : x > 0 ? 1 : x */
#define SIGN(x) ({{ V _x = (x); M _n = (M)(_x < 0.), _p = (M)(_x > 0.); \\
  (V)((_n & MS(0xbff0000000000000LL)) | (_p & MS(0x3ff0000000000000LL)) \\
      | (~(_n | _p) & (M)_x)); }})
#if defined(__AVX512F__) && L == 8
#include <immintrin.h>
#define VSQRT(x) ((V)_mm512_sqrt_pd((__m512d)(x)))
#elif defined(__AVX512F__) && L % 8 == 0
#include <immintrin.h>
#define VSQRT(x) ({{ V _x = (x), _r; int _c; \
  for (_c = 0; _c < L; _c += 8) {{ __m512d _v; memcpy(&_v, (double*)&_x + _c, 64); \
    _v = _mm512_sqrt_pd(_v); memcpy((double*)&_r + _c, &_v, 64); }} _r; }})
#else
#define VSQRT(x) ({{ V _x = (x), _r; int _l; \\
  for (_l = 0; _l < L; ++_l) _r[_l] = sqrt(_x[_l]); _r; }})
#endif
/* fmin / fmax as glibc's x86_64 ones (s_fmin.S: ucomisd, minsd / maxsd; one NaN
   argument: the other if the NaN is quiet, else x + y; both NaN: x + y) on whole vectors:
   x < y ? x : y (x > y ? x : y) for ordered pairs, the NaN cases blended in. Elsewhere
   the libm call per lane. */
#if defined(__x86_64__) && defined(__GLIBC__)
#define FMM(op, x, y) ({{ V _x = (x), _y = (y); \
  M _c = (M)(_x op _y), _xn = (M)(_x != _x), _yn = (M)(_y != _y); \
  M _qx = ((M)_x & MS(0x0008000000000000LL)) != 0, _qy = ((M)_y & MS(0x0008000000000000LL)) != 0; \
  M _k = _yn & ~_xn & _qy, _s = (_xn & _yn) | (_xn & ~_qx) | (_yn & ~_qy); \
  M _r = (_c & (M)_x) | (~_c & (M)_y); \
  _r = (_k & (M)_x) | (~_k & _r); \
  (V)((_s & (M)(_x + _y)) | (~_s & _r)); }})
#define FMIN_(x, y) FMM(<, x, y)
#define FMAX_(x, y) FMM(>, x, y)
#else
#define FMIN_(x, y) F2(fmin, x, y)
#define FMAX_(x, y) F2(fmax, x, y)
#endif
/* a libm function per lane; the L results read back by one gather (a vector load of
   them would wait for the L scalar stores: no store forwarding) */
#if defined(__AVX512F__) && L == 8
#define VRD(r) ((V)_mm512_i64gather_pd(_mm512_set_epi64(7, 6, 5, 4, 3, 2, 1, 0), (r), 8))
#else
#define VRD(r) ({{ V _v; memcpy(&_v, (r), sizeof(V)); _v; }})
#endif
#define F1(f, x) ({{ V _x = (x); double _r[L]; int _l; \\
  for (_l = 0; _l < L; ++_l) _r[_l] = f(_x[_l]); VRD(_r); }})
#define F2(f, x, y) ({{ V _x = (x), _y = (y); double _r[L]; int _l; \\
  for (_l = 0; _l < L; ++_l) _r[_l] = f(_x[_l], _y[_l]); VRD(_r); }})

/* lanes of p[0], p[stride], ... (nl plants; the idle lanes repeat the last one) */
static inline V ld(const double* p, long stride, int nl) {{
#if defined(__AVX512F__) && defined(__AVX512DQ__) && L == 8  /* one gather */
  __m512i l = _mm512_set_epi64(7, 6, 5, 4, 3, 2, 1, 0);
  l = _mm512_min_epi64(l, _mm512_set1_epi64(nl - 1));
  return (V)_mm512_i64gather_pd(_mm512_mullo_epi64(l, _mm512_set1_epi64(stride)), p, 8);
#else
  V r; int l;
  for (l = 0; l < L; ++l) r[l] = p[(l < nl ? l : nl - 1) * stride];
  return r;
#endif
}}
static inline void st(double* p, long stride, V x, int nl) {{
  int l;
  for (l = 0; l < nl; ++l) p[l * stride] = x[l];
}}

/* one call of the scalar Function f per lane: inputs from the work vectors i_in (flat
   over f's inputs, n_x nonzeros; -1 a zero), outputs to i_out (-1: not used); the idle
   lanes get lane 0's outputs */
static int lane_call(cfun f, int n_arg, const int* nz_in, int n_res, const int* nz_out,
                     int n_x, const int* i_in, int n_y, const int* i_out, V* w, int nl) {{
  double x[256], y[1024], wk[1024];
  casadi_int iwk[256];
  const double* a[16];
  double* r[16];
  int l, k, o;
  for (k = 0, o = 0; k < n_arg; o += nz_in[k++]) a[k] = x + o;
  for (k = 0, o = 0; k < n_res; o += nz_out[k++]) r[k] = y + o;
  for (l = 0; l < nl; ++l) {{
    for (k = 0; k < n_x; ++k) x[k] = i_in[k] >= 0 ? w[i_in[k]][l] : 0.;
    if (f(a, r, iwk, wk, 0)) return 1;
    for (k = 0; k < n_y; ++k)
      if (i_out[k] >= 0) w[i_out[k]][l] = y[k];
  }}
  for (k = 0; k < n_y; ++k)
    if (i_out[k] >= 0)
      for (l = nl; l < L; ++l) w[i_out[k]][l] = w[i_out[k]][0];
  return 0;
}}
"""


def _c(x: float) -> str:
    """A double as an exact C literal."""
    if x != x:
        return "NAN"
    if x in (float("inf"), float("-inf")):
        return "INFINITY" if x > 0 else "(-INFINITY)"
    return float(x).hex()


_MAX = {"x": 256, "y": 1024, "arg": 16, "iw": 256, "w": 1024}


def translate(
    f: ca.Function, prefix: str, lanes: int = LANES, calls: LaneCalls | None = None
) -> tuple[str, list[str]]:
    """C source of the lane evaluation of the SX Function ``f``: exports
    ``int {prefix}_eval(const double** arg, double** res, long long n, void* work)``
    (arguments and results laid out as ``f.map(n)``'s, ``work`` at least
    ``{prefix}_work_bytes()`` bytes, aligned to 64) and returns (source, names of the
    external Functions it calls through their library). ``calls`` (a ``LaneCalls``, e.g.
    the helium kernel's): the calls it handles are evaluated in this library, lane by lane
    in vector form (its ``source``); other calls go to the external.
    Raises NotImplementedError for an operation or a call it does not handle."""
    if not f.is_a("SXFunction"):
        raise NotImplementedError(f"{f.name()}: an SX Function is needed, got {f.class_name()}")
    for i in range(f.n_in()):
        if f.sparsity_in(i).nnz() != f.sparsity_in(i).numel():
            raise NotImplementedError(f"{f.name()}: input {i} is not dense")
    for i in range(f.n_out()):
        if f.sparsity_out(i).nnz() != f.sparsity_out(i).numel():
            raise NotImplementedError(f"{f.name()}: output {i} is not dense")
    sx = None
    nnz_in = [f.nnz_in(i) for i in range(f.n_in())]
    nnz_out = [f.nnz_out(i) for i in range(f.n_out())]
    callees: dict[str, ca.Function] = {}
    used_k: set[tuple[str, int]] = set()
    statics: list[str] = []
    body: list[str] = []
    n_calls = 0
    sx = (
        f.instructions_sx()
        if any(f.instruction_id(k) == ca.OP_CALL for k in range(f.n_instructions()))
        else None
    )
    pairs, extra_of, n_extra = _fused_pairs(f, sx, calls)
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        i_in, i_out = f.instruction_input(k), f.instruction_output(k)
        if op == ca.OP_INPUT:
            i, nz = i_in
            body.append(
                f"w[{i_out[0]}] = arg[{i}] ? ld(arg[{i}] + b * {nnz_in[i]} + {nz}, "
                f"{nnz_in[i]}, nl) : S(0.);"
            )
        elif op == ca.OP_OUTPUT:
            i, nz = i_out
            body.append(f"if (res[{i}]) st(res[{i}] + b * {nnz_out[i]} + {nz}, {nnz_out[i]}, "
                        f"w[{i_in[0]}], nl);")  # fmt: skip
        elif op == ca.OP_CONST:
            body.append(f"w[{i_out[0]}] = S({_c(f.instruction_constant(k))});")
        elif op == ca.OP_CALL:
            fn = sx[k].which_function()
            if not fn.is_a("External"):
                raise NotImplementedError(f"{f.name()}: call of {fn.name()} ({fn.class_name()})")
            name = fn.name()
            n_x, n_y = len(i_in), len(i_out)
            lane_k = calls.which(name) if calls is not None else None
            c = f"c{n_calls}"
            n_calls += 1
            statics.append(
                f"static const int {c}_in[] = {{{', '.join(map(str, i_in))}}};\n"
                f"static const int {c}_out[] = {{{', '.join(map(str, i_out))}}};\n"
            )
            if lane_k is not None and k in pairs:  # values and the later gradient at once
                used_k.add((lane_k[0], 2))
                e = f.sz_w() + extra_of[k]
                body.append(f"kv_{lane_k[0]}_2(w, {c}_in, {c}_out, {e});")
                continue
            if lane_k is not None and k in extra_of:  # the gradient of an earlier pair
                e = f.sz_w() + extra_of[k]
                body.extend(f"w[{o}] = w[{e + q}];" for q, o in enumerate(i_out) if o >= 0)
                continue
            if lane_k is not None:
                used_k.add(lane_k)
                body.append(f"kv_{lane_k[0]}_{lane_k[1]}(w, {c}_in, {c}_out, 0);")
                continue
            callees[name] = fn
            if (
                n_x > _MAX["x"] or sum(fn.nnz_out(j) for j in range(fn.n_out())) > _MAX["y"]
                or max(fn.n_in(), fn.n_out()) > _MAX["arg"]
                or fn.sz_iw() > _MAX["iw"] or fn.sz_w() > _MAX["w"]
            ):  # fmt: skip
                raise NotImplementedError(f"{f.name()}: call of {name} is too large")
            body.append(
                f"if (lane_call({name}, {fn.n_in()}, {name}_nz_in, {fn.n_out()}, "
                f"{name}_nz_out, {n_x}, {c}_in, {n_y}, {c}_out, w, nl)) return 1;"
            )
        elif op in _ARITH:
            a = f"w[{i_in[0]}]"
            b_ = f"w[{i_in[1]}]" if len(i_in) > 1 else ""
            body.append(f"w[{i_out[0]}] = {_ARITH[op].format(a=a, b=b_)};")
        elif op in _LIBM1:
            body.append(f"w[{i_out[0]}] = F1({_LIBM1[op]}, w[{i_in[0]}]);")
        elif op in (ca.OP_FMIN, ca.OP_FMAX):
            body.append(f"w[{i_out[0]}] = {_LIBM2[op]}_(w[{i_in[0]}], w[{i_in[1]}]);")
        elif op in _LIBM2:
            body.append(f"w[{i_out[0]}] = F2({_LIBM2[op]}, w[{i_in[0]}], w[{i_in[1]}]);")
        else:
            raise NotImplementedError(f"{f.name()}, instruction {k}: operation {op}")
    out = [_prelude(lanes)]
    for name, fn in sorted(callees.items()):
        nz_i = ", ".join(str(fn.nnz_in(j)) for j in range(fn.n_in()))
        nz_o = ", ".join(str(fn.nnz_out(j)) for j in range(fn.n_out()))
        out.append(
            f"int {name}(const casadi_real**, casadi_real**, casadi_int*, casadi_real*, int);\n"
            f"static const int {name}_nz_in[] = {{{nz_i}}};\n"
            f"static const int {name}_nz_out[] = {{{nz_o}}};\n"
        )
    out.append(calls.source(used_k) if calls is not None and used_k else "")
    out.extend(statics)
    head = "const double** arg, double** res, long long b, int nl, V* w"
    chunks = [body[i : i + CHUNK] for i in range(0, len(body), CHUNK)]
    for j, chunk in enumerate(chunks):
        lines = "\n  ".join(chunk)
        out.append(
            f"static __attribute__((noinline)) int part{j}({head}) {{\n"
            f"  (void)arg; (void)res; (void)b;\n  {lines}\n  return 0;\n}}\n"
        )
    calls = "\n    ".join(f"if (part{j}(arg, res, b, nl, w)) return 1;" for j in range(len(chunks)))
    sz_w = max(f.sz_w() + n_extra, 1)
    out.append(
        f"long long {prefix}_work_bytes(void) {{ return {sz_w * 8 * lanes}; }}\n"
        f"int {prefix}_eval(const double** arg, double** res, long long n, void* work) {{\n"
        f"  V* w = (V*)work;\n  long long b;\n"
        f"  for (b = 0; b < n; b += L) {{\n"
        f"    int nl = n - b < L ? (int)(n - b) : L;\n"
        f"    {calls}\n  }}\n  return 0;\n}}\n"
    )
    return "".join(out), sorted(callees)


def _fused_pairs(
    f: ca.Function, sx: list | None, calls: LaneCalls | None
) -> tuple[dict[int, int], dict[int, int], int]:
    """Value calls of a table followed by a gradient call of the same table at the same
    point (the same work variables, not written in between: the call-site derivatives of
    ``site_jacobian``): both are evaluated at the value call (one cell location, one set
    of weights, the sums over the second axis shared), the gradient kept in extra work
    vectors until its own call copies it out. Returns ({value call: gradient call},
    {call: offset of its extra vectors after f's work}, number of extra vectors)."""
    if sx is None or calls is None:
        return {}, {}, 0
    version: dict[int, int] = {}
    open_values: dict[tuple, int] = {}
    pairs: dict[int, int] = {}
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        i_in, i_out = f.instruction_input(k), f.instruction_output(k)
        if op == ca.OP_CALL:
            lane_k = calls.which(sx[k].which_function().name())
            if lane_k is not None and calls.shape(lane_k[0])[0] <= 8:
                nd = calls.shape(lane_k[0])[1]
                key = (lane_k[0], tuple((j, version.get(j, 0)) for j in i_in[:nd]))
                if lane_k[1] == 0:
                    open_values[key] = k
                elif key in open_values:
                    pairs[open_values.pop(key)] = k
            written = [j for j in i_out if j >= 0]
        elif op == ca.OP_OUTPUT:
            written = []
        else:
            written = [i_out[0]]
        for j in written:
            version[j] = version.get(j, 0) + 1
    # extra vectors: a block per pair, live from its value call to its gradient call
    extra_of: dict[int, int] = {}
    free: dict[int, list[int]] = {}
    live: list[tuple[int, int, int]] = []  # (gradient call, offset, size)
    top = 0
    for kv, kj in sorted(pairs.items()):
        for item in [it for it in live if it[0] < kv]:
            live.remove(item)
            free.setdefault(item[2], []).append(item[1])
        m, nd = calls.shape(calls.which(sx[kv].which_function().name())[0])
        size = m * nd
        if free.get(size):
            off = free[size].pop()
        else:
            off, top = top, top + size
        live.append((kj, off, size))
        extra_of[kv] = extra_of[kj] = off
    return pairs, extra_of, top


class LaneCalls(Protocol):
    """Calls of external Functions that a lane library evaluates itself, lane by lane in
    vector form (registered by their owner with ``register_lane_calls``; the helium
    kernel's ``properties.kernel_lanes``). ``which(name)``: (table, level) of a call of
    the external ``name`` handled here (level 0: values, 1: gradient), or None;
    ``shape(table)``: (m outputs, n inputs); ``source(used)``: the C of the lane
    functions ``kv_<table>_<level>(V* w, const int* i_in, const int* i_out, int e)`` of the
    (table, level) pairs used (level 2: a fused value and gradient pair), "" for none;
    ``key``: the part of the cache key their C adds."""

    key: str

    def which(self, name: str) -> tuple[str, int] | None: ...

    def shape(self, table: str) -> tuple[int, int]: ...

    def source(self, used: set[tuple[str, int]]) -> str: ...


_LANE_CALLS: list[Any] = []


def register_lane_calls(provider: LaneCalls) -> None:
    """Let the lane libraries evaluate ``provider``'s calls themselves (once per provider;
    the helium kernel registers itself when it is built)."""
    if provider not in _LANE_CALLS:
        _LANE_CALLS.append(provider)


def lane_calls() -> LaneCalls | None:
    """The registered ``LaneCalls`` (the last one registered), or None."""
    return _LANE_CALLS[-1] if _LANE_CALLS else None


def _wrapper(f: ca.Function, n: int, name: str, prefix: str) -> str:
    """C of the CasADi external ``name`` with f.map(n)'s signature over ``prefix``_eval
    (the dense sparsity patterns, (rows, n cols) each, are built when the library is
    loaded, so that the source stays small for any n)."""
    shapes = [f.size_in(i) for i in range(f.n_in())] + [f.size_out(i) for i in range(f.n_out())]
    rows = ", ".join(str(r) for r, _ in shapes)
    cols = ", ".join(str(n * c) for _, c in shapes)
    names_in = ", ".join(f'"{s}"' for s in f.name_in())
    names_out = ", ".join(f'"{s}"' for s in f.name_out())
    n_in, n_out = f.n_in(), f.n_out()
    return f"""
#include <stdlib.h>
typedef long long int casadi_int;
typedef double casadi_real;
long long {prefix}_work_bytes(void);
int {prefix}_eval(const double** arg, double** res, long long n, void* work);
static const char* names_in[] = {{{names_in}}};
static const char* names_out[] = {{{names_out}}};
static const casadi_int sp_rows[] = {{{rows}}}, sp_cols[] = {{{cols}}};
static casadi_int* sp[{n_in + n_out}];
/* CasADi's compressed-column pattern of a dense rows x cols matrix */
static casadi_int* dense(casadi_int r, casadi_int c) {{
  casadi_int* p = (casadi_int*)malloc(sizeof(casadi_int) * (2 + c + 1 + r * c));
  casadi_int j, k;
  if (!p) return 0;
  p[0] = r;
  p[1] = c;
  for (j = 0; j <= c; ++j) p[2 + j] = r * j;
  for (j = 0; j < c; ++j)
    for (k = 0; k < r; ++k) p[3 + c + r * j + k] = k;
  return p;
}}
__attribute__((constructor)) static void init_sparsity(void) {{
  int i;
  for (i = 0; i < {n_in + n_out}; ++i) sp[i] = dense(sp_rows[i], sp_cols[i]);
}}
casadi_int {name}_n_in(void) {{ return {n_in}; }}
casadi_int {name}_n_out(void) {{ return {n_out}; }}
const char* {name}_name_in(casadi_int i) {{ return i >= 0 && i < {n_in} ? names_in[i] : 0; }}
const char* {name}_name_out(casadi_int i) {{ return i >= 0 && i < {n_out} ? names_out[i] : 0; }}
const casadi_int* {name}_sparsity_in(casadi_int i) {{ return i >= 0 && i < {n_in} ? sp[i] : 0; }}
const casadi_int* {name}_sparsity_out(casadi_int i) {{
  return i >= 0 && i < {n_out} ? sp[{n_in} + i] : 0;
}}
int {name}_work(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw, casadi_int* sz_w) {{
  if (sz_arg) *sz_arg = {n_in};
  if (sz_res) *sz_res = {n_out};
  if (sz_iw) *sz_iw = 0;
  if (sz_w) *sz_w = {prefix}_work_bytes() / 8 + 8; /* + 8: the 64-byte alignment */
  return 0;
}}
int {name}(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem) {{
  unsigned long long p = (unsigned long long)w;
  (void)iw; (void)mem;
  p = (p + 63) & ~63ULL;
  return {prefix}_eval(arg, res, {n}, (void*)p);
}}
"""


def _key(*parts: str) -> str:
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:20]


def simd_map(
    f: ca.Function,
    n: int,
    fallback: ca.Function | None = None,
    lanes: int = LANES,
    enabled: bool | None = None,
    lane_kernels: bool = True,
) -> ca.Function:
    """``f.map(n)`` (same inputs and outputs, bitwise the same numbers) evaluated L
    ``lanes`` plants per vector instruction (module docstring), for the SX Function ``f``.
    If that is not possible (``enabled`` False, ``codegen.jit_enabled()`` false by
    default, an operation or call not handled, a compiler failure) the serial map of
    ``fallback`` (default ``f``), with a RuntimeWarning unless ``enabled`` is False.
    ``lane_kernels``: the calls of a registered ``LaneCalls`` (the helium kernel's)
    evaluated in the lane library (default) or by their own library, lane by lane."""
    if not isinstance(n, int) or isinstance(n, bool) or not 1 <= n <= 10_000_000:
        raise ValueError(f"n must be an int in [1, 10000000], got {n!r}")
    if not isinstance(lanes, int) or lanes not in _LANE_CHOICES:
        raise ValueError(f"lanes must be one of {_LANE_CHOICES}, got {lanes!r}")
    serial = (fallback or f).map(n, "serial")
    if enabled is None:
        enabled = jit_enabled()
    if not enabled:
        return serial
    try:
        calls = lane_calls() if lane_kernels else None
        flags = SIMD_FLAGS + [g for g in machine_flags() if g not in SIMD_FLAGS]
        digest = _key(
            function_key(f), str(TRANSLATOR_VERSION), _SOURCE_DIGEST, str(lanes),
            library_key(flags), str(lane_kernels), _prelude(lanes), calls.key if calls else "",
        )  # fmt: skip
        body_lib = cache_dir() / f"simd_{f.name()}_{digest}.so"
        prefix = f"cryo_simd_{digest}"
        if not verified(body_lib):
            discard(body_lib)
            src, _callees = translate(f, prefix, lanes, calls)
            links = [str(p) for p in linked_kernels()]
            expected = SIMD_COMPILE_S[0] + SIMD_COMPILE_S[1] * f.n_instructions()
            compile_library(
                body_lib, text_source(f"simd_{f.name()}.c", src), flags, link=links,
                expected_s=expected,
            )  # fmt: skip
        name = f"simd_{f.name()}_{n}"
        wrap_lib = cache_dir() / f"{name}_{digest}.so"
        return load_external(
            name, wrap_lib,
            lambda: compile_library(
                wrap_lib, text_source(f"{name}.c", _wrapper(f, n, name, prefix)),
                ["-O1", "-fPIC", "-shared"], link=[str(body_lib)],
            ),
        )  # fmt: skip
    except NotImplementedError as err:
        reason = f"not translated: {err}"
    except (OSError, subprocess.CalledProcessError, RuntimeError) as err:
        detail = getattr(err, "stderr", b"") or b""
        reason = f"{err} {detail.decode(errors='replace')[:500]}".strip()
    if find_compiler() is None:
        reason = "no C compiler"
    warnings.warn(
        f"simd_map of {f.name()} failed ({reason}); using the serial map",
        RuntimeWarning,
        stacklevel=2,
    )
    return serial
