"""simd_map: the lane-parallel map gives bitwise the serial map's numbers (plant functions,
every translated operation at edge values, the helium kernel's branches), propagates NaN
per plant, and falls back to the serial map when it cannot be built."""

from __future__ import annotations

import warnings

import casadi as ca
import numpy as np
import pytest

from cryo_gym.numerics import simd_map as sm
from cryo_gym.numerics.codegen import compiled, jit_enabled
from cryo_gym.plant import ColdBoxPlant
from cryo_gym.properties import helium, kernel_c

pytestmark = pytest.mark.skipif(not jit_enabled(), reason="needs a C compiler")


def _bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(a, dtype=float)).view(np.int64)


def _assert_bitwise(f_ref: ca.Function, f_simd: ca.Function, args: list[np.ndarray]) -> None:
    ref, got = f_ref.call(args), f_simd.call(args)
    for i, (r, g) in enumerate(zip(ref, got, strict=True)):
        r, g = np.asarray(r), np.asarray(g)
        assert r.shape == g.shape
        np.testing.assert_array_equal(_bits(r), _bits(g), err_msg=f"output {i}")


def _plant_args(plant: ColdBoxPlant, name: str, f: ca.Function, n: int, seed: int) -> list:
    """Inputs of ``f`` for n plants around the starting steady state of the env (states
    perturbed by 1e-3 relative, loads and h varied), as f.map(n) takes them."""
    from cryo_gym.envs.cold_box import CryoColdBoxEnv

    env = CryoColdBoxEnv()
    env.reset(seed=0)
    snap = env.snapshot()
    x0, u0 = snap.x, snap.u
    rng = np.random.default_rng(seed)
    X = x0[:, None] * (1.0 + 1e-3 * rng.standard_normal((x0.size, n)))
    U = u0[:, None] + rng.normal(0.0, 1.0, (u0.size, n)) * np.array([[2.0], [2.0], [0.02]])
    D = 1.0 + 0.05 * rng.standard_normal((1, n))
    H = rng.choice([0.5, 1.0], (1, n))
    if name in ("y", "outputs"):
        return [X, U, D]
    P = np.vstack([U, D])
    if name == "fresh":
        return [X, P, H]
    W = np.asarray(plant.ros2_fresh().map(n, "serial")(X, P, H)[0])
    return [X, P, W, H]


@pytest.mark.parametrize("name", ["fresh", "step_w", "y", "outputs"])
@pytest.mark.parametrize("n", [1, 11])
def test_plant_functions_bitwise_as_the_serial_map(
    plant_pi: ColdBoxPlant, name: str, n: int
) -> None:
    """n = 1 (one partial block) and 11 (a full block of 8 and a partial one of 3)."""
    fresh, step_w = plant_pi.symbolic_steps()
    sx = {"fresh": fresh, "step_w": step_w, "y": plant_pi.y_function,
          "outputs": plant_pi.output_function}[name]  # fmt: skip
    fast = {"fresh": plant_pi.ros2_fresh(), "step_w": plant_pi.ros2_step_w(),
            "y": plant_pi.fast_y, "outputs": plant_pi.fast_outputs}[name]  # fmt: skip
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # no fallback
        g = sm.simd_map(sx, n, fallback=fast)
    serial = fast.map(n, "serial")
    assert g.is_a("External") and g.name_in() == serial.name_in()
    for i in range(g.n_in()):
        assert g.sparsity_in(i) == serial.sparsity_in(i)
    _assert_bitwise(serial, g, _plant_args(plant_pi, name, sx, n, seed=n))


def test_kernel_calls_through_the_kernel_library_bitwise(plant_pi: ColdBoxPlant) -> None:
    """``lane_kernels=False``: every helium call made lane by lane through the kernel
    library's own functions (the path of calls the lane kernels do not cover)."""
    n = 10
    g = sm.simd_map(plant_pi.y_function, n, fallback=plant_pi.fast_y, lane_kernels=False)
    assert g.is_a("External")
    args = _plant_args(plant_pi, "y", plant_pi.y_function, n, seed=5)
    _assert_bitwise(plant_pi.fast_y.map(n, "serial"), g, args)


