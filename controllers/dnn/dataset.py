"""A data set written in shards with a manifest, resumable and parallel by episode.

One episode of the generator gives one shard, ``shard-<episode>.npz``: arrays with one row a
sample (``z``, ``u``, ``J_loc``, ``status``, ``success``, ...). ``manifest.json`` records the
data set's config, its seed, the code version, and per shard its episode, sample counts
and the SHA-256 of its arrays (not of the file: the same data give the same hash). Shards
are written to a temporary file and renamed, and the manifest is rewritten the same way
after each shard, so a run killed at any moment leaves only
complete shards and a manifest naming a subset of them. Run again with the same arguments,
it verifies what is there, skips finished episodes and (re)generates the rest: no sample
lost, none duplicated. Episode e draws its randomness from ``SeedSequence([seed, e])``,
so the data do not depend on the number of workers or on the order episodes finish, and
a data set grows: run again with the same config and seed and more episodes, it keeps the
verified shards and adds the new episodes (the same data as a run of that size at once).

Workers: a local process pool (``backend="process"``, default), or Ray (``backend="ray"``:
``ray.init()`` on this machine, or ``address=`` an existing cluster).
"""

from __future__ import annotations

import hashlib
import importlib
import json
import os
import tempfile
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import numpy as np

FORMAT = "cryo-gym-dnn-data/1"
MANIFEST = "manifest.json"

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
    with np.load(path, allow_pickle=False) as f:
        return {k: f[k] for k in f.files}


def shard_hash(path: Path) -> str | None:
    """The content hash of the shard at ``path``, or None if it cannot be read."""
    try:
        return content_hash(read_shard(path))
    except (OSError, ValueError, EOFError):
        return None


def _atomic_write(path: Path, write: Callable[[Any], None], mode: str = "wb") -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode) as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def resolve(source: str | EpisodeFn) -> EpisodeFn:
    """An episode function, or ``"module:function"`` naming one (picklable for workers)."""
    if callable(source):
        return source
    module, _, name = str(source).partition(":")
    if not name:
        raise ValueError(f"source must be 'module:function', got {source!r}")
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


def _write_shard(out: str, episode: int, arrays: dict[str, np.ndarray]) -> dict[str, Any]:
    """Write episode ``episode``'s shard (atomically); returns its manifest entry."""
    n = len(next(iter(arrays.values()))) if arrays else 0
    path = Path(out) / f"shard-{episode:05d}.npz"
    _atomic_write(path, lambda fh: np.savez(fh, **arrays))
    success = arrays.get("success", np.ones(n, bool))
    return {
        "file": path.name,
        "episode": episode,
        "n_samples": int(n),
        "n_failed": int(np.count_nonzero(~np.asarray(success, bool))),
        "sha256": content_hash(arrays),
    }


def _run_episode(
    source: str | EpisodeFn, out: str, episode: int, seed: int, config: dict[str, Any]
) -> dict[str, Any]:
    """Generate episode ``episode`` and write its shard (in a local worker)."""
    return _write_shard(out, episode, _generate(source, episode, seed, config))


