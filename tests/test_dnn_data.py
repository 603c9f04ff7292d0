"""Damaged data sets and models: the documented resume regenerates what fails verification
and rebuilds a damaged manifest; the other commands name the bad file; one writer per
folder; pool workers die with their parent; files get the user's umask."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
import types
from pathlib import Path

import numpy as np
import pytest

from cryo_gym.controllers.dnn.dataset import (
    DAMAGED_MANIFEST,
    DatasetBusyError,
    DatasetError,
    ShardedDataset,
    shard_record,
)
from cryo_gym.controllers.dnn.model import DNNModel
from cryo_gym.evaluation.cli import main
from cryo_gym.evaluation.executor import Executor

ROOT = Path(__file__).resolve().parents[1]
SOURCE = "toy_data_episodes:episode"
FEATURES = {"input_names": ["a", "b", "c"], "output_names": ["u0", "u1"],
            "u_lo": [-5.0, -5.0], "u_hi": [5.0, 5.0]}  # fmt: skip
EPISODES = textwrap.dedent(
    """
    import time
    import numpy as np

    def episode(e, seq, config):
        rng = np.random.default_rng(seq)
        n = 40 + e % 4
        time.sleep(config.get("sleep", 0.0))
        z = rng.normal(size=(n, 3))
        return {"z": z, "u": np.stack([np.tanh(z[:, 0]), z[:, 1] * z[:, 2]], 1),
                "success": rng.random(n) > 0.1, "episode": np.full(n, e)}
    """
)


@pytest.fixture()
def toy(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    mod = tmp_path / "mods"
    mod.mkdir()
    (mod / "toy_data_episodes.py").write_text(EPISODES)
    monkeypatch.syspath_prepend(str(mod))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(mod), str(ROOT)]))
    return mod


def _flip(path: Path, offset: int) -> None:
    data = bytearray(path.read_bytes())
    data[offset] ^= 0xFF
    path.write_bytes(bytes(data))


def _copy(src: Path, dst: Path) -> Path:
    dst.mkdir()
    for p in src.iterdir():
        (dst / p.name).write_bytes(p.read_bytes())
    return dst


def test_resume_regenerates_damaged_shards_and_counts_them(tmp_path: Path, toy: Path) -> None:
    ref = ShardedDataset(tmp_path / "ref").generate(SOURCE, 6, 3, {"features": FEATURES})
    out = _copy(tmp_path / "ref", tmp_path / "damaged")
    shard = out / "shard-00001.npz"
    shard.write_bytes(shard.read_bytes()[: shard.stat().st_size // 2])  # truncated
    _flip(out / "shard-00002.npz", 600)  # one bit-flipped byte in the array data
    (out / "shard-00003.npz").write_bytes(b"")  # empty
    (out / "shard-00004.npz").unlink()  # deleted
    ds = ShardedDataset(out)
    with pytest.raises(DatasetError, match="shard-00001.npz: not a readable shard"):
        ds.load()
    m = ds.generate(SOURCE, 6, 3, {"features": FEATURES})
    assert m["complete"] and m["hash"] == ref["hash"]
    assert ds.last_run["generated"] == [1, 2, 3, 4]
    assert ds.last_run["regenerated"] == [1, 2, 3, 4] and not ds.last_run["manifest_rebuilt"]
    a, b = ds.load(), ShardedDataset(tmp_path / "ref").load()
    assert all(np.array_equal(a[k], b[k]) for k in a)
    assert shard_record(out / "shard-00001.npz")["episode"] == 1
    ds.generate(SOURCE, 6, 3, {"features": FEATURES})  # nothing left to do
    assert ds.last_run["generated"] == [] and ds.last_run["regenerated"] == []


@pytest.mark.parametrize(
    "damage",
    ["half", "empty", "binary", "list", "no-shards", "bad-entry", "deleted"],
)
def test_resume_rebuilds_a_damaged_manifest_from_the_shards(
    tmp_path: Path, toy: Path, damage: str
) -> None:
    ref = ShardedDataset(tmp_path / "ref").generate(SOURCE, 5, 1, {"features": FEATURES})
    out = _copy(tmp_path / "ref", tmp_path / "d")
    man = out / "manifest.json"
    text = man.read_text()
    bad = {
        "half": text[: len(text) // 2],
        "empty": "",
        "binary": "\x00\xff",
        "list": "[1, 2]",
        "no-shards": json.dumps({**json.loads(text), "shards": None}),
        "bad-entry": json.dumps({**json.loads(text), "shards": {"00000": [1]}}),
    }
    if damage == "deleted":
        man.unlink()
    else:
        man.write_bytes(bad[damage].encode("utf-8", "surrogateescape"))
        with pytest.raises(DatasetError, match=r"manifest.json is damaged"):
            ShardedDataset(out).manifest()
        assert main(["dnn", "train", "--data", str(out), "--no-progress"]) == 2
    (out / "shard-00004.npz").write_bytes(b"torn")  # and one shard torn as well
    ds = ShardedDataset(out)
    warns = pytest.warns(RuntimeWarning, match="manifest.json is damaged")
    with warns if damage != "deleted" else contextlib.nullcontext():
        m = ds.generate(SOURCE, 5, 1, {"features": FEATURES})
    assert m["complete"] and m["hash"] == ref["hash"]
    assert ds.last_run["adopted"] == [0, 1, 2, 3] and ds.last_run["generated"] == [4]
    assert ds.last_run["manifest_rebuilt"] == (damage != "deleted")
    assert (out / DAMAGED_MANIFEST).is_file() == (damage != "deleted")


def test_shards_of_another_data_set_are_not_adopted(tmp_path: Path, toy: Path) -> None:
    ShardedDataset(tmp_path / "a").generate(SOURCE, 3, 1, {"features": FEATURES})
    out = _copy(tmp_path / "a", tmp_path / "b")
    (out / "manifest.json").unlink()
    ds = ShardedDataset(out)
    ds.generate(SOURCE, 3, 2, {"features": FEATURES})  # another seed: all regenerated
    assert ds.last_run["adopted"] == [] and ds.last_run["generated"] == [0, 1, 2]


def test_commands_name_the_bad_file(
    tmp_path: Path, toy: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """dnn train, bench and compare exit 2 naming the damaged shard, manifest or model."""
    out = tmp_path / "data"
    ShardedDataset(out).generate(SOURCE, 3, 0, {"features": FEATURES})
    train = ["dnn", "train", "--data", str(out), "--arch", "1x4", "--epochs", "5",
             "--out", str(tmp_path / "models"), "--no-progress"]  # fmt: skip
    shard = out / "shard-00001.npz"
    good = shard.read_bytes()
    for damaged in (good[:300], good[: len(good) - 300], b""):
        shard.write_bytes(damaged)
        assert main(train) == 2
        err = capsys.readouterr().err
        assert "shard-00001.npz" in err and "run dnn generate again" in err
        assert main(["dnn", "bench", "--data", str(out), "--n", "2"]) == 2
        assert "shard-00001.npz" in capsys.readouterr().err
    shard.write_bytes(good)
    # a shard without its "u" (and a matching manifest): named, no KeyError
    data = dict(np.load(shard))
    del data["u"]
    np.savez(shard, **data)
    ds = ShardedDataset(out)
    with pytest.raises(DatasetError, match="shard-00001.npz has no array u"):
        ds.load(verify=False, require=("z", "u"))
    shard.write_bytes(good)
    man = json.loads((out / "manifest.json").read_text())
    (out / "manifest.json").write_text(json.dumps({**man, "config": {}}))
    assert main(train) == 2
    assert "config.features must hold" in capsys.readouterr().err
    assert main(["dnn", "bench", "--data", str(out), "--n", "2"]) == 2  # bench checks it too
    assert "config.features must hold" in capsys.readouterr().err
    (out / "manifest.json").write_text(json.dumps(man))
    # damaged model files: named, no BadZipFile, EOFError or KeyError
    model = ROOT / "cryo_gym" / "data" / "dnn" / "nn-2-25.npz"
    raw = model.read_bytes()
    cases = {"trunc.npz": raw[:200], "tail.npz": raw[:-40], "empty.npz": b"",
             "text.npz": b"hello"}  # fmt: skip
    for name, content in cases.items():
        (tmp_path / name).write_bytes(content)
        with pytest.raises(ValueError, match=f"{name} is not a readable cryo-gym DNN model"):
            DNNModel.load(tmp_path / name)
        assert main(["dnn", "compare", "--model", str(tmp_path / name)]) == 2
        assert name in capsys.readouterr().err
    (tmp_path / "dir.npz").mkdir()
    with pytest.raises(ValueError, match="dir.npz is a directory"):
        DNNModel.load(tmp_path / "dir.npz")
    assert DNNModel.load(model).n_in == len(DNNModel.load(model).meta["input_names"])


def test_input_name_mismatch_names_the_inputs() -> None:
    model = ROOT / "cryo_gym" / "data" / "dnn" / "nn-2-25.npz"
    names = list(DNNModel.load(model).meta["input_names"])
    with pytest.raises(ValueError, match=r"input_names\[3\] is .*, this problem 'zz'"):
        DNNModel.load(model, input_names=names[:3] + ["zz"] + names[4:])
    with pytest.raises(ValueError, match=r"this problem's \['extra'\] not in the model"):
        DNNModel.load(model, input_names=names + ["extra"])


def test_generate_command_counts_a_regenerated_episode(
    tmp_path: Path, toy: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    """episodes_generated_now counts the episodes this call generated, a damaged shard's
    regeneration included (it reported 0)."""
    import toy_data_episodes

    import cryo_gym.controllers.dnn.generate as gen

    monkeypatch.setattr(gen, "hierarchy_episode", toy_data_episodes.episode)
    argv = ["dnn", "generate", "--out", str(tmp_path / "d"), "--episodes", "3",
            "--no-progress", "--json"]  # fmt: skip
    assert main(argv) == 0
    assert json.loads(capsys.readouterr().out)["episodes_generated_now"] == 3
    (tmp_path / "d" / "shard-00002.npz").write_bytes(b"torn")
    assert main(argv) == 0
    rec = json.loads(capsys.readouterr().out)
    assert rec["episodes_generated_now"] == 1 and rec["episodes_regenerated"] == 1
    assert rec["complete"] and not rec["manifest_rebuilt"]


@pytest.mark.parametrize("mask", [0o022, 0o002])
def test_shards_and_manifests_get_the_users_umask(tmp_path: Path, toy: Path, mask: int) -> None:
    old = os.umask(mask)
    try:
        out = tmp_path / "d"
        ShardedDataset(out).generate(SOURCE, 2, 0, {})
    finally:
        os.umask(old)
    for p in (out / "manifest.json", out / "shard-00000.npz", out / "shard-00001.npz"):
        assert p.stat().st_mode & 0o777 == 0o666 & ~mask, p.name


def _children(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_kill_9_of_the_writer_ends_its_workers_and_frees_the_folder(
    tmp_path: Path, toy: Path
) -> None:
    """kill -9 of a generate with 2 pool workers: the workers end within seconds and
    write nothing more; while it ran, a second writer was refused naming its pid; after,
    the rerun finishes the data set as if nothing happened."""
    out = tmp_path / "d"
    config = {"sleep": 0.8}
    code = (
        "from cryo_gym.controllers.dnn.dataset import ShardedDataset; "
        "from cryo_gym.evaluation.executor import Executor; "
        f"ShardedDataset({str(out)!r}).generate({SOURCE!r}, 8, 5, {config!r}, "
        "executor=Executor(workers=2))"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], env=os.environ.copy())
    workers: list[int] = []
    try:
        deadline = time.time() + 120
        while time.time() < deadline:
            m = out / "manifest.json"
            if m.is_file() and len(json.loads(m.read_text())["shards"]) >= 1:
                break
            time.sleep(0.05)
        else:
            pytest.fail("the generate subprocess wrote no shard in 120 s")
        with pytest.raises(DatasetBusyError, match=rf"pid {proc.pid} "):
            ShardedDataset(out).generate(SOURCE, 8, 5, config)
        workers = _children(proc.pid)
        assert len(workers) >= 2
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    deadline = time.time() + 15
    while time.time() < deadline and any(_alive(p) for p in workers):
        time.sleep(0.1)
    assert not any(_alive(p) for p in workers), "pool workers outlived their parent"
    shards = sorted(p.name for p in out.glob("shard-*.npz"))
    time.sleep(2.0)  # an orphan would finish its 0.8 s episode and write a shard by now
    assert sorted(p.name for p in out.glob("shard-*.npz")) == shards
    ds = ShardedDataset(out)
    m = ds.generate(SOURCE, 8, 5, config, executor=Executor(workers=2))  # the lock is free
    assert m["complete"] and 0 < len(ds.last_run["generated"]) < 8
    data = ds.load()
    assert np.array_equal(np.unique(data["episode"]), np.arange(8))
    assert len(data["z"]) == sum(40 + e % 4 for e in range(8))  # none lost, none twice


def test_a_directory_where_a_shard_goes_is_refused_or_replaced_when_empty(
    tmp_path: Path, toy: Path
) -> None:
    """It was an IsADirectoryError from a worker's atomic write (probe set): a directory
    with files is refused before any episode, an empty one replaced by the shard."""
    from cryo_gym.controllers.dnn.dataset import DatasetError

    ds = ShardedDataset(tmp_path / "d")
    ds.generate(SOURCE, 2, 3, {"features": FEATURES})
    shard = tmp_path / "d" / "shard-00000.npz"
    shard.unlink()
    shard.mkdir()
    (shard / "notes.txt").write_text("mine")
    with pytest.raises(DatasetError, match="shard-00000.npz is not a file"):
        ds.generate(SOURCE, 2, 3, {"features": FEATURES})
    assert (shard / "notes.txt").read_text() == "mine"  # nothing of the user's removed
    (shard / "notes.txt").unlink()  # an empty directory: the shard takes its place
    m = ds.generate(SOURCE, 2, 3, {"features": FEATURES})
    assert shard.is_file() and len(m["shards"]) == 2


class _Ref:
    def __init__(self, value: object) -> None:
        self.value = value


class _FakeRay(types.ModuleType):
    """Ray's API as the executor uses it, on this process: a cluster of 4 CPUs."""

    def __init__(self) -> None:
        super().__init__("ray")

    def is_initialized(self) -> bool:
        return True

    def cluster_resources(self) -> dict[str, float]:
        return {"CPU": 4.0}

    def remote(self, fn):  # noqa: ANN001, ANN201
        return types.SimpleNamespace(remote=lambda *a: _Ref(fn(*a)))

    def wait(self, pending, num_returns=1):  # noqa: ANN001, ANN201
        return pending[:num_returns], pending[num_returns:]

    def get(self, ref):  # noqa: ANN001, ANN201
        return ref.value


