"""The compile cache (``cryo_gym.numerics.codegen``): damaged files are rebuilt, never
loaded; keys depend on the function and the build only (a copied cache and a second run
compile nothing); long builds are announced, cache hits are silent."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from cryo_gym.numerics import codegen

pytestmark = pytest.mark.skipif(codegen.find_compiler() is None, reason="no C compiler")

# A process that builds what the plant builds, in small: a kernel library of its own (an
# external Function, linked into generated code), a cached transform (ca.cse) of a graph
# that calls it, and a compiled function of the transform's result together with a direct
# call of the kernel. It prints what it compiled and transformed, and the values.
SCRIPT = textwrap.dedent(
    r"""
    import hashlib, json, sys
    import casadi as ca
    from cryo_gym.numerics import codegen

    built, transformed = [], []
    _compile = codegen.compile_library
    def compile_library(lib, *a, **k):
        built.append(lib.name)
        return _compile(lib, *a, **k)
    codegen.compile_library = compile_library

    SRC = '''
    typedef long long int casadi_int;
    static const casadi_int sp[] = {1, 1, 0, 1, 0};
    int toy_n_in(void) { return 1; }
    int toy_n_out(void) { return 1; }
    const casadi_int* toy_sparsity_in(casadi_int i) { (void)i; return sp; }
    const casadi_int* toy_sparsity_out(casadi_int i) { (void)i; return sp; }
    int toy(const double** arg, double** res, casadi_int* iw, double* w, int mem) {
      (void)iw; (void)w; (void)mem;
      if (res[0]) res[0][0] = 3.0 * arg[0][0] + 0.5;
      return 0;
    }
    '''
    digest = hashlib.sha256((codegen.build_key([]) + SRC).encode()).hexdigest()[:16]
    kernel = codegen.cache_dir() / f"toy_kernel_{digest}.so"
    if not codegen.verified(kernel):
        flags = ["-O1", "-fPIC", "-shared"]
        codegen.compile_library(kernel, codegen.text_source("toy.c", SRC), flags)
    codegen.register_linked_library(kernel)
    toy = ca.external("toy", str(kernel))

    x = ca.SX.sym("x", 2)
    raw = ca.Function("toy_raw", [x], [toy(x[0]) * toy(x[0]) + ca.sin(toy(x[1])) * x[0]])
    def cse(f):
        transformed.append(f.name())
        xs = f.sx_in()
        return ca.Function(f.name(), xs, ca.cse(f.call(xs)))
    merged = codegen.cached_transform(raw, cse, "cse")
    step = ca.Function("toy_step", [x], [merged(x) + toy(x[1]) * x[1]])
    fast = codegen.compiled(step, True)
    print(json.dumps({
        "built": built, "transformed": transformed,
        "value": float(fast([0.3, -1.2])), "external": fast.is_a("External"),
    }))
    """
)


def _run(cache: Path, script: str = SCRIPT) -> dict:
    env = {**os.environ, "CRYO_GYM_CACHE": str(cache), "CRYO_GYM_QUIET": "1"}
    out = subprocess.run(
        [sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def _expected() -> float:
    def k(v: float) -> float:
        return 3.0 * v + 0.5

    return k(0.3) * k(0.3) + np.sin(k(-1.2)) * 0.3 + k(-1.2) * -1.2


def test_second_run_compiles_nothing(tmp_path: Path) -> None:
    """A fresh cache: the first process compiles and transforms, the second loads all of
    it (the transform's loaded result builds the same graph as its fresh one)."""
    first = _run(tmp_path)
    assert first["built"] and first["transformed"] == ["toy_raw"] and first["external"]
    second = _run(tmp_path)
    assert second["built"] == [] and second["transformed"] == []
    assert second["value"] == first["value"] == pytest.approx(_expected(), rel=1e-14)


def test_copied_cache_is_used_as_is(tmp_path: Path) -> None:
    """A cache copied to another path (the original gone) compiles nothing; no library
    holds the folder's path."""
    a, b = tmp_path / "a", tmp_path / "b"
    first = _run(a)
    libs = list(a.rglob("*.so"))
    assert libs and all(os.fsencode(str(a)) not in p.read_bytes() for p in libs)
    shutil.copytree(a, b)
    shutil.rmtree(a)
    second = _run(b)
    assert second["built"] == [] and second["transformed"] == []
    assert second["value"] == first["value"]


def test_a_transform_leaves_the_functions_it_sees_as_they_were(tmp_path: Path, monkeypatch) -> None:
    """Computing a transform (a cache miss) does not change what later graphs on the same
    Functions serialise to, so a process after a miss builds the keys of one after a hit
    (a site Jacobian caches derivatives in the MX Functions it differentiates, and
    CasADi's later derivatives of them use those: ``bench-plant``'s B-spline plant
    compiled again on the second run)."""
    from cryo_gym.numerics.site_jacobian import site_jacobian

    monkeypatch.setenv("CRYO_GYM_CACHE", str(tmp_path))
    knots = [[0.0] * 3 + list(np.linspace(0.0, 1.0, 8)) + [1.0] * 3]
    spline = ca.Function.bspline("B", knots, list(np.linspace(1.0, 2.0, 10)), [3], 1, {})
    X = ca.MX.sym("X")
    F = ca.Function("F", [X], [spline(X) * X], {"never_inline": True})
    x = ca.SX.sym("x")

    def graph() -> ca.Function:
        y = F(x)
        return ca.Function("cache_sj", [x], [y, ca.jacobian(y, x)])

    def jacobians(f: ca.Function) -> ca.Function:
        return ca.Function(f.name(), f.sx_in(), [b[0] for b in site_jacobian(f, [0])])

    before = codegen.function_key(graph())
    g = codegen.cached_transform(graph(), jacobians, "sj")
    assert codegen.function_key(graph()) == before
    assert float(g(0.3)[0]) == pytest.approx(
        float(ca.Function("r", [x], [ca.jacobian(F(x), x)])(0.3))
    )


def test_function_key_does_not_depend_on_the_cache_path(tmp_path: Path, monkeypatch) -> None:
    keys = []
    for name in ("one", "two-longer"):
        monkeypatch.setenv("CRYO_GYM_CACHE", str(tmp_path / name))
        lib = codegen.cache_dir() / "toy_key.so"
        flags = ["-O0", "-fPIC", "-shared"]
        codegen.compile_library(lib, codegen.text_source("t.c", _TOY_C), flags)
        toy = ca.external("toy", str(lib))
        x = ca.SX.sym("x")
        keys.append(codegen.function_key(ca.Function("k", [x], [toy(x) * x])))
    assert keys[0] == keys[1]


_TOY_C = textwrap.dedent(SCRIPT.split("'''")[1])


def _lib_of(name: str) -> Path:
    (lib,) = [p for p in codegen.cache_dir().glob(f"{name}_*.so")]
    return lib


def _damage(path: Path, how: str) -> None:
    data = path.read_bytes()
    if how == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif how == "bit-flipped":
        i = len(data) // 2
        path.write_bytes(data[:i] + bytes([data[i] ^ 0x10]) + data[i + 1 :])
    elif how == "unsealed":
        Path(str(path) + ".sha256").unlink()
    else:
        raise ValueError(how)


LOAD = textwrap.dedent(
    """
    import casadi as ca
    from cryo_gym.numerics import codegen
    x = ca.SX.sym("x", 3)
    f = ca.Function("cache_probe", [x], [ca.sin(x) * ca.exp(x[0]) + 1.0])
    g = codegen.compiled(f, True)
    assert g.is_a("External"), g
    print(float(ca.sum1(g([0.1, 0.2, 0.3]))))
    """
)


@pytest.mark.parametrize("how", ["truncated", "bit-flipped", "unsealed"])
def test_damaged_library_is_rebuilt(tmp_path: Path, monkeypatch, how: str) -> None:
    """A truncated, altered or unsealed library in the cache is rebuilt, not loaded (a
    truncated shared object would be mapped and crash the process with SIGBUS: the load is
    in a subprocess, so that a regression fails here rather than killing pytest)."""
    env = {**os.environ, "CRYO_GYM_CACHE": str(tmp_path)}

    def load() -> float:
        out = subprocess.run([sys.executable, "-c", LOAD], env=env, capture_output=True, text=True)
        assert out.returncode == 0, f"rc {out.returncode}: {out.stderr[-2000:]}"
        return float(out.stdout.split()[-1])

    value = load()
    monkeypatch.setenv("CRYO_GYM_CACHE", str(tmp_path))
    lib = _lib_of("cache_probe")
    good = lib.read_bytes()
    _damage(lib, how)
    assert not codegen.verified(lib)
    assert load() == value
    assert lib.read_bytes() == good and codegen.verified(lib)


@pytest.mark.parametrize("how", ["truncated", "bit-flipped", "unsealed", "garbage"])
def test_damaged_transform_is_recomputed(tmp_path: Path, monkeypatch, how: str) -> None:
    """A stored transform that is truncated, altered, unsealed or sealed but not CasADi's
    is recomputed (and stored again), never loaded or raised."""
    monkeypatch.setenv("CRYO_GYM_CACHE", str(tmp_path))
    calls = []

    def double(f: ca.Function) -> ca.Function:
        calls.append(1)
        xs = f.sx_in()
        return ca.Function(f.name(), xs, [2 * f.call(xs)[0]])

    x = ca.SX.sym("x", 2)
    f = ca.Function("cache_tf", [x], [ca.dot(x, x)])
    ref = float(codegen.cached_transform(f, double, "t")([1.0, 2.0]))
    (path,) = tmp_path.rglob("cache_tf_t_*.casadi")
    if how == "garbage":
        codegen.write_sealed(path, b"not a casadi function")
    else:
        _damage(path, how)
    assert float(codegen.cached_transform(f, double, "t")([1.0, 2.0])) == ref == 10.0
    assert len(calls) == 2 and codegen.verified(path)
    assert float(codegen.cached_transform(f, double, "t")([1.0, 2.0])) == ref
    assert len(calls) == 2


def test_stored_files_follow_the_umask(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("CRYO_GYM_CACHE", str(tmp_path))
    umask = os.umask(0o022)
    try:
        x = ca.SX.sym("x")
        codegen.cached_transform(ca.Function("cache_mode", [x], [x * x]), _same, "m")
    finally:
        os.umask(umask)
    (path,) = tmp_path.rglob("cache_mode_m_*.casadi")
    for p in (path, Path(str(path) + ".sha256")):
        assert p.stat().st_mode & 0o777 == 0o644, p


def _same(f: ca.Function) -> ca.Function:
    return f


def test_transform_key_follows_the_transform_code() -> None:
    def a(f: ca.Function) -> ca.Function:
        return f

    def b(f: ca.Function) -> ca.Function:
        return ca.Function(f.name(), f.sx_in(), f.call(f.sx_in()))

    assert codegen.transform_key(a) == codegen.transform_key(a)
    assert codegen.transform_key(a) != codegen.transform_key(b)
    k1, k2 = 1, 2
    assert codegen.transform_key(lambda f: f * k1) != codegen.transform_key(lambda f: f * k2)


def test_long_builds_are_announced_and_hits_are_silent(tmp_path: Path, monkeypatch, capsys) -> None:
    """A build expected to be long logs one line on stderr first, naming what is built and
    about how long; the cache hit that follows logs nothing; CRYO_GYM_QUIET silences it."""
    monkeypatch.setenv("CRYO_GYM_CACHE", str(tmp_path))
    monkeypatch.delenv(codegen.QUIET_ENV, raising=False)
    monkeypatch.setattr(codegen, "LONG_BUILD_S", 0.0)
    x = ca.SX.sym("x", 2)
    f = ca.Function("cache_notice", [x], [ca.sin(x) * 2.0])
    codegen.compiled(f, True)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "compiling cache_notice" in err[0] and "about" in err[0]
    codegen.compiled(f, True)

    def same(h: ca.Function) -> ca.Function:
        return h

    g = codegen.cached_transform(f, same, "id")
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "building cache_notice" in err[0]  # the transform's miss only
    codegen.cached_transform(f, same, "id")
    assert capsys.readouterr().err == "" and g.name() == "cache_notice"
    monkeypatch.setattr(codegen, "LARGE_SOURCE_MB", 0.0)  # a large source: the memory too
    codegen.compiled(ca.Function("cache_large", [x], [x * 5.0]), True)
    err = capsys.readouterr().err
    assert "compiling cache_large" in err and "or more" in err and "GB of memory" in err
    monkeypatch.setenv(codegen.QUIET_ENV, "1")
    codegen.compiled(ca.Function("cache_quiet", [x], [x * 3.0]), True)
    assert capsys.readouterr().err == ""


def test_expected_compile_time() -> None:
    """The estimate grows with the source and the optimisation level."""
    one_mb = 1_000_000
    o1, o2, o3 = (codegen.expected_compile_s(one_mb, [f"-O{k}", "-fPIC"]) for k in (1, 2, 3))
    assert 0 < o1 < o2 < o3
    assert codegen.expected_compile_s(2 * one_mb, ["-O2"]) == pytest.approx(2 * o2)


@pytest.mark.slow
def test_readme_main_job_twice_in_a_fresh_cache(tmp_path: Path) -> None:
    """The README's main job twice in an empty cache: the second run compiles nothing (no
    file added to the cache, no build notice) and prints the same figures."""
    env = {**os.environ, "CRYO_GYM_CACHE": str(tmp_path / "cache")}
    env.pop(codegen.QUIET_ENV, None)
    cmd = [sys.executable, "-m", "cryo_gym.evaluation.cli", "run", "--controller", "pi",
           "--scenario", "paper-pulses", "--json"]  # fmt: skip
    runs = []
    for _ in range(2):
        out = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=3600)
        assert out.returncode == 0, out.stderr[-2000:]
        runs.append((out, sorted(p.name for p in (tmp_path / "cache").rglob("*"))))
    (first, files1), (second, files2) = runs
    assert "cryo-gym: compiling" in first.stderr
    assert files2 == files1
    assert "cryo-gym: compiling" not in second.stderr and "cryo-gym: building" not in second.stderr
    j1, j2 = json.loads(first.stdout), json.loads(second.stdout)
    assert j1["J_c_cl"] == j2["J_c_cl"] and j1["J_s"] == j2["J_s"]
