"""Compile CasADi functions to C once and cache the shared library.

The plant step and output functions are generated as C (``Function.generate``), compiled
with the system C compiler and loaded back with ``casadi.external``. Builds are cached in
``$CRYO_GYM_CACHE`` (default ``~/.cache/cryo-gym``; ``cache_dir``), so a given model
compiles once per machine. Set ``CRYO_GYM_JIT=0`` to skip compilation and use CasADi's
virtual machine (slower, same numbers); a failed compilation falls back to it with a
warning.

Cache keys (``function_key``, ``build_key``, ``library_key``) depend on the function and
the build only: CasADi's serialisation of the function with every path inside the cache
folder written relative to it, the compiler flags, the machine flags and their meaning
here, the names of the linked kernel libraries (which name their content) and
``CACHE_FORMAT``. The folder's own path is in no key and in no library (a library finds
the libraries it links in its own folder, ``$ORIGIN``), so a cache copied or moved to
another path is used as it is. ``cached_transform`` results are stored with the cache
folder's path replaced by a placeholder and returned as loaded back from that form, and
the transform runs on a copy of its input, so a run that computes a transform and a run
that loads it build the same graphs on it (the same keys downstream, the same code).

Integrity: every library and stored transform is written under a temporary name and
renamed into place (never written in place), with a seal beside it (``<file>.sha256``:
size and SHA-256). A file is used only if its seal matches (``verified``); a missing,
truncated or altered file, or one without a seal, is rebuilt.

Notices: a build expected to take more than ``LONG_BUILD_S`` seconds (a compilation, by the
size of its C source and the optimisation level, ``expected_compile_s``; a slow symbolic
transform, by the size of its input) logs one line on the ``cryo_gym.compile`` logger
first, saying what is built and about how long it may take; a cache hit logs nothing. The
logger prints to stderr unless its level is raised (``logging.getLogger("cryo_gym.compile")
.setLevel(logging.WARNING)``) or ``CRYO_GYM_QUIET=1``.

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
import inspect
import logging
import os
import platform
import shutil
import stat
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import casadi as ca

OPT_FLAGS = ["-O2", "-fPIC", "-shared", "-ffp-contract=off"]
"""Flags of every generated library (-ffp-contract=off: no fused multiply-add on any
architecture, so the compiled, lane-parallel and virtual-machine numbers agree bitwise;
baseline x86-64 has no FMA instruction, aarch64 would fuse by default)."""
NATIVE_ENV = "CRYO_GYM_NATIVE"
"""Environment variable: 0 / false / no / off compiles for the baseline x86-64 only."""
NATIVE_FLAGS = ("-march=native", "-ffp-contract=off")
"""Machine flags (x86-64): the CPU's own instruction set, no fused multiply-add."""
CACHE_FORMAT = "3"
"""Version of the cache's layout (sealed files, libraries that find their kernels in their
own folder, relocatable transforms): part of every key."""
LONG_BUILD_S = 5.0
"""Builds expected to take longer than this [s] are announced (module docstring)."""
COMPILE_S_PER_MB = {"-O0": 3.0, "-O1": 10.0, "-O2": 18.0, "-O3": 22.0}
"""Seconds of compilation per MB of CasADi's generated C by optimisation level, on the
project's 2-core machines under moderate load (idle about 0.6x these, fully loaded about
2x; e.g. the plant's fresh ROS2 step, 0.9 MB at -O2: 9.4 s idle, 35 s at load 7): the
estimate of ``expected_compile_s``."""
LARGE_SOURCE_MB = 5.0
"""C sources above this size [MB] compile slower than in proportion and need much memory:
their notice says "or more" and the memory (``COMPILE_GB_PER_MB``)."""
COMPILE_GB_PER_MB = 0.6
"""The compiler's memory per MB of generated C (-O1, the N = 400 horizon of S1: 31 MB of C,
about 20 GB)."""
TRANSFORM_S_PER_OP = 2e-5
"""Seconds per operation of the input of a symbolic transform (``ca.cse`` and the
call-site rewrites, ``cached_transform``; the N = 400 S1 prediction's 962,130 operations
merge in 10-20 s)."""
QUIET_ENV = "CRYO_GYM_QUIET"
"""Environment variable: 1 / true / yes / on silences the build notices."""
_RW_ALL = stat.S_IRUSR | stat.S_IWUSR | stat.S_IRGRP | stat.S_IWGRP | stat.S_IROTH | stat.S_IWOTH
"""Mode of a new stored file before the umask (read and write for all)."""
_PLACEHOLDER = "@CRYO_GYM_CACHE@"
"""The cache folder's path in stored transforms (``cached_transform``)."""

