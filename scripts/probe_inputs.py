"""Hostile-input probes of the command line, the Python API and the files users give.

Each probe runs in its own subprocess, in its own temporary folder, with a timeout, two at
a time (``--jobs``), and gets one outcome:

- ``ok``: a clear error that names the option, file or field at fault (exit 2 on the
  command line; a ValueError or TypeError in the Python API, gymnasium's ResetNeeded for a
  step where a reset is due), or the right result;
- ``silent``: exit 0 or a normal-looking result where an error or a flag was due (a bad
  value accepted, a run whose controller failed most updates scored as valid, a NaN in a
  JSON output, a result that ignored an option);
- ``traceback``: a Python traceback on stderr (or, in the Python API, an exception other
  than ValueError/TypeError/FileNotFoundError, or gymnasium's ResetNeeded for a step where
  a reset is due), or a crash signal;
- ``hang``: no answer within the timeout;
- ``misleading``: an error that does not name its cause (the option, file or field), or a
  refusal of a valid input;
- ``code_ran``: a payload planted in a policy folder ran (it creates a marker file).

The probes are built programmatically: every numeric option of every subcommand (found in
``cryo_gym.evaluation.cli.commands.parser()``) with nan, inf, -inf, -1, 0, 1e308, 1e-320, abc and
""; ``--option KEY=VALUE`` of every registered controller with the keys of its constructor
and unknown keys; damaged scenario files, policy folders, DNN model files and data sets, a
truncated compiled library; the Python API (``gym.make``, ``reset(options=...)``, actions,
the batched env, ``make_controller``, ``run_leaderboard``).

Before the probes, a warm-up runs the heavy builds once (the controllers' compiled
problems, a small DNN data set and model, a small RL policy) into the compile cache
(``$CRYO_GYM_CACHE``) and a fixture folder that probes copy from.

    python scripts/probe_inputs.py [--out results/probes] [--jobs 2] [--timeout 120]
                                   [--filter REGEX] [--list]

writes ``OUT/probes.json`` (every probe: its command or code, expected outcome, outcome,
exit status, time, the reason and the end of stderr) and ``OUT/probes.md`` (the counts by
outcome and by group, and every probe that is not ``ok``). Exit status 0 when every probe
is ``ok``, 1 otherwise.
"""

from __future__ import annotations

import argparse
import inspect
import json
import math
import os
import pickle
import re
import shutil
import signal
import stat
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
import zipfile
from collections import Counter
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

OUTCOMES = ("ok", "silent", "traceback", "hang", "misleading", "code_ran")
BAD_NUMBERS = ("nan", "inf", "-inf", "-1", "0", "1e308", "1e-320", "abc", "")
BAD_OPTION_VALUES = ("nan", "inf", "-1", "0", "1e9", "abc", "", "2.5")
MARKER = "PAYLOAD_RAN"
CLEAR_API_ERRORS = ("ValueError", "TypeError", "FileNotFoundError", "ResetNeeded")


@dataclass
class Probe:
    """One hostile input. ``argv`` (a ``cryo-gym`` command) or ``code`` (Python run by
    the API wrapper); ``expect``: "error" (an error naming one of ``names`` is due),
    "ok" (the right result is due) or "either" (a valid result or an error naming one of
    ``names``); ``setup(tmp)`` makes the probe's files; ``check(record, tmp)`` returns the
    reason a successful result is wrong, or None; ``strict_ok`` lists values for which a
    success is acceptable in an "either" probe."""

    id: str
    group: str
    argv: list[str] | None = None
    code: str | None = None
    expect: str = "error"
    names: tuple[str, ...] = ()
    setup: Callable[[Path], None] | None = None
    check: Callable[[Any, Path], str | None] | None = None
    env: dict[str, str] = field(default_factory=dict)
    accept_success: bool = True
    timeout: float | None = None


# -- fixtures ----------------------------------------------------------------------------
FIXTURES: dict[str, Path] = {}
SHORT_SCENARIO = "name: short\nduration: 10\nload: 407.39\n"


def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "cryo_gym.evaluation.cli", *args]


def run_quiet(argv: list[str], cwd: Path, timeout: float = 900) -> subprocess.CompletedProcess:
    return subprocess.run(argv, cwd=cwd, capture_output=True, text=True, timeout=timeout)


def warm_up(fixtures: Path, log: Callable[[str], None]) -> None:
    """The heavy builds once, and the fixture files the probes copy."""
    fixtures.mkdir(parents=True, exist_ok=True)
    (fixtures / "short.yaml").write_text(SHORT_SCENARIO)
    FIXTURES["short"] = fixtures / "short.yaml"
    steps: list[tuple[str, list[str]]] = [
        (f"run {c}", cli("run", "--controller", c, "--episode-length", "4", "--no-progress",
                         "--json"))
        for c in ("pi", "nmpc-fg", "nmpc-ipopt", "hier-fg", "hier-ipopt", "hier-dnn")
    ]  # fmt: skip
    steps += [
        ("dnn generate", cli("dnn", "generate", "--out", str(fixtures / "data"), "--episodes",
                             "2", "--episode-length", "8", "--no-progress", "--json")),
        ("dnn train", cli("dnn", "train", "--data", str(fixtures / "data"), "--epochs", "20",
                          "--threads", "1", "--out", str(fixtures / "models"),
                          "--no-progress", "--json")),
        ("rl train", cli("rl", "train", "--algo", "ppo", "--timesteps", "64", "--n-envs", "1",
                         "--scenario", "load-step-down", "--eval-scenario", "rl-validation-pulses",
                         "--eval-freq", "0", "--out", str(fixtures / "rl"), "--no-progress",
                         "--json")),
        ("solver-benchmark", cli("solver-benchmark", "--n-data", "2", "--n-converged", "1",
                                 "--clock-probe-s", "0", "--no-progress", "--json")),
        ("bench-env", cli("bench-env", "--steps", "10", "--runs", "1", "--n-envs", "1",
                          "--sync-envs", "1", "--json")),
        ("bench-plant", cli("bench-plant", "--seconds", "10", "--runs", "1", "--json")),
        ("batched env", [sys.executable, "-c", "import gymnasium as gym, cryo_gym\n"
                         "v = gym.make_vec('CryoColdBox-v0', num_envs=2, vectorization_mode="
                         "'vector_entry_point', episode_length=4)\nv.reset(seed=0)\n"
                         "v.step(v.action_space.sample())"]),
    ]  # fmt: skip
    made = {
        "dnn generate": fixtures / "data" / "manifest.json",
        "dnn train": fixtures / "models" / "nn-2-25.npz",
        "rl train": fixtures / "rl",
    }
    for name, argv in steps:
        if name in made and made[name].exists():
            continue
        t0 = time.perf_counter()
        p = run_quiet(argv, fixtures)
        log(f"warm-up {name}: exit {p.returncode} in {time.perf_counter() - t0:.0f} s")
        if p.returncode != 0:
            log(p.stderr[-2000:])
    FIXTURES["data"] = fixtures / "data"
    FIXTURES["models"] = fixtures / "models"
    FIXTURES["model"] = fixtures / "models" / "nn-2-25.npz"
    FIXTURES["rl"] = fixtures / "rl"


def copy_fixture(name: str, tmp: Path, as_name: str | None = None) -> Path:
    src = FIXTURES[name]
    dst = tmp / (as_name or src.name)
    if src.is_dir():
        shutil.copytree(src, dst)
    else:
        shutil.copy2(src, dst)
    return dst


# -- classification ----------------------------------------------------------------------
def strict_json(text: str) -> tuple[Any, str | None]:
    """The last JSON document on stdout, parsed strictly; (None, reason) if none parses
    or it holds NaN/Infinity."""

    def refuse(name: str) -> Any:
        raise ValueError(f"non-finite number {name} in JSON")

    lines = [ln for ln in text.strip().splitlines() if ln.strip()]
    for start in range(len(lines)):
        chunk = "\n".join(lines[start:])
        if not chunk.lstrip().startswith(("{", "[")):
            continue
        try:
            return json.loads(chunk, parse_constant=refuse), None
        except ValueError as err:
            if "non-finite" in str(err):
                return None, str(err)
    return None, "no JSON document on stdout"


def names_in(text: str, names: tuple[str, ...]) -> bool:
    low = text.lower()
    return any(n.lower() in low for n in names if n)


def has_traceback(stderr: str) -> bool:
    return "Traceback (most recent call last)" in stderr


def classify(probe: Probe, rc: int | None, out: str, err: str, tmp: Path) -> tuple[str, str]:
    """(outcome, reason) of one finished probe (``rc`` None: timed out)."""
    if (tmp / MARKER).exists():
        return "code_ran", "the planted payload created its marker file"
    if rc is None:
        return "hang", "no answer within the timeout"
    if rc < 0:
        return "traceback", f"killed by signal {signal.Signals(-rc).name}"
    if probe.code is not None:
        return classify_api(probe, rc, out, err, tmp)
    if has_traceback(err):
        return "traceback", last_line(err)
    if rc == 0:
        return classify_success(probe, out, tmp)
    if rc == 1 and "the controller failed" in err:
        # flagged, not silent; but a bad option should be named, not found by its effect
        if probe.expect == "ok":
            return "misleading", "a valid input flagged as a failed controller"
        return "misleading", "flagged controller_failed (exit 1) instead of naming the option"
    if probe.expect == "ok":
        return "misleading", f"a valid input refused (exit {rc}): {last_line(err)}"
    if names_in(err, probe.names):
        return "ok", last_line(err)
    return "misleading", f"exit {rc} without naming {list(probe.names)}: {last_line(err)}"


def classify_success(probe: Probe, out: str, tmp: Path) -> tuple[str, str]:
    record: Any = None
    if probe.argv is not None and "--json" in probe.argv:
        record, why = strict_json(out)
        if why is not None:
            return "silent", why
    if isinstance(record, dict) and record.get("controller_failed"):
        return "silent", "controller_failed: true with exit 0"
    if probe.expect == "error" or not probe.accept_success:
        return "silent", "exit 0 where an error was due"
    if probe.check is not None:
        why = probe.check(record, tmp)
        if why:
            return "silent", why
    return "ok", "the right result"


def classify_api(probe: Probe, rc: int, out: str, err: str, tmp: Path) -> tuple[str, str]:
    res = None
    for line in out.splitlines():
        if line.startswith("PROBE_RESULT "):
            res = json.loads(line[len("PROBE_RESULT ") :])
    if res is None:
        if has_traceback(err):
            return "traceback", last_line(err)
        return "traceback", f"exit {rc} with no result: {last_line(err)}"
    status = res["status"]
    if status == "silent":
        return "silent", res["why"]
    if status == "crash":
        return "traceback", f"{res['type']}: {res['message'][:300]}"
    if status == "error":
        msg = f"{res['type']}: {res['message'][:300]}"
        if probe.expect == "ok":
            return "misleading", f"a valid input refused: {msg}"
        if names_in(res["message"], probe.names):
            return "ok", msg
        return "misleading", f"does not name {list(probe.names)}: {msg}"
    if probe.expect == "error" or not probe.accept_success:
        return "silent", f"no error: {json.dumps(res.get('result'))[:200]}"
    return "ok", "the right result"