def test_ray_throughput_is_per_cluster_cpu(tmp_path: Path, toy: Path, monkeypatch) -> None:
    """On the Ray backend the data are those of the local run, and the per-worker rate
    divides by the CPUs the cluster offers (not by one worker, nor by --workers)."""
    ref = ShardedDataset(tmp_path / "ref").generate(SOURCE, 5, 2, {"features": FEATURES})
    monkeypatch.setitem(sys.modules, "ray", _FakeRay())
    ex = Executor("ray", workers=1)
    m = ShardedDataset(tmp_path / "ray").generate(SOURCE, 5, 2, {"features": FEATURES},
                                                  executor=ex)  # fmt: skip
    assert m["hash"] == ref["hash"]
    t = ex.throughput.as_dict()
    assert t["units"] == 5 and t["workers"] == 4
    assert t["units_per_s_per_worker"] == pytest.approx(t["units_per_s"] / 4)


def test_ray_backend_makes_the_same_data_set(tmp_path: Path, toy: Path) -> None:
    """A real local Ray cluster (skipped without Ray): the same data set hash as the local
    run."""
    ray = pytest.importorskip("ray")
    ref = ShardedDataset(tmp_path / "ref").generate(SOURCE, 3, 4, {"features": FEATURES})
    try:
        ex = Executor("ray")
        m = ShardedDataset(tmp_path / "ray").generate(SOURCE, 3, 4, {"features": FEATURES},
                                                      executor=ex)  # fmt: skip
    finally:
        ray.shutdown()
    assert m["hash"] == ref["hash"] and ex.throughput.workers >= 1