def test_nan_in_one_plant_stays_in_that_plant(plant_pi: ColdBoxPlant) -> None:
    """A NaN state of plant 2 of 9 gives that plant's (serial-map) NaNs and leaves the
    other plants' numbers as they are."""
    n = 9
    sx, fast = plant_pi.output_function, plant_pi.fast_outputs
    g = sm.simd_map(sx, n, fallback=fast)
    args = _plant_args(plant_pi, "outputs", sx, n, seed=3)
    args[0][5, 2] = np.nan
    _assert_bitwise(fast.map(n, "serial"), g, args)
    tags = np.asarray(g.call(args)[0])
    assert np.isnan(tags[:, 2]).any()
    clean = [a.copy() for a in args]
    clean[0][:, 2] = clean[0][:, 3]
    tags_clean = np.asarray(g.call(clean)[0])
    others = [j for j in range(n) if j != 2]
    np.testing.assert_array_equal(tags[:, others], tags_clean[:, others])


_EDGE = [0.0, -0.0, 1.0, -1.0, 0.5, -2.5, 3.0, 1e-310, -1e300, np.inf, -np.inf, np.nan, 7.25]


def test_every_translated_operation_at_edge_values() -> None:
    """Each operation of the translator against CasADi's compiled scalar code, over all
    pairs of signed zeros, infinities, NaN, subnormals and ordinary numbers. Bitwise,
    except fmin / fmax of two zeros of opposite sign: IEEE 754 leaves the sign open and
    GCC treats fmin / fmax as commutative (it may swap the arguments of a libm call, in
    CasADi's code as in ours), so only the value (zero) is checked there."""
    a, b = ca.SX.sym("a"), ca.SX.sym("b")
    binary = [op for op in (*sm._ARITH, *sm._LIBM2) if op not in sm._UNARY]
    exprs = [ca.SX.binary(op, a, b) for op in binary]
    exprs += [ca.SX.unary(op, a) for op in (*sm._UNARY, *sm._LIBM1)]
    exprs += [ca.SX.binary(ca.OP_CONSTPOW, a, ca.SX(2.5)), a * 0.1 + 3.0]
    f = ca.Function("simd_ops", [a, b], [ca.vertcat(*exprs)])
    pairs = np.array([(x, y) for x in _EDGE for y in _EDGE]).T
    n = pairs.shape[1]
    g = sm.simd_map(f, n)
    args = [pairs[:1], pairs[1:]]
    ref = np.asarray(compiled(f).map(n, "serial")(*args))
    got = np.asarray(g(*args))
    open_sign = np.zeros(ref.shape, dtype=bool)
    zeros = (pairs[0] == 0.0) & (pairs[1] == 0.0) & (np.signbit(pairs[0]) != np.signbit(pairs[1]))
    for r, op in enumerate(binary):
        if op in (ca.OP_FMIN, ca.OP_FMAX):
            open_sign[r] = zeros
    np.testing.assert_array_equal(_bits(ref)[~open_sign], _bits(got)[~open_sign])
    np.testing.assert_array_equal(ref[open_sign], got[open_sign])
    assert (ref[open_sign] == 0.0).all()


def test_fmin_fmax_nan_payloads_bitwise() -> None:
    """fmin / fmax (vector form on x86_64 glibc, the libm call per lane elsewhere) with
    signaling and quiet NaNs of either sign and with payloads, against each other and
    against numbers: bitwise the compiled scalar code's libm results (the other argument
    for one quiet NaN, a quieted NaN otherwise)."""
    a, b = ca.SX.sym("a"), ca.SX.sym("b")
    f = ca.Function("simd_nan_minmax", [a, b], [ca.vertcat(ca.fmin(a, b), ca.fmax(a, b))])
    nans = np.array(
        [0x7FF0000000000001, 0xFFF0000000000123, 0x7FF8000000000456, 0xFFF8000000000000],
        dtype=np.uint64,
    ).view(np.float64)
    vals = [*nans, 1.0, -2.0, np.inf, 0.0]
    pairs = np.array([(x, y) for x in vals for y in vals]).T.copy()
    n = pairs.shape[1]
    args = [pairs[:1], pairs[1:]]
    assert (_bits(args[0][0, :4]) == _bits(np.repeat(nans[:1], 4))).all()  # bits kept
    _assert_bitwise(compiled(f).map(n, "serial"), sm.simd_map(f, n), args)


