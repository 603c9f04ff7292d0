"""DNN imitation pieces: features, model file, numpy inference, training, sharded data."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from cryo_gym.controllers.dnn.dataset import ShardedDataset
from cryo_gym.controllers.dnn.features import FeatureSpec
from cryo_gym.controllers.dnn.model import DNNModel
from cryo_gym.controllers.dnn.train import (
    BLOCKS,
    ChunkedMLP,
    TrainConfig,
    parse_arch,
    standardisation,
    train,
)

ROOT = Path(__file__).resolve().parents[1]


def _spec() -> FeatureSpec:
    return FeatureSpec(("LTB131", "TTb108"), ("a", "b", "c"), ("T", "P"), ("w",),
                       ("NCR22_a", "CV155"), 3)  # fmt: skip


def test_features_round_trip_and_names() -> None:
    spec = _spec()
    assert spec.n_in == 2 + 3 + 3 * 2 + 3 and spec.n_out == 6
    rng = np.random.default_rng(0)
    r, x, v, d = (
        rng.normal(size=2),
        rng.normal(size=3),
        rng.normal(size=(3, 2)),
        rng.normal(size=(3, 1)),
    )
    z = spec.build(r, x, v, d)
    assert len(spec.input_feature_names) == z.size
    assert spec.input_feature_names[5] == "v_in[0]:T" and spec.input_feature_names[6] == "v_in[0]:P"
    r2, x2, v2, d2 = spec.split(z)
    assert np.array_equal(r2, r) and np.array_equal(x2, x)
    assert np.array_equal(v2, v) and np.array_equal(d2, d)
    with pytest.raises(ValueError, match="x must have 3"):
        spec.build(r, x[:2], v, d)


def test_feature_spec_of_s1(plant_pi) -> None:
    spec = FeatureSpec.for_subsystem(plant_pi.subsystems["S1"], N=6)
    assert spec.n_out == 12  # the paper's 2 x 6 outputs
    assert spec.output_feature_names[:2] == ["u[0]:NCR22_a", "u[0]:CV155"]
    assert spec.input_feature_names[:2] == ["r:LTB131", "r:TTb108"]


def test_standardisation_round_trip() -> None:
    rng = np.random.default_rng(1)
    a = rng.normal(3.0, 5.0, size=(200, 4))
    a[:, 2] = 7.0  # a constant column keeps a unit std, not a division by zero
    mean, std = standardisation(a)
    assert std[2] == 1.0
    s = (a - mean) / std
    assert np.allclose(s[:, [0, 1, 3]].mean(0), 0, atol=1e-12)
    assert np.allclose(s[:, [0, 1, 3]].std(0), 1, atol=1e-12)
    assert np.allclose(s * std + mean, a, atol=1e-12)


def _toy(n: int = 600, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    Z = rng.normal(size=(n, 5)) * [1, 2, 3, 4, 5] + [0, 10, 0, 0, 100]
    U = np.stack([np.tanh(Z[:, 0]) * 20 + 30, 0.1 * Z[:, 1] * Z[:, 2] + 50], 1)
    return Z, U


def test_training_lowers_validation_loss_and_is_seeded() -> None:
    pytest.importorskip("torch")  # training needs torch (inference does not)
    Z, U = _toy()
    cfg = TrainConfig(hidden=(8,), epochs=200, eval_every=10, seed=3)
    m, rec = train(Z, U, cfg, np.full(2, -1e9), np.full(2, 1e9))
    first_val = rec["history"][0][2]
    assert rec["val_mse"] < 0.5 * first_val
    assert rec["n_train"] + rec["n_val"] == len(Z) and rec["n_val"] == len(Z) // 2
    m2, rec2 = train(Z, U, cfg, np.full(2, -1e9), np.full(2, 1e9))
    assert rec2["val_mse"] == rec["val_mse"]
    assert np.array_equal(m2.weights[0][0], m.weights[0][0])


def test_training_time_budget_stops_early_and_records_epochs_run() -> None:
    pytest.importorskip("torch")
    Z, U = _toy()
    cfg = TrainConfig(hidden=(8,), epochs=10**6, eval_every=10, time_budget_s=0.3)
    _, rec = train(Z, U, cfg, np.full(2, -1e9), np.full(2, 1e9))
    assert 1 <= rec["epochs"] < 10**6 and rec["epochs_requested"] == 10**6
    assert rec["history"][-1][0] == rec["epochs"]  # the last epoch is evaluated
    with pytest.raises(ValueError, match="time_budget_s"):
        TrainConfig(time_budget_s=0.0)


@pytest.mark.parametrize("chunk", [1, 16, 10_000])
def test_chunked_gradient_equals_autograd_full_batch(chunk: int) -> None:
    torch = pytest.importorskip("torch")
    Z, U = _toy(203)  # not a multiple of the chunk: a short last chunk, some empty blocks
    X = torch.as_tensor((Z - Z.mean(0)) / Z.std(0))
    Y = torch.as_tensor((U - U.mean(0)) / U.std(0))
    net = ChunkedMLP([5, 7, 6, 2], torch.float64, seed=1, chunk=chunk, threads=2)
    # Move the weights off their initialisation so that no gradient entry is trivially small.
    for p in net.params:
        p.add_(
            0.3 * torch.randn(p.shape, dtype=p.dtype, generator=torch.Generator().manual_seed(2))
        )
    Xa = net.augment(X)
    mse = net.gradient(Xa, Y)
    net.close()
    layers: list = []
    for i, (W, b) in enumerate(zip(net.W, net.b)):
        lin = torch.nn.Linear(W.shape[1], W.shape[0]).double()
        lin.weight.data[:], lin.bias.data[:] = W, b
        layers += [lin] + ([torch.nn.Sigmoid()] if i < len(net.W) - 1 else [])
    ref = torch.nn.Sequential(*layers)
    loss = torch.nn.functional.mse_loss(ref(X), Y)
    loss.backward()
    loss = float(loss.detach())
    assert mse == pytest.approx(loss, rel=1e-12)
    lins = [lin for lin in ref if isinstance(lin, torch.nn.Linear)]
    for P, lin in zip(net.params, lins):  # each parameter block is [W_l b_l]
        for ours, theirs in ((P.grad[:, :-1], lin.weight.grad), (P.grad[:, -1], lin.bias.grad)):
            scale = float(theirs.abs().max())
            assert scale > 1e-6
            assert torch.allclose(ours, theirs, rtol=0, atol=1e-12 * scale)
    assert net.mse(Xa, Y) == pytest.approx(loss, rel=1e-12)
    with pytest.raises(ValueError, match="augment"):
        net.mse(X, Y)  # the data without their column of ones


def test_training_is_the_same_for_any_thread_count() -> None:
    pytest.importorskip("torch")
    Z, U = _toy(400)
    runs = []
    for threads in (1, 2, BLOCKS):
        cfg = TrainConfig(hidden=(8, 8), epochs=60, eval_every=10, seed=5, chunk=32,
                          threads=threads)  # fmt: skip
        m, rec = train(Z, U, cfg, np.full(2, -1e9), np.full(2, 1e9))
        assert rec["threads"] == threads
        runs.append((m, rec))
    for m, rec in runs[1:]:
        assert rec["val_mse"] == runs[0][1]["val_mse"]
        for (W, b), (W0, b0) in zip(m.weights, runs[0][0].weights):
            assert np.array_equal(W, W0) and np.array_equal(b, b0)
    with pytest.raises(ValueError, match="threads must be in"):
        TrainConfig(threads=BLOCKS + 1)
    with pytest.raises(ValueError, match="chunk must be in"):
        TrainConfig(chunk=0)


def test_data_records_the_hierarchy_setting_and_its_cv155_range() -> None:
    from cryo_gym.controllers.dnn.generate import (
        HIERARCHY_SETTINGS,
        feature_config,
        hierarchy_kwargs,
        make_config,
    )
    from cryo_gym.controllers.hierarchy.controller import HIER_CV155_MIN

    plain = {"cv155_min": 45.0, "R4": 0.0, "sweep": "jacobi", "budget": 4, "cyclic": 1,
             "fg_iters": 0, "m_out_local": 0, "tail": 0, "desired": 0}  # fmt: skip
    assert HIERARCHY_SETTINGS["issue10"] == HIERARCHY_SETTINGS["plain"]  # the older name
    names = None
    for setting, cv_min, kw in (("defaults", HIER_CV155_MIN, {}), ("plain", 45.0, plain),
                                ("issue10", 45.0, plain)):  # fmt: skip
        cfg = make_config(hierarchy_setting=setting)
        assert hierarchy_kwargs(cfg) == kw
        f = feature_config(cfg)
        names = f["output_names"]
        cv = [i for i, n in enumerate(names) if n.endswith(":CV155")]
        ncr = [i for i, n in enumerate(names) if n.endswith(":NCR22_a")]
        assert [f["u_lo"][i] for i in cv] == [cv_min] * 6
        assert [f["u_hi"][i] for i in cv] == [100.0] * 6
        assert [(f["u_lo"][i], f["u_hi"][i]) for i in ncr] == [(0.0, 55.0)] * 6
    # A single key of the config's hierarchy overrides the setting, and the bound follows it.
    cfg = make_config(hierarchy={"cv155_min": 30.0})
    assert feature_config(cfg)["u_lo"][1] == 30.0
    with pytest.raises(ValueError, match="hierarchy_setting must be one of"):
        make_config(hierarchy_setting="paper")


def test_data_config_validation_names_the_key() -> None:
    from cryo_gym.controllers.dnn.generate import DATA_DESIGNS, make_config

    for bad, key in (({"load_signal": "sine"}, "load_signal"),
                     ({"initial_state": "random"}, "initial_state"),
                     ({"load_pulse_share": 1.5}, "load_pulse_share"),
                     ({"load_range": [430.0, 170.0]}, "load_range"),
                     ({"load_range": [0.0, 430.0]}, "load_range"),
                     ({"load_range": "wide"}, "load_range"),
                     ({"load_baseline_range": [150.0, 400.0]}, "load_baseline_range"),
                     ({"initial_heater_range": [0.0, 80.0]}, "initial_heater_range"),
                     ({"load_weather": 1}, "unknown")):  # fmt: skip
        with pytest.raises(ValueError, match=key):
            make_config(**bad)
    # Levels only: the baseline range is not used, so it need not lie in the load range.
    make_config(load_signal="levels", load_baseline_range=[150.0, 400.0])
    for name, design in DATA_DESIGNS.items():
        assert make_config(**design)["load_signal"] in ("mixed", "prbs"), name


@pytest.mark.parametrize("signal", ["prbs", "levels", "pulses", "mixed"])
def test_load_profiles_stay_in_their_design(signal: str) -> None:
    from cryo_gym.controllers.dnn.generate import load_profile, make_config

    cfg = make_config(load_signal=signal)
    lo, hi = cfg["load_range"]
    seen_pulse = False
    for e in range(20):
        prof = load_profile(np.random.default_rng(e), cfg, 600.0)
        t, v = np.array(prof).T
        assert t[0] == 0.0 and np.all(np.diff(t) >= cfg["load_hold"][0]) and t[-1] < 600.0
        assert np.all((v >= lo) & (v <= hi))
        if signal == "prbs":
            assert set(v) <= {lo, hi} and np.all(v[1:] != v[:-1])
        if signal == "pulses":  # a baseline in its range, every other hold below it
            b_lo, b_hi = cfg["load_baseline_range"]
            assert b_lo <= v[0] <= b_hi and np.all(v[::2] == v[0]) and np.all(v[1::2] <= v[0])
        seen_pulse |= len(v) > 2 and bool(np.all(v[::2] == v[0]))
    if signal == "mixed":
        assert seen_pulse  # some episodes have pulses, ...
    prof = load_profile(np.random.default_rng(3), cfg, 600.0)
    assert prof == load_profile(np.random.default_rng(3), cfg, 600.0)  # seeded


def test_initial_state_is_a_steady_state_at_low_and_high_load(plant_pi) -> None:
    from cryo_gym.controllers.dnn.generate import initial_state, make_config
    from cryo_gym.signals import action_to_plant

    cfg = make_config()
    rng = np.random.default_rng(1)
    for load in (175.0, 410.0):  # paper-pulses' low pulse and its baseline
        init = initial_state(rng, load, 60.0, cfg)
        u = action_to_plant(init["action"])
        xdot = np.asarray(plant_pi.ode(init["x"], u, [load])).ravel()
        scale = np.maximum(np.abs(init["x"]), 1.0)
        assert np.max(np.abs(xdot) / scale) < 1e-6  # a steady state, the bath level held
        assert 0.0 <= u[1] <= 55.0 and abs(init["level"] - 60.0) <= cfg["level_offset"]
        assert 20.0 <= u[0] <= 100.0 and init["CV155"] == u[0]


def test_numpy_inference_matches_torch() -> None:
    torch = pytest.importorskip("torch")
    Z, U = _toy(300)
    m, _ = train(Z, U, TrainConfig(hidden=(6, 6), epochs=30, eval_every=10), np.full(2, -1e9),
                 np.full(2, 1e9))  # fmt: skip
    layers = []
    for W, b in m.weights[:-1]:
        lin = torch.nn.Linear(W.shape[1], W.shape[0]).double()
        lin.weight.data[:], lin.bias.data[:] = torch.from_numpy(W), torch.from_numpy(b)
        layers += [lin, torch.nn.Sigmoid()]
    W, b = m.weights[-1]
    lin = torch.nn.Linear(W.shape[1], W.shape[0]).double()
    lin.weight.data[:], lin.bias.data[:] = torch.from_numpy(W), torch.from_numpy(b)
    net = torch.nn.Sequential(*layers, lin)
    with torch.no_grad():
        ref = net(torch.from_numpy((Z - m.x_mean) / m.x_std)).numpy() * m.y_std + m.y_mean
    ours = np.array([m(z) for z in Z])
    assert np.max(np.abs(ours - ref)) < 1e-6
    assert np.max(np.abs(m.predict(Z) - ref)) < 1e-6


def test_outputs_projected_on_bounds_and_out_of_range_flag() -> None:
    pytest.importorskip("torch")  # training needs torch (inference does not)
    Z, U = _toy(300)
    lo, hi = np.array([25.0, 49.0]), np.array([35.0, 51.0])
    m, _ = train(Z, U, TrainConfig(hidden=(6,), epochs=20, eval_every=10), lo, hi)
    far = Z * 50.0  # far outside the data: outputs must still respect the bounds
    out = np.array([m(z) for z in far])
    assert np.all(out >= lo) and np.all(out <= hi)
    assert np.any(np.abs(m.predict(far) - (lo + hi) / 2) > (hi - lo) / 2)  # projection acted
    assert not m.out_of_range(Z[0]) and m.out_of_range(Z[0] + [0, 0, 0, 0, 1e3])


def test_model_file_round_trip_and_rejections(tmp_path: Path) -> None:
    pytest.importorskip("torch")  # training needs torch (inference does not)
    Z, U = _toy(200)
    names = [f"z{i}" for i in range(5)]
    m, _ = train(Z, U, TrainConfig(hidden=(4,), epochs=10, eval_every=5), np.full(2, -1e9),
                 np.full(2, 1e9), meta={"input_names": names, "output_names": ["a", "b"],
                                        "data_hash": "abc"})  # fmt: skip
    path = m.save(tmp_path / "m.npz")
    m2 = DNNModel.load(path, input_names=names, output_names=["a", "b"], data_hash="abc")
    assert np.array_equal(m2(Z[0]), m(Z[0]))
    assert m2.architecture == [5, 4, 2]
    with pytest.raises(ValueError, match="5 input_names, this problem 6"):
        DNNModel.load(path, input_names=names + ["z5"])
    with pytest.raises(ValueError, match=r"input_names\[1\] is 'z1', this problem 'q'"):
        DNNModel.load(path, input_names=["z0", "q", "z2", "z3", "z4"])
    with pytest.raises(ValueError, match="trained on data 'abc', not 'other'"):
        DNNModel.load(path, data_hash="other")
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip file")
    with pytest.raises(ValueError, match="not a readable cryo-gym DNN model"):
        DNNModel.load(bad)
    with pytest.raises(FileNotFoundError):
        DNNModel.load(tmp_path / "missing.npz")


def test_model_file_with_non_finite_weights_is_refused_at_load(tmp_path: Path) -> None:
    """A model file whose weights, standardisation or bounds hold NaN or inf (a run of
    hier-dnn would score the held inputs as valid) is refused at load, naming the file
    and the array; so are bounds in the wrong order."""
    rng = np.random.default_rng(0)
    good = {"W0": rng.normal(size=(3, 2)), "b0": rng.normal(size=3),
            "W1": rng.normal(size=(1, 3)), "b1": rng.normal(size=1)}  # fmt: skip
    scale = {"x_mean": [0.0, 0.0], "x_std": [1.0, 1.0], "y_mean": [0.0], "y_std": [1.0],
             "z_lo": [-1.0, -1.0], "z_hi": [1.0, 1.0], "u_lo": [-1.0], "u_hi": [1.0]}  # fmt: skip
    path = DNNModel([(good["W0"], good["b0"]), (good["W1"], good["b1"])], **scale).save(
        tmp_path / "m.npz"
    )
    assert DNNModel.load(path).architecture == [2, 3, 1]
    with np.load(path) as f:
        arrays = {k: f[k] for k in f.files}
    for key, value, why in (("W0", np.nan, "W0 has 6 non-finite entries of 6"),
                            ("b1", np.inf, "b1 has 1 non-finite"),
                            ("y_std", np.inf, "y_std has non-finite"),
                            ("z_hi", np.nan, "z_hi has non-finite"),
                            ("u_lo", 5.0, r"a lower bound \(u_lo or z_lo\)")):  # fmt: skip
        bad = tmp_path / f"bad-{key}.npz"
        np.savez(bad, **{**arrays, key: np.full_like(arrays[key], value)})
        with pytest.raises(ValueError, match=f"bad-{key}.npz: {why}"):
            DNNModel.load(bad)


def test_parse_arch() -> None:
    assert parse_arch("2x25") == (25, 25) and parse_arch("25,10") == (25, 10)
    for bad in ("x", "0x25", "2x0", ""):
        with pytest.raises(ValueError, match="--arch"):
            parse_arch(bad)


# -- sharded data -----------------------------------------------------------------------
EPISODES = textwrap.dedent(
    """
    import time
    import numpy as np

    def episode(e, seq, config):
        rng = np.random.default_rng(seq)
        n = 3 + e % 4
        time.sleep(config.get("sleep", 0.0))
        return {"z": rng.normal(size=(n, 4)), "u": rng.normal(size=(n, 2)),
                "episode": np.full(n, e), "success": rng.random(n) > 0.2,
                "status": np.array(["ok"] * n)}
    """
)


@pytest.fixture()
def episodes_module(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    mod = tmp_path / "mods"
    mod.mkdir()
    (mod / "toy_episodes.py").write_text(EPISODES)
    monkeypatch.syspath_prepend(str(mod))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(mod), str(ROOT)]))
    return mod


def test_same_data_for_one_and_two_workers(tmp_path: Path, episodes_module: Path) -> None:
    from cryo_gym.evaluation.executor import Executor

    a = ShardedDataset(tmp_path / "a").generate("toy_episodes:episode", 6, 7, {})
    two = Executor(workers=2)
    b = ShardedDataset(tmp_path / "b").generate("toy_episodes:episode", 6, 7, {}, executor=two)
    assert two.throughput.units == 6 and two.throughput.workers == 2  # ran on the workers
    assert a["hash"] == b["hash"] and a["complete"] and a["n_samples"] == b["n_samples"]
    da, db = ShardedDataset(tmp_path / "a").load(), ShardedDataset(tmp_path / "b").load()
    for k in da:
        assert np.array_equal(da[k], db[k])
    assert a["n_failed"] == int(np.count_nonzero(~da["success"]))
    other = ShardedDataset(tmp_path / "c").generate("toy_episodes:episode", 6, 8, {})
    assert other["hash"] != a["hash"]


def test_resume_after_kill_loses_and_duplicates_nothing(
    tmp_path: Path, episodes_module: Path
) -> None:
    ref = ShardedDataset(tmp_path / "ref").generate("toy_episodes:episode", 10, 1, {"sleep": 0.15})
    out = tmp_path / "killed"
    code = (
        "from cryo_gym.controllers.dnn.dataset import ShardedDataset; "
        f"ShardedDataset({str(out)!r}).generate('toy_episodes:episode', 10, 1, {{'sleep': 0.15}})"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], env=os.environ.copy())
    deadline = time.time() + 60
    while time.time() < deadline:
        m = out / "manifest.json"
        if m.is_file() and len(json.loads(m.read_text())["shards"]) >= 3:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    partial = json.loads((out / "manifest.json").read_text())
    assert 3 <= len(partial["shards"]) < 10 and not partial["complete"]
    # A torn shard (killed mid-write elsewhere) must be redone, not trusted.
    (out / "shard-00009.npz").write_bytes(b"torn")
    with pytest.raises(ValueError, match="another config"):
        ShardedDataset(out).generate("toy_episodes:episode", 10, 1, {"sleep": 0.1})
    done = ShardedDataset(out).generate("toy_episodes:episode", 10, 1, {"sleep": 0.15})
    assert done["complete"] and done["hash"] == ref["hash"]
    a, b = ShardedDataset(out).load(), ShardedDataset(tmp_path / "ref").load()
    assert len(a["z"]) == len(b["z"]) == ref["n_samples"]
    for k in a:
        assert np.array_equal(a[k], b[k])
    assert np.array_equal(np.unique(a["episode"]), np.arange(10))


def test_data_set_grows_keeping_its_shards(tmp_path: Path, episodes_module: Path) -> None:
    out = tmp_path / "grow"
    small = ShardedDataset(out).generate("toy_episodes:episode", 4, 3, {})
    before = {p.name: p.stat().st_mtime_ns for p in out.glob("shard-*.npz")}
    grown = ShardedDataset(out).generate("toy_episodes:episode", 7, 3, {})
    ref = ShardedDataset(tmp_path / "ref").generate("toy_episodes:episode", 7, 3, {})
    assert grown["complete"] and grown["n_episodes"] == 7 and grown["hash"] == ref["hash"]
    assert grown["hash"] != small["hash"] and grown["grown"][0]["from"] == 4
    after = {p.name: p.stat().st_mtime_ns for p in out.glob("shard-*.npz")}
    assert all(after[k] == v for k, v in before.items())  # the first 4 shards were kept
    a, b = ShardedDataset(out).load(), ShardedDataset(tmp_path / "ref").load()
    for k in a:
        assert np.array_equal(a[k], b[k])
    with pytest.raises(ValueError, match="grows but does not shrink"):
        ShardedDataset(out).generate("toy_episodes:episode", 5, 3, {})
    with pytest.raises(ValueError, match="another seed"):
        ShardedDataset(out).generate("toy_episodes:episode", 9, 4, {})


def test_dataset_rejections(tmp_path: Path, episodes_module: Path) -> None:
    ds = ShardedDataset(tmp_path / "d")
    with pytest.raises(FileNotFoundError, match="no data set"):
        ds.load()
    with pytest.raises(TypeError, match="executor must have a map_unordered"):
        ds.generate("toy_episodes:episode", 2, 0, {}, executor=2)
    with pytest.raises(ValueError, match="n_episodes"):
        ds.generate("toy_episodes:episode", 0, 0, {})
    ds.generate("toy_episodes:episode", 2, 0, {})
    shard = tmp_path / "d" / "shard-00001.npz"
    arrays = dict(np.load(shard))
    arrays["z"] = arrays["z"] + 1.0
    np.savez(shard, **arrays)
    with pytest.raises(ValueError, match="does not match its hash"):
        ds.load()


# -- the pipeline on the plant: data from the hierarchy, a network, the agent, hier-dnn ----
@pytest.fixture(scope="module")
def tiny_pipeline(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """One 12 s closed-loop episode of hier-fg (about 70 S1 solves), a small network. The
    hierarchy without tails and with the earlier search (the shipped network's setting): the
    pipeline is the same for every setting, and these problems are compiled for the other
    tests already."""
    pytest.importorskip("torch")
    from cryo_gym.controllers.dnn.generate import feature_config, make_config

    root = tmp_path_factory.mktemp("dnn")
    cfg = make_config(episode_length=12.0, hierarchy={"budget": 4, "cyclic": 1, "fg_iters": 0,
                      "m_out_local": 0, "tail": 0, "desired": 0})  # fmt: skip
    cfg["features"] = feature_config(cfg)
    ds = ShardedDataset(root / "data")
    m = ds.generate("cryo_gym.controllers.dnn.generate:hierarchy_episode", 1, 5, cfg)
    data = ds.load()
    ok = data["success"]
    lo, hi = np.array(cfg["features"]["u_lo"]), np.array(cfg["features"]["u_hi"])
    meta = {"input_names": cfg["features"]["input_names"], "N": 6, "step": 10.0,
            "output_names": cfg["features"]["output_names"], "data_hash": m["hash"]}  # fmt: skip
    cfg_train = TrainConfig(hidden=(10, 10), epochs=100, eval_every=10)
    model, rec = train(data["z"][ok], data["u"][ok], cfg_train, lo, hi, meta)
    path = model.save(root / "nn-2-10.npz")
    return {"manifest": m, "data": data, "model": model, "path": path, "cfg": cfg, "rec": rec}


def test_generated_samples_are_s1_solves(tiny_pipeline: dict, plant_pi) -> None:
    d, cfg = tiny_pipeline["data"], tiny_pipeline["cfg"]
    spec = FeatureSpec.for_subsystem(plant_pi.subsystems["S1"], 6)
    assert d["z"].shape[1] == spec.n_in and d["u"].shape[1] == 12
    assert len(d["z"]) >= 6 * 4  # >= one S1 solve per fixed-point iteration and update
    assert np.all(d["u"] >= np.array(cfg["features"]["u_lo"]) - 1e-9)
    assert np.all(d["u"] <= np.array(cfg["features"]["u_hi"]) + 1e-9)
    r = d["z"][:, :2]  # set-points inside the coordinator's box around the PRBS ranges
    assert np.all((r[:, 0] > 45) & (r[:, 0] < 75) & (r[:, 1] > 4.5) & (r[:, 1] < 6.2))
    loads = d["z"][:, -6:]
    assert np.all((loads >= cfg["load_range"][0]) & (loads <= cfg["load_range"][1]))


def test_dnn_agent_answers_inside_bounds_and_counts_extrapolation(
    tiny_pipeline: dict, plant_pi
) -> None:
    from cryo_gym.controllers.dnn.agent import DNNAgent
    from cryo_gym.controllers.hierarchy.agents import AgentQuery

    agent = DNNAgent(plant_pi.subsystems["S1"], tiny_pipeline["model"], 6, 10.0)
    spec, d = agent.spec, tiny_pipeline["data"]
    r, x, v, dd = spec.split(d["z"][0])
    ans = agent.answer(AgentQuery(x, r, r, v, dd))
    assert ans.success and ans.u.shape == (6, 2) and ans.v_out.shape[0] == 6
    assert np.all(ans.u[:, 0] >= 0) and np.all(ans.u[:, 0] <= 55)
    cv_lo = tiny_pipeline["cfg"]["features"]["u_lo"][1]  # S1's bound in the hierarchy: 25 %
    assert cv_lo == 25.0 and tiny_pipeline["model"].u_lo[1] == cv_lo
    assert np.all(ans.u[:, 1] >= cv_lo) and np.all(ans.u[:, 1] <= 100)
    assert agent.out_of_range == 0 and ans.status == "ok"
    ans = agent.answer(AgentQuery(x, r + [30.0, 0.0], r, v, dd))  # LTB131 far off the data
    assert agent.out_of_range == 1 and ans.status == "extrapolated"
    assert agent.statistics()["out_of_range_inputs"] == {"r:LTB131": 1}
    # A model of another layout (e.g. another cell count or horizon) is refused by name.
    with pytest.raises(ValueError, match="do not match S1 over N = 5"):
        DNNAgent(plant_pi.subsystems["S1"], tiny_pipeline["model"], 5, 10.0)


def test_dnn_agent_fallback_answers_out_of_range_calls(tiny_pipeline: dict, plant_pi) -> None:
    from cryo_gym.controllers.dnn.agent import DNNAgent
    from cryo_gym.controllers.hierarchy.agents import AgentQuery, NMPCAgent
    from cryo_gym.controllers.hierarchy.controller import hierarchy_nmpc

    sub = plant_pi.subsystems["S1"]
    fg = NMPCAgent(hierarchy_nmpc(plant_pi, "S1", 6, 10.0, None, 25.0, 0.0), "fast_gradient")
    agent = DNNAgent(sub, tiny_pipeline["model"], 6, 10.0, fallback=fg)
    r, x, v, dd = agent.spec.split(tiny_pipeline["data"]["z"][0])
    inside = agent.answer(AgentQuery(x, r, r, v, dd))
    assert inside.status == "ok" and inside.iterations == 1  # the network's answer
    far = AgentQuery(x, r + [30.0, 0.0], r, v, dd)
    ans, ref = agent.answer(far), fg.answer(far)
    assert np.array_equal(ans.u, ref.u) and ans.status == ref.status != "extrapolated"
    st = agent.statistics()
    assert (st["calls"], st["out_of_range"], st["fallbacks"]) == (2, 1, 1)
    assert st["fallback_s_max"] > 0 and st["out_of_range_inputs"] == {"r:LTB131": 1}
    s4 = NMPCAgent(hierarchy_nmpc(plant_pi, "S4", 6, 10.0, None, 25.0, 0.0), "fast_gradient")
    with pytest.raises(ValueError, match="fallback: an agent of S4"):
        DNNAgent(sub, tiny_pipeline["model"], 6, 10.0, fallback=s4)


def test_dnn_agent_teacher_labels_every_call_and_the_recorder_takes_the_label(
    tiny_pipeline: dict, plant_pi
) -> None:
    """DAgger's labels: the network answers (its u drives the loop), the teacher answers
    the same query, and the coordinator's sample holds the teacher's u, J_loc and status."""
    from cryo_gym.controllers.dnn.agent import DNNAgent
    from cryo_gym.controllers.hierarchy.agents import AgentQuery, NMPCAgent
    from cryo_gym.controllers.hierarchy.controller import hierarchy_nmpc
    from cryo_gym.controllers.hierarchy.coordinator import recorded_sample

    sub = plant_pi.subsystems["S1"]
    fg = NMPCAgent(hierarchy_nmpc(plant_pi, "S1", 6, 10.0, None, 25.0, 0.0), "fast_gradient")
    plain = DNNAgent(sub, tiny_pipeline["model"], 6, 10.0)
    agent = DNNAgent(sub, tiny_pipeline["model"], 6, 10.0, teacher=fg)
    r, x, v, dd = agent.spec.split(tiny_pipeline["data"]["z"][3])
    q = AgentQuery(x, r, r, v, dd)
    ans, net, ref = agent.answer(q), plain.answer(q), fg.answer(q)
    assert np.array_equal(ans.u, net.u) and ans.label is not None
    assert np.array_equal(ans.label.u, ref.u) and not np.allclose(ans.u, ref.u)
    sample = recorded_sample("S1", q, ans)
    assert np.array_equal(sample["u"], ref.u) and sample["J_loc"] == ref.J_loc
    assert sample["status"] == ref.status
    assert net.label is None  # no teacher, no label: the sample is the answer itself
    assert np.array_equal(recorded_sample("S1", q, net)["u"], net.u)
    assert agent.statistics()["labels"] == 1 and plain.statistics()["labels"] == 0
    s4 = NMPCAgent(hierarchy_nmpc(plant_pi, "S4", 6, 10.0, None, 25.0, 0.0), "fast_gradient")
    with pytest.raises(ValueError, match="teacher: an agent of S4"):
        DNNAgent(sub, tiny_pipeline["model"], 6, 10.0, teacher=s4)


def test_wide_design_starts_where_a_steady_state_exists_and_goes_beyond_the_capacity() -> None:
    """--data-design wide: levels up to 520 W, the first capped at 410 W (the initial steady
    state); the other designs' profiles are unchanged by the cap's key."""
    from cryo_gym.controllers.dnn.generate import DATA_DESIGNS, load_profile, make_config

    wide = make_config(**DATA_DESIGNS["wide"])
    profiles = [load_profile(np.random.default_rng(k), wide, 3600.0) for k in range(20)]
    assert all(p[0][1] <= 410.0 for p in profiles)
    levels = np.array([v for p in profiles for _, v in p[1:]])
    assert levels.max() > 480.0 and levels.min() >= 170.0 and levels.max() <= 520.0
    cover = make_config()
    assert "initial_load_max" not in cover  # the default config (and its hash) as before
    with_cap = make_config(initial_load_max=1e6)  # a cap that never binds: the same draws
    for k in range(5):
        a = load_profile(np.random.default_rng(k), cover, 3600.0)
        assert a == load_profile(np.random.default_rng(k), with_cap, 3600.0)


def test_dagger_data_are_the_networks_states_with_the_teachers_labels(tiny_pipeline) -> None:
    """generate's ``policy``: the same episode draws as the teacher's data (the first
    query is the same), then the network's closed loop; every sample's u is the fast
    gradient's answer, not the network's. The model rides in the config exactly."""
    from cryo_gym.controllers.dnn.generate import hierarchy_episode, make_config
    from cryo_gym.controllers.dnn.model import DNNModel

    model = tiny_pipeline["model"]
    assert DNNModel.from_dict(model.to_dict()).to_dict() == model.to_dict()
    seq = np.random.SeedSequence(11)
    hier = tiny_pipeline["cfg"]["hierarchy"]
    base = hierarchy_episode(0, seq, make_config(episode_length=6.0, hierarchy=hier))
    dag = hierarchy_episode(
        0, seq, make_config(episode_length=6.0, hierarchy=hier, policy=model.to_dict())
    )
    assert np.array_equal(dag["z"][0], base["z"][0])  # the same draws, the same first query
    assert dag["success"].all() and len(dag["z"]) >= 3 * 4
    net = model.predict(dag["z"])
    assert not np.allclose(net, dag["u"], atol=1e-3)  # labels, not the network's outputs
    with pytest.raises(ValueError, match="policy must be a DNN model"):
        make_config(policy="nn-2-25")
    with pytest.raises(ValueError, match="initial_load_max must be a load > 0 W"):
        make_config(initial_load_max="high")
    with pytest.raises(ValueError, match="needs \\['weights'"):
        DNNModel.from_dict({})
    with pytest.raises(ValueError, match="malformed weights"):
        DNNModel.from_dict({**model.to_dict(), "weights": [[1.0]]})


def test_hier_dnn_runs_in_closed_loop(tiny_pipeline: dict) -> None:
    from cryo_gym.controllers import make_controller
    from cryo_gym.evaluation import run_episode

    ctrl = make_controller("hier-dnn", period=0.7, model=str(tiny_pipeline["path"]))
    res = run_episode(ctrl, "nominal", dt=0.7, episode_length=7.0)
    s = res.summary()
    assert not s["terminated"]
    stats = ctrl.statistics()
    assert stats["dnn"]["calls"] >= 10 and stats["updates"] == 10
    with pytest.raises(ValueError, match="no DNN model file"):
        make_controller("hier-dnn", model=str(tiny_pipeline["path"]) + ".missing")
    with pytest.raises(ValueError, match="fallback must be one of"):
        make_controller("hier-dnn", model=str(tiny_pipeline["path"]), fallback="ipopt")
    fb = make_controller("hier-dnn", period=0.7, model=str(tiny_pipeline["path"]), fallback="fg")
    run_episode(fb, "paper-pulses", dt=0.7, episode_length=3.5)
    st = fb.statistics()["dnn"]
    assert st["fallback"] == "fg" and 0 < st["fallbacks"] == st["out_of_range"] <= st["calls"]


def test_shipped_models_are_selectable_by_name(tmp_path: Path) -> None:
    from cryo_gym.controllers.dnn.controller import default_model_path, resolve_model

    assert resolve_model(None) == default_model_path() == resolve_model("nn-2-25")
    assert default_model_path().is_file() and default_model_path().name == "nn-2-25.npz"
    other = tmp_path / "nn-2-25.npz"
    assert resolve_model(str(other)) == other  # a path stays a path, even a missing one
    assert resolve_model("nn-9-99") == Path("nn-9-99")  # unknown name: reported as missing
    # --option model=0 arrives as an int, model= as "": named, not a TypeError
    for bad in (0, 2.5, "", ["m.npz"]):
        with pytest.raises(ValueError, match="model must be a model file path"):
            resolve_model(bad)


def test_hier_dnn_runs_the_network_in_the_hierarchy_it_was_recorded_in(tmp_path) -> None:
    """The model file's meta "hierarchy" gives the coordinator's defaults (the shipped
    NN-2-25: the earlier search without tails); options given override them; a malformed
    record is refused naming the model."""
    import json

    from cryo_gym.controllers.dnn.controller import HierarchicalDNN, default_model_path

    shipped = HierarchicalDNN(period=0.7)
    assert shipped.recorded_hierarchy == {"budget": 4, "cyclic": 1, "fg_iters": 0,
                                          "m_out_local": 0, "tail": 0, "desired": 0}  # fmt: skip
    assert shipped.settings.budget == 4 and not shipped.use_tail
    given = HierarchicalDNN(period=0.7, budget=8, tail=1)
    assert given.settings.budget == 8 and given.use_tail
    assert "budget" not in given.recorded_hierarchy
    data = dict(np.load(default_model_path(), allow_pickle=False))
    meta = json.loads(str(data["meta"]))
    for record, ok in (({}, True), ([1, 2], False)):
        meta["hierarchy"] = record
        data["meta"] = np.array(json.dumps(meta))
        path = tmp_path / "m.npz"
        np.savez(path, **data)
        if ok:
            assert HierarchicalDNN(period=2.0, model=str(path)).settings.budget == 8
        else:
            with pytest.raises(ValueError, match="meta 'hierarchy'"):
                HierarchicalDNN(period=2.0, model=str(path))


def test_a_model_whose_names_do_not_fit_its_network_is_refused(tmp_path) -> None:
    """Three input names for a 34-input network were read without a word (probe set)."""
    import json

    from cryo_gym.controllers.dnn.controller import default_model_path
    from cryo_gym.controllers.dnn.model import DNNModel

    data = dict(np.load(default_model_path(), allow_pickle=False))
    meta = json.loads(str(data["meta"]))
    meta["input_names"] = ["a"] * 3
    data["meta"] = np.array(json.dumps(meta))
    np.savez(tmp_path / "m.npz", **data)
    with pytest.raises(ValueError, match="not the 34 names of the network's inputs"):
        DNNModel.load(tmp_path / "m.npz")