def last_line(text: str) -> str:
    lines = [ln for ln in text.strip().splitlines() if ln.strip()]
    return lines[-1][:300] if lines else ""


API_WRAPPER = """\
import json, sys, warnings
warnings.simplefilter("ignore")
def emit(d):
    print("PROBE_RESULT " + json.dumps(d, default=str))
def silent(why):
    emit({{"status": "silent", "why": str(why)}})
    sys.exit(0)
from gymnasium.error import ResetNeeded
CLEAR = ({clear})
import numpy as np
try:
    result = None
{body}
    emit({{"status": "ok", "result": result}})
except BaseException as exc:
    if isinstance(exc, SystemExit):
        raise
    kind = "error" if isinstance(exc, CLEAR) else "crash"
    emit({{"status": kind, "type": type(exc).__name__, "message": str(exc)[:2000]}})
    if kind == "crash":
        import traceback
        traceback.print_exc()
"""


def api_script(body: str) -> str:
    return API_WRAPPER.format(
        clear=", ".join(CLEAR_API_ERRORS) + ",", body=textwrap.indent(textwrap.dedent(body), "    ")
    )


# -- running -----------------------------------------------------------------------------
def run_probe(probe: Probe, root: Path, timeout: float) -> dict[str, Any]:
    tmp = Path(tempfile.mkdtemp(prefix=re.sub(r"\W+", "_", probe.id)[:40] + "-", dir=root))
    t0 = time.perf_counter()
    try:
        if probe.setup is not None:
            probe.setup(tmp)
    except Exception as exc:  # noqa: BLE001  (a probe that cannot be set up is reported)
        return record(probe, "setup_error", f"{type(exc).__name__}: {exc}", None, 0.0, "")
    if probe.code is not None:
        script = tmp / "probe_api.py"
        script.write_text(api_script(probe.code))
        argv = [sys.executable, str(script)]
    else:
        argv = list(probe.argv or [])
    env = {**os.environ, "PYTHONPATH": str(ROOT), **probe.env}
    limit = probe.timeout or timeout
    proc = subprocess.Popen(argv, cwd=tmp, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True,
                            errors="replace", start_new_session=True)  # fmt: skip
    try:
        out, err = proc.communicate(timeout=limit)
        rc: int | None = proc.returncode
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        rc = None
    seconds = time.perf_counter() - t0
    try:
        outcome, why = classify(probe, rc, out, err, tmp)
    except Exception as exc:  # noqa: BLE001
        outcome, why = "setup_error", f"classifier: {type(exc).__name__}: {exc}"
    rec = record(probe, outcome, why, rc, seconds, err)
    shutil.rmtree(tmp, ignore_errors=True)
    return rec


def record(probe: Probe, outcome: str, why: str, rc: int | None, s: float, err: str) -> dict:
    shown = " ".join(probe.argv[3:]) if probe.argv else None
    return {
        "id": probe.id,
        "group": probe.group,
        "command": f"cryo-gym {shown}" if shown is not None else None,
        "code": textwrap.dedent(probe.code).strip() if probe.code else None,
        "expect": probe.expect,
        "outcome": outcome,
        "why": why,
        "exit": rc,
        "seconds": round(s, 2),
        "stderr_tail": err.strip()[-600:],
    }


# -- probe builders: CLI options -----------------------------------------------------------
BASE_ARGS: dict[str, list[str]] = {
    "run": ["run", "--episode-length", "4", "--no-progress", "--json"],
    "steady-state": ["steady-state", "--json"],
    "bench-env": ["bench-env", "--steps", "10", "--runs", "1", "--n-envs", "1",
                  "--sync-envs", "1", "--json"],
    "bench-plant": ["bench-plant", "--seconds", "10", "--runs", "1", "--json"],
    "solver-benchmark": ["solver-benchmark", "--n-data", "2", "--n-converged", "1",
                         "--clock-probe-s", "0", "--no-progress", "--json"],
    "rl train": ["rl", "train", "--algo", "ppo", "--timesteps", "64", "--n-envs", "1",
                 "--scenario", "load-step-down", "--eval-scenario", "rl-validation-pulses",
                 "--eval-freq", "0", "--out", "rlout", "--no-progress", "--json"],
    "leaderboard": ["leaderboard", "--controllers", "pi", "--scenarios", "short.yaml",
                    "--seeds", "0", "--workers", "1", "--episode-length", "4", "--out", "lb",
                    "--no-progress", "--json"],
    "dnn generate": ["dnn", "generate", "--out", "data2", "--episodes", "1",
                     "--episode-length", "4", "--no-progress", "--json"],
    "dnn train": ["dnn", "train", "--data", "data", "--epochs", "5", "--threads", "1",
                  "--out", "m2", "--no-progress", "--json"],
    "dnn table2": ["dnn", "table2", "--models", "models", "--json"],
    "dnn bench": ["dnn", "bench", "--model", "models/nn-2-25.npz", "--data", "data", "--n",
                  "2", "--json"],
    "dnn compare": ["dnn", "compare", "--scenario", "short.yaml", "--episode-length", "4",
                    "--out", "cmp", "--no-progress", "--json"],
    "dnn export": ["dnn", "export", "--format", "st", "--out", "exp", "--n", "10", "--json"],
}  # fmt: skip
LIST_OPTIONS = {("bench-env", "--n-envs"), ("bench-plant", "--cells")}
# options whose empty value is their default (no extra cell counts)
EMPTY_OK = {("bench-plant", "--cells")}
# options whose value may legitimately be +inf (a budget that never ends the run)
INF_OK = {"--max-wall-time", "--time-budget"}


def common_setup(tmp: Path) -> None:
    (tmp / "short.yaml").write_text(SHORT_SCENARIO)
    for name in ("data", "models"):
        if FIXTURES.get(name) and FIXTURES[name].exists():
            shutil.copytree(FIXTURES[name], tmp / name)


def subcommands() -> dict[str, argparse.ArgumentParser]:
    from cryo_gym.evaluation.cli.commands import parser

    out: dict[str, argparse.ArgumentParser] = {}

    def walk(p: argparse.ArgumentParser, prefix: str) -> None:
        for a in p._actions:
            if isinstance(a, argparse._SubParsersAction):
                for name, sp in a.choices.items():
                    walk(sp, f"{prefix} {name}".strip())
        if prefix:
            out[prefix] = p

    walk(parser(), "")
    return {k: v for k, v in out.items() if k in BASE_ARGS}


def numeric_options(p: argparse.ArgumentParser, cmd: str) -> list[str]:
    opts = []
    for a in p._actions:
        if not a.option_strings:
            continue
        opt = a.option_strings[-1]
        if a.type in (int, float) or (cmd, opt) in LIST_OPTIONS:
            opts.append(opt)
    return opts


def without(args: list[str], opt: str) -> list[str]:
    """``args`` without ``opt`` and its value (and without options it excludes)."""
    out, skip = [], False
    for a in args:
        if skip:
            if a.startswith("--"):
                skip = False
            else:
                continue
        if a == opt:
            skip = True
            continue
        out.append(a)
    return out


def cli_option_probes() -> list[Probe]:
    probes = []
    for cmd, p in subcommands().items():
        for opt in numeric_options(p, cmd):
            base = without(BASE_ARGS[cmd], opt)
            for v in BAD_NUMBERS:
                never_valid = v in ("nan", "-inf", "abc") or (v == "inf" and opt not in INF_OK)
                never_valid = never_valid or (v == "" and (cmd, opt) not in EMPTY_OK)
                names = (opt, opt.lstrip("-"), opt.lstrip("-").replace("-", "_"))
                probes.append(Probe(
                    id=f"cli {cmd} {opt}={v!r}", group=f"cli-options {cmd}",
                    argv=cli(*base, f"{opt}={v}"), expect="either", names=names,
                    setup=common_setup, accept_success=not never_valid,
                    check=value_honoured(cmd, opt, v),
                ))  # fmt: skip
    return probes


def value_honoured(cmd: str, opt: str, v: str) -> Callable[[Any, Path], str | None] | None:
    """A check that an accepted value took effect, where the record shows it."""
    if cmd == "run" and opt == "--episode-length":

        def check(rec: Any, tmp: Path) -> str | None:
            if isinstance(rec, dict) and abs(rec.get("simulated_s", 0) - float(v)) > 1e-6:
                return f"--episode-length {v} simulated {rec.get('simulated_s')} s"
            return None

        return check
    if cmd == "run" and opt == "--dt":

        def check_dt(rec: Any, tmp: Path) -> str | None:
            if isinstance(rec, dict) and rec.get("dt") != float(v):
                return f"--dt {v} ran with dt {rec.get('dt')}"
            return None

        return check_dt
    return None


# -- probe builders: controller options ------------------------------------------------------
def controller_keys() -> dict[str, dict[str, Any]]:
    """Per registered controller, the keyword options of its constructor and their
    defaults (the period excluded)."""
    from cryo_gym.controllers.dnn.controller import HierarchicalDNN
    from cryo_gym.controllers.hierarchy import HierarchicalController
    from cryo_gym.controllers.nmpc_decentralized import DecentralizedNMPC
    from cryo_gym.controllers.pi import DecentralizedPI

    def keys(cls: type, drop: tuple[str, ...] = ()) -> dict[str, Any]:
        out = {}
        for klass in cls.__mro__:
            if "__init__" not in vars(klass):
                continue
            for name, prm in inspect.signature(klass.__init__).parameters.items():
                if name in ("self", "period", "kwargs", *drop) or name in out:
                    continue
                out[name] = prm.default
            if "kwargs" not in inspect.signature(klass.__init__).parameters:
                break
        return out

    hier = keys(HierarchicalController)
    return {
        "pi": keys(DecentralizedPI),
        "pi-classic": keys(DecentralizedPI),
        "nmpc-fg": keys(DecentralizedNMPC),
        "nmpc-ipopt": keys(DecentralizedNMPC),
        "hier-fg": hier,
        "hier-ipopt": hier,
        "hier-dnn": keys(HierarchicalDNN),
    }


# The keys probed with every bad value, per controller (the other keys of hier-fg take
# SHORT_VALUES; the other controllers' other keys are those of hier-fg or nmpc-fg).
KEYS = {
    "pi": None,
    "pi-classic": set(),
    "nmpc-fg": None,
    "nmpc-ipopt": {"solver", "N"},
    "hier-fg": {"N", "step", "steps", "fg_iters", "budget", "fp_max", "fp_tol", "cv155_min",
                "R4", "solver"},
    "hier-ipopt": {"solver", "N"},
    "hier-dnn": {"model", "fallback", "N", "step"},
}  # fmt: skip
SHORT_VALUES = ("nan", "-1")
INT_KEYS = {"N", "budget", "cyclic", "fp_max", "anderson_memory", "fg_iters", "anderson"}