log = logging.getLogger("cryo_gym.compile")
"""The build notices (module docstring)."""


class _StderrHandler(logging.Handler):
    """Writes to the ``sys.stderr`` of the moment (so captured or redirected stderr gets
    the notices too)."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            sys.stderr.write(self.format(record) + "\n")
            sys.stderr.flush()
        except Exception:  # noqa: BLE001 - logging must not raise
            self.handleError(record)


if not log.handlers:
    _handler = _StderrHandler()
    _handler.setFormatter(logging.Formatter("cryo-gym: %(message)s"))
    log.addHandler(_handler)
    log.setLevel(logging.INFO)
    log.propagate = False


def _off(name: str, default: str) -> bool:
    return os.environ.get(name, default).strip().lower() in ("0", "false", "no", "off")


def notice(message: str) -> None:
    """One line on the ``cryo_gym.compile`` logger (stderr by default), unless
    ``CRYO_GYM_QUIET`` is set."""
    if os.environ.get(QUIET_ENV, "").strip().lower() in ("1", "true", "yes", "on"):
        return
    log.info(message)


def _duration(seconds: float) -> str:
    if seconds < 90:
        return f"about {max(5, round(seconds / 5) * 5):.0f} s"
    return f"about {max(2, round(seconds / 60)):.0f} min"


def cache_dir() -> Path:
    """Directory holding the compiled libraries (absolute; created if missing)."""
    root = os.environ.get("CRYO_GYM_CACHE") or Path.home() / ".cache" / "cryo-gym"
    path = Path(os.path.abspath(os.path.expanduser(str(root)))) / f"casadi-{ca.__version__}"
    path.mkdir(parents=True, exist_ok=True)
    return path


def jit_enabled() -> bool:
    """Whether compilation is enabled (``CRYO_GYM_JIT`` unset or not 0) and a compiler
    exists."""
    if _off("CRYO_GYM_JIT", "1"):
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
    if _off(NATIVE_ENV, "1"):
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
    """The part of a cache key that the compilation adds to the source: ``CACHE_FORMAT``,
    the architecture, flags, machine flags and their meaning here (``machine_signature``)."""
    head = f"format {CACHE_FORMAT} {platform.machine()} " + " ".join(
        [*flags, *machine_flags(compiler)]
    )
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


# -- keys -------------------------------------------------------------------------------
def _decode(text: str) -> bytes:
    """The bytes of CasADi's text serialisation (two letters a-p per byte, low nibble
    first)."""
    raw = text.encode("ascii")
    return bytes((raw[i] - 97) | (raw[i + 1] - 97) << 4 for i in range(0, len(raw), 2))


def _encode(data: bytes) -> str:
    """Inverse of ``_decode``."""
    return "".join(chr(97 + (b & 15)) + chr(97 + (b >> 4)) for b in data)


def _rebase(text: str, old: str, new: str) -> str:
    """CasADi's text serialisation ``text`` with every string that begins with the folder
    ``old`` (e.g. an external library's path) made to begin with ``new`` instead, its length
    field (4 bytes before it) updated."""
    prefix = os.fsencode(old.rstrip(os.sep) + os.sep)
    pattern = _encode(prefix)
    out, pos = [], 0
    i = text.find(pattern)
    while i >= 0:
        if i % 2 == 0 and i >= 8:
            length = int.from_bytes(_decode(text[i - 8 : i]), "little", signed=True)
            end = i + 2 * length
            value = _decode(text[i:end]) if len(prefix) <= length <= 4096 else b"\0"
            if end <= len(text) and b"\0" not in value:
                value = os.fsencode(new.rstrip(os.sep) + os.sep) + value[len(prefix) :]
                head = _encode(len(value).to_bytes(4, "little", signed=True))
                out += [text[pos : i - 8], head, _encode(value)]
                pos = end
                i = text.find(pattern, end)
                continue
        i = text.find(pattern, i + 1)
    out.append(text[pos:])
    return "".join(out)


def _portable(text: str) -> str:
    """``text`` (a serialisation) with the cache folder's path replaced by a placeholder."""
    return _rebase(text, str(cache_dir()), _PLACEHOLDER)


def function_key(f: ca.Function) -> str:
    """SHA-256 of ``f``'s serialisation with every path inside the cache folder written
    relative to it (the libraries of the externals it calls, whose names name their
    content): the same for the same function wherever the cache is."""
    return hashlib.sha256(_portable(f.serialize()).encode()).hexdigest()


def _digest(*parts: str) -> str:
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:20]


