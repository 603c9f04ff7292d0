"""One executor for every sweep: episodes (and other units of work) on local workers or a
Ray cluster, with a store that lets a killed sweep resume.

``Executor(backend="process", workers=W)`` runs work on W local worker processes that stay
alive for the whole sweep and start warm: on Linux they are forked from the calling
process once it has loaded the compiled plant (``cryo_gym.evaluation.executor_preload``), elsewhere
(or with torch in use) from a fork server that preloads it, else spawned (``_context``);
so W workers pay the plant's load once, not per episode, and keep every compiled
controller they build for their next episodes. ``workers=1`` runs in the calling
process. ``Executor(backend="ray", address=ADDR)`` sends each unit to a Ray cluster
(``ray.init(address)``; a local one without ``address``); Ray is an optional extra
(``pip install 'cryo-gym[ray]'``).

Registrations made in the calling process (``register_controller``,
``register_scenario``, and the modules named by ``--import``) reach every worker and Ray
task: they are sent along (cloudpickle, which serialises a ``__main__`` factory by value)
and installed before the first unit runs.

Episodes: ``EpisodeJob`` names one episode (controller and its options, scenario, seed, dt,
episode length); its ``key()`` hashes all of it with the scenario's content and the
package version. ``run_episodes(jobs, executor, store=FOLDER)`` writes each episode's
summary to ``FOLDER/<key>.json`` as it finishes (atomically) and, run again, skips every
job whose file is there: a killed sweep loses at most the episodes in flight
(``fresh=True`` ignores the store). Local workers end with the sweep's process, even after
``kill -9`` (``_die_with``). Throughput is reported per worker and in total
(``Executor.throughput``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cryo_gym import jsonio
from cryo_gym.fileio import quote

BACKENDS = ("process", "ray")
MAX_WORKERS = 64


def registrations(imports: Sequence[str] = ()) -> bytes:
    """The calling process's runtime registrations (controllers, scenarios) and the
    ``imports`` modules, as bytes a worker installs with ``install_registrations``."""
    import cloudpickle

    from cryo_gym.controllers.registry import runtime_registrations as controllers
    from cryo_gym.scenarios.registry import runtime_registrations as scenarios

    return cloudpickle.dumps(
        {"imports": list(imports), "controllers": controllers(), "scenarios": scenarios()}
    )


_INSTALLED: set[bytes] = set()


def install_registrations(payload: bytes | None) -> None:
    """Install the registrations of ``registrations()`` in this process (once per payload)."""
    if not payload or payload in _INSTALLED:
        return
    import pickle

    from cryo_gym.controllers.registry import CONTROLLERS
    from cryo_gym.plugins import import_modules
    from cryo_gym.scenarios.registry import register_scenario

    data = pickle.loads(payload)  # produced by this package's own parent process
    import_modules(data["imports"])
    CONTROLLERS.update(data["controllers"])
    for name, scenario in data["scenarios"].items():
        register_scenario(name, scenario, overwrite=True)
    _INSTALLED.add(payload)


def _worker_init(payload: bytes | None, parent: int) -> None:
    """A local worker's initializer: end with ``parent`` (``_die_with``), then install the
    registrations."""
    _die_with(parent)
    install_registrations(payload)


def _die_with(parent: int) -> None:
    """End this process when ``parent`` (the sweep's process) ends, even by ``kill -9``:
    by the kernel's parent-death signal on Linux, and by a watcher thread that checks the
    parent's pid every second (any POSIX system). No orphan keeps working. ``parent`` 0:
    this process's parent now (a fork server's worker: the fork server, which ends when
    the sweep's process does)."""
    if parent == 0:
        parent = os.getppid()
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent:  # the parent ended before the signal was armed
        os._exit(1)

    def watch() -> None:
        while True:
            time.sleep(1.0)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def _call(fn: Callable[[Any], Any], item: Any, payload: bytes | None) -> Any:
    install_registrations(payload)
    return fn(item)


@dataclass
class Throughput:
    """What a sweep did: ``units`` run (not skipped), ``wall_s``, ``workers`` (Ray: the CPUs
    the cluster offered), ``units_per_s`` in total and ``units_per_s_per_worker``."""

    units: int = 0
    wall_s: float = 0.0
    workers: int = 1
    skipped: int = 0

    def as_dict(self) -> dict[str, Any]:
        rate = self.units / self.wall_s if self.wall_s > 0 else None
        return {
            "units": self.units,
            "skipped": self.skipped,
            "wall_s": self.wall_s,
            "workers": self.workers,
            "units_per_s": rate,
            "units_per_s_per_worker": rate / self.workers if rate is not None else None,
        }


class Executor:
    """Runs ``fn(item)`` for many items on a backend (module docstring).

    backend "process" (``workers`` local processes in [1, 64], default the CPU count; 1: in this
    process) or "ray" (``address`` of a running cluster, or None for a local one).
    ``imports``: modules every worker imports first (``--import``). ValueError for a bad
    argument (``address`` without the ray backend, workers out of [1, 256], Ray missing).
    """

    def __init__(
        self,
        backend: str = "process",
        workers: int | None = None,
        address: str | None = None,
        imports: Sequence[str] = (),
    ) -> None:
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {quote(backend)}")
        if address is not None and backend != "ray":
            raise ValueError("address: a Ray cluster address needs backend ray (--backend ray)")
        if workers is not None and not (
            isinstance(workers, int)
            and not isinstance(workers, bool)
            and 1 <= workers <= MAX_WORKERS
        ):
            raise ValueError(f"workers must be in [1, {MAX_WORKERS}], got {quote(workers)}")
        if backend == "ray":
            try:
                import ray  # noqa: F401
            except ImportError as err:
                raise ValueError("backend ray needs Ray: pip install 'cryo-gym[ray]'") from err
        self.backend, self.address, self.imports = backend, address, list(imports)
        self.workers = workers if workers is not None else (os.cpu_count() or 1)
        self.throughput = Throughput(workers=self.workers)

    def map_unordered(
        self, fn: Callable[[Any], Any], items: Sequence[Any], progress: Any = None
    ) -> Iterator[tuple[int, Any]]:
        """(index, fn(items[index])) as each finishes; ``progress``: a callable called once
        per finished item (e.g. a tqdm bar's update). ``fn`` must be importable by name
        (a module-level function) for the process and Ray backends."""
        payload = registrations(self.imports) if self.imports or self._has_runtime() else None
        t0 = time.perf_counter()
        n = 0
        try:
            if self.backend == "ray":
                gen = self._ray(fn, items, payload)
            elif self.workers == 1 or len(items) <= 1:
                from cryo_gym.plugins import import_modules

                import_modules(self.imports)
                gen = ((i, fn(item)) for i, item in enumerate(items))
            else:
                gen = self._processes(fn, items, payload)
            for i, result in gen:
                n += 1
                if progress is not None:
                    progress(1)
                yield i, result
        finally:
            self.throughput.units += n
            self.throughput.wall_s += time.perf_counter() - t0

    @staticmethod
    def _has_runtime() -> bool:
        from cryo_gym.controllers.registry import runtime_registrations as controllers
        from cryo_gym.scenarios.registry import runtime_registrations as scenarios

        return bool(controllers() or scenarios())

    def _processes(
        self, fn: Callable[[Any], Any], items: Sequence[Any], payload: bytes | None
    ) -> Iterator[tuple[int, Any]]:
        workers = min(self.workers, len(items))
        self.throughput.workers = workers  # the processes that ran (per-worker rates)
        ctx = _context()
        parent = 0 if ctx.get_start_method() == "forkserver" else os.getpid()
        with ProcessPoolExecutor(
            workers, mp_context=ctx, initializer=_worker_init, initargs=(payload, parent)
        ) as pool:
            futures = {pool.submit(fn, item): i for i, item in enumerate(items)}
            pending = set(futures)
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for f in done:
                    yield futures[f], f.result()

    def _ray(
        self, fn: Callable[[Any], Any], items: Sequence[Any], payload: bytes | None
    ) -> Iterator[tuple[int, Any]]:
        import ray

        if not ray.is_initialized():
            ray.init(address=self.address, include_dashboard=False, log_to_driver=False)
        self.throughput.workers = max(int(ray.cluster_resources().get("CPU", 1)), 1)
        remote = ray.remote(_call)
        refs = {remote.remote(fn, item, payload): i for i, item in enumerate(items)}
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                yield refs[ref], ray.get(ref)


def _context() -> Any:
    """How the local workers start warm. On Linux, forked from this process once it has
    loaded the plant itself (``cryo_gym.evaluation.executor_preload``): the workers share the warm
    state at no cost, and inherit every registration. Where torch is in use in this
    process (its thread pools do not survive a fork), or without fork (macOS, Windows):
    forked from a fork server that preloads the plant (POSIX), else spawned; the
    registrations are sent along (``registrations``)."""
    methods = mp.get_all_start_methods()
    if sys.platform.startswith("linux") and "fork" in methods and "torch" not in sys.modules:
        import cryo_gym.evaluation.executor_preload  # noqa: F401  (the plant, before the fork)

        return mp.get_context("fork")
    if "forkserver" in methods and sys.platform != "darwin":
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(["cryo_gym.evaluation.executor_preload"])
        return ctx
    return mp.get_context("spawn")


# -- episodes ------------------------------------------------------------------------------
@dataclass(frozen=True)
class EpisodeJob:
    """One episode: ``controller`` (a name ``make_controller`` resolves) with its keyword
    ``options``, ``scenario`` (a name, a file, or a Scenario), ``seed``, ``dt`` [s],
    ``episode_length`` [s] (None: the scenario's), ``label`` (free text for the caller)."""

    controller: str
    scenario: Any
    seed: int = 0
    dt: float = 2.0
    episode_length: float | None = None
    options: dict[str, Any] = field(default_factory=dict)
    label: str = ""

    def key(self) -> str:
        """A hash of everything that makes the episode's result: the controller and its
        options, the scenario's content, seed, dt, episode length and the package version."""
        from cryo_gym import __version__
        from cryo_gym.scenarios import get_scenario

        scenario = dataclasses.asdict(get_scenario(self.scenario))
        text = json.dumps(
            [self.controller, self.options, scenario, self.seed, self.dt, self.episode_length,
             __version__],
            sort_keys=True, default=str,
        )  # fmt: skip
        return hashlib.sha256(text.encode()).hexdigest()[:24]


def run_job(job: EpisodeJob) -> dict[str, Any]:
    """The runner's summary of one episode, with ``oracles``, ``wall_time_s`` and the job's
    fields; ``{"error": ...}`` (and the job's fields) when the controller cannot be built
    or the episode raises: a failing controller is a result, not a crash."""
    from cryo_gym.controllers import make_controller
    from cryo_gym.evaluation.runner import run_episode

    t0 = time.perf_counter()
    try:
        c = make_controller(job.controller, period=job.dt, **job.options)
        kwargs = {} if job.episode_length is None else {"episode_length": job.episode_length}
        s = run_episode(c, job.scenario, dt=job.dt, seed=job.seed, **kwargs).summary()
        s["oracles"] = dict(c.oracles)
    except Exception as err:  # noqa: BLE001  (a failing controller is a row, not a crash)
        s = {"error": f"{type(err).__name__}: {err}"[:2000]}
    s.update(
        controller_key=job.controller,
        scenario_key=job.scenario if isinstance(job.scenario, str) else job.scenario.name,
        seed=job.seed,
        label=job.label,
        wall_time_s=time.perf_counter() - t0,
    )
    return s


class EpisodeStore:
    """Episode summaries in ``folder``, one strict JSON file per ``EpisodeJob.key()``."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)

    def path(self, job: EpisodeJob) -> Path:
        return self.folder / f"{job.key()}.json"

    def get(self, job: EpisodeJob) -> dict[str, Any] | None:
        """The stored summary of ``job``, or None (missing, or unreadable: then rerun)."""
        p = self.path(job)
        try:
            return jsonio.loads_strict(p.read_text())
        except (OSError, ValueError):
            return None

    def put(self, job: EpisodeJob, result: dict[str, Any]) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        jsonio.write(self.path(job), result)


def run_episodes(
    jobs: Sequence[EpisodeJob],
    executor: Executor | None = None,
    store: str | Path | None = None,
    fresh: bool = False,
    progress: bool = False,
    desc: str = "episodes",
) -> list[dict[str, Any]]:
    """Every job's summary (``run_job``), in the order of ``jobs``. With ``store`` (a
    folder), finished episodes are kept there as they finish and reused on a rerun (not
    with ``fresh``); episodes that ended in an error are not kept (a rerun retries them)."""
    executor = executor or Executor(workers=1)
    box = EpisodeStore(store) if store is not None else None
    results: list[dict[str, Any] | None] = [None] * len(jobs)
    todo = []
    for i, job in enumerate(jobs):
        cached = box.get(job) if box is not None and not fresh else None
        if cached is not None:
            results[i] = cached
        else:
            todo.append(i)
    executor.throughput.skipped += len(jobs) - len(todo)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), initial=len(jobs) - len(todo), unit="episode", desc=desc)
    try:
        items = [jobs[i] for i in todo]
        for k, result in executor.map_unordered(run_job, items, bar.update if bar else None):
            results[todo[k]] = result
            if box is not None and "error" not in result:
                box.put(jobs[todo[k]], result)
    finally:
        if bar is not None:
            bar.close()
    return [r for r in results if r is not None]


def run_stored(
    fn: Callable[[Any], dict[str, Any]],
    items: Sequence[Any],
    keys: Sequence[str],
    executor: Executor | None = None,
    store: str | Path | None = None,
    fresh: bool = False,
    on_result: Callable[[int, int, dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """``fn(item)`` (a JSON-able dict) for every item, in the order of ``items``. With
    ``store`` (a folder) each result is kept as ``FOLDER/<key>.json`` (``keys[i]``: a hash
    of what makes item i's result) as it finishes, and reused when run again (not with
    ``fresh``; an unreadable file is run again). ``on_result(n, total, result)`` is called
    per result computed here (n counts them)."""
    if len(keys) != len(items):
        raise ValueError(f"keys: one per item, got {len(keys)} for {len(items)}")
    executor = executor or Executor(workers=1)
    folder = Path(store) if store is not None else None
    results: list[dict[str, Any] | None] = [None] * len(items)
    for i, key in enumerate(keys):
        if folder is not None and not fresh:
            try:
                results[i] = jsonio.loads_strict((folder / f"{key}.json").read_text())
            except (OSError, ValueError):
                results[i] = None
    todo = [i for i, r in enumerate(results) if r is None]
    executor.throughput.skipped += len(items) - len(todo)
    for n, (k, result) in enumerate(executor.map_unordered(fn, [items[i] for i in todo]), 1):
        i = todo[k]
        results[i] = result
        if folder is not None:
            folder.mkdir(parents=True, exist_ok=True)
            jsonio.write(folder / f"{keys[i]}.json", result)
        if on_result is not None:
            on_result(n, len(todo), result)
    return [r for r in results if r is not None]


def content_key(*parts: Any) -> str:
    """A short hash of ``parts`` (JSON-able, others by ``str``) and the package version."""
    from cryo_gym import __version__

    text = json.dumps([*parts, __version__], sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def check_backend_args(backend: str, address: str | None) -> None:
    """ValueError for ``--address`` without ``--backend ray`` (before any work)."""
    if address is not None and backend != "ray":
        raise ValueError("--address: a Ray cluster address needs --backend ray")


__all__ = [
    "BACKENDS",
    "EpisodeJob",
    "EpisodeStore",
    "content_key",
    "run_stored",
    "Executor",
    "Throughput",
    "check_backend_args",
    "install_registrations",
    "registrations",
    "run_episodes",
    "run_job",
]