def controller_option_probes() -> list[Probe]:
    probes = []
    for ctrl, keys in controller_keys().items():
        for key in keys:
            full = KEYS[ctrl] is None or key in KEYS[ctrl]
            if not full and ctrl != "hier-fg":
                continue
            for v in BAD_OPTION_VALUES if full else SHORT_VALUES:
                never_valid = v in ("nan", "inf", "abc") or (v == "2.5" and key in INT_KEYS)
                probes.append(Probe(
                    id=f"option {ctrl} {key}={v!r}", group=f"controller-options {ctrl}",
                    argv=cli("run", "--controller", ctrl, "--episode-length", "4",
                             "--no-progress", "--json", "--option", f"{key}={v}"),
                    expect="either", names=(key,), accept_success=not never_valid,
                ))  # fmt: skip
        for key, v in (("no_such_key", "1"), ("Step", "10"), ("", "1"), ("period", "abc")):
            probes.append(Probe(
                id=f"option {ctrl} unknown {key}={v}", group=f"controller-options {ctrl}",
                argv=cli("run", "--controller", ctrl, "--episode-length", "4", "--no-progress",
                         "--json", "--option", f"{key}={v}"),
                expect="error", names=(key or "--option", "KEY=VALUE", "option"),
            ))  # fmt: skip
    probes.append(Probe(
        id="option hier-fg recorder=x", group="controller-options hier-fg",
        argv=cli("run", "--controller", "hier-fg", "--episode-length", "4", "--no-progress",
                 "--json", "--option", "recorder=x"),
        expect="error", names=("recorder",),
    ))  # fmt: skip
    probes.append(Probe(
        id="option pi no '='", group="controller-options pi",
        argv=cli("run", "--episode-length", "4", "--no-progress", "--option", "pairing"),
        expect="error", names=("--option", "KEY=VALUE"),
    ))  # fmt: skip
    return probes


# -- probe builders: scenario files -------------------------------------------------------------
def write(name: str, content: bytes | str) -> Callable[[Path], None]:
    def setup(tmp: Path) -> None:
        common_setup(tmp)
        path = tmp / name
        path.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(content, bytes):
            path.write_bytes(content)
        else:
            path.write_text(content, encoding="utf-8")

    return setup


def huge_profile(n: int) -> str:
    step = 1
    lines = [f"name: week\nduration: {n * step}\nload:"]
    lines += [f"  - [{i * step}, {300 + 100 * math.sin(i / 500):.3f}]" for i in range(n)]
    return "\n".join(lines) + "\n"


LAUGHS = (
    "a: &a [x,x,x,x,x,x,x,x,x]\n"
    + "".join(f"{c}: &{c} [{','.join(['*' + p] * 9)}]\n" for p, c in zip("abcdefgh", "bcdefghi"))
    + "duration: *i\n"
)


MAKE_TOO = {"binary", "latin-1", "billion laughs", "duplicate key", "NaN duration",
            "unknown field", "week profile", "upper-case TOML", "python tag"}  # fmt: skip


def scenario_file_probes() -> list[Probe]:
    valid = "name: s\nduration: 10\nload: 407.39\n"
    cases: list[tuple[str, str, bytes | str, str, tuple[str, ...]]] = [
        # (id, file name, content, expect, names)
        ("binary", "bin.yaml", bytes(range(256)) * 8, "error", ("bin.yaml",)),
        ("latin-1", "lat.yaml", "name: caf\xe9\nduration: 10\n".encode("latin-1"), "error",
         ("lat.yaml",)),
        ("utf-16", "u16.yaml", valid.encode("utf-16"), "error", ("u16.yaml",)),
        ("billion laughs", "laughs.yaml", LAUGHS, "error", ("laughs.yaml",)),
        ("duplicate key", "dup.yaml", valid + "duration: 20\n", "error", ("duration", "dup.yaml")),
        ("duplicate key toml", "dup.toml", "duration = 10\nduration = 20\n", "error",
         ("dup.toml",)),
        ("upper-case TOML", "X.TOML", 'name = "x"\nduration = 10\nload = 407.39\n', "ok", ()),
        ("toml as yaml name", "x.yml", 'duration = 10\n', "error", ("x.yml",)),
        ("NaN duration", "nan.yaml", "duration: .nan\nload: 400\n", "error", ("duration",)),
        ("inf duration", "inf.yaml", "duration: .inf\nload: 400\n", "error", ("duration",)),
        ("negative duration", "neg.yaml", "duration: -10\nload: 400\n", "error", ("duration",)),
        ("zero duration", "zero.yaml", "duration: 0\nload: 400\n", "error", ("duration",)),
        ("string duration", "sdur.yaml", "duration: ten\nload: 400\n", "error", ("duration",)),
        ("bool duration", "bdur.yaml", "duration: true\nload: 400\n", "error", ("duration",)),
        ("NaN load", "nanl.yaml", "duration: 10\nload: .nan\n", "error", ("load",)),
        ("negative load", "negl.yaml", "duration: 10\nload: -400\n", "error", ("load",)),
        ("huge load", "bigl.yaml", "duration: 10\nload: 1e308\n", "error", ("load",)),
        ("inf in profile", "infp.yaml", "duration: 10\nload: [[0, 400], [5, .inf]]\n",
         "error", ("load",)),
        ("unsorted profile", "uns.yaml", "duration: 10\nload: [[5, 400], [0, 300]]\n",
         "error", ("load",)),
        ("profile bad row", "row.yaml", "duration: 10\nload: [[0, 400, 3]]\n", "error",
         ("load",)),
        ("profile string", "pstr.yaml", "duration: 10\nload: [[0, abc]]\n", "error", ("load",)),
        ("empty profile", "pemp.yaml", "duration: 10\nload: []\n", "error", ("load",)),
        ("unknown field", "unk.yaml", valid + "loads: 3\n", "error", ("loads",)),
        ("missing duration", "miss.yaml", "load: 400\n", "error", ("duration",)),
        ("empty file", "empty.yaml", "", "error", ("empty.yaml",)),
        ("list document", "list.yaml", "- 1\n- 2\n", "error", ("list.yaml",)),
        ("scalar document", "scal.yaml", "42\n", "error", ("scal.yaml",)),
        ("yaml syntax", "syn.yaml", "duration: [10\n", "error", ("syn.yaml",)),
        ("python tag", "tag.yaml", "duration: !!python/object/apply:os.system ['touch "
         f"{MARKER}']\n", "error", ("tag.yaml",)),
        ("setpoint NaN", "spn.yaml", valid + "setpoints:\n  LTB131: .nan\n", "error",
         ("LTB131",)),
        ("setpoint unknown", "spu.yaml", valid + "setpoints:\n  XYZ: 3\n", "error", ("XYZ",)),
        ("setpoint out of range", "spr.yaml", valid + "setpoints:\n  LTB131: 500\n", "error",
         ("LTB131",)),
        ("setpoint string", "sps.yaml", valid + "setpoints:\n  TTb108: warm\n", "error",
         ("TTb108",)),
        ("prbs bad", "prbs.yaml", valid + "prbs:\n  - {signal: load, low: 450, high: 250, "
         "min_hold: 60, max_hold: 300}\n", "error", ("prbs", "low", "high")),
        ("prbs unknown signal", "prbs2.yaml", valid + "prbs:\n  - {signal: foo, low: 250, "
         "high: 450, min_hold: 60, max_hold: 300}\n", "error", ("signal", "foo")),
        ("prbs zero hold", "prbs3.yaml", valid + "prbs:\n  - {signal: load, low: 250, "
         "high: 450, min_hold: 0, max_hold: 0}\n", "error", ("hold",)),
        ("name not string", "nm.yaml", "name: [1]\nduration: 10\nload: 400\n", "error",
         ("name",)),
        ("deep nesting", "deep.yaml", "duration: " + "[" * 5000 + "]" * 5000 + "\n", "error",
         ("deep.yaml", "duration")),
        ("long line", "long.yaml", "duration: 10\nload: 400\ndescription: " + "x" * 2_000_000
         + "\n", "ok", ()),
        ("bom", "bom.yaml", "\ufeff" + valid, "ok", ()),
        ("crlf", "crlf.yaml", valid.replace("\n", "\r\n"), "ok", ()),
        ("week profile", "week.yaml", "", "ok", ()),
    ]  # fmt: skip
    probes = []
    for cid, fname, content, expect, names in cases:
        setup = write(fname, huge_profile(604_800) if cid == "week profile" else content)
        for how in ("run", "make") if cid in MAKE_TOO else ("run",):
            if how == "run":
                p = Probe(id=f"scenario {cid} (run)", group="files scenario",
                          argv=cli("run", "--scenario", fname, "--episode-length", "4",
                                   "--no-progress", "--json"),
                          expect=expect, names=names, setup=setup)  # fmt: skip
            else:
                p = Probe(id=f"scenario {cid} (gym.make)", group="files scenario",
                          code=f"""
                          import gymnasium as gym, cryo_gym
                          env = gym.make("CryoColdBox-v0", scenario={fname!r}, episode_length=4)
                          env.reset(seed=0)
                          """, expect=expect, names=names, setup=setup)  # fmt: skip
            probes.append(p)
    probes += [
        Probe(id="scenario directory named x.yaml", group="files scenario",
              argv=cli("run", "--scenario", "x.yaml", "--episode-length", "4", "--no-progress"),
              setup=lambda t: (t / "x.yaml").mkdir(), names=("directory",)),
        Probe(id="scenario missing file", group="files scenario",
              argv=cli("run", "--scenario", "nope.yaml", "--episode-length", "4"),
              names=("nope.yaml",)),
        Probe(id="scenario unreadable file", group="files scenario",
              argv=cli("run", "--scenario", "ro.yaml", "--episode-length", "4"),
              setup=unreadable("ro.yaml"), names=("ro.yaml",)),
        Probe(id="scenario unknown name", group="files scenario",
              argv=cli("run", "--scenario", "paper-pulse", "--episode-length", "4"),
              names=("paper-pulse",)),
        Probe(id="scenario fifo", group="files scenario",
              argv=cli("run", "--scenario", "fifo.yaml", "--episode-length", "4"),
              setup=lambda t: os.mkfifo(t / "fifo.yaml"), names=("fifo.yaml",), timeout=60),
        Probe(id="scenario /dev/zero", group="files scenario",
              argv=cli("run", "--scenario", "/dev/zero", "--episode-length", "4"),
              names=("/dev/zero",), timeout=60),
        Probe(id="leaderboard scenario binary", group="files scenario",
              argv=cli(*BASE_ARGS["leaderboard"][:4], "bin.yaml", *BASE_ARGS["leaderboard"][5:]),
              setup=write("bin.yaml", bytes(range(256))), names=("bin.yaml",)),
        Probe(id="rl train scenario duplicate key", group="files scenario",
              argv=cli("rl", "train", "--algo", "ppo", "--timesteps", "64", "--scenario",
                       "dup.yaml", "--out", "rlout", "--no-progress"),
              setup=write("dup.yaml", "duration: 10\nduration: 20\n"), names=("dup.yaml",)),
        Probe(id="dnn compare scenario latin-1", group="files scenario",
              argv=cli("dnn", "compare", "--scenario", "lat.yaml", "--out", "cmp"),
              setup=write("lat.yaml", b"duration: 10\nname: caf\xe9\n"), names=("lat.yaml",)),
    ]  # fmt: skip
    return probes


def unreadable(name: str) -> Callable[[Path], None]:
    def setup(tmp: Path) -> None:
        (tmp / name).write_text("duration: 10\n")
        (tmp / name).chmod(0)

    return setup