def transform_key(transform: Callable[..., Any]) -> str:
    """SHA-256 of the source of ``transform`` (a function, method, lambda or
    ``functools.partial``) and of the functions it calls by global name or holds in its
    closure, followed in its own top-level package and in this one, with the plain values
    (str, int, float, bool, None, tuples of them) of its closure: a change of that code
    changes the key. Code reached otherwise (methods called through attributes, module
    constants) is not followed: a change there must change the caller's tag."""
    roots = {__name__.split(".")[0]}
    parts: list[str] = []
    seen: set[int] = set()

    def names(code: Any) -> list[str]:
        out = list(code.co_names)
        for c in code.co_consts:
            if inspect.iscode(c):
                out += names(c)
        return out

    def visit(obj: Any) -> None:
        if isinstance(obj, functools.partial):
            parts.append(repr([a for a in obj.args if _plain(a)]))
            visit(obj.func)
            return
        fn = inspect.unwrap(getattr(obj, "__func__", obj))
        code = getattr(fn, "__code__", None)
        if code is None or id(code) in seen:
            return
        if str(getattr(fn, "__module__", "") or "").split(".")[0] not in roots:
            return
        seen.add(id(code))
        try:
            parts.append(inspect.getsource(fn))
        except (OSError, TypeError):
            parts.append(code.co_code.hex())
        glob = getattr(fn, "__globals__", {})
        for name in names(code):
            if name in glob:
                visit(glob[name])
        for cell in getattr(fn, "__closure__", None) or ():
            try:
                value = cell.cell_contents
            except ValueError:
                continue
            if _plain(value):
                parts.append(repr(value))
            else:
                visit(value)

    top = getattr(getattr(transform, "func", transform), "__module__", None) or ""
    roots.add(str(top).split(".")[0])
    visit(transform)
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()


def _plain(value: Any) -> bool:
    if isinstance(value, tuple):
        return all(_plain(v) for v in value)
    return value is None or isinstance(value, (str, int, float, bool))


# -- sealed files ------------------------------------------------------------------------
def _seal_of(path: Path) -> Path:
    return path.with_name(path.name + ".sha256")


def _seal_text(data: bytes) -> str:
    return f"{len(data)} {hashlib.sha256(data).hexdigest()}\n"


def verified(path: Path) -> bool:
    """Whether ``path`` exists with a seal (``<file>.sha256``) that matches its size and
    SHA-256 (module docstring)."""
    return _verified_bytes(path) is not None


def _verified_bytes(path: Path) -> bytes | None:
    """The content of ``path`` if it matches its seal, else None."""
    try:
        seal = _seal_of(path).read_text().split()
        if len(seal) != 2 or int(seal[0]) != path.stat().st_size:
            return None
        data = path.read_bytes()
    except (OSError, ValueError):
        return None
    return data if _seal_text(data).split() == seal else None


def read_sealed(path: Path) -> bytes | None:
    """The content of ``path`` written by ``write_sealed``, or None when it is missing or
    does not match its seal (the caller then rebuilds it)."""
    return _verified_bytes(path)


def discard(path: Path) -> None:
    """Remove ``path`` and its seal (missing files are fine)."""
    for p in (path, _seal_of(path)):
        p.unlink(missing_ok=True)


