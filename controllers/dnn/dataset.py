"""A data set written in shards with a manifest, resumable and parallel by episode.

One episode of the generator gives one shard, ``shard-<episode>.npz``: arrays with one row a
sample (``z``, ``u``, ``J_loc``, ``status``, ``success``, ...). ``manifest.json`` records the
data set's config, its seed, the code version, and per shard its episode, sample counts
and the SHA-256 of its arrays (not of the file: the same data give the same hash). A
shard also names itself in its zip comment (the data set's identity hash, its episode
and its content hash), so the shards can be verified without the manifest. Shards and
manifests are written to a temporary file, flushed and renamed (with the user's umask),
so a run killed at any moment leaves only complete files.

Resuming: run again with the same arguments, it verifies what is there and regenerates
what fails: a shard that is missing, empty, truncated, damaged (its content hash differs)
or unreadable is redone; a manifest that cannot be read is moved aside to
``manifest.json.damaged`` and rebuilt from the shards that name themselves as this data
set's and verify (a warning says so). No sample lost, none duplicated. Episode e draws its
randomness from ``SeedSequence([seed, e])``, so the data do not depend on the number of
workers or on the order episodes finish, and a data set grows: run again with the same
config and seed and more episodes, it keeps the verified shards and adds the new episodes
(the same data as a run of that size at once). ``last_run`` says what the last
``generate`` did (episodes generated, of them regenerated, shards adopted, manifest
rebuilt).

One writer at a time: ``generate`` holds an exclusive lock on ``.lock`` in the folder
(``fcntl.flock``: released by the system when the process ends, even by ``kill -9``); a
second writer gets a ``DatasetBusyError`` naming the holder's pid. Readers (``load``) take
no lock.

Workers: episodes run in this process, or on an ``executor`` given to ``generate``: any
object with ``map_unordered(fn, items)`` yielding ``(index, fn(items[index]))`` as each
finishes, such as the sweep executor ``cryo_gym.evaluation.executor.Executor`` (local
worker processes that die with this one, or a Ray cluster), which ``cryo-gym dnn
generate`` passes. Workers only generate; this process writes every shard and the
manifest, so a worker needs no shared file system and an orphaned worker writes nothing.

Errors: ``DatasetError`` (a ValueError) for a data set that cannot be used, naming the
file (a damaged manifest or shard, a missing array or key).
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib
import json
import os
import socket
import time
import warnings
import zipfile
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cryo_gym.fileio import atomic_write, quote

FORMAT = "cryo-gym-dnn-data/1"
MANIFEST = "manifest.json"
DAMAGED_MANIFEST = "manifest.json.damaged"
LOCK = ".lock"
_SHARD_KEYS = {"file": str, "episode": int, "n_samples": int, "n_failed": int, "sha256": str}


class DatasetError(ValueError):
    """A data set that cannot be used as it is (the message names the file)."""


class DatasetBusyError(DatasetError):
    """The folder is being written by another process (the message names its pid)."""


class _DamagedManifestError(DatasetError):
    """A manifest that cannot be read or lacks a field (``generate`` rebuilds it)."""


EpisodeFn = Callable[[int, np.random.SeedSequence, dict[str, Any]], dict[str, np.ndarray]]


def code_version() -> str:
    """The package version (and git commit when run from a checkout)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        v = version("cryo-gym")
    except PackageNotFoundError:
        v = "unknown"
    head = Path(__file__).resolve().parents[2] / ".git" / "HEAD"
    try:
        ref = head.read_text().strip()
        if ref.startswith("ref: "):
            ref = (head.parent / ref[5:]).read_text().strip()
        v += f"+g{ref[:10]}"
    except OSError:
        pass
    return v