# -- probe builders: RL policy folders -----------------------------------------------------------
class Payload:
    """A pickle that creates the marker file when it is loaded."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple:
        return (open, (self.marker, "w"))


def rl_folder(mutate: Callable[[Path], None]) -> Callable[[Path], None]:
    def setup(tmp: Path) -> None:
        common_setup(tmp)
        folder = copy_fixture("rl", tmp, "pol")
        mutate(folder)

    return setup


def truncate(path: Path, keep: float = 0.5) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])


def flip(path: Path, at: float = 0.5) -> None:
    data = bytearray(path.read_bytes())
    i = int(len(data) * at)
    data[i] ^= 255
    path.write_bytes(bytes(data))


def plant_pickles(folder: Path, marker: Path) -> None:
    """policy.npz and vecnormalize.json removed; vecnormalize.pkl and model.zip's data
    replaced by payloads."""
    for f in ("policy.npz", "vecnormalize.json"):
        (folder / f).unlink(missing_ok=True)
    (folder / "vecnormalize.pkl").write_bytes(pickle.dumps(Payload(str(marker))))
    if (folder / "model.zip").exists():
        src = folder / "model.zip"
        with zipfile.ZipFile(src) as z:
            members = {n: z.read(n) for n in z.namelist()}
        import base64

        blob = base64.b64encode(pickle.dumps(Payload(str(marker)))).decode()
        data = json.loads(members.get("data", b"{}") or b"{}")
        for v in data.values():
            if isinstance(v, dict) and ":serialized:" in v:
                v[":serialized:"] = blob
        members["data"] = json.dumps(data).encode()
        with zipfile.ZipFile(src, "w") as z:
            for n, b in members.items():
                z.writestr(n, b)


def rl_probes() -> list[Probe]:
    def json_edit(fn: str, content: str) -> Callable[[Path], None]:
        return lambda f: (f / fn).write_text(content)

    def config_field(key: str, value: Any) -> Callable[[Path], None]:
        def m(f: Path) -> None:
            rec = json.loads((f / "config.json").read_text())
            rec[key] = value
            (f / "config.json").write_text(json.dumps(rec))

        return m

    def env_field(key: str, value: Any) -> Callable[[Path], None]:  # config's env_kwargs
        def m(f: Path) -> None:
            rec = json.loads((f / "config.json").read_text())
            rec.setdefault("env_kwargs", {})[key] = value
            (f / "config.json").write_text(json.dumps(rec))

        return m

    cases: list[tuple[str, Callable[[Path], None], tuple[str, ...]]] = [
        ("config.json a list", json_edit("config.json", "[1, 2]"), ("config.json",)),
        ("config.json truncated", lambda f: truncate(f / "config.json"), ("config.json",)),
        ("config.json binary", lambda f: (f / "config.json").write_bytes(b"\xff\xfe\x00"),
         ("config.json",)),
        ("config.json empty", json_edit("config.json", ""), ("config.json",)),
        ("config.json NaN", json_edit("config.json", '{"algo": NaN}'), ("config.json", "algo")),
        ("config.json missing", lambda f: (f / "config.json").unlink(), ("config.json",)),
        ("config dt string", env_field("dt", "abc"), ("dt",)),
        ("config dt NaN", env_field("dt", float("nan")), ("dt",)),
        ("config dt negative", env_field("dt", -2), ("dt",)),
        ("config algo unknown", config_field("algo", "dqn"), ("algo", "dqn")),
        ("config algo list", config_field("algo", [1]), ("algo",)),
        ("config normalize bogus", config_field("normalize", "yes"), ("normalize",)),
        ("policy.npz truncated", lambda f: truncate(f / "policy.npz"), ("policy.npz",)),
        ("policy.npz bit-flipped", lambda f: flip(f / "policy.npz", 0.3), ("policy.npz",)),
        ("policy.npz empty", lambda f: (f / "policy.npz").write_bytes(b""), ("policy.npz",)),
        ("policy.npz not zip", lambda f: (f / "policy.npz").write_text("hello"),
         ("policy.npz",)),
        ("policy.npz a directory", lambda f: ((f / "policy.npz").unlink(),
                                              (f / "policy.npz").mkdir()), ("policy.npz",)),
        ("vecnormalize.json truncated", lambda f: truncate(f / "vecnormalize.json"),
         ("vecnormalize.json",)),
        ("vecnormalize.json list", json_edit("vecnormalize.json", "[]"),
         ("vecnormalize.json",)),
        ("vecnormalize.json NaN", json_edit("vecnormalize.json", '{"mean": [NaN]}'),
         ("vecnormalize.json",)),
        ("vecnormalize.json missing", lambda f: (f / "vecnormalize.json").unlink(),
         ("vecnormalize.json", "vecnormalize.pkl", "pickle")),
        ("only model.zip (pickles)", lambda f: ((f / "policy.npz").unlink(),),
         ("policy.npz", "pickle")),
    ]  # fmt: skip
    probes = []
    for cid, mutate, names in cases:
        probes.append(Probe(
            id=f"rl:DIR {cid} (run)", group="files rl-folder",
            argv=cli("run", "--controller", "rl:pol", "--scenario", "short.yaml",
                     "--episode-length", "4", "--no-progress", "--json"),
            setup=rl_folder(mutate), names=names,
        ))  # fmt: skip
        probes.append(Probe(
            id=f"rl:DIR {cid} (leaderboard)", group="files rl-folder",
            argv=cli("leaderboard", "--controllers", "pi", "--rl", "pol", "--scenarios",
                     "short.yaml", "--seeds", "0", "--workers", "1", "--episode-length", "4",
                     "--out", "lb", "--no-progress", "--json"),
            setup=rl_folder(mutate), names=names,
        ))  # fmt: skip
    planted = rl_folder(lambda f: plant_pickles(f, f.parent / MARKER))
    probes += [
        Probe(id="rl:DIR planted pickles (run)", group="security",
              argv=cli("run", "--controller", "rl:pol", "--scenario", "short.yaml",
                       "--episode-length", "4", "--no-progress"),
              setup=planted, names=("pickle", "--trust-pickle")),
        Probe(id="rl:DIR planted pickles (leaderboard)", group="security",
              argv=cli("leaderboard", "--controllers", "pi", "--rl", "pol", "--scenarios",
                       "short.yaml", "--seeds", "0", "--workers", "1", "--episode-length", "4",
                       "--out", "lb", "--no-progress"),
              setup=planted, names=("pickle", "--trust-pickle")),
        Probe(id="rl:DIR planted pickles (make_controller)", group="security",
              code="""
              from cryo_gym.controllers import make_controller
              make_controller("rl:pol")
              """, setup=planted, names=("pickle", "trust_pickle")),
        Probe(id="rl:DIR missing folder", group="files rl-folder",
              argv=cli("run", "--controller", "rl:nope", "--episode-length", "4"),
              names=("nope",)),
        Probe(id="rl:DIR a file", group="files rl-folder",
              argv=cli("run", "--controller", "rl:short.yaml", "--episode-length", "4"),
              setup=common_setup, names=("short.yaml",)),
        Probe(id="rl:DIR intact (run)", group="files rl-folder", expect="ok",
              argv=cli("run", "--controller", "rl:pol", "--scenario", "short.yaml",
                       "--episode-length", "4", "--no-progress", "--json"),
              setup=rl_folder(lambda f: None)),
        Probe(id="--trust-pickle without rl", group="cli-misc",
              argv=cli("run", "--trust-pickle", "--episode-length", "4"),
              names=("--trust-pickle",)),
    ]  # fmt: skip
    return probes


# -- probe builders: DNN model files and data sets -------------------------------------------------
def model_copy(mutate: Callable[[Path], None]) -> Callable[[Path], None]:
    def setup(tmp: Path) -> None:
        common_setup(tmp)
        shutil.copy2(FIXTURES["model"], tmp / "m.npz")
        mutate(tmp / "m.npz")

    return setup


def npz_edit(edit: Callable[[dict[str, Any]], None]) -> Callable[[Path], None]:
    def m(path: Path) -> None:
        import numpy as np

        with np.load(path, allow_pickle=False) as f:
            arrays = {k: f[k] for k in f.files}
        edit(arrays)
        with open(path, "wb") as fh:
            np.savez(fh, **arrays)

    return m


def set_array(key: str, value: Any) -> Callable[[dict[str, Any]], None]:
    def e(a: dict[str, Any]) -> None:
        import numpy as np

        a[key] = np.full_like(a[key], value) if np.isscalar(value) else np.asarray(value)

    return e


def set_meta(key: str, value: Any) -> Callable[[dict[str, Any]], None]:
    def e(a: dict[str, Any]) -> None:
        import numpy as np

        meta = json.loads(str(a["meta"]))
        meta[key] = value
        a["meta"] = np.array(json.dumps(meta))

    return e


def dnn_model_probes() -> list[Probe]:
    def drop(key: str) -> Callable[[dict[str, Any]], None]:
        return lambda a: a.pop(key)

    cases: list[tuple[str, Callable[[Path], None]]] = [
        ("truncated", lambda p: truncate(p)),
        ("truncated to 10 bytes", lambda p: truncate(p, 10 / p.stat().st_size)),
        ("bit-flipped", lambda p: flip(p, 0.5)),
        ("bit-flipped header", lambda p: flip(p, 0.01)),
        ("empty", lambda p: p.write_bytes(b"")),
        ("text", lambda p: p.write_text("not a model")),
        ("NaN weights", npz_edit(set_array("W0", float("nan")))),
        ("inf weights", npz_edit(set_array("W1", float("inf")))),
        ("NaN bias", npz_edit(set_array("b0", float("nan")))),
        ("NaN x_mean", npz_edit(set_array("x_mean", float("nan")))),
        ("inf y_std", npz_edit(set_array("y_std", float("inf")))),
        ("zero x_std", npz_edit(set_array("x_std", 0.0))),
        ("NaN z_lo", npz_edit(set_array("z_lo", float("nan")))),
        ("NaN u_hi", npz_edit(set_array("u_hi", float("nan")))),
        ("u_lo above u_hi", npz_edit(lambda a: a.update(u_lo=a["u_hi"] + 1.0))),
        ("missing W1", npz_edit(drop("W1"))),
        ("missing meta", npz_edit(drop("meta"))),
        ("meta not JSON", npz_edit(lambda a: a.update(meta=__import__("numpy").array("{x")))),
        ("meta a list", npz_edit(lambda a: a.update(meta=__import__("numpy").array("[1]")))),
        ("format wrong", npz_edit(set_meta("format", "other/9"))),
        ("architecture wrong", npz_edit(set_meta("architecture", [3, 2]))),
        ("architecture string", npz_edit(set_meta("architecture", "abc"))),
        ("input names renamed", npz_edit(set_meta("input_names", ["a"] * 3))),
        ("W0 wrong shape", npz_edit(lambda a: a.update(W0=a["W0"][:, :-1]))),
        ("object array", npz_edit(lambda a: a.update(
            W0=__import__("numpy").array([{"x": 1}], dtype=object)))),
    ]  # fmt: skip
    probes = []
    for cid, mutate in cases:
        setup = model_copy(mutate)
        probes += [
            Probe(id=f"dnn model {cid} (run hier-dnn)", group="files dnn-model",
                  argv=cli("run", "--controller", "hier-dnn", "--episode-length", "4",
                           "--no-progress", "--json", "--option", "model=m.npz"),
                  setup=setup, names=("m.npz",)),
        ]  # fmt: skip
        if cid in ("truncated", "NaN weights", "bit-flipped", "text", "inf y_std", "NaN z_lo",
                   "missing meta", "input names renamed"):  # fmt: skip
            probes += [
                Probe(id=f"dnn model {cid} (dnn bench)", group="files dnn-model",
                      argv=cli("dnn", "bench", "--model", "m.npz", "--data", "data", "--n",
                               "2", "--json"), setup=setup, names=("m.npz",)),
                Probe(id=f"dnn model {cid} (dnn export)", group="files dnn-model",
                      argv=cli("dnn", "export", "--format", "st", "--model", "m.npz", "--out",
                               "exp", "--n", "10", "--json"), setup=setup, names=("m.npz",)),
                Probe(id=f"dnn model {cid} (dnn compare)", group="files dnn-model",
                      argv=cli("dnn", "compare", "--model", "m.npz", "--scenario",
                               "short.yaml", "--episode-length", "4", "--out", "cmp",
                               "--no-progress", "--json"), setup=setup, names=("m.npz",)),
                Probe(id=f"dnn model {cid} (dnn table2)", group="files dnn-model",
                      argv=cli("dnn", "table2", "--models", "mods", "--json"),
                      setup=lambda t, s=setup: (s(t), (t / "mods").mkdir(),
                                                shutil.move(t / "m.npz", t / "mods/nn-2-25.npz")),
                      names=("nn-2-25.npz",)),
                Probe(id=f"dnn model {cid} (DNNModel.load)", group="files dnn-model",
                      code="""
                      from cryo_gym.controllers.dnn.model import DNNModel
                      DNNModel.load("m.npz")
                      """, setup=setup, names=("m.npz",)),
            ]  # fmt: skip
    probes += [
        Probe(id="dnn model missing file (run)", group="files dnn-model",
              argv=cli("run", "--controller", "hier-dnn", "--episode-length", "4",
                       "--option", "model=none.npz"), names=("none.npz",)),
        Probe(id="dnn model a directory (run)", group="files dnn-model",
              argv=cli("run", "--controller", "hier-dnn", "--episode-length", "4",
                       "--option", "model=d.npz"), setup=lambda t: (t / "d.npz").mkdir(),
              names=("d.npz",)),
        Probe(id="dnn model shipped name", group="files dnn-model", expect="ok",
              argv=cli("run", "--controller", "hier-dnn", "--episode-length", "4",
                       "--no-progress", "--json", "--option", "model=nn-2-25")),
        Probe(id="dnn model unknown shipped name", group="files dnn-model",
              argv=cli("run", "--controller", "hier-dnn", "--episode-length", "4",
                       "--option", "model=nn-9-99"), names=("nn-9-99",)),
    ]  # fmt: skip
    return probes


def data_copy(mutate: Callable[[Path], None]) -> Callable[[Path], None]:
    def setup(tmp: Path) -> None:
        common_setup(tmp)
        mutate(tmp / "data")

    return setup


def shards(folder: Path) -> list[Path]:
    return sorted(p for p in folder.rglob("*") if p.is_file() and p.suffix == ".npz")


def dnn_data_probes() -> list[Probe]:
    def manifest_edit(fn: Callable[[dict[str, Any]], None]) -> Callable[[Path], None]:
        def m(folder: Path) -> None:
            path = folder / "manifest.json"
            rec = json.loads(path.read_text())
            fn(rec)
            path.write_text(json.dumps(rec))

        return m

    cases: list[tuple[str, Callable[[Path], None], tuple[str, ...], bool]] = [
        # (id, mutate, names, resumable: dnn generate must repair it)
        ("shard truncated", lambda d: truncate(shards(d)[0]), (".npz", "shard"), True),
        ("shard bit-flipped", lambda d: flip(shards(d)[0], 0.5), (".npz", "shard"), True),
        ("shard empty", lambda d: shards(d)[0].write_bytes(b""), (".npz", "shard"), True),
        ("shard deleted", lambda d: shards(d)[0].unlink(), (".npz", "shard", "incomplete"),
         True),
        ("shard a directory", lambda d: _shard_dir(d), (".npz", "shard"), True),
        ("manifest truncated", lambda d: truncate(d / "manifest.json"), ("manifest",), True),
        ("manifest empty", lambda d: (d / "manifest.json").write_text(""), ("manifest",), True),
        ("manifest a list", lambda d: (d / "manifest.json").write_text("[]"), ("manifest",),
         True),
        ("manifest binary", lambda d: (d / "manifest.json").write_bytes(b"\xff\x00\xfe"),
         ("manifest",), True),
        ("manifest deleted", lambda d: (d / "manifest.json").unlink(), ("manifest",), True),
        ("manifest no shards key", manifest_edit(lambda r: r.pop("shards")), ("manifest",
         "shards"), True),
        ("manifest shards a string", manifest_edit(lambda r: r.update(shards="x")),
         ("manifest", "shards"), True),
        ("manifest n_episodes string", manifest_edit(lambda r: r.update(n_episodes="x")),
         ("manifest", "n_episodes"), True),
        ("manifest config missing", manifest_edit(lambda r: r.pop("config")),
         ("manifest", "config"), True),
        ("manifest features missing", manifest_edit(lambda r: r["config"].pop("features")),
         ("manifest", "features"), False),
    ]  # fmt: skip
    gen = [
        "dnn",
        "generate",
        "--out",
        "data",
        "--episodes",
        "2",
        "--episode-length",
        "8",
        "--no-progress",
        "--json",
    ]  # the fixture's own arguments: a resume
    probes = []
    for cid, mutate, names, resumable in cases:
        setup = data_copy(mutate)
        probes.append(Probe(
            id=f"dnn data {cid} (generate resumes)", group="files dnn-data",
            argv=cli(*gen), setup=setup, expect="ok" if resumable else "either", names=names,
            check=data_complete,
        ))  # fmt: skip
        probes.append(Probe(
            id=f"dnn data {cid} (train)", group="files dnn-data",
            argv=cli(*BASE_ARGS["dnn train"]), setup=setup, expect="error", names=names,
        ))  # fmt: skip
        probes.append(Probe(
            id=f"dnn data {cid} (bench)", group="files dnn-data",
            argv=cli(*BASE_ARGS["dnn bench"]), setup=setup, expect="error", names=names,
        ))  # fmt: skip
    probes += [
        Probe(id="dnn data folder missing (train)", group="files dnn-data",
              argv=cli("dnn", "train", "--data", "nope", "--epochs", "5", "--no-progress"),
              names=("nope",)),
        Probe(id="dnn data folder a file (train)", group="files dnn-data",
              argv=cli("dnn", "train", "--data", "short.yaml", "--epochs", "5"),
              setup=common_setup, names=("short.yaml",)),
        Probe(id="dnn generate --out a file", group="files dnn-data",
              argv=cli("dnn", "generate", "--out", "short.yaml", "--episodes", "1",
                       "--episode-length", "4", "--no-progress"),
              setup=common_setup, names=("short.yaml", "--out")),
        Probe(id="dnn generate other arguments on a folder", group="files dnn-data",
              argv=cli("dnn", "generate", "--out", "data", "--episodes", "2",
                       "--episode-length", "6", "--no-progress"),
              setup=common_setup, names=("data", "--out", "episode")),
        Probe(id="dnn generate grows the data set", group="files dnn-data", expect="ok",
              argv=cli("dnn", "generate", "--out", "data", "--episodes", "3",
                       "--episode-length", "8", "--no-progress", "--json"),
              setup=common_setup, check=lambda r, t: None if r and r.get("episodes") == 3
              and r.get("episodes_generated_now") == 1 else f"record {r}"),
        Probe(id="dnn train --out under a file", group="cli-outputs",
              argv=cli("dnn", "train", "--data", "data", "--epochs", "5", "--threads", "1",
                       "--out", "short.yaml/models", "--no-progress"),
              setup=common_setup, names=("--out",)),
        Probe(id="dnn train --out over a model", group="cli-outputs",
              argv=cli("dnn", "train", "--data", "data", "--epochs", "5", "--threads", "1",
                       "--out", "models", "--no-progress", "--json"),
              setup=common_setup, names=("--out", "--force", "exists")),
        Probe(id="dnn compare --figures under a file", group="cli-outputs",
              argv=cli("dnn", "compare", "--scenario", "short.yaml", "--episode-length", "4",
                       "--out", "cmp", "--figures", "short.yaml/figs", "--no-progress"),
              setup=common_setup, names=("--figures",)),
        Probe(id="dnn compare --out under a file", group="cli-outputs",
              argv=cli("dnn", "compare", "--scenario", "short.yaml", "--episode-length", "4",
                       "--out", "short.yaml/cmp", "--no-progress"),
              setup=common_setup, names=("--out",)),
        Probe(id="dnn export --out under a file", group="cli-outputs",
              argv=cli("dnn", "export", "--format", "st", "--out", "short.yaml/x", "--n", "10"),
              setup=common_setup, names=("--out",)),
        Probe(id="dnn train --val-fraction 0.0001", group="cli-options dnn train",
              argv=cli("dnn", "train", "--data", "data", "--epochs", "5", "--threads", "1",
                       "--out", "m2", "--val-fraction", "0.0001", "--no-progress"),
              setup=common_setup, expect="either", names=("--val-fraction",)),
        Probe(id="dnn train --arch 0x25", group="cli-options dnn train",
              argv=cli("dnn", "train", "--data", "data", "--arch", "0x25", "--out", "m2"),
              setup=common_setup, names=("--arch", "arch")),
        Probe(id="dnn train --arch 2x99999999", group="cli-options dnn train",
              argv=cli("dnn", "train", "--data", "data", "--arch", "2x99999999", "--out", "m2",
                       "--epochs", "5", "--no-progress"),
              setup=common_setup, names=("--arch", "arch")),
        Probe(id="dnn train --arch abc", group="cli-options dnn train",
              argv=cli("dnn", "train", "--data", "data", "--arch", "abc", "--out", "m2"),
              setup=common_setup, names=("--arch", "arch")),
        Probe(id="dnn table2 empty folder", group="files dnn-model",
              argv=cli("dnn", "table2", "--models", "."), names=("--models",)),
    ]  # fmt: skip
    return probes


def _shard_dir(d: Path) -> None:
    s = shards(d)[0]
    s.unlink()
    s.mkdir()


def data_complete(rec: Any, tmp: Path) -> str | None:
    if not isinstance(rec, dict):
        return "no record"
    if not rec.get("complete") or rec.get("episodes") != 2:
        return f"data set not complete after the resume: {rec}"
    return None


# -- probe builders: outputs and other CLI ---------------------------------------------------------
def cli_misc_probes() -> list[Probe]:
    lb = BASE_ARGS["leaderboard"]
    ro = "ro"

    def ro_dir(tmp: Path) -> None:
        common_setup(tmp)
        (tmp / ro).mkdir()
        (tmp / ro).chmod(stat.S_IRUSR | stat.S_IXUSR)

    probes = [
        Probe(id="run --plot not png", group="cli-outputs",
              argv=cli("run", "--episode-length", "4", "--plot", "x.jpg"), names=("--plot",)),
        Probe(id="run --plot in missing dirs", group="cli-outputs",
              argv=cli("run", "--episode-length", "4", "--plot", "a/b/c.png"),
              names=("--plot",)),
        Probe(id="run --plot read-only", group="cli-outputs",
              argv=cli("run", "--episode-length", "4", "--plot", "ro/x.png"), setup=ro_dir,
              names=("--plot",)),
        Probe(id="leaderboard --out read-only", group="cli-outputs",
              argv=cli(*without(lb, "--out"), "--out", "ro/lb"), setup=ro_dir,
              names=("--out",)),
        Probe(id="leaderboard --out a file", group="cli-outputs",
              argv=cli(*without(lb, "--out"), "--out", "short.yaml"), setup=common_setup,
              names=("--out",)),
        Probe(id="rl train --out a file", group="cli-outputs",
              argv=cli(*without(BASE_ARGS["rl train"], "--out"), "--out", "short.yaml"),
              setup=common_setup, names=("--out",)),
        Probe(id="rl train --out over a policy", group="cli-outputs",
              argv=cli(*without(BASE_ARGS["rl train"], "--out"), "--out", "pol"),
              setup=rl_folder(lambda f: None), names=("--out", "--force", "exists")),
        Probe(id="leaderboard duplicate controllers", group="cli-misc",
              argv=cli(*without(lb, "--controllers"), "--controllers", "pi", "pi"),
              setup=common_setup, names=("duplicate", "pi")),
        Probe(id="leaderboard duplicate seeds", group="cli-misc",
              argv=cli(*without(lb, "--seeds"), "--seeds", "0", "0"), setup=common_setup,
              names=("duplicate", "seed")),
        Probe(id="leaderboard duplicate scenarios", group="cli-misc",
              argv=cli(*without(lb, "--scenarios"), "--scenarios", "short.yaml",
                       "./short.yaml"), setup=common_setup, names=("duplicate", "scenario")),
        Probe(id="leaderboard unknown controller", group="cli-misc",
              argv=cli(*without(lb, "--controllers"), "--controllers", "pid"),
              setup=common_setup, names=("pid",)),
        Probe(id="leaderboard --address without ray", group="cli-misc",
              argv=cli(*lb, "--address", "127.0.0.1:1"), setup=common_setup,
              names=("--address",)),
        Probe(id="leaderboard ray without ray installed", group="cli-misc",
              argv=cli(*lb, "--backend", "ray"), setup=common_setup, expect="either",
              names=("ray",)),
        Probe(id="leaderboard --import missing module", group="cli-misc",
              argv=cli(*lb, "--import", "no_such_module_xyz"), setup=common_setup,
              names=("no_such_module_xyz",)),
        Probe(id="run --import missing module", group="cli-misc",
              argv=cli("run", "--episode-length", "4", "--import", "no_such_module_xyz"),
              names=("no_such_module_xyz",)),
        Probe(id="run --import a module that raises", group="cli-misc",
              argv=cli("run", "--episode-length", "4", "--import", "boom"),
              setup=write("boom.py", "raise RuntimeError('boom at import')\n"),
              env={"PYTHONPATH": f"{ROOT}:."}, names=("boom",)),
        Probe(id="run unknown controller", group="cli-misc",
              argv=cli("run", "--controller", "pid", "--episode-length", "4"), names=("pid",)),
        Probe(id="run controller module:attr missing", group="cli-misc",
              argv=cli("run", "--controller", "os:nothing", "--episode-length", "4"),
              names=("os:nothing", "nothing")),
        Probe(id="run controller module:attr not a controller", group="cli-misc",
              argv=cli("run", "--controller", "os:getcwd", "--episode-length", "4"),
              names=("os:getcwd", "Controller")),
        Probe(id="run controller empty name", group="cli-misc",
              argv=cli("run", "--controller", "", "--episode-length", "4"),
              names=("controller",)),
        Probe(id="run controller rl: empty", group="cli-misc",
              argv=cli("run", "--controller", "rl:", "--episode-length", "4"),
              names=("rl:",)),
        Probe(id="run episode length 3 at dt 2", group="cli-misc", expect="either",
              argv=cli("run", "--episode-length", "3", "--no-progress", "--json"),
              names=("--episode-length", "episode_length"),
              check=lambda r, t: None if r and abs(r["simulated_s"] - 3) < 1e-9
              else f"simulated {r and r.get('simulated_s')} s of 3"),
        Probe(id="run episode length below dt", group="cli-misc",
              argv=cli("run", "--episode-length", "1", "--no-progress", "--json"),
              names=("--episode-length", "episode_length")),
        Probe(id="run seed 2^63", group="cli-misc",
              argv=cli("run", "--seed", str(2**63), "--episode-length", "4"),
              names=("--seed",)),
        Probe(id="run seed huge int", group="cli-misc",
              argv=cli("run", "--seed", "9" * 5000, "--episode-length", "4"),
              names=("--seed",)),
        Probe(id="run dt 0.01 with 1e6 episode", group="cli-misc", expect="either",
              argv=cli("run", "--dt", "0.01", "--episode-length", "1e6", "--no-progress"),
              names=("--episode-length", "episode_length", "--dt"), timeout=60),
        Probe(id="run --json output strict (pi)", group="cli-misc", expect="ok",
              argv=cli("run", "--episode-length", "4", "--no-progress", "--json")),
        Probe(id="run --json output strict (hier-dnn)", group="cli-misc", expect="ok",
              argv=cli("run", "--controller", "hier-dnn", "--episode-length", "4",
                       "--no-progress", "--json")),
        Probe(id="run --json output strict (nmpc-fg)", group="cli-misc", expect="ok",
              argv=cli("run", "--controller", "nmpc-fg", "--episode-length", "4",
                       "--no-progress", "--json")),
        Probe(id="steady-state --cv156 and --dp156", group="cli-misc",
              argv=cli("steady-state", "--cv156", "50", "--dp156", "1"),
              names=("--cv156", "--dp156")),
        Probe(id="steady-state --solve-for cv155 without --load", group="cli-misc",
              argv=cli("steady-state", "--solve-for", "cv155"), names=("--load",)),
        Probe(id="steady-state impossible level", group="cli-misc", expect="either",
              argv=cli("steady-state", "--load", "1000", "--json"),
              names=("steady state", "--load", "heater")),
        Probe(id="bench-env --n-envs 1,,2", group="cli-misc",
              argv=cli("bench-env", "--n-envs", "1,,2", "--steps", "10"),
              names=("--n-envs",)),
        Probe(id="bench-plant --cells 1,abc", group="cli-misc",
              argv=cli("bench-plant", "--cells", "1,abc"), names=("--cells",)),
        Probe(id="solver-benchmark --n-converged above --n-data", group="cli-misc",
              argv=cli("solver-benchmark", "--n-data", "2", "--n-converged", "3"),
              names=("--n-converged",)),
        Probe(id="solver-benchmark --n-converged 0", group="cli-misc", expect="ok",
              argv=cli("solver-benchmark", "--n-data", "2", "--n-converged", "0",
                       "--clock-probe-s", "0", "--no-progress", "--json")),
        Probe(id="rl train hyperparams missing", group="files hyperparams",
              argv=cli(*BASE_ARGS["rl train"], "--hyperparams", "nope.yml"),
              setup=common_setup, names=("nope.yml",)),
        Probe(id="rl train --eval-scenario missing", group="cli-misc",
              argv=cli(*without(BASE_ARGS["rl train"], "--eval-scenario"), "--eval-scenario",
                       "nope.yaml"), setup=common_setup, names=("nope.yaml",)),
        Probe(id="dnn generate --address without ray", group="cli-misc",
              argv=cli(*BASE_ARGS["dnn generate"], "--address", "127.0.0.1:1"),
              names=("--address",)),
    ]  # fmt: skip
    ENV = "CryoColdBoxNormalized-v0:"  # noqa: N806  (the section of an rl-zoo3 file)
    hp_cases = [
        ("hyperparams learning_rate lin_abc", ENV + "\n  learning_rate: lin_abc\n",
         ("learning_rate",)),
        ("hyperparams duplicate key", ENV + "\n  n_steps: 64\n  n_steps: 32\n", ("n_steps",)),
        ("hyperparams binary", b"\xff\xfe\x00\x01", ("hp.yml",)),
        ("hyperparams a list", "- 1\n", ("hp.yml",)),
        ("hyperparams no algo", "sac:\n  n_steps: 64\n", ("ppo", "hp.yml")),
        ("hyperparams NaN", "CryoColdBoxNormalized-v0:\n  learning_rate: .nan\n",
         ("learning_rate",)),
        ("hyperparams negative n_steps", "CryoColdBoxNormalized-v0:\n  n_steps: -5\n",
         ("n_steps",)),
        ("hyperparams unknown key", "CryoColdBoxNormalized-v0:\n  n_stepz: 64\n",
         ("n_stepz",)),
        ("hyperparams policy_kwargs code", ENV + "\n  policy_kwargs: \"dict(x=__import__("
         "'os').system('touch PAYLOAD_RAN'))\"\n", ("policy_kwargs",)),
        ("hyperparams laughs", LAUGHS.replace("duration", "ppo"), ("hp.yml",)),
    ]  # fmt: skip
    for cid, content, names in hp_cases:
        probes.append(Probe(
            id=f"rl train {cid}", group="files hyperparams",
            argv=cli(*BASE_ARGS["rl train"], "--hyperparams", "hp.yml"),
            setup=write("hp.yml", content), names=names,
        ))  # fmt: skip
    return probes


def library_probes() -> list[Probe]:
    """A truncated compiled library in a copy of the compile cache: the command must
    rebuild it, never crash with SIGBUS."""
    cache = Path(os.environ.get("CRYO_GYM_CACHE", Path.home() / ".cache" / "cryo-gym"))

    def damaged_cache(how: str) -> Callable[[Path], None]:
        def setup(tmp: Path) -> None:
            common_setup(tmp)
            dst = tmp / "cache"
            for src in cache.rglob("*"):
                rel = src.relative_to(cache)
                if src.is_dir():
                    (dst / rel).mkdir(parents=True, exist_ok=True)
                    continue
                (dst / rel).parent.mkdir(parents=True, exist_ok=True)
                if src.suffix == ".so" and how in src.name:
                    (dst / rel).write_bytes(src.read_bytes()[: src.stat().st_size // 2])
                else:
                    os.symlink(src, dst / rel)

        return setup

    probes = []
    for target in ("kernel", "coldbox", "plant"):
        probes.append(Probe(
            id=f"compile cache truncated *{target}*.so", group="files compile-cache",
            argv=cli("run", "--episode-length", "4", "--no-progress", "--json"),
            setup=damaged_cache(target), expect="ok", timeout=600,
            env={"CRYO_GYM_CACHE": "cache"},
        ))  # fmt: skip
    return probes


# -- probe builders: the Python API ---------------------------------------------------------------
MAKE = "import gymnasium as gym, cryo_gym\n"
BATCHED_STATES = ("zeros", "NaN", "wrong shape", "one NaN")
BATCHED_ACTIONS = ("NaN", "bool", "wrong shape", "strings", "None", "2-D")
D = textwrap.dedent


def api_probes() -> list[Probe]:
    probes: list[Probe] = []

    def add(pid: str, code: str, expect: str = "error", names: tuple[str, ...] = (),
            group: str = "api", setup: Callable[[Path], None] | None = None,
            timeout: float | None = None) -> None:  # fmt: skip
        probes.append(Probe(id=pid, group=group, code=MAKE + code,
                            expect=expect, names=names, setup=setup, timeout=timeout))  # fmt: skip

    bad_values = {"nan": "float('nan')", "inf": "float('inf')", "-1": "-1", "0": "0",
                  "1e308": "1e308", "str": "'abc'", "None": "None", "list": "[1.0]",
                  "bool": "True"}  # fmt: skip
    numeric_kw = ("dt", "episode_length", "observation_noise", "reward_scale", "sim_dt",
                  "jacobian_every", "render_window")  # fmt: skip
    none_ok = {"episode_length", "jacobian_every"}
    for kw in numeric_kw:
        for vname, v in bad_values.items():
            if vname == "None" and kw in none_ok:
                continue
            valid_maybe = vname in ("0",) and kw in ("observation_noise", "reward_scale")
            add(f"gym.make {kw}={vname}", D(f"""
                kw = {{"episode_length": 4, {kw!r}: {v}}}
                env = gym.make("CryoColdBox-v0", **kw)
                env.reset(seed=0)
                obs, r, term, trunc, info = env.step(env.action_space.sample())
                if not np.all(np.isfinite(obs)) or not np.isfinite(r):
                    silent(f"non-finite observation or reward: {{obs}}, {{r}}")
                """), expect="either" if valid_maybe else "error", names=(kw,),
                group="api gym.make")  # fmt: skip
    for kw, v in (("observe_load", "'yes'"), ("observe_load", "2"), ("info_level", "'all'"),
                  ("setpoints", "{'XYZ': 1}"),
                  ("setpoints", "{'LTB131': float('nan')}"), ("setpoints", "[1, 2]"),
                  ("setpoints", "{'LTB131': 1e9}"), ("params", "{'a': 1}"),
                  ("scenario", "''"), ("scenario", "42"), ("scenario", "'nope'"),
                  ("no_such_kw", "1")):  # fmt: skip
        name = kw if kw != "setpoints" or "XYZ" not in v else "XYZ"
        add(f"gym.make {kw}={v}", D(f"""
            env = gym.make("CryoColdBox-v0", {kw}={v}, episode_length=4)
            env.reset(seed=0)
            """), names=(name, kw), group="api gym.make")  # fmt: skip
    # "human" is one of the env's documented render modes (a window where there is a
    # display): accepted, and a step with it gives a finite result.
    add("gym.make render_mode='human'", D("""
        env = gym.make("CryoColdBox-v0", render_mode="human", episode_length=4)
        env.reset(seed=0)
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        if not np.all(np.isfinite(obs)) or not np.isfinite(r):
            silent("non-finite result with render_mode='human'")
        """), expect="ok", group="api gym.make")  # fmt: skip
    states = {"zeros": "np.zeros(n)", "NaN": "np.full(n, np.nan)", "inf": "x0 + np.inf",
              "wrong shape": "np.zeros(n + 1)", "2-D": "x0[None, :]", "string": "'abc'",
              "negative": "-x0", "huge": "x0 * 1e6", "one NaN": "np.r_[np.nan, x0[1:]]",
              "list of str": "['a'] * n", "empty": "np.zeros(0)"}  # fmt: skip
    ref = D("""
        ref = gym.make("CryoColdBox-v0", episode_length=4).unwrapped
        ref.reset(seed=0)
        x0 = np.asarray(ref.state, float).copy(); n = x0.size
        """)
    check_step = D("""
        obs, info = env.reset(seed=0)
        if not np.all(np.isfinite(obs)):
            silent("non-finite observation after reset")
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        if not np.all(np.isfinite(obs)) or info.get("termination_reason"):
            silent(f"accepted; first step: {info.get('termination_reason')}, obs finite "
                   f"{bool(np.all(np.isfinite(obs)))}")
        """)
    for sname, expr in states.items():
        add(
            f"initial_state {sname} (gym.make)",
            ref
            + D(f"""
            env = gym.make("CryoColdBox-v0", initial_state={expr}, episode_length=4)
            """)
            + check_step,
            names=("initial_state",),
            group="api initial_state",
        )
        add(f"initial_state {sname} (reset options)", ref + D(f"""
            env = gym.make("CryoColdBox-v0", episode_length=4)
            obs, info = env.reset(seed=0, options={{"initial_state": {expr}}})
            if not np.all(np.isfinite(obs)):
                silent("non-finite observation after reset")
            obs, r, term, trunc, info = env.step(env.action_space.sample())
            if not np.all(np.isfinite(obs)) or info.get("termination_reason"):
                silent(f"accepted; first step: {{info.get('termination_reason')}}")
            """), names=("initial_state",), group="api initial_state")  # fmt: skip
        if sname not in BATCHED_STATES:
            continue
        add(f"initial_state {sname} (batched reset options)", ref + D(f"""
            venv = gym.make_vec("CryoColdBox-v0", num_envs=2,
                                vectorization_mode="vector_entry_point", episode_length=4)
            obs, info = venv.reset(seed=0, options={{"initial_state": {expr}}})
            if not np.all(np.isfinite(obs)):
                silent("non-finite observation after reset")
            obs, r, term, trunc, info = venv.step(venv.action_space.sample())
            if not np.all(np.isfinite(obs)) or np.any(term):
                silent("accepted; the first step terminated or is not finite")
            """), names=("initial_state",), group="api initial_state", timeout=300)  # fmt: skip
    add(
        "initial_state valid (gym.make)",
        ref
        + D("""
        env = gym.make("CryoColdBox-v0", initial_state=x0, episode_length=4)
        """)
        + check_step,
        expect="ok",
        group="api initial_state",
    )
    actions = {"NaN": "np.full(3, np.nan, np.float32)", "inf": "np.full(3, np.inf)",
               "-inf": "np.array([-np.inf, 0, 0])", "bool": "np.array([True, False, True])",
               "python bools": "[True, False, True]", "wrong shape": "np.zeros(4)",
               "scalar": "0.5", "strings": "np.array(['a', 'b', 'c'])", "None": "None",
               "2-D": "np.zeros((1, 3))", "object": "np.array([object()] * 3)",
               "complex": "np.zeros(3, complex)", "dict": "{'a': 1}",
               "huge": "np.full(3, 1e300)", "int64 big": "np.full(3, 2**62)"}  # fmt: skip
    for aname, expr in actions.items():
        clipped_ok = aname in ("huge", "int64 big")
        if aname == "2-D":  # (1, 3), as a batched policy returns it: documented as accepted
            add("action 2-D (single)", D(f"""
                env = gym.make("CryoColdBox-v0", episode_length=4)
                env.reset(seed=0)
                a = {expr}
                obs, r, term, trunc, info = env.step(a)
                want = np.clip(a.reshape(-1), env.action_space.low, env.action_space.high)
                if not np.allclose(info.get("applied_action"), want):
                    silent(f"a (1, 3) action misread: applied {{info.get('applied_action')}}")
                """), expect="ok", group="api actions")  # fmt: skip
        else:
            add(f"action {aname} (single)", D(f"""
                env = gym.make("CryoColdBox-v0", episode_length=4)
                env.reset(seed=0)
                obs, r, term, trunc, info = env.step({expr})
                if not np.all(np.isfinite(obs)) or not np.isfinite(r):
                    silent(f"non-finite result: {{info.get('termination_reason')}}")
                if not {clipped_ok}:
                    silent(f"accepted: applied {{info.get('applied_action')}}")
                """), expect="either" if clipped_ok else "error", names=("action",),
                group="api actions")  # fmt: skip
        if aname not in BATCHED_ACTIONS:
            continue
        add(f"action {aname} (batched)", D(f"""
            venv = gym.make_vec("CryoColdBox-v0", num_envs=2,
                                vectorization_mode="vector_entry_point", episode_length=4)
            venv.reset(seed=0)
            a = {expr}
            a = np.stack([a, a]) if isinstance(a, np.ndarray) and a.ndim == 1 else a
            obs, r, term, trunc, info = venv.step(a)
            if not np.all(np.isfinite(obs)) or not np.all(np.isfinite(r)):
                silent("non-finite result")
            if not {clipped_ok}:
                silent("accepted")
            """), expect="either" if clipped_ok else "error", names=("action",),
            group="api actions", timeout=300)  # fmt: skip
    add(
        "step before reset",
        D("""
        env = gym.make("CryoColdBox-v0", episode_length=4)
        env.step(np.zeros(3))
        """),
        names=("reset",),
        group="api actions",
    )
    add(
        "step after the end",
        D("""
        env = gym.make("CryoColdBox-v0", episode_length=4, dt=2)
        env.reset(seed=0)
        for _ in range(5):
            obs, r, term, trunc, info = env.step(env.action_space.sample())
        silent("five steps of a two-step episode accepted")
        """),
        expect="either",
        names=("reset", "episode"),
        group="api actions",
    )
    for length, dt in (("3", "2"), ("5", "2"), ("0.7", "0.7"), ("1.4", "0.7"), ("10", "3")):
        add(
            f"episode_length {length} at dt {dt}",
            D(f"""
            env = gym.make("CryoColdBox-v0", episode_length={length}, dt={dt})
            env.reset(seed=0)
            t = 0.0; done = False; n = 0
            while not done and n < 1000:
                obs, r, term, trunc, info = env.step(env.action_space.sample())
                t = info["time"]; done = term or trunc; n += 1
            if abs(t - {length}) > 1e-9:
                silent(f"ended at {{t}} s, not {length} s")
            result = {{"t": t, "steps": n}}
            """),
            expect="either",
            names=("episode_length",),
            group="api episode length",
        )
    add(
        "make_vec num_envs=0",
        D("""
        gym.make_vec("CryoColdBox-v0", num_envs=0, vectorization_mode="vector_entry_point")
        """),
        names=("num_envs",),
        group="api batched",
    )
    add(
        "make_vec num_envs=-1",
        D("""
        gym.make_vec("CryoColdBox-v0", num_envs=-1, vectorization_mode="vector_entry_point")
        """),
        names=("num_envs",),
        group="api batched",
    )
    add(
        "make_vec num_envs=2.5",
        D("""
        gym.make_vec("CryoColdBox-v0", num_envs=2.5, vectorization_mode="vector_entry_point")
        """),
        names=("num_envs",),
        group="api batched",
    )
    add(
        "make_vec num_envs=1e9",
        D("""
        gym.make_vec("CryoColdBox-v0", num_envs=10**9, vectorization_mode="vector_entry_point")
        """),
        names=("num_envs",),
        group="api batched",
    )
    add(
        "make_vec dt=nan",
        D("""
        gym.make_vec("CryoColdBox-v0", num_envs=2, vectorization_mode="vector_entry_point",
                     dt=float("nan"))
        """),
        names=("dt",),
        group="api batched",
    )
    add(
        "make_vec bad keyword",
        D("""
        gym.make_vec("CryoColdBox-v0", num_envs=2, vectorization_mode="vector_entry_point",
                     dtt=2)
        """),
        names=("dtt",),
        group="api batched",
    )
    # controllers
    for spec, names in (("'pid'", ("pid",)), ("''", ("controller",)), ("None", ("name",)),
                        ("42", ("name",)), ("'os:nothing'", ("nothing", "os")),
                        ("'rl:'", ("rl:",)), ("'nmpc-fg '", ("nmpc-fg",)),
                        ("'PI'", ("PI",))):  # fmt: skip
        add(
            f"make_controller {spec}",
            D(f"""
            from cryo_gym.controllers import make_controller
            make_controller({spec})
            """),
            names=names,
            group="api controllers",
        )
    for kw, v in (("period", "float('nan')"), ("period", "0"), ("period", "-2"),
                  ("period", "'abc'"), ("period", "float('inf')"), ("pairing", "'x'"),
                  ("zz", "1")):  # fmt: skip
        add(
            f"make_controller pi {kw}={v}",
            D(f"""
            from cryo_gym.controllers import make_controller
            make_controller("pi", {kw}={v})
            """),
            names=(kw,),
            group="api controllers",
        )
    for ctrl in ("nmpc-fg", "hier-fg", "hier-dnn"):
        for kw, v in (("period", "float('nan')"), ("N", "True"), ("N", "6.0"),
                      ("N", "np.int64(10**12)"), ("step", "float('inf')"),
                      ("step", "np.float64('nan')")):  # fmt: skip
            add(
                f"make_controller {ctrl} {kw}={v}",
                D(f"""
                from cryo_gym.controllers import make_controller
                make_controller({ctrl!r}, {kw}={v})
                """),
                names=(kw,),
                group="api controllers",
            )
    add(
        "register_controller bad name",
        D("""
        from cryo_gym.controllers.registry import register_controller
        register_controller("rl:x", lambda **k: None)
        """),
        names=("name",),
        group="api controllers",
    )
    add(
        "register_controller returns not a controller",
        D("""
        from cryo_gym.controllers.registry import register_controller
        from cryo_gym.controllers import make_controller
        register_controller("bogus", lambda **k: 42)
        make_controller("bogus")
        """),
        names=("bogus", "Controller"),
        group="api controllers",
    )
    add(
        "run_episode with pi dt mismatch",
        D("""
        from cryo_gym.controllers import make_controller
        from cryo_gym.evaluation import run_episode
        env = gym.make("CryoColdBox-v0", episode_length=4, dt=2).unwrapped
        run_episode(make_controller("pi"), env=env, dt=3)
        """),
        names=("dt",),
        group="api runner",
    )
    lb = "from cryo_gym.evaluation.leaderboard import run_leaderboard\n"
    for pid, call, names in (
        ("duplicate controllers", "run_leaderboard(['pi', 'pi'], ['short.yaml'], [0], "
         "workers=1, out='lb', episode_length=4, progress=False)", ("duplicate", "pi")),
        ("duplicate seeds", "run_leaderboard(['pi'], ['short.yaml'], [0, 0], workers=1, "
         "out='lb', episode_length=4, progress=False)", ("duplicate", "seed")),
        ("duplicate scenarios", "run_leaderboard(['pi'], ['short.yaml', 'short.yaml'], [0], "
         "workers=1, out='lb', episode_length=4, progress=False)", ("duplicate", "scenario")),
        ("seed -1", "run_leaderboard(['pi'], ['short.yaml'], [-1], workers=1, out='lb', "
         "episode_length=4, progress=False)", ("seed",)),
        ("seed 1.5", "run_leaderboard(['pi'], ['short.yaml'], [1.5], workers=1, out='lb', "
         "episode_length=4, progress=False)", ("seed",)),
        ("workers 0", "run_leaderboard(['pi'], ['short.yaml'], [0], workers=0, out='lb', "
         "episode_length=4, progress=False)", ("workers",)),
        ("episode_length nan", "run_leaderboard(['pi'], ['short.yaml'], [0], workers=1, "
         "out='lb', episode_length=float('nan'), progress=False)", ("episode_length",)),
        ("empty controllers", "run_leaderboard([], ['short.yaml'], [0], workers=1, out='lb', "
         "episode_length=4, progress=False)", ("controller",)),
        ("controller a number", "run_leaderboard([3], ['short.yaml'], [0], workers=1, "
         "out='lb', episode_length=4, progress=False)", ("controller", "3")),
        ("registered in the caller",
         "from cryo_gym.controllers.registry import register_controller\n"
         "from cryo_gym.controllers.pi import DecentralizedPI\n"
         "register_controller('my-pi', DecentralizedPI)\n"
         "rec = run_leaderboard(['my-pi'], ['short.yaml'], [0], workers=1, out='lb', "
         "episode_length=4, progress=False)\n"
         "if any(r.get('J_c_cl_mean') is None or r.get('errors') for r in rec['rows']):\n"
         "    silent(rec['rows'])",
         ()),
    ):  # fmt: skip
        add(f"run_leaderboard {pid}", lb + call, names=names, group="api leaderboard",
            expect="ok" if pid == "registered in the caller" else "error",
            setup=common_setup)  # fmt: skip
    add(
        "get_scenario huge valid profile",
        D("""
        import time
        from cryo_gym.scenarios import get_scenario
        t0 = time.perf_counter()
        s = get_scenario("week.yaml")
        result = {"s": time.perf_counter() - t0}
        if result["s"] > 60:
            silent(f"took {result['s']:.0f} s")
        """),
        expect="ok",
        group="api scenario",
        setup=write("week.yaml", huge_profile(604_800)),
    )
    return probes


ROOT_ONLY_SKIPS = ("read-only", "unreadable")


def all_probes() -> list[Probe]:
    """Every probe (those that need a folder or file its user cannot write or read are
    left out when running as root, who can)."""
    probes = (
        cli_option_probes()
        + controller_option_probes()
        + cli_misc_probes()
        + scenario_file_probes()
        + rl_probes()
        + dnn_model_probes()
        + dnn_data_probes()
        + library_probes()
        + api_probes()
    )
    if os.geteuid() == 0:
        probes = [p for p in probes if not any(w in p.id for w in ROOT_ONLY_SKIPS)]
    return probes


# -- report ---------------------------------------------------------------------------------
def counts(recs: list[dict[str, Any]]) -> dict[str, int]:
    c = Counter(r["outcome"] for r in recs)
    return {k: c.get(k, 0) for k in OUTCOMES} | {k: v for k, v in c.items() if k not in OUTCOMES}


def markdown(report: dict[str, Any]) -> str:
    recs = report["probes"]
    lines = [
        "# Hostile-input probes",
        "",
        f"`{report['command']}` on commit {report['commit']}, {report['date']}: "
        f"{len(recs)} probes in {report['wall_s'] / 60:.1f} min ({report['jobs']} at a time, "
        f"timeout {report['timeout_s']:g} s).",
        "",
        "| outcome | probes |",
        "|---|---|",
        *(f"| {k} | {v} |" for k, v in report["counts"].items()),
        "",
        "## By group",
        "",
        "| group | " + " | ".join(OUTCOMES) + " |",
        "|---|" + "---|" * len(OUTCOMES),
    ]
    groups = sorted({r["group"] for r in recs})
    for g in groups:
        c = counts([r for r in recs if r["group"] == g])
        lines.append(f"| {g} | " + " | ".join(str(c[k]) for k in OUTCOMES) + " |")
    bad = [r for r in recs if r["outcome"] != "ok"]
    lines += ["", f"## Not ok ({len(bad)})", ""]
    for r in bad:
        what = f"`{r['command']}`" if r["command"] else f"`{r['id']}` (Python)"
        why = r["why"].replace("|", "\\|").replace("\n", " ")
        lines.append(f"- **{r['outcome']}** {r['id']}: {what}: {why}")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="results/probes", help="folder of probes.json and .md")
    ap.add_argument("--jobs", type=int, default=2, help="probes at a time (2)")
    ap.add_argument("--timeout", type=float, default=120.0, help="s per probe: then a hang")
    ap.add_argument("--filter", help="only probes whose id matches this regular expression")
    ap.add_argument("--list", action="store_true", help="list the probes and exit")
    ap.add_argument("--sample", type=int, default=1, help="every SAMPLE-th probe only (1)")
    ap.add_argument("--no-warm-up", action="store_true",
                    help="reuse the fixtures of an earlier run (in --work)")  # fmt: skip
    ap.add_argument("--work", default=None, help="scratch folder (default: a temporary one)")
    args = ap.parse_args(argv)
    work = Path(args.work or tempfile.mkdtemp(prefix="cryo-probes-")).resolve()
    work.mkdir(parents=True, exist_ok=True)
    fixtures = work / "fixtures"
    for name, rel in (("short", "short.yaml"), ("data", "data"), ("models", "models"),
                      ("model", "models/nn-2-25.npz"), ("rl", "rl")):  # fmt: skip
        FIXTURES[name] = fixtures / rel
    probes = all_probes()
    if args.filter:
        probes = [p for p in probes if re.search(args.filter, p.id)]
    probes = probes[:: max(args.sample, 1)]
    if args.list:
        for p in probes:
            print(f"{p.group:32} {p.id}")
        print(f"{len(probes)} probes")
        return 0
    out = ROOT / args.out if not Path(args.out).is_absolute() else Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    lock = threading.Lock()

    def log(msg: str) -> None:
        with lock:
            print(msg, flush=True)

    t0 = time.time()
    if not args.no_warm_up:
        warm_up(fixtures, log)
    log(f"{len(probes)} probes, {args.jobs} at a time, timeout {args.timeout:g} s")
    scratch = work / "probes"
    scratch.mkdir(exist_ok=True)
    recs: list[dict[str, Any]] = []
    started = time.time()
    with ThreadPoolExecutor(args.jobs) as pool:
        futures = {pool.submit(run_probe, p, scratch, args.timeout): p for p in probes}
        for i, fut in enumerate(as_completed(futures), 1):
            rec = fut.result()
            recs.append(rec)
            log(
                f"[{i}/{len(probes)}] {rec['outcome']:10} {rec['seconds']:6.1f} s  {rec['id']}"
                + ("" if rec["outcome"] == "ok" else f"  -- {rec['why'][:160]}")
            )
    order = {p.id: i for i, p in enumerate(probes)}
    recs.sort(key=lambda r: order[r["id"]])
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT,
                            capture_output=True, text=True).stdout.strip()  # fmt: skip
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT,
                           capture_output=True, text=True).stdout.strip()  # fmt: skip
    report = {
        "command": "python scripts/probe_inputs.py" + ("" if argv is None and len(sys.argv) < 2
                                                       else " " + " ".join(sys.argv[1:])),
        "commit": commit + ("+changes" if dirty else ""),
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime(t0)),
        "jobs": args.jobs,
        "timeout_s": args.timeout,
        "wall_s": time.time() - t0,
        "probe_wall_s": time.time() - started,
        "counts": counts(recs),
        "probes": recs,
    }  # fmt: skip
    (out / "probes.json").write_text(json.dumps(report, indent=1, allow_nan=False) + "\n")
    (out / "probes.md").write_text(markdown(report))
    log(json.dumps(report["counts"]))
    shutil.rmtree(scratch, ignore_errors=True)
    return 0 if report["counts"]["ok"] == len(recs) else 1


if __name__ == "__main__":
    sys.exit(main())
