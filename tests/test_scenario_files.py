"""Scenario and YAML files with unexpected content: clear errors naming the file, bounded
messages, no alias bombs, duplicate keys refused, and long recorded profiles read once and
fast (``cryo_gym.fileio``, ``cryo_gym.scenarios.files``)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from cryo_gym import fileio
from cryo_gym.evaluation.cli import main
from cryo_gym.fileio import MAX_ALIAS_EXPANSION, TextFileError, load_yaml, quote
from cryo_gym.scenarios import ScenarioError, get_scenario
from cryo_gym.scenarios import files as scenario_files

BOMB = "\n".join(
    ["duration: 100", "a: &a [lol, lol, lol, lol, lol, lol, lol, lol, lol]"]
    + [f"{c}: &{c} [{', '.join([f'*{p}'] * 9)}]" for p, c in zip("abcdefgh", "bcdefghi")]
    + ["load: *i"]
)


@pytest.mark.parametrize(
    ("name", "content", "needle"),
    [
        ("bin.yaml", b"\x89PNG\r\n\x1a\n\x00\x00\x00", r"bin.yaml' is a binary file"),
        ("latin.yaml", "description: caf\xe9\nduration: 9\n".encode("latin-1"),
         r"latin.yaml' is not UTF-8 text \(byte 0xe9 at offset 16, line 1\)"),
        ("latin.toml", "duration = 9\n# \xe9\n".encode("latin-1"), r"latin.toml' is not UTF-8"),
        ("dup.yaml", b"duration: 100\nload: 300\nduration: 200\n",
         r"dup.yaml, line 3, column 1: duplicate key 'duration' \(first given on line 1\)"),
        ("dupflow.yaml", b"duration: 100\nsetpoints: {LTB131: 60, LTB131: 61}\n",
         r"duplicate key 'LTB131'"),
        ("dup.toml", b"duration = 100\nduration = 200\n", r"dup.toml: cannot parse"),
        ("bomb.yaml", BOMB.encode(), r"bomb.yaml: its aliases .* more than 10,000"),
        ("loop.yaml", b"duration: 100\nload: &a [*a]\n", r"loop.yaml: its aliases"),
        ("keys.yaml", b"duration: 10\n1: 2\nfoo: 3\n", r"unknown fields \['foo', 1\]"),
        ("syntax.yaml", b"duration: [1, 2\n", r"syntax.yaml, line 2, column 1"),
        ("list.yaml", b"- 1\n- 2\n", r"expected a mapping of scenario fields, got \[1, 2\]"),
    ],
)  # fmt: skip
def test_unexpected_file_content_gets_a_clear_error(
    tmp_path: Path, name: str, content: bytes, needle: str
) -> None:
    path = tmp_path / name
    path.write_bytes(content)
    t0 = time.perf_counter()
    with pytest.raises(ScenarioError, match=needle) as err:
        get_scenario(str(path))
    assert time.perf_counter() - t0 < 5.0  # the alias bomb is refused, not expanded
    assert len(str(err.value)) < 600


def test_directories_missing_files_and_suffix_case(tmp_path: Path) -> None:
    (tmp_path / "x.yaml").mkdir()
    with pytest.raises(ScenarioError, match=r"x.yaml' is a directory, not a file"):
        get_scenario(str(tmp_path / "x.yaml"))
    with pytest.raises(ScenarioError, match=r"nowhere.TOML' does not exist"):
        get_scenario(str(tmp_path / "nowhere.TOML"))
    upper = tmp_path / "x.TOML"
    upper.write_text("duration = 100\nload = 300.0\n[setpoints]\nTTb130 = 10.2\n")
    s = get_scenario(str(upper))  # read as TOML, not YAML
    assert s.load == [(0.0, 300.0)] and s.setpoints["TTb130"] == [(0.0, 10.2)]


def test_error_messages_bound_the_values_they_quote(tmp_path: Path) -> None:
    """A huge or deeply shared value is quoted in a few dozen characters, at once."""
    shared: list = ["lol"] * 9
    for _ in range(9):
        shared = [shared] * 9  # 9^10 strings once expanded
    t0 = time.perf_counter()
    text = quote(shared)
    assert time.perf_counter() - t0 < 0.1 and len(text) <= fileio.QUOTE_CHARS
    assert quote(10**5000) == "<int>" and len(quote("x" * 10**6)) <= fileio.QUOTE_CHARS
    path = tmp_path / "long.yaml"
    path.write_text("duration: 100\nload: " + json.dumps({"k": ["w"] * 100_000}) + "\n")
    with pytest.raises(
        ScenarioError, match=r"got \{'k': \['w', 'w', 'w', 'w', 'w', 'w', \.\.\.\]\}"
    ):
        get_scenario(str(path))


def test_yaml_reads_as_the_safe_loader_does() -> None:
    """The fast event path gives the safe loader's values (YAML 1.1 numbers, booleans,
    nulls, dates, strings, block scalars); anchors, tags and merges take the full loader."""
    docs = [
        "a: 1\nb: [1, 2.5, -3, 0.0, -0.0, 1e5, 1.5e3, +1, 017, 1_000, .inf, 1:30, 0x1f]\n"
        "c: {x: true, y: no, z: ~, t: 2001-12-14, s: 'q', u: \"1\", v: ''}\n",
        "- !!float 1e-5\n- &a [1, 2]\n- *a\n",
        "x: {<<: {a: 1}, b: 2}\n",
        "a: |\n  text\n  - [1, 2]\nb: >\n  folded\n",
        "",
        "# only a comment\n",
        "[[0, 407.39], [300, 307.39]]\n",
    ]
    for doc in docs:
        assert repr(load_yaml(doc)) == repr(yaml.load(doc, Loader=yaml.SafeLoader)), doc
    with pytest.raises(TextFileError, match="duplicate key 'k'"):
        load_yaml("x:\n  - {k: 1, k: 2}\n")
    assert load_yaml("a: &x [1, 2]\nb: *x\n") == {"a": [1, 2], "b": [1, 2]}
    n = MAX_ALIAS_EXPANSION // 10 + 1  # each *x repeats 11 values (the list and its 10)
    with pytest.raises(TextFileError, match="aliases"):
        load_yaml("a: &x [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]\nb: [" + ", ".join(["*x"] * n) + "]\n")


def test_a_week_long_recorded_profile_is_read_once_in_seconds(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """604,800 points (a week at 1 s, 13 MB of YAML): read and checked once for the whole
    ``cryo-gym run`` (its check and the env's own reading), in seconds of CPU."""
    n = 7 * 24 * 3600
    load = 300.0 + 100.0 * np.random.default_rng(0).random(n)
    path = tmp_path / "week.yaml"
    with path.open("w") as fh:
        fh.write(f"description: a recorded week\nduration: {n}\nload:\n")
        fh.writelines(f"  - [{i}, {v:.3f}]\n" for i, v in enumerate(load))
    assert path.stat().st_size > 11e6
    calls = []
    real = scenario_files.load_yaml
    monkeypatch.setattr(scenario_files, "load_yaml", lambda *a: calls.append(1) or real(*a))
    c0 = time.process_time()
    s = get_scenario(str(path))
    cpu = time.process_time() - c0
    assert len(s.load) == n and s.load[12345] == (12345.0, round(float(load[12345]), 3))
    assert cpu < 20.0, f"{cpu:.1f} s of CPU"  # about 3 s on the 2-core reference machine
    argv = ["run", "--scenario", str(path), "--episode-length", "4", "--no-progress", "--json"]
    assert main(argv) == 0
    assert json.loads(capsys.readouterr().out)["scenario"] == "week"
    assert len(calls) == 1  # the run's check and its env reused the first reading
    path.write_text("duration: 100\nload: 300\n")  # a new content is read again
    assert get_scenario(str(path)).duration == 100.0 and len(calls) == 2


def test_a_fifo_given_as_a_scenario_file_is_refused_at_once(tmp_path: Path) -> None:
    """A named pipe blocked the reader for ever (the probe set's 'scenario fifo')."""
    import os

    fifo = tmp_path / "day.yaml"
    os.mkfifo(fifo)
    with pytest.raises(ScenarioError, match="not a regular file"):
        get_scenario(str(fifo))