def test_kernel_branches_bitwise() -> None:
    """The lane kernels against the kernel library: values and gradients of every table
    inside, on the linear continuation, beyond it (zero) and at NaN."""
    lib = helium._c_library()
    if lib is None or helium.kernel() != "c":
        pytest.skip("the C property kernel is not in use")
    tables = helium.kernel_tables()
    x = ca.SX.sym("x", 2)
    outs = []
    for name, (table, _coeffs) in sorted(tables.items()):
        ext = kernel_c.CKernel(name, table, lib).external
        xi = x[: table.ndim]
        y = ext(xi)
        outs += [y, ca.vec(ext.jacobian()(xi, y))]
    f = ca.Function("simd_kernels", [x], [ca.vertcat(*outs)])
    rng = np.random.default_rng(7)
    cols = []
    for table, _c in tables.values():  # inside, on the continuation, past it, NaN
        lo = [ax.ext_lo for ax in table.axes] + [0.0]
        hi = [ax.ext_hi for ax in table.axes] + [1.0]
        ilo = [ax.lo for ax in table.axes] + [0.0]
        ihi = [ax.hi for ax in table.axes] + [1.0]
        for _ in range(12):
            cols.append([rng.uniform(ilo[0], ihi[0]), rng.uniform(ilo[1], ihi[1])])
            cols.append([rng.uniform(lo[0], hi[0]), rng.uniform(lo[1], hi[1])])
        cols.append([hi[0] + 1.0, ilo[1]])
        cols.append([np.nan, ilo[1]])
        cols.append([ilo[0], np.nan])
    X = np.array(cols).T
    n = X.shape[1]
    g = sm.simd_map(f, n)
    _assert_bitwise(compiled(f).map(n, "serial"), g, [X])


def test_falls_back_to_the_serial_map() -> None:
    """Disabled: the serial map, silently; an operation it does not translate or a
    failing compiler: the serial map with a RuntimeWarning naming the function."""
    a = ca.SX.sym("a")
    f = ca.Function("simd_fallback", [a], [ca.erfinv(a) + 1.0])
    x = np.array([[0.1, -0.3, 0.5]])
    ref = np.asarray(f.map(3, "serial")(x))
    g = sm.simd_map(f, 3, enabled=False)
    assert not g.is_a("External")
    with pytest.warns(RuntimeWarning, match="simd_fallback"):
        g = sm.simd_map(f, 3)
    assert not g.is_a("External")
    np.testing.assert_array_equal(np.asarray(g(x)), ref)


def test_falls_back_when_the_compiler_fails(monkeypatch: pytest.MonkeyPatch, tmp_path) -> None:
    monkeypatch.setenv("CRYO_GYM_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    a = ca.SX.sym("a")
    f = ca.Function("simd_nocc", [a], [ca.sqrt(a) * 2.0])
    with pytest.warns(RuntimeWarning, match="simd_nocc"):
        g = sm.simd_map(f, 2)
    assert not g.is_a("External")
    np.testing.assert_array_equal(np.asarray(g(np.array([[4.0, 9.0]]))), [[4.0, 6.0]])


def test_bad_arguments_are_named() -> None:
    a = ca.SX.sym("a")
    f = ca.Function("simd_bad", [a], [a])
    with pytest.raises(ValueError, match="n must be"):
        sm.simd_map(f, 0)
    for lanes in (0, 1, 3, 12, 128):  # the C handles powers of two from 2 to 64
        with pytest.raises(ValueError, match="lanes"):
            sm.simd_map(f, 2, lanes=lanes)


def test_no_compiler_falls_back_to_the_serial_map(monkeypatch, tmp_path) -> None:
    """No C compiler on the machine (CC unset, gcc and cc not found) with ``enabled=True``:
    the serial map with a RuntimeWarning that says so, not an exception."""
    import cryo_gym.numerics.codegen as cg

    a = ca.SX.sym("a")
    f = ca.Function("simd_nocc", [a], [2.0 * a])
    monkeypatch.setenv("CRYO_GYM_CACHE", str(tmp_path))
    monkeypatch.setattr(cg, "find_compiler", lambda: None)
    monkeypatch.setattr(sm, "find_compiler", lambda: None)
    with pytest.warns(RuntimeWarning, match="no C compiler"):
        g = sm.simd_map(f, 3, enabled=True)
    assert not g.is_a("External")
    np.testing.assert_array_equal(np.asarray(g(np.array([[1.0, 2.0, 3.0]]))), [[2.0, 4.0, 6.0]])