def _fsynced(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _install(tmp: Path, path: Path) -> None:
    """Move the finished file ``tmp`` (same file system) to ``path`` with its seal: both
    written under temporary names and renamed into place, the file first."""
    _fsynced(tmp)
    seal_tmp = tmp.with_name(tmp.name + ".sha256")
    seal_tmp.write_text(_seal_text(tmp.read_bytes()))
    _fsynced(seal_tmp)
    os.replace(tmp, path)
    os.replace(seal_tmp, _seal_of(path))


def write_sealed(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically, with its seal (module docstring); the file's
    mode follows the umask."""
    name = str(path.parent / f".{path.name}.{os.getpid()}.{os.urandom(4).hex()}.tmp")
    fd = os.open(name, os.O_WRONLY | os.O_CREAT | os.O_EXCL, _RW_ALL)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        _install(Path(name), path)
    finally:
        Path(name).unlink(missing_ok=True)
        Path(name + ".sha256").unlink(missing_ok=True)


# -- transforms --------------------------------------------------------------------------
def text_source(filename: str, text: str) -> Callable[[Path], Path]:
    """A ``write_source`` for ``compile_library``: ``text`` written to ``filename``."""

    def write(folder: Path) -> Path:
        c_file = folder / filename
        c_file.write_text(text)
        return c_file

    return write


def _load_transform(path: Path) -> ca.Function | None:
    """The stored transform at ``path`` (its seal checked, the placeholder made this cache
    folder), or None if it is missing or fails either check (then it is discarded)."""
    data = _verified_bytes(path)
    if data is None:
        if path.exists() or _seal_of(path).exists():
            discard(path)
        return None
    try:
        return _loaded(data.decode("ascii"))
    except (RuntimeError, UnicodeDecodeError):
        discard(path)
        return None


def cached_transform(
    f: ca.Function, transform: Callable[[ca.Function], ca.Function], tag: str
) -> ca.Function:
    """``transform(f)``, computed once per machine and kept in the cache (CasADi's own
    serialisation, sealed and with the cache folder's path as a placeholder), for slow
    symbolic passes such as ``ca.cse``. Keyed by ``function_key(f)``, ``tag`` and
    ``transform_key(transform)``. On a miss the transform runs on a copy of ``f`` (its
    side effects on the Functions ``f`` calls, such as cached derivatives, stay off this
    process's instances), and the result is always the stored form loaded back, so this
    process and the graphs built on the result are the same whether it was computed or
    loaded."""
    key = _digest(function_key(f), tag, transform_key(transform), CACHE_FORMAT)
    path = cache_dir() / f"{f.name()}_{tag}_{key}.casadi"
    g = _load_transform(path)
    if g is not None:
        return g
    n_ops = f.n_instructions() if f.is_a("SXFunction") else 0
    expected = n_ops * TRANSFORM_S_PER_OP
    if expected > LONG_BUILD_S:
        notice(
            f"building {f.name()} ({tag}, {n_ops:,} operations): {_duration(expected)}, once; "
            f"cached in {cache_dir()}"
        )
    # on a copy: later derivatives of the Functions f calls would use derivatives that the
    # transform cached in them, and build other graphs than after a hit
    text = _portable(transform(ca.Function.deserialize(f.serialize())).serialize())
    write_sealed(path, text.encode("ascii"))
    return _loaded(text)


def _loaded(text: str) -> ca.Function:
    """The Function of a stored transform's text (the placeholder made this cache folder)."""
    return ca.Function.deserialize(_rebase(text, _PLACEHOLDER, str(cache_dir())))


# -- libraries ---------------------------------------------------------------------------
def compiled(
    f: ca.Function,
    enabled: bool | None = None,
    with_jacobian: bool = False,
    flags: list[str] | None = None,
) -> ca.Function:
    """A compiled copy of ``f`` (same inputs and outputs), or ``f`` itself if compilation is
    disabled or fails. ``with_jacobian`` puts ``f.jacobian()`` in the same library, so that
    CasADi can differentiate the compiled function (e.g. for ``nlpsol``). ``flags``: the
    compiler flags (default ``OPT_FLAGS``; ``machine_flags`` are added). Keyed by
    ``function_key(f)``, ``library_key(flags)`` and ``with_jacobian``."""
    flags = list(OPT_FLAGS if flags is None else flags)
    if enabled is None:
        enabled = jit_enabled()
    if not enabled:
        return f
    digest = _digest(function_key(f), library_key(flags), f"jacobian {with_jacobian}")
    name = f.name()
    lib = cache_dir() / f"{name}{'_jac' if with_jacobian else ''}_{digest}.so"
    return load_external(
        name,
        lib,
        lambda: build_library(f, lib, flags, [f.jacobian()] if with_jacobian else None),
        fallback=f,
    )


def load_external(
    name: str, lib: Path, build: Callable[[], None], fallback: ca.Function | None = None
) -> ca.Function:
    """``casadi.external(name, lib)``, building ``lib`` first (``build()``) unless it is
    ``verified``, and once more if it is verified but does not load. If building fails
    (OSError, CalledProcessError) or the rebuilt library does not load either: ``fallback``
    with a RuntimeWarning, or the error if ``fallback`` is None."""
    try:
        if not verified(lib):
            discard(lib)
            build()
        try:
            return ca.external(name, str(lib))
        except RuntimeError:  # sealed, yet it does not load: once more from scratch
            discard(lib)
            build()
            return ca.external(name, str(lib))
    except (OSError, subprocess.CalledProcessError, RuntimeError) as err:
        if fallback is None:
            raise
        detail = (getattr(err, "stderr", b"") or b"").decode(errors="replace")[:300]
        warnings.warn(
            f"compiling {name} failed ({err} {detail}".rstrip() + "); using the CasADi virtual "
            "machine",
            RuntimeWarning,
            stacklevel=3,
        )
        return fallback


def compiled_with_jacobian(f: ca.Function, enabled: bool | None = None) -> ca.Function:
    """``compiled(f, enabled, with_jacobian=True)``."""
    return compiled(f, enabled, with_jacobian=True)


def expected_compile_s(c_bytes: int, flags: list[str]) -> float:
    """Rough duration [s] of compiling ``c_bytes`` of C with ``flags`` (their last -O
    level, ``COMPILE_S_PER_MB``)."""
    level = next((g for g in reversed(flags) if g.startswith("-O")), "-O0")
    return c_bytes / 1e6 * COMPILE_S_PER_MB.get(level, COMPILE_S_PER_MB["-O2"])


def _link_flags(lib: Path, link: list[str]) -> list[str]:
    """The shared library's own name (soname / install name: libraries that link it record
    that name, not a path) and, when it links others, its own folder as the place to find
    them."""
    if sys.platform == "darwin":
        own = [f"-Wl,-install_name,@rpath/{lib.name}"]
        return own + (["-Wl,-rpath,@loader_path"] if link else [])
    return [f"-Wl,-soname,{lib.name}"] + (["-Wl,-rpath,$ORIGIN"] if link else [])


def compile_library(
    lib: Path,
    write_source: Callable[[Path], Path],
    flags: list[str],
    compiler: str | None = None,
    link: list[str] | None = None,
    expected_s: float | None = None,
) -> None:
    """Compile the C source that ``write_source(folder)`` writes (it returns the file) into
    the shared library ``lib``: in a temporary folder next to ``lib``, then renamed to it
    with its seal (a half-written library is never named; ``verified``). ``link``: the
    libraries it links (found at run time in ``lib``'s own folder). ``flags`` are used as
    given (callers that want ``machine_flags`` add them, and ``build_key`` to their cache
    key). A compilation expected to take more than ``LONG_BUILD_S`` (``expected_s``, by
    default ``expected_compile_s`` of the source) is announced (``notice``)."""
    cc = compiler or find_compiler()
    if cc is None:
        raise OSError("no C compiler found (set CC, or install gcc or cc)")
    link = list(link or [])
    with tempfile.TemporaryDirectory(dir=lib.parent) as tmp:
        c_file = write_source(Path(tmp))
        expected = (
            expected_compile_s(c_file.stat().st_size, flags) if expected_s is None else expected_s
        )
        if expected > LONG_BUILD_S:
            mb = c_file.stat().st_size / 1e6
            large = (
                f" or more, and about {mb * COMPILE_GB_PER_MB:.0f} GB of memory"
                if mb > LARGE_SOURCE_MB and expected_s is None
                else ""
            )
            notice(
                f"compiling {lib.name.rsplit('_', 1)[0]} ({mb:.1f} MB of C) to machine code: "
                f"{_duration(expected)}{large}, once; cached in {lib.parent}"
            )
        tmp_lib = Path(tmp) / lib.name
        t0 = time.perf_counter()
        subprocess.run(
            [cc, *flags, *_link_flags(lib, link), str(c_file), *link, "-o", str(tmp_lib),
             "-lm"],
            check=True,
            capture_output=True,
        )  # fmt: skip
        log.debug("compiled %s in %.1f s", lib.name, time.perf_counter() - t0)
        _install(tmp_lib, lib)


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
