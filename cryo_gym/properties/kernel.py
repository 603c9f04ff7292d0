"""Straight-line evaluation of the helium tables' cubic tensor-product B-splines.

The tables (``cryo_gym/data/helium_tables.npz``) are cubic B-splines on grids that are
uniform in ln P and exponentially stretched in the offset coordinate,
``x = X (e^(beta xi) - 1) / (e^beta - 1)`` with xi uniform. Inside one grid cell the spline
is one polynomial, so a query needs no knot search:

* the cell is found in closed form, ``floor((ln P - lo) / d)`` on the uniform axis and
  ``floor((N - 1) ln(1 + x (e^beta - 1) / X) / beta)`` on the stretched one;
* per axis and cell, a 4x4 matrix (computed once at load time from the knots) turns the
  local coordinate t = x - (cell centre) into the four non-zero basis values,
  ``B_i(t) = sum_p M[p, i] t^p``;
* the value is the contraction of those basis values with the 4x4 (x m outputs) block of
  B-spline coefficients of the cell, ``y_k = sum_ij Bu_i Bv_j c_ijk``.

In CasADi the cell lookup is MX parametric indexing into constant arrays (GetNonzerosParam,
code-generated as a bounds-checked array read), and the arithmetic is a small SX Function
(straight-line C after code generation); CasADi AD differentiates both (the index is
piecewise constant, its derivative is zero). The result is the same spline as
``casadi.Function.bspline`` on the same knots and coefficients, to rounding (tested), with
the same behaviour outside the domain: the linear (C1) continuation over one domain span
beyond each edge that the table build put into the knots, and zero beyond that.
"""

from __future__ import annotations

import hashlib
import os
import zipfile
from dataclasses import dataclass

import casadi as ca
import numpy as np

from cryo_gym.numerics.codegen import cache_dir

__all__ = ["CubicTable", "TableAxis"]

DEGREE = 3
_K1 = DEGREE + 1


@dataclass(frozen=True)
class TableAxis:
    """One axis of a table: its grid map and, per cell, the local basis matrices.

    ``rows`` has shape (n_cells + 2, 2 + 16): row 0 is the left continuation span, rows
    1..n_cells the grid cells, the last row the right continuation span; each row holds
    (centre, index of the first non-zero basis function, M[p, i] for p, i in 0..3).
    """

    lo: float
    hi: float
    n: int
    beta: float  # 0: uniform grid
    ext_lo: float
    ext_hi: float
    rows: np.ndarray
    grid: np.ndarray

    @staticmethod
    def build(grid: np.ndarray, knots: np.ndarray) -> TableAxis:
        """Axis of ``grid`` (the interpolation nodes) and the spline's full knot vector. The
        basis matrices are computed once per machine and kept in the compile cache (the
        computation evaluates every basis function of every cell: seconds), keyed by the
        grid and the knots; a missing or unreadable file is recomputed."""
        grid = np.asarray(grid, dtype=float)
        knots = np.asarray(knots, dtype=float)
        lo, hi, n = float(grid[0]), float(grid[-1]), len(grid)
        beta = _stretching(grid)
        digest = hashlib.sha256(grid.tobytes() + b"|" + knots.tobytes() + b"|1").hexdigest()
        path = cache_dir() / f"table_axis_{digest[:20]}.npz"
        try:
            with np.load(path) as cached:
                rows = np.array(cached["rows"], dtype=float)
            if rows.shape != (n + 1, 2 + _K1 * _K1) or not np.isfinite(rows).all():
                raise ValueError("not this axis")
        except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError):
            rows = _basis_rows(grid, knots, lo, hi)
            tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.npz")
            np.savez(tmp, rows=rows)
            os.replace(tmp, path)
        return TableAxis(lo, hi, n, beta, float(knots[0]), float(knots[-1]), rows, grid)

    def row(self, x: ca.MX) -> ca.MX:
        """Row index (MX, integer valued) of the cell holding x."""
        n_cells = self.n - 1
        if self.beta == 0.0:
            cell = ca.floor((x - self.lo) * (n_cells / (self.hi - self.lo)))
        else:
            k = np.expm1(self.beta) / (self.hi - self.lo)
            xc = ca.fmin(ca.fmax(x - self.lo, 0.0), self.hi - self.lo)
            cell = ca.floor(ca.log1p(k * xc) * (n_cells / self.beta))
        cell = ca.fmin(ca.fmax(cell, 0.0), n_cells - 1.0)
        return cell + 1.0 + (x > self.hi) - (x < self.lo)

    def locate(self, x: ca.MX) -> tuple[ca.MX, ca.MX, ca.MX]:
        """(first basis index, local coordinate t, 16 basis-matrix entries) at x."""
        width = self.rows.shape[1]
        vals = _fetch(ca.DM(self.rows.ravel()), self.row(x) * width, width)
        return vals[1], x - vals[0], vals[2:]

    def outside(self, x: ca.MX) -> ca.MX:
        """1 where x is beyond the linear continuation (the spline is zero there)."""
        return (x < self.ext_lo) + (x > self.ext_hi)


