"""``cryo-gym dnn compare`` (the table, JSON and two figures of the DNN in the loop, on a
short scenario with the shipped model) and ``dnn train`` / ``table2`` from the command line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from cryo_gym.evaluation.cli import main

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def compared(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, Path]:
    out = tmp_path_factory.mktemp("compare")
    argv = ["dnn", "compare", "--scenario", "nominal", "--episode-length", "6", "--out",
            str(out), "--figures", str(out / "img"), "--no-progress", "--json"]  # fmt: skip
    assert main(argv) == 0
    return json.loads((out / "compare.json").read_text()), out


def test_compare_writes_the_three_runs_table_and_figures(compared: tuple[dict, Path]) -> None:
    rec, out = compared
    runs = rec["runs"]
    assert [(r["controller"], r["period"]) for r in runs] == [
        ("hier-fg", 2.0), ("hier-dnn", 2.0), ("hier-dnn", 0.7)
    ]  # fmt: skip
    for r in runs:
        assert r["hierarchy"]["updates"] == int(np.ceil(6.0 / r["period"] - 1e-9))
        per_update = r["hierarchy"]["local_time_per_update_s"]
        assert set(per_update) == {"S1", "S2", "S3", "S4"}
        assert r["s1_time_per_update_s"]["max"] == pytest.approx(per_update["S1"]["max"])
    assert "dnn" not in runs[0] and runs[2]["dnn"]["calls"] > runs[1]["dnn"]["calls"] > 0
    md = (out / "compare.md").read_text().strip().splitlines()
    assert len(md) == 2 + 3 and md[2].startswith("| hier-fg 2 s") and "0.7 s" in md[4]
    for name in ("dnn-nominal-overlay.png", "dnn-nominal-s1-time.png"):
        assert (out / "img" / name).read_bytes()[:8] == PNG
    assert set(rec["figures"]) == {"overlay", "s1_time"}


def test_compare_reports_the_runs_it_made(compared: tuple[dict, Path]) -> None:
    """The table's J_c_cl is the episode's: an independent run of hier-dnn at 0.7 s on the
    same scenario and seed scores the same."""
    from cryo_gym.controllers import make_controller
    from cryo_gym.evaluation import run_episode

    rec, _ = compared
    ctrl = make_controller("hier-dnn", period=0.7)
    res = run_episode(ctrl, "nominal", dt=0.7, seed=0, episode_length=6.0)
    assert res.summary()["J_c_cl"] == pytest.approx(rec["runs"][2]["J_c_cl"], rel=1e-9)


def test_compare_reuses_its_kept_episodes(compared: tuple[dict, Path], capsys) -> None:
    """Run again on the same --out, the comparison reuses the three episodes kept in
    OUT/episodes (a killed comparison resumes) with the same table; --fresh reruns them."""
    rec, out = compared
    assert len(list((out / "episodes").glob("*.json"))) == 3
    argv = ["dnn", "compare", "--scenario", "nominal", "--episode-length", "6", "--out",
            str(out), "--figures", str(out / "img"), "--no-progress", "--json"]  # fmt: skip
    assert main(argv) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["episodes_reused"] == 3 and again["table"] == rec["table"]
    kept = out / "episodes"
    victim = sorted(kept.glob("*.json"))[0]
    victim.write_text("{torn")  # an unreadable record is run again, the others reused
    assert main(argv) == 0
    assert json.loads(capsys.readouterr().out)["episodes_reused"] == 2
    assert json.loads(victim.read_text())["J_c_cl"] >= 0


def test_compare_rejects_bad_options(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["dnn", "compare", "--jobs", "4"]) == 2
    assert "--jobs must be in [1, 3]" in capsys.readouterr().err
    assert main(["dnn", "compare", "--scenario", "no-such-scenario"]) == 2
    assert "--scenario" in capsys.readouterr().err
    assert main(["dnn", "compare", "--model", "/nonexistent/nn.npz"]) == 2
    assert "--model" in capsys.readouterr().err


def test_compare_checks_its_output_folders_before_the_episodes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "file").write_text("x")
    under_file = str(tmp_path / "file" / "figs")
    argv = ["dnn", "compare", "--scenario", "nominal", "--episode-length", "6"]
    assert main([*argv, "--out", str(tmp_path / "c"), "--figures", under_file]) == 2
    assert "--figures: cannot write in" in capsys.readouterr().err
    assert main([*argv, "--out", str(tmp_path / "file")]) == 2
    assert "is not a directory" in capsys.readouterr().err


TOY = """
import numpy as np

def episode(e, seq, config):
    rng = np.random.default_rng(seq)
    z = rng.normal(size=(150, 3))
    u = np.stack([np.tanh(z[:, 0]) + 0.5 * z[:, 1], z[:, 1] * z[:, 2]], 1)
    return {"z": z, "u": u, "success": np.ones(150, bool)}
