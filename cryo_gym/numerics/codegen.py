"""Compile CasADi functions to C once and cache the shared library.

The plant step and output functions are generated as C (``Function.generate``), compiled
with the system C compiler and loaded back with ``casadi.external``. Builds are cached in
``$CRYO_GYM_CACHE`` (default ``~/.cache/cryo-gym``) under a hash of the serialised function,
so a given model compiles once per machine. Set ``CRYO_GYM_JIT=0`` to skip compilation and
use CasADi's virtual machine (slower, same numbers); a failed compilation falls back to it
with a warning.

Machine flags (``machine_flags``): on x86-64 every library is compiled for the CPU it runs on
(``-march=native``, e.g. AVX2/AVX-512 vectors in the helium kernel) with
``-ffp-contract=off``, so that no multiply-add is fused and every result stays bitwise that
of the baseline x86-64 build (IEEE operations in the same order; checked against the
baseline build in the tests); the cache key holds the compiler's expansion of
``-march=native`` (``machine_signature``), so a cache copied to another CPU rebuilds
rather than loading code for instructions it may lack. ``CRYO_GYM_NATIVE=0`` compiles for
the baseline x86-64 (same numbers, slower).
"""

from __future__ import annotations

import functools
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
import warnings
from collections.abc import Callable
from pathlib import Path

import casadi as ca

OPT_FLAGS = ["-O2", "-fPIC", "-shared", "-ffp-contract=off"]
"""Flags of every generated library (-ffp-contract=off: no fused multiply-add on any
architecture, so the compiled, lane-parallel and virtual-machine numbers agree bitwise;
baseline x86-64 has no FMA instruction, aarch64 would fuse by default)."""
NATIVE_ENV = "CRYO_GYM_NATIVE"
"""Environment variable: 0 / false / no / off compiles for the baseline x86-64 only."""
NATIVE_FLAGS = ("-march=native", "-ffp-contract=off")
"""Machine flags (x86-64): the CPU's own instruction set, no fused multiply-add."""


def cache_dir() -> Path:
    """Directory holding the compiled libraries."""
    root = os.environ.get("CRYO_GYM_CACHE") or Path.home() / ".cache" / "cryo-gym"
    path = Path(root) / f"casadi-{ca.__version__}"
    path.mkdir(parents=True, exist_ok=True)
    return path


def jit_enabled() -> bool:
    """Whether compilation is enabled (``CRYO_GYM_JIT`` unset or not 0) and a compiler
    exists."""
    if os.environ.get("CRYO_GYM_JIT", "1").strip().lower() in ("0", "false", "no", "off"):
        return False
    return find_compiler() is not None


def find_compiler() -> str | None:
    """The C compiler: ``$CC``, else gcc or cc on the PATH, else None."""
    return os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")


@functools.cache
def _native_probe(compiler: str) -> str | None:
    """The instruction set that ``NATIVE_FLAGS`` select here: the -m options (gcc) or
    target cpu and features (clang) of the compiler's cc1 / -cc1 line; None if it rejects
    the flags."""
    try:
        out = subprocess.run(
            [compiler, *NATIVE_FLAGS, "-E", "-v", "-x", "c", os.devnull],
            check=True, capture_output=True, text=True, timeout=60,
        )  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return None
    toks = " ".join(ln for ln in out.stderr.splitlines() if "cc1" in ln).split()
    target = ("-target-cpu", "-target-feature", "-tune-cpu")
    keep = [t for i, t in enumerate(toks) if t.startswith("-m") or (i and toks[i - 1] in target)]
    return " ".join(keep) or None


def machine_flags(compiler: str | None = None) -> list[str]:
    """``NATIVE_FLAGS`` on x86-64 when ``CRYO_GYM_NATIVE`` is not 0 and the compiler takes
    them, else none (see the module docstring)."""
    if os.environ.get(NATIVE_ENV, "1").strip().lower() in ("0", "false", "no", "off"):
        return []
    if platform.machine().lower() not in ("x86_64", "amd64"):
        return []
    cc = compiler or find_compiler()
    if cc is None or _native_probe(cc) is None:
        return []
    return list(NATIVE_FLAGS)


def machine_signature(compiler: str | None = None) -> str:
    """What ``machine_flags`` mean on this machine (the compiler's expansion of
    ``-march=native``: the CPU's instruction set), "" without machine flags: part of every
    cache key of code compiled with them."""
    cc = compiler or find_compiler()
    if not machine_flags(cc) or cc is None:
        return ""
    return _native_probe(cc) or ""


def build_key(flags: list[str], compiler: str | None = None) -> str:
    """The part of a cache key that the compilation adds to the source: the architecture,
    flags, machine flags and their meaning here (``machine_signature``)."""
    head = f"{platform.machine()} " + " ".join([*flags, *machine_flags(compiler)])
    return head + "\n" + machine_signature(compiler)


_LINKED: dict[str, Path] = {}


def register_linked_library(lib: Path) -> None:
    """Link the shared library ``lib`` into every library compiled from now on in this
    process (``build_library``, ``simd_map``): the one that defines external Functions
    which generated code may call (the helium property kernel registers itself when it
    is built)."""
    _LINKED[Path(lib).name] = Path(lib)