def _basis_rows(grid: np.ndarray, knots: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Per cell of ``grid`` (and the two continuation spans): centre, first basis index and
    the Taylor coefficients M[p, i] of the four non-zero basis functions at the centre."""
    from scipy.interpolate import BSpline  # only when the rows are computed (slow import)

    # every cell must lie inside one knot interval (no knot strictly inside a cell)
    inner = knots[(knots > lo) & (knots < hi)]
    if np.any(np.min(np.abs(inner[:, None] - grid[None, :]), axis=1) > 1e-9 * (hi - lo)):
        raise ValueError("a knot lies inside a grid cell; the kernel needs knots on nodes")
    edges = np.r_[knots[0], grid, knots[-1]]
    n_basis = len(knots) - _K1
    rows = np.zeros((len(edges) - 1, 2 + _K1 * _K1))
    for r, (a, b) in enumerate(zip(edges[:-1], edges[1:])):
        centre = 0.5 * (a + b)
        span = int(np.searchsorted(knots, centre, side="right")) - 1
        first = span - DEGREE
        if not 0 <= first <= n_basis - _K1:
            raise ValueError(f"cell [{a:g}, {b:g}] is outside the knot vector")
        rows[r, 0], rows[r, 1] = centre, first
        for i in range(_K1):
            coef = np.zeros(n_basis)
            coef[first + i] = 1.0
            basis = BSpline(knots, coef, DEGREE, extrapolate=False)
            for p in range(_K1):
                # Taylor coefficient of basis i at the cell centre
                rows[r, 2 + _K1 * p + i] = float(basis(centre, nu=p)) / float(
                    np.prod(np.arange(1, p + 1))
                )
    return rows


def _fetch(table: ca.DM, start: ca.MX, count: int, rows: ca.DM | None = None) -> ca.MX:
    """``table[start + r + k]`` for k < count and r in ``rows`` (default [0]), ordered k
    major, r minor: one parametric slice read (GetNonzerosParamSlice)."""
    inner = start if rows is None else start + rows
    return ca.vec(ca.MX(table).get_nz(False, inner, ca.Slice(0, count)))


def _stretching(grid: np.ndarray) -> float:
    """beta of an exponentially stretched grid (0 for a uniform one); raises otherwise."""
    d = np.diff(grid)
    span = grid[-1] - grid[0]
    if np.max(np.abs(d - d.mean())) < 1e-9 * span:
        return 0.0
    ratio = d[0] / span  # = (e^(beta / (n-1)) - 1) / (e^beta - 1), decreasing in beta
    m = len(grid) - 1
    lo, hi = 1e-6, 50.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if np.expm1(mid / m) / np.expm1(mid) > ratio:
            lo = mid
        else:
            hi = mid
    beta = 0.5 * (lo + hi)
    xi = np.linspace(0.0, 1.0, m + 1)
    model = grid[0] + span * np.expm1(beta * xi) / np.expm1(beta)
    if np.max(np.abs(model - grid)) > 1e-9 * span:
        raise ValueError("grid is neither uniform nor exponentially stretched")
    return float(beta)


def _weights(t: ca.SX, m: ca.SX) -> list[ca.SX]:
    """The four basis values sum_p m[4 p + i] t^p (Horner)."""
    return [((m[12 + i] * t + m[8 + i]) * t + m[4 + i]) * t + m[i] for i in range(_K1)]


class CubicTable:
    """A cubic tensor-product B-spline (1-D or 2-D, m outputs) evaluated cell by cell.

    ``knots``: full knot vector per axis; ``coeffs``: (n_0[, n_1], m) B-spline
    coefficients; ``grids``: the interpolation nodes per axis (uniform or exponentially
    stretched). Call with an MX vector (x_0[, x_1]) to get the m outputs.
    """

    def __init__(
        self, name: str, knots: list[np.ndarray], coeffs: np.ndarray, grids: list[np.ndarray]
    ) -> None:
        coeffs = np.asarray(coeffs, dtype=float)
        self.ndim = coeffs.ndim - 1
        if self.ndim not in (1, 2) or len(knots) != self.ndim or len(grids) != self.ndim:
            raise ValueError("CubicTable handles 1-D and 2-D tables")
        self.name = name
        self.m = coeffs.shape[-1]
        self.axes = [TableAxis.build(g, t) for g, t in zip(grids, knots, strict=True)]
        self.coeffs = ca.DM(coeffs.ravel())  # C order: (i0[, i1], k)
        self.strides = [int(np.prod(coeffs.shape[a + 1 :])) for a in range(self.ndim)]
        # the cell's block: rows i0 (parametric starts) x a contiguous slice over (i1, k)
        self.block_rows = ca.DM([i * self.strides[0] for i in range(_K1)])
        self.block_len = self.m if self.ndim == 1 else _K1 * self.m
        ts = [ca.SX.sym(f"t{a}") for a in range(self.ndim)]
        ms = [ca.SX.sym(f"M{a}", _K1 * _K1) for a in range(self.ndim)]
        c = ca.SX.sym("c", _K1 * self.block_len)
        y = self._core(ts, ms, c)
        args = [*ts, *ms, c]
        self.core = ca.Function(f"{name}_cell", args, [y])
        self.core_jac = ca.Function(f"{name}_cell_jac", args, [ca.jacobian(y, ca.vertcat(*ts))])
        xv, yv = ca.MX.sym("x", self.ndim), ca.MX.sym("y", self.m)
        jac = ca.Function(
            f"jac_{name}_table", [xv, yv], [self._eval(xv, self.core_jac, self.ndim)],
            {"never_inline": True},
        )  # fmt: skip
        self.function = ca.Function(
            f"{name}_table",
            [xv],
            [self._eval(xv, self.core, 1)],
            {"never_inline": True, "custom_jacobian": jac, "jac_penalty": 0},
        )
        self.jacobian = jac

    def _core(self, ts: list[ca.SX], ms: list[ca.SX], c: ca.SX) -> ca.SX:
        """The m values from the local coordinates, basis matrices and coefficient block
        (c ordered (i1, k) major, i0 minor, as ``_fetch`` returns it)."""
        w = [_weights(t, m) for t, m in zip(ts, ms, strict=True)]
        out = []
        for k in range(self.m):
            if self.ndim == 1:
                y = sum(w[0][i] * c[k * _K1 + i] for i in range(_K1))
            else:
                y = 0
                for i in range(_K1):
                    inner = sum(w[1][j] * c[(j * self.m + k) * _K1 + i] for j in range(_K1))
                    y = y + w[0][i] * inner
            out.append(y)
        return ca.vertcat(*out)

    def _eval(self, x: ca.MX, core: ca.Function, n_cols: int) -> ca.MX:
        """``core`` at x (m x n_cols; zero beyond the linear continuation)."""
        xs = [x[a] for a in range(self.ndim)]
        base = 0
        ts, ms, outside = [], [], 0
        for axis, xa, stride in zip(self.axes, xs, self.strides, strict=True):
            first, t, m = axis.locate(xa)
            base = base + first * float(stride)
            ts.append(t)
            ms.append(m)
            outside = outside + axis.outside(xa)
        block = _fetch(self.coeffs, base, self.block_len, self.block_rows)
        y = core(*ts, *ms, block)
        return ca.if_else(outside, ca.MX.zeros(self.m, n_cols), y)

    def __call__(self, x: ca.MX) -> ca.MX:
        """The m outputs at x = (x_0[, x_1]) (MX): a call of the table's Function, whose
        Jacobian is the analytic derivative of the cell polynomial (``self.jacobian``)."""
        return self.function(x)