"""


def test_train_and_table2_commands(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                   capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    """dnn train with the speed options, and table2's JSON keys (the issue's contract)."""
    pytest.importorskip("torch")
    from cryo_gym.controllers.dnn.dataset import ShardedDataset

    (tmp_path / "toy_train_episodes.py").write_text(TOY)
    monkeypatch.syspath_prepend(str(tmp_path))
    features = {"input_names": ["a", "b", "c"], "output_names": ["u0", "u1"],
                "u_lo": [-5.0, -5.0], "u_hi": [5.0, 5.0]}  # fmt: skip
    ShardedDataset(tmp_path / "data").generate(
        "toy_train_episodes:episode", 2, 0, {"features": features}
    )
    argv = ["dnn", "train", "--data", str(tmp_path / "data"), "--arch", "1x6", "--epochs",
            "40", "--threads", "2", "--chunk", "16", "--eval-every", "5", "--out",
            str(tmp_path / "models"), "--json", "--no-progress"]  # fmt: skip
    assert main(argv) == 0
    rec = json.loads(capsys.readouterr().out)
    assert rec["rows"][0]["threads"] == 2 and rec["rows"][0]["epochs"] == 40
    from cryo_gym.controllers.dnn.model import DNNModel

    meta = DNNModel.load(tmp_path / "models" / "nn-1-6.npz").meta
    assert meta["hierarchy"] == {}  # the data's setting: the current defaults
    assert meta["data_dir"] == str(tmp_path / "data")  # as given
    assert main(["dnn", "table2", "--models", str(tmp_path / "models"), "--json"]) == 0
    row = json.loads(capsys.readouterr().out)["rows"][0]
    keys = {"structure", "architecture", "val_mse", "train_time_s", "n_train", "n_val", "epochs"}
    assert keys <= set(row) and row["structure"] == "NN-1-6" and row["architecture"] == [6, 2]
    assert row["n_train"] + row["n_val"] == 300 and row["val_mse"] < 1.0
    assert main(argv[:-2] + ["--threads", "17", "--json"]) == 2
    assert "--threads must be in [0, 16]" in capsys.readouterr().err
    # the model just trained is kept: a second training to the same --out needs --force
    before = (tmp_path / "models" / "nn-1-6.npz").read_bytes()
    assert main(argv) == 2
    assert "nn-1-6.npz exists; --force overwrites it" in capsys.readouterr().err
    assert (tmp_path / "models" / "nn-1-6.npz").read_bytes() == before
    # an --out that cannot be a folder is refused before the training
    (tmp_path / "file").write_text("x")
    out_at = argv.index("--out") + 1
    assert main([*argv[:out_at], str(tmp_path / "file" / "m"), *argv[out_at + 1 :]]) == 2
    assert "--out: cannot write in" in capsys.readouterr().err
    # a validation share that leaves no sample is refused, naming it (not a traceback)
    assert main([*argv, "--force", "--val-fraction", "0.0001"]) == 2
    assert "--val-fraction 0.0001: 300 samples cannot be split" in capsys.readouterr().err


def test_generate_and_compare_refuse_episodes_shorter_than_a_step(tmp_path: Path, capsys) -> None:
    """An episode length or period below the env's bounds was passed to the episodes and
    came back as a traceback (compare) or a failed data set (generate)."""
    out = str(tmp_path / "d")
    assert main(["dnn", "generate", "--out", out, "--dt", "1e-320"]) == 2
    assert "--dt must be in [0.01, 60] s" in capsys.readouterr().err
    assert main(["dnn", "generate", "--out", out, "--episode-length", "1"]) == 2
    assert "--episode-length must be in [2, 100000] s, got 1" in capsys.readouterr().err
    assert main(["dnn", "compare", "--out", out, "--episode-length", "1e-320"]) == 2
    assert "--episode-length must be in [2, 100000] s" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()


def test_generate_address_needs_the_ray_backend(tmp_path: Path, capsys) -> None:
    argv = ["dnn", "generate", "--out", str(tmp_path / "d"), "--address", "10.0.0.1:6379"]
    assert main(argv) == 2
    assert "--address: a Ray cluster address needs --backend ray" in capsys.readouterr().err


def test_generate_names_an_out_that_is_a_file_and_train_bounds_the_width(tmp_path, capsys):
    """The probe set: dnn generate --out FILE raised FileExistsError; --arch 2x99999999
    reached torch's allocator."""
    from cryo_gym.evaluation.cli import main

    (tmp_path / "f").write_text("x")
    assert main(["dnn", "generate", "--out", str(tmp_path / "f"), "--episodes", "1",
                 "--no-progress"]) == 2  # fmt: skip
    assert "--out:" in capsys.readouterr().err
    assert main(["dnn", "train", "--data", str(tmp_path), "--arch", "2x99999999"]) == 2
    assert "--arch" in capsys.readouterr().err