class ShardedDataset:
    """The data set in folder ``out``: its manifest, generation and loading."""

    def __init__(self, out: str | Path) -> None:
        self.out = Path(out)

    @property
    def manifest_path(self) -> Path:
        return self.out / MANIFEST

    def manifest(self) -> dict[str, Any]:
        if not self.manifest_path.is_file():
            raise FileNotFoundError(f"no data set in {self.out} (no {MANIFEST})")
        m = json.loads(self.manifest_path.read_text())
        if m.get("format") != FORMAT:
            raise ValueError(f"{self.manifest_path}: format {m.get('format')!r}, not {FORMAT}")
        return m

    def _write_manifest(self, m: dict[str, Any]) -> None:
        shards = m["shards"]
        m["n_samples"] = sum(s["n_samples"] for s in shards.values())
        m["n_failed"] = sum(s["n_failed"] for s in shards.values())
        m["complete"] = len(shards) == m["n_episodes"]
        m["hash"] = _dataset_hash(m)
        text = json.dumps(m, indent=1, sort_keys=True)
        _atomic_write(self.manifest_path, lambda fh: fh.write(text), mode="w")

    def generate(
        self,
        source: str | EpisodeFn,
        n_episodes: int,
        seed: int,
        config: dict[str, Any],
        workers: int = 1,
        backend: str = "process",
        address: str | None = None,
        progress: bool = False,
    ) -> dict[str, Any]:
        """Generate (or finish) ``n_episodes`` episodes; returns the manifest.

        A folder that holds a data set of another config or seed is refused rather than
        mixed; one of the same config and seed with fewer episodes grows (its verified
        shards are kept, the new episodes added; the result equals a data set generated at
        the larger size at once), one with more is refused (no shrinking). ``workers``
        processes (``backend="process"``) or Ray tasks.
        """
        if int(n_episodes) < 1:
            raise ValueError(f"n_episodes must be >= 1, got {n_episodes}")
        if int(workers) < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        if backend not in ("process", "ray"):
            raise ValueError(f"backend must be 'process' or 'ray', got {backend!r}")
        self.out.mkdir(parents=True, exist_ok=True)
        config = json.loads(json.dumps(config))  # plain JSON types, as stored
        ident = {"n_episodes": int(n_episodes), "seed": int(seed), "config": config,
                 "source": source if isinstance(source, str) else _qualname(source)}  # fmt: skip
        if self.manifest_path.is_file():
            m = self.manifest()
            for k, v in ident.items():
                if k != "n_episodes" and m.get(k) != v:
                    raise ValueError(
                        f"{self.out} holds a data set with another {k} ({m.get(k)!r}, asked "
                        f"{v!r}): use another folder, or remove it to start afresh"
                    )
            if int(n_episodes) < int(m["n_episodes"]):
                raise ValueError(
                    f"{self.out} holds a data set of {m['n_episodes']} episodes, asked "
                    f"{n_episodes}: a data set grows but does not shrink (use another folder)"
                )
            # Growth: the same config and seed with more episodes keeps every verified
            # shard and adds the new episodes (episode e's data depend on (seed, e) only).
            if int(n_episodes) > int(m["n_episodes"]):
                m.setdefault("grown", []).append({"from": int(m["n_episodes"]),
                                                  "to": int(n_episodes),
                                                  "code_version": code_version()})  # fmt: skip
            m["n_episodes"] = int(n_episodes)
        else:
            m = {"format": FORMAT, **ident, "code_version": code_version(), "shards": {}}
        # Keep only the shards that verify; stray files of unfinished episodes are redone.
        for key, entry in list(m["shards"].items()):
            path = self.out / entry["file"]
            if not path.is_file() or shard_hash(path) != entry["sha256"]:
                del m["shards"][key]
        todo = [e for e in range(int(n_episodes)) if f"{e:05d}" not in m["shards"]]
        self._write_manifest(m)
        bar = None
        if progress and todo:
            from tqdm import tqdm

            bar = tqdm(total=len(todo), desc="episodes", unit="episode")
        for entry in self._dispatch(source, todo, int(seed), config, workers, backend, address):
            m["shards"][f"{entry['episode']:05d}"] = entry
            self._write_manifest(m)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(samples=sum(s["n_samples"] for s in m["shards"].values()))
        if bar is not None:
            bar.close()
        return self.manifest()

    def _dispatch(
        self,
        source: str | EpisodeFn,
        todo: list[int],
        seed: int,
        config: dict[str, Any],
        workers: int,
        backend: str,
        address: str | None,
    ) -> Iterable[dict[str, Any]]:
        out = str(self.out)
        if backend == "ray":
            yield from _ray_dispatch(source, out, todo, seed, config, address)
        elif workers == 1:
            for e in todo:
                yield _run_episode(source, out, e, seed, config)
        else:
            with ProcessPoolExecutor(max_workers=workers) as pool:
                futures = [pool.submit(_run_episode, source, out, e, seed, config) for e in todo]
                for fut in as_completed(futures):
                    yield fut.result()

    def load(self, verify: bool = True) -> dict[str, np.ndarray]:
        """All samples, shards in episode order, concatenated; checks every shard's hash."""
        m = self.manifest()
        parts: dict[str, list[np.ndarray]] = {}
        for key in sorted(m["shards"]):
            entry = m["shards"][key]
            path = self.out / entry["file"]
            arrays = read_shard(path)
            if verify and content_hash(arrays) != entry["sha256"]:
                raise ValueError(f"{path} does not match its hash in the manifest")
            for k, v in arrays.items():
                parts.setdefault(k, []).append(v)
        return {k: np.concatenate(v) for k, v in parts.items()}


def _qualname(fn: Callable[..., Any]) -> str:
    return f"{fn.__module__}:{fn.__qualname__}"


def _dataset_hash(m: dict[str, Any]) -> str:
    h = hashlib.sha256()
    h.update(json.dumps({k: m[k] for k in ("config", "seed", "source")}, sort_keys=True).encode())
    for key in sorted(m["shards"]):
        h.update(f"{key}:{m['shards'][key]['sha256']};".encode())
    return h.hexdigest()[:16]


def _ray_dispatch(
    source: str | EpisodeFn,
    out: str,
    todo: list[int],
    seed: int,
    config: dict[str, Any],
    address: str | None,
) -> Iterable[dict[str, Any]]:
    try:
        import ray
    except ImportError as exc:
        raise RuntimeError(
            "backend 'ray' needs Ray: pip install 'cryo-gym[ray]' (or use the process pool)"
        ) from exc
    if not ray.is_initialized():
        ray.init(address=address, ignore_reinit_error=True, log_to_driver=False)
    # Remote nodes generate; this process writes the shards (no shared file system needed).
    task = ray.remote(_generate)
    pending = {task.remote(source, e, seed, config): e for e in todo}
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        episode = pending.pop(done[0])
        yield _write_shard(out, episode, ray.get(done[0]))