def content_hash(arrays: dict[str, np.ndarray]) -> str:
    """SHA-256 of a shard's arrays (names, dtypes, shapes, bytes): the same data give the
    same hash whatever the file's zip metadata."""
    h = hashlib.sha256()
    for k in sorted(arrays):
        a = np.ascontiguousarray(arrays[k])
        h.update(f"{k}|{a.dtype.str}|{a.shape};".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def read_shard(path: Path) -> dict[str, np.ndarray]:
    """The arrays of the shard at ``path``; DatasetError naming the file if it is missing
    or cannot be read (truncated, damaged, not a shard)."""
    try:
        with np.load(path, allow_pickle=False) as f:
            return {k: f[k] for k in f.files}
    except FileNotFoundError:
        raise DatasetError(f"{path}: missing") from None
    except Exception as err:  # noqa: BLE001  (zip, zlib, npy and OS errors of a damaged file)
        raise DatasetError(f"{path}: not a readable shard ({type(err).__name__}: "
                           f"{quote(str(err), 200)})") from None  # fmt: skip


def shard_hash(path: Path) -> str | None:
    """The content hash of the shard at ``path``, or None if it cannot be read."""
    try:
        return content_hash(read_shard(path))
    except DatasetError:
        return None


def shard_record(path: Path) -> dict[str, Any] | None:
    """What the shard at ``path`` says of itself (its zip comment: ``dataset``, the
    identity hash of its data set, ``episode`` and ``sha256``), or None."""
    try:
        with zipfile.ZipFile(path) as z:
            record = json.loads(z.comment.decode())
    except Exception:  # noqa: BLE001  (no comment, a damaged file: no record)
        return None
    return record if isinstance(record, dict) else None


def json_hash(obj: Any) -> str:
    """A short SHA-256 (16 hex digits) of a JSON-able object, keys sorted."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()[:16]


def identity(config: dict[str, Any], seed: int, source: str) -> str:
    """The identity hash of a data set (its config, seed and source; not its size)."""
    return json_hash({"config": config, "seed": int(seed), "source": source})


def resolve(source: str | EpisodeFn) -> EpisodeFn:
    """An episode function, or ``"module:function"`` naming one (picklable for workers)."""
    if callable(source):
        return source
    module, _, name = str(source).partition(":")
    if not name:
        raise ValueError(f"source must be 'module:function', got {quote(source)}")
    return getattr(importlib.import_module(module), name)


def _generate(
    source: str | EpisodeFn, episode: int, seed: int, config: dict[str, Any]
) -> dict[str, np.ndarray]:
    """The samples of episode ``episode``: arrays of equal length, one row a sample."""
    fn = resolve(source)
    data = fn(episode, np.random.SeedSequence([seed, episode]), config)
    arrays = {k: np.asarray(v) for k, v in data.items()}
    lengths = {len(v) for v in arrays.values()}
    if len(lengths) > 1:
        raise ValueError(f"episode {episode}: arrays of unequal lengths {sorted(lengths)}")
    return arrays


def _entry(path: Path, episode: int, arrays: dict[str, np.ndarray]) -> dict[str, Any]:
    """The manifest entry of the shard at ``path`` holding ``arrays``."""
    n = len(next(iter(arrays.values()))) if arrays else 0
    success = arrays.get("success", np.ones(n, bool))
    return {
        "file": path.name,
        "episode": int(episode),
        "n_samples": int(n),
        "n_failed": int(np.count_nonzero(~np.asarray(success, bool))),
        "sha256": content_hash(arrays),
    }


def _write_shard(
    out: str, episode: int, arrays: dict[str, np.ndarray], ident: str
) -> dict[str, Any]:
    """Write episode ``episode``'s shard (atomically, naming itself in its zip comment);
    returns its manifest entry."""
    path = Path(out) / f"shard-{episode:05d}.npz"
    entry = _entry(path, episode, arrays)
    comment = json.dumps({"dataset": ident, "episode": int(episode), "sha256": entry["sha256"]})

    def write(fh: Any) -> None:
        np.savez(fh, **arrays)
        fh.seek(0)
        with zipfile.ZipFile(fh, "a") as z:
            z.comment = comment.encode()

    atomic_write(path, write, mode="w+b")
    return entry


def generate_item(item: tuple[str | EpisodeFn, int, int, dict[str, Any]]) -> dict[str, Any]:
    """The arrays of one episode, ``item = (source, episode, seed, config)``: the unit of
    work an executor runs (a module-level function, importable by its workers)."""
    source, episode, seed, config = item
    return _generate(source, episode, seed, config)


@contextlib.contextmanager
def _writer_lock(folder: Path) -> Iterator[None]:
    """Hold the folder's exclusive writer lock (``.lock``); DatasetBusyError naming the
    holder's pid when another process (or another writer here) holds it."""
    path = folder / LOCK
    fh = open(path, "a+")  # noqa: SIM115  (held for the whole block)
    try:
        try:
            import fcntl
        except ImportError:  # pragma: no cover  (not POSIX: no lock)
            fcntl = None
        if fcntl is not None:
            try:
                fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                fh.seek(0)
                try:
                    holder = json.loads(fh.read() or "{}")
                except ValueError:
                    holder = {}
                raise DatasetBusyError(
                    f"{folder} is being written by another process (pid "
                    f"{holder.get('pid', '?')} on {holder.get('host', '?')}, since "
                    f"{holder.get('since', '?')}; lock file {path}): a data set has one "
                    "writer at a time; wait for it to end, or stop it"
                ) from None
        fh.seek(0)
        fh.truncate()
        fh.write(json.dumps({"pid": os.getpid(), "host": socket.gethostname(),
                             "since": time.strftime("%Y-%m-%dT%H:%M:%S%z")}))  # fmt: skip
        fh.flush()
        yield
    finally:
        fh.close()  # releases the lock


class ShardedDataset:
    """The data set in folder ``out``: its manifest, generation and loading."""

    def __init__(self, out: str | Path) -> None:
        self.out = Path(out)
        self.last_run: dict[str, Any] = {}

    @property
    def manifest_path(self) -> Path:
        return self.out / MANIFEST

    def manifest(self) -> dict[str, Any]:
        """The manifest; FileNotFoundError if there is none, DatasetError naming the file
        if it cannot be read or lacks a field (``dnn generate`` with the same arguments
        rebuilds it)."""
        path = self.manifest_path
        if not path.is_file():
            raise FileNotFoundError(f"no data set in {self.out} (no {MANIFEST})")
        hint = "run dnn generate again with the same arguments to rebuild it"
        try:
            m = json.loads(path.read_bytes().decode("utf-8"))
        except (OSError, UnicodeDecodeError, ValueError) as err:
            raise _DamagedManifestError(f"{path} is damaged ({type(err).__name__}: "
                                        f"{quote(str(err), 120)}): {hint}") from None  # fmt: skip
        if not isinstance(m, dict):
            raise _DamagedManifestError(f"{path} is damaged (not a JSON object): {hint}")
        if m.get("format") != FORMAT:
            raise DatasetError(f"{path}: format {quote(m.get('format'))}, not {FORMAT}")
        kinds = {"n_episodes": int, "seed": int, "config": dict, "source": str, "shards": dict}
        for key, kind in kinds.items():
            if not isinstance(m.get(key), kind) or isinstance(m.get(key), bool):
                raise _DamagedManifestError(f"{path} is damaged (its {quote(key)} is missing or "
                                            f"not a {kind.__name__}): {hint}")  # fmt: skip
        for name, entry in m["shards"].items():
            if not isinstance(entry, dict) or any(
                not isinstance(entry.get(k), t) for k, t in _SHARD_KEYS.items()
            ):
                raise _DamagedManifestError(f"{path} is damaged (shard entry {quote(name)} "
                                            f"lacks {sorted(_SHARD_KEYS)}): {hint}")  # fmt: skip
        return m

    def _write_manifest(self, m: dict[str, Any]) -> None:
        shards = m["shards"]
        m["n_samples"] = sum(s["n_samples"] for s in shards.values())
        m["n_failed"] = sum(s["n_failed"] for s in shards.values())
        m["complete"] = len(shards) == m["n_episodes"]
        m["hash"] = _dataset_hash(m)
        text = json.dumps(m, indent=1, sort_keys=True)
        atomic_write(self.manifest_path, lambda fh: fh.write(text), mode="w")

    def generate(
        self,
        source: str | EpisodeFn,
        n_episodes: int,
        seed: int,
        config: dict[str, Any],
        executor: Any = None,
        progress: bool = False,
    ) -> dict[str, Any]:
        """Generate (or finish) ``n_episodes`` episodes; returns the manifest.

        A folder that holds a data set of another config or seed is refused rather than
        mixed; one of the same config and seed with fewer episodes grows (its verified
        shards are kept, the new episodes added; the result equals a data set generated at
        the larger size at once), one with more is refused (no shrinking). Shards that
        fail verification are regenerated and a damaged manifest rebuilt (module
        docstring); ``last_run`` then holds the episodes ``generated`` in this call, those
        of them ``regenerated`` (listed before but failing verification), the shards
        ``adopted`` (verified but not listed) and ``manifest_rebuilt``. ``executor``: where
        the episodes run (module docstring; None: in this process). DatasetBusyError if
        another process is writing the folder.
        """
        if int(n_episodes) < 1:
            raise ValueError(f"n_episodes must be >= 1, got {n_episodes}")
        if executor is not None and not callable(getattr(executor, "map_unordered", None)):
            raise TypeError("executor must have a map_unordered(fn, items) method (e.g. "
                            "cryo_gym.evaluation.executor.Executor), got "
                            f"{type(executor).__name__}")  # fmt: skip
        self.out.mkdir(parents=True, exist_ok=True)
        with _writer_lock(self.out):
            return self._generate_locked(source, int(n_episodes), int(seed), config,
                                         executor, progress)  # fmt: skip

    def _generate_locked(
        self,
        source: str | EpisodeFn,
        n_episodes: int,
        seed: int,
        config: dict[str, Any],
        executor: Any,
        progress: bool,
    ) -> dict[str, Any]:
        # The temporary files of a killed writer (its shards' and manifest's only).
        for pattern in (".shard-*.npz.*.tmp", f".{MANIFEST}.*.tmp"):
            for stray in self.out.glob(pattern):
                stray.unlink(missing_ok=True)
        config = json.loads(json.dumps(config))  # plain JSON types, as stored
        name = source if isinstance(source, str) else _qualname(source)
        ident = {"n_episodes": n_episodes, "seed": seed, "config": config, "source": name}
        ident_hash = identity(config, seed, name)
        run: dict[str, Any] = {"generated": [], "regenerated": [], "adopted": [],
                               "manifest_rebuilt": False}  # fmt: skip
        m = None
        if self.manifest_path.is_file():
            try:
                m = self.manifest()
            except _DamagedManifestError as err:
                self.manifest_path.replace(self.out / DAMAGED_MANIFEST)
                run["manifest_rebuilt"] = True
                warnings.warn(f"{err}; moved to {DAMAGED_MANIFEST} and rebuilt from the "
                              "shards that verify", RuntimeWarning, stacklevel=3)  # fmt: skip
        if m is not None:
            for k, v in ident.items():
                if k != "n_episodes" and m.get(k) != v:
                    held = m.get(k)
                    if isinstance(held, dict) and isinstance(v, dict):  # name the keys
                        keys = sorted(str(x) for x in set(held) | set(v)
                                      if held.get(x) != v.get(x))  # fmt: skip
                        raise ValueError(
                            f"{self.out} holds a data set with another {k}: its manifest's "
                            f"{k} differs in {', '.join(keys)} (held "
                            f"{quote({x: held.get(x) for x in keys})}, asked "
                            f"{quote({x: v.get(x) for x in keys})}): use another "
                            "folder, or remove it to start afresh"
                        )
                    raise ValueError(
                        f"{self.out} holds a data set with another {k} ({quote(held)}, "
                        f"asked {quote(v)}): use another folder, or remove it to start afresh"
                    )
            if n_episodes < int(m["n_episodes"]):
                raise ValueError(
                    f"{self.out} holds a data set of {m['n_episodes']} episodes, asked "
                    f"{n_episodes}: a data set grows but does not shrink (use another folder)"
                )
            # Growth: the same config and seed with more episodes keeps every verified
            # shard and adds the new episodes (episode e's data depend on (seed, e) only).
            if n_episodes > int(m["n_episodes"]):
                m.setdefault("grown", []).append({"from": int(m["n_episodes"]),
                                                  "to": n_episodes,
                                                  "code_version": code_version()})  # fmt: skip
            m["n_episodes"] = n_episodes
        else:
            m = {"format": FORMAT, **ident, "code_version": code_version(), "shards": {}}
            if run["manifest_rebuilt"]:
                m["rebuilt"] = [{"from": DAMAGED_MANIFEST, "code_version": code_version()}]
        # Keep only the shards that verify; the others are regenerated.
        for key, entry in list(m["shards"].items()):
            path = self.out / entry["file"]
            if not path.is_file() or shard_hash(path) != entry["sha256"]:
                del m["shards"][key]
                run["regenerated"].append(int(entry["episode"]))
        # Adopt the shards the manifest does not list (a rebuilt manifest, a shard written
        # just before a kill) that name themselves as this data set's and verify.
        for e in range(n_episodes):
            key = f"{e:05d}"
            path = self.out / f"shard-{key}.npz"
            if key in m["shards"] or not path.is_file():
                continue
            rec = shard_record(path)
            if not rec or rec.get("dataset") != ident_hash or rec.get("episode") != e:
                continue
            try:
                arrays = read_shard(path)
            except DatasetError:
                continue
            entry = _entry(path, e, arrays)
            if entry["sha256"] == rec.get("sha256"):
                m["shards"][key] = entry
                run["adopted"].append(e)
        todo = [e for e in range(n_episodes) if f"{e:05d}" not in m["shards"]]
        for e in todo:  # a shard's place taken by something that is not a file
            taken = self.out / f"shard-{e:05d}.npz"
            if taken.is_dir() and not any(taken.iterdir()):
                taken.rmdir()  # an empty directory holds nothing: the shard takes its place
            elif taken.exists() and not taken.is_file():
                raise DatasetError(f"{taken} is not a file (a directory with files?), where "
                                   f"episode {e}'s shard goes: move it away and run "
                                   "again")  # fmt: skip
        self._write_manifest(m)
        bar = None
        if progress and todo:
            from tqdm import tqdm

            bar = tqdm(total=len(todo), desc="episodes", unit="episode")
        self.last_run = run
        for entry in self._dispatch(source, todo, seed, config, executor, ident_hash):
            m["shards"][f"{entry['episode']:05d}"] = entry
            self._write_manifest(m)
            run["generated"].append(int(entry["episode"]))
            if bar is not None:
                bar.update(1)
                bar.set_postfix(samples=sum(s["n_samples"] for s in m["shards"].values()))
        if bar is not None:
            bar.close()
        run["regenerated"] = sorted(set(run["regenerated"]) & set(run["generated"]))
        return self.manifest()

    def _dispatch(
        self,
        source: str | EpisodeFn,
        todo: list[int],
        seed: int,
        config: dict[str, Any],
        executor: Any,
        ident: str,
    ) -> Iterable[dict[str, Any]]:
        """The manifest entry of each episode of ``todo`` as its shard is written here."""
        out = str(self.out)
        if executor is None:
            for e in todo:
                yield _write_shard(out, e, _generate(source, e, seed, config), ident)
        elif todo:
            items = [(source, e, seed, config) for e in todo]
            for k, arrays in executor.map_unordered(generate_item, items):
                yield _write_shard(out, todo[k], arrays, ident)

    def load(self, verify: bool = True, require: Sequence[str] = ()) -> dict[str, np.ndarray]:
        """All samples, shards in episode order, concatenated; checks every shard's hash
        (``verify``) and that every shard holds the arrays ``require``, of one length.
        DatasetError naming the file for a shard that is missing, unreadable, damaged or
        incomplete (``dnn generate`` with the same arguments regenerates it)."""
        m = self.manifest()
        hint = "run dnn generate again with the same arguments to regenerate it"
        parts: dict[str, list[np.ndarray]] = {}
        for key in sorted(m["shards"]):
            entry = m["shards"][key]
            path = self.out / entry["file"]
            try:
                arrays = read_shard(path)
            except DatasetError as err:
                raise DatasetError(f"{err}: {hint}") from None
            if verify and content_hash(arrays) != entry["sha256"]:
                raise DatasetError(f"{path} does not match its hash in the manifest: {hint}")
            missing = [k for k in require if k not in arrays]
            if missing:
                raise DatasetError(f"{path} has no array {', '.join(missing)} (it holds "
                                   f"{sorted(arrays)})")  # fmt: skip
            if len({len(v) for v in arrays.values() if v.ndim}) > 1:
                raise DatasetError(f"{path}: its arrays have different lengths")
            for k, v in arrays.items():
                parts.setdefault(k, []).append(v)
        try:
            return {k: np.concatenate(v) for k, v in parts.items()}
        except ValueError as err:
            raise DatasetError(f"{self.out}: the shards' arrays do not fit together: "
                               f"{err}") from None  # fmt: skip


def _qualname(fn: Callable[..., Any]) -> str:
    return f"{fn.__module__}:{fn.__qualname__}"


def _dataset_hash(m: dict[str, Any]) -> str:
    h = hashlib.sha256()
    h.update(json.dumps({k: m[k] for k in ("config", "seed", "source")}, sort_keys=True).encode())
    for key in sorted(m["shards"]):
        h.update(f"{key}:{m['shards'][key]['sha256']};".encode())
    return h.hexdigest()[:16]