def test_bench_without_a_data_set_draws_closed_loop_instances(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """dnn bench on a fresh machine: the model's data folder is not there, so the S1
    instances come from short closed-loop runs of the data design, the same for a seed."""
    from cryo_gym.controllers.dnn.controller import default_model_path
    from cryo_gym.controllers.dnn.model import DNNModel
    from cryo_gym.evaluation.cli.dnn import closed_loop_instances

    model = DNNModel.load(default_model_path())
    model.meta["data_dir"] = str(tmp_path / "not-here")  # trained on another machine
    path = model.save(tmp_path / "m.npz")
    assert main(["dnn", "bench", "--model", str(path), "--n", "3", "--json"]) == 0
    rec = json.loads(capsys.readouterr().out)
    assert rec["instances"] == "closed-loop" and rec["data"] is None and rec["n"] == 3
    src = rec["closed_loop"]
    assert src["episodes"] == 1 and src["solves"] >= 3
    assert src["hierarchy"] == model.meta["hierarchy"]  # the hierarchy of the model's data
    assert rec["fast_gradient_us_median"] > rec["inference_us_median"]
    a = closed_loop_instances(model, 3, seed=0, progress=False)
    b = closed_loop_instances(model, 3, seed=0, progress=False)
    assert a["z"].shape == (src["solves"], model.n_in) and np.array_equal(a["z"], b["z"])
    # every recorded instance is finite, and at least n solves succeeded
    assert np.all(np.isfinite(a["z"])) and a["success"].sum() >= 3
    assert main(["dnn", "bench", "--model", str(path), "--seed", "-1"]) == 2
    assert "--seed must be >= 0" in capsys.readouterr().err
    assert main(["dnn", "bench", "--model", str(path), "--n", "5001"]) == 2
    assert "--n: at most 5000 instances without a data set" in capsys.readouterr().err
    # a --data that is not there is still an error (only the model's own folder falls back)
    assert main(["dnn", "bench", "--data", str(tmp_path / "not-here"), "--n", "2"]) == 2


def test_dagger_generate_with_a_policy_and_train_on_the_aggregate(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """dnn generate --policy (DAgger data in the model's recorded hierarchy) and dnn train
    on several data sets: one layout and one hierarchy, the hashes recorded."""
    pytest.importorskip("torch")
    from cryo_gym.controllers.dnn.controller import default_model_path
    from cryo_gym.controllers.dnn.model import DNNModel

    shipped = DNNModel.load(default_model_path())
    gen = ["dnn", "generate", "--episodes", "1", "--episode-length", "4", "--no-progress",
           "--json"]  # fmt: skip
    d1, d2, d0 = tmp_path / "d1", tmp_path / "d2", tmp_path / "d0"
    assert main([*gen, "--out", str(d1), "--policy", "nn-2-25"]) == 0
    rec = json.loads(capsys.readouterr().out)
    assert rec["policy"] == "nn-2-25" and rec["n_samples"] > 0
    config = json.loads((d1 / "manifest.json").read_text())["config"]
    assert config["hierarchy"] == shipped.meta["hierarchy"]
    assert DNNModel.from_dict(config["policy"]).to_dict() == shipped.to_dict()
    assert main([*gen, "--out", str(d2), "--policy", "nn-2-25", "--seed", "1"]) == 0
    assert main([*gen, "--out", str(d0)]) == 0  # the teacher in the current defaults
    hashes = [json.loads((d / "manifest.json").read_text())["hash"] for d in (d1, d2)]
    assert hashes[0] != hashes[1]
    capsys.readouterr()
    train = ["dnn", "train", "--arch", "1x4", "--epochs", "5", "--out", str(tmp_path / "m"),
             "--no-progress", "--json", "--data"]  # fmt: skip
    assert main([*train, str(d1), str(d2)]) == 0
    meta = DNNModel.load(tmp_path / "m" / "nn-1-4.npz").meta
    assert meta["data_hashes"] == hashes and meta["data_hash"] not in hashes
    assert meta["hierarchy"] == shipped.meta["hierarchy"]
    gens = meta["data_generation"]  # what made each set: hash, seed, config, the policy's hash
    assert [g["hash"] for g in gens] == hashes and [g["seed"] for g in gens] == [0, 1]
    assert gens[0]["config"]["policy_hash"] == gens[1]["config"]["policy_hash"]
    assert "policy" not in gens[0]["config"] and gens[0]["config"]["episode_length"] == 4.0
    out = json.loads(capsys.readouterr().out)["rows"][0]
    mans = [json.loads((d / "manifest.json").read_text()) for d in (d1, d2)]
    assert out["n_train"] + out["n_val"] == sum(m["n_samples"] - m["n_failed"] for m in mans)
    assert main([*train, str(d0), str(d1), "--force"]) == 2
    assert "recorded in another hierarchy" in capsys.readouterr().err
    assert main([*train, str(d1), str(d1), "--force"]) == 2
    assert "give each data set once" in capsys.readouterr().err
    assert main([*gen, "--out", str(tmp_path / "x"), "--policy", str(tmp_path / "no.npz")]) == 2
    assert "--policy: no DNN model file" in capsys.readouterr().err