def linked_kernels() -> list[Path]:
    """The libraries registered with ``register_linked_library`` in this process: code
    generated from graphs that call them links them (``build_library``), and their names
    are part of its cache key (``library_key``)."""
    return list(_LINKED.values())


def library_key(flags: list[str]) -> str:
    """The part of a cache key that compiling with ``flags`` and linking the kernel
    libraries adds to the source: ``build_key(flags)`` and the ``linked_kernels`` names."""
    return build_key(flags) + " ".join(sorted(p.name for p in linked_kernels()))


def text_source(filename: str, text: str) -> Callable[[Path], Path]:
    """A ``write_source`` for ``compile_library``: ``text`` written to ``filename``."""

    def write(folder: Path) -> Path:
        c_file = folder / filename
        c_file.write_text(text)
        return c_file

    return write


def cached_transform(
    f: ca.Function, transform: Callable[[ca.Function], ca.Function], tag: str
) -> ca.Function:
    """``transform(f)``, computed once per machine and kept in the cache (CasADi's own
    serialisation), keyed by a hash of ``f``. For slow symbolic passes such as ``ca.cse``."""
    digest = hashlib.sha256(f.serialize().encode()).hexdigest()[:20]
    path = cache_dir() / f"{f.name()}_{tag}_{digest}.casadi"
    if path.exists():
        try:
            return ca.Function.load(str(path))
        except RuntimeError:
            path.unlink(missing_ok=True)  # a corrupt cache entry: rebuild it
    g = transform(f)
    tmp = path.with_suffix(f".{os.getpid()}.tmp")
    g.save(str(tmp))
    os.replace(tmp, path)
    return g


def compiled(
    f: ca.Function,
    enabled: bool | None = None,
    with_jacobian: bool = False,
    flags: list[str] | None = None,
) -> ca.Function:
    """A compiled copy of ``f`` (same inputs and outputs), or ``f`` itself if compilation is
    disabled or fails. ``with_jacobian`` puts ``f.jacobian()`` in the same library, so that
    CasADi can differentiate the compiled function (e.g. for ``nlpsol``). ``flags``: the
    compiler flags (default ``OPT_FLAGS``; ``machine_flags`` are added)."""
    flags = list(OPT_FLAGS if flags is None else flags)
    if enabled is None:
        enabled = jit_enabled()
    if not enabled:
        return f
    key = f.serialize() + library_key(flags)
    digest = hashlib.sha256(key.encode()).hexdigest()[:20]
    name = f.name()
    lib = cache_dir() / f"{name}{'_jac' if with_jacobian else ''}_{digest}.so"
    if not lib.exists():
        try:
            build_library(f, lib, flags, extra=[f.jacobian()] if with_jacobian else None)
        except (OSError, subprocess.CalledProcessError) as err:
            warnings.warn(
                f"compiling {name} failed ({err}); using the CasADi virtual machine",
                RuntimeWarning,
                stacklevel=2,
            )
            return f
    return ca.external(name, str(lib))


def compiled_with_jacobian(f: ca.Function, enabled: bool | None = None) -> ca.Function:
    """``compiled(f, enabled, with_jacobian=True)``."""
    return compiled(f, enabled, with_jacobian=True)


def compile_library(
    lib: Path,
    write_source: Callable[[Path], Path],
    flags: list[str],
    compiler: str | None = None,
    link: list[str] | None = None,
) -> None:
    """Compile the C source that ``write_source(folder)`` writes (it returns the file) into
    the shared library ``lib``: in a temporary folder next to ``lib`` and renamed to it
    atomically (same file system), so a half-written library is never named. ``flags`` are
    used as given (callers that want ``machine_flags`` add them, and ``build_key`` to their
    cache key)."""
    cc = compiler or find_compiler()
    if cc is None:
        raise OSError("no C compiler found (set CC, or install gcc or cc)")
    with tempfile.TemporaryDirectory(dir=lib.parent) as tmp:
        c_file = write_source(Path(tmp))
        tmp_lib = Path(tmp) / lib.name
        subprocess.run(
            [cc, *flags, str(c_file), *(link or []), "-o", str(tmp_lib),
             "-lm"],
            check=True,
            capture_output=True,
        )  # fmt: skip
        os.replace(tmp_lib, lib)


def build_library(
    f: ca.Function, lib: Path, flags: list[str], extra: list[ca.Function] | None = None
) -> None:
    """The C code of ``f`` and the Functions ``extra`` (one file, ``<f's name>.c``)
    compiled into ``lib`` with ``flags`` and ``machine_flags``, linking the kernel
    libraries (``linked_kernels``); raises as ``compile_library``."""

    def write_source(folder: Path) -> Path:
        src = f"{f.name()}.c"
        cg = ca.CodeGenerator(src, {"with_header": False})
        cg.add(f)
        for g in extra or []:
            cg.add(g)
        cg.generate(str(folder) + os.sep)
        return folder / src

    flags = [*flags, *machine_flags()]
    compile_library(lib, write_source, flags, link=[str(p) for p in linked_kernels()])
