"""``cryo-gym dnn export``: the shipped NN-2-25 as ONNX (checked by onnxruntime) and as IEC
61131-3 Structured Text (checked by its translation to C, compiled and run), each against
the Python model on 10,000 inputs drawn in its training input box; the ST-to-C translator
on its own; the command line."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from cryo_gym.controllers.dnn import export as ex
from cryo_gym.controllers.dnn import st_to_c
from cryo_gym.controllers.dnn.controller import resolve_model
from cryo_gym.controllers.dnn.model import DNNModel
from cryo_gym.evaluation.cli import main
from cryo_gym.numerics.codegen import find_compiler

N = 10_000
needs_cc = pytest.mark.skipif(find_compiler() is None, reason="no C compiler")


@pytest.fixture(scope="module")
def shipped() -> DNNModel:
    return DNNModel.load(resolve_model(None))


@pytest.fixture(scope="module")
def inputs(shipped: DNNModel) -> tuple[np.ndarray, np.ndarray]:
    """10,000 validation inputs and the Python model's outputs on them."""
    Z = ex.validation_inputs(shipped, N, seed=0)
    return Z, np.array([shipped(z) for z in Z])


def rel_error(model: DNNModel, U: np.ndarray, U_ref: np.ndarray) -> float:
    """|U - U_ref| over max(|U_ref|, 1e-6 of the output's span), the largest."""
    floor = 1e-6 * (model.u_hi - model.u_lo)
    return float(np.max(np.abs(U - U_ref) / np.maximum(np.abs(U_ref), floor)))


def tiny_model() -> DNNModel:
    rng = np.random.default_rng(1)
    layers = [(rng.normal(size=(3, 2)), rng.normal(size=3)),
              (rng.normal(size=(2, 3)), rng.normal(size=2))]  # fmt: skip
    names = {"input_names": ["r:LTB131", "x:P_bath"],
             "output_names": ["u[0]:NCR22_a", "u[0]:CV155"]}  # fmt: skip
    return DNNModel(
        layers, x_mean=[1.0, 2.0], x_std=[1.0, 2.0], y_mean=[0.0, 1.0], y_std=[1.0, 1.0],
        z_lo=[-1.0, -1.0], z_hi=[3.0, 5.0], u_lo=[-1.0, -1.0], u_hi=[1.0, 2.0], meta=names,
    )  # fmt: skip


# -- validation inputs ------------------------------------------------------------------------
def test_validation_inputs_are_seeded_float32_numbers_inside_the_training_box(
    shipped: DNNModel, inputs: tuple[np.ndarray, np.ndarray]
) -> None:
    Z, _ = inputs
    assert Z.shape == (N, shipped.n_in)
    assert np.all(Z >= shipped.z_lo) and np.all(Z <= shipped.z_hi)
    assert np.array_equal(Z.astype(np.float32).astype(np.float64), Z)
    assert np.array_equal(ex.validation_inputs(shipped, N, seed=0), Z)
    assert not np.array_equal(ex.validation_inputs(shipped, N, seed=1), Z)
    # the draws fill the box: every input spans most of its range
    span = (Z.max(0) - Z.min(0)) / (shipped.z_hi - shipped.z_lo)
    assert np.all(span > 0.99)
    with pytest.raises(ValueError, match="n must be"):
        ex.validation_inputs(shipped, 0)


# -- ONNX -------------------------------------------------------------------------------------
def test_onnx_export_reproduces_the_model_on_10000_inputs(
    shipped: DNNModel, inputs: tuple[np.ndarray, np.ndarray], tmp_path: Path
) -> None:
    pytest.importorskip("onnx")
    ort = pytest.importorskip("onnxruntime")
    Z, U_ref = inputs
    rec = ex.export(shipped, "onnx", tmp_path, "nn-2-25")
    path = tmp_path / "nn-2-25.onnx"
    assert rec["path"] == str(path) and rec["size_bytes"] == path.stat().st_size > 0
    assert rec["passed"] and rec["n_inputs"] == N and rec["max_rel_error"] <= 1e-5
    assert sorted(p.name for p in tmp_path.iterdir()) == ["nn-2-25.onnx"]
    # independently of the export's own check: onnxruntime on the raw float32 inputs
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    U = sess.run(None, {"z": Z.astype(np.float32)})[0]
    assert U.dtype == np.float32 and U.shape == (N, shipped.n_out)
    assert rel_error(shipped, U.astype(float), U_ref) <= 1e-5
    assert np.max(np.abs(U - U_ref)) == pytest.approx(rec["max_abs_error"], rel=1e-12)
    # a single input (n_in,) gives (n_out,), the same numbers as in the batch
    u0 = sess.run(None, {"z": Z[0].astype(np.float32)})[0]
    assert u0.shape == (shipped.n_out,) and u0.dtype == np.float32
    np.testing.assert_allclose(u0, U[0], rtol=1e-6)
    # the projection on the output bounds is in the graph
    assert np.all(U >= shipped.u_lo.astype(np.float32)) and np.all(U <= shipped.u_hi)
    assert np.any(U_ref == shipped.u_lo) and np.array_equal(
        U == shipped.u_lo, U_ref == shipped.u_lo
    )


def test_onnx_file_names_its_inputs_and_outputs_and_passes_the_checker(
    shipped: DNNModel, tmp_path: Path
) -> None:
    onnx = pytest.importorskip("onnx")
    pytest.importorskip("onnxruntime")
    ex.export(shipped, "onnx", tmp_path, "nn-2-25", n=10)
    m = onnx.load(str(tmp_path / "nn-2-25.onnx"))
    props = {p.key: p.value for p in m.metadata_props}
    assert json.loads(props["input_names"]) == shipped.meta["input_names"]
    assert json.loads(props["output_names"]) == shipped.meta["output_names"]
    units = json.loads(props["output_units"])
    assert units[:2] == ["W", "%"]
    assert [i.name for i in m.graph.input] == ["z"] and [o.name for o in m.graph.output] == ["u"]
    assert {n.op_type for n in m.graph.node} == {"Cast", "Sub", "Div", "MatMul", "Add", "Sigmoid",
                                                 "Mul", "Min", "Max"}  # fmt: skip
    onnx.checker.check_model(ex.with_batch_shape(m, shipped.n_in, shipped.n_out), full_check=True)


# -- Structured Text --------------------------------------------------------------------------
@needs_cc
def test_st_export_reproduces_the_model_on_10000_inputs_through_its_c_translation(
    shipped: DNNModel, inputs: tuple[np.ndarray, np.ndarray], tmp_path: Path
) -> None:
    Z, U_ref = inputs
    rec = ex.export(shipped, "st", tmp_path, "nn-2-25", repeats=2)
    path = tmp_path / "nn-2-25.st"
    assert rec["checked"] and rec["passed"] and rec["max_rel_error"] <= 1e-5
    assert rec["size_bytes"] == path.stat().st_size and rec["c_inference_us_per_call"] > 0
    # independently of the export's own check: translate the file, compile, run, compare
    tr = st_to_c.translate(path.read_text())
    assert tr.name == "FB_NN_2_25"
    build = st_to_c.compile_translation(tr, tmp_path)
    U, _ = st_to_c.run(build, Z)
    assert U.shape == (N, shipped.n_out)
    assert rel_error(shipped, U, U_ref) <= 1e-5
    assert np.max(np.abs(U - U_ref)) == pytest.approx(rec["max_abs_error"], rel=1e-12)
    assert np.array_equal(U == shipped.u_lo, U_ref == shipped.u_lo)  # the projection


@needs_cc
def test_the_st_check_sees_a_changed_weight(shipped: DNNModel) -> None:
    text = ex.st_source(shipped, "nn-2-25")
    Z = ex.validation_inputs(shipped, 200, seed=3)
    w3 = text.index("W3 : ARRAY")
    first = re.compile(r"-?\d\.\d{16}E[+-]\d\d").search(text, w3)
    changed = (
        text[: first.start()]
        + ex.st_literal(float(first.group()) * (1 + 1e-3))
        + text[first.end() :]
    )
    assert ex.check_st(text, shipped, Z, repeats=1)["max_rel_error"] <= 1e-5
    assert ex.check_st(changed, shipped, Z, repeats=1)["max_rel_error"] > 1e-5


def test_st_text_is_one_function_block_of_named_lreal_inputs_and_constant_arrays(
    shipped: DNNModel,
) -> None:
    text = ex.st_source(shipped, "nn-2-25")
    code = re.sub(r"\(\*.*?\*\)", "", text, flags=re.S)
    assert code.count("FUNCTION_BLOCK FB_NN_2_25") == 1 and code.count("END_FUNCTION_BLOCK") == 1
    for word in ("POINTER", "REFERENCE", "__NEW", "__DELETE", "ANY", "WHILE", "REPEAT", "REAL "):
        assert word not in code.upper().replace("LREAL", "")
    ins, outs = shipped.meta["input_names"], shipped.meta["output_names"]
    decl = dict(re.findall(r"^    (\w+) : LREAL; (\(\*.*?\*\))$", text, flags=re.M))
    ids_in, ids_out = ex.st_identifiers(ins), ex.st_identifiers(outs)
    assert ids_in[:3] == ["r_LTB131", "r_TTb108", "x_h_NEF1_hot_0"]
    assert ids_in[10] == "v_in_0_T_H_2_1" and ids_out[:2] == ["u_0_NCR22_a", "u_0_CV155"]
    for k, (idn, name) in enumerate(zip(ids_in, ins)):
        assert f"input {k} = {name} [{ex.feature_unit(name)}]" in decl[idn]
        assert "X_MEAN" in decl[idn] and "trained on" in decl[idn]
    for idn, name in zip(ids_out, outs):
        assert name in decl[idn] and "Y_STD" in decl[idn] and "projected on" in decl[idn]
    const = code[code.index("VAR CONSTANT") : code.index("END_VAR", code.index("VAR CONSTANT"))]
    arrays = dict(re.findall(r"(\w+) : ARRAY\[([0-9., ]+)\] OF LREAL :=", const))
    assert arrays == {
        "X_MEAN": "0..33", "X_STD": "0..33", "W1": "0..24, 0..33", "B1": "0..24",
        "W2": "0..24, 0..24", "B2": "0..24", "W3": "0..11, 0..24", "B3": "0..11",
        "Y_STD": "0..11", "Y_MEAN": "0..11", "U_LO": "0..11", "U_HI": "0..11",
    }  # fmt: skip


def test_st_parses_with_an_iec_61131_3_grammar() -> None:
    """blark (a TwinCAT Structured Text grammar) accepts the exporter's text: a small model,
    the same constructs as the shipped one; and it rejects the text with a THEN
    missing."""
    parse = pytest.importorskip("blark.parse")
    text = ex.st_source(tiny_model(), "tiny")
    res = parse.parse_source_code(text)
    assert res.exception is None
    fb = res.transform().items[0]
    assert type(fb).__name__ == "FunctionBlock" and str(fb.name) == "FB_TINY"
    assert parse.parse_source_code(text.replace(" THEN", "", 1)).exception is not None


def test_st_identifiers_are_unique_valid_and_never_keywords() -> None:
    names = ["v_in[0]:T_H[2->1]", "v_in_0:T_H_2_1", "IF", "e", "Acc", "w1", "9lives", "__x__"]
    ids = ex.st_identifiers(names)
    assert ids[0] == "v_in_0_T_H_2_1" and ids[1] == "v_in_0_T_H_2_1_2"
    assert len({i.upper() for i in ids}) == len(ids)
    for i in ids:
        assert re.fullmatch(r"[A-Za-z](?:_?[A-Za-z0-9])*", i), i
        assert i.upper() not in ex.ST_RESERVED and i.upper() not in st_to_c.KEYWORDS


def test_feature_units() -> None:
    units = {"r:LTB131": "%", "r:TTb108": "K", "x:h_NEF1_hot_0": "J/kg", "x:P_bath": "Pa",
             "x:M_bath": "kg", "v_in[3]:T_H[2->1]": "K", "v_in[0]:P_C[2->1]": "Pa",
             "d[5]:NCR22_w": "W", "u[0]:NCR22_a": "W", "u[2]:CV155": "%", "q": ""}  # fmt: skip
    assert {n: ex.feature_unit(n) for n in units} == units


# -- the translator on its own -----------------------------------------------------------------
DEMO = """
FUNCTION_BLOCK Demo (* a comment *)
VAR_INPUT a : LREAL; b : LREAL; END_VAR
VAR_OUTPUT s : LREAL; m : LREAL; n : LREAL; END_VAR
VAR i, j : DINT; acc : LREAL; END_VAR
VAR CONSTANT K : ARRAY[1..2, 3..4] OF LREAL := [1.0, 2.0, 3.0, -4.5E+00]; END_VAR
acc := 0.0;
FOR i := 1 TO 2 DO
  FOR j := 3 TO 4 DO
    acc := acc + K[i, j] * a;
  END_FOR;
END_FOR;
IF b >= 0.0 THEN s := acc; ELSIF b < -1.0 THEN s := -acc; ELSE s := EXP(b); END_IF;
m := MAX(MIN(a, b), -1.0);
n := -a * 2.0 - 8.0 / 4.0 / 2.0;
END_FUNCTION_BLOCK
"""


@needs_cc
def test_translator_keeps_st_semantics(tmp_path: Path) -> None:
    """FOR bounds inclusive, arrays from their declared lower bound and initialised with the
    rightmost index fastest, IF/ELSIF/ELSE, MIN/MAX/EXP, precedence and left association."""
    build = st_to_c.compile_translation(st_to_c.translate(DEMO), tmp_path)
    Z = np.array([[2.0, 1.0], [2.0, -2.0], [2.0, -0.5], [-3.0, 5.0]])
    U, timing = st_to_c.run(build, Z, repeats=2)
    acc = 1.5 * Z[:, 0]  # (1 + 2 + 3 - 4.5) a
    s = np.where(Z[:, 1] >= 0, acc, np.where(Z[:, 1] < -1, -acc, np.exp(Z[:, 1])))
    m = np.maximum(np.minimum(Z[:, 0], Z[:, 1]), -1.0)
    n = -Z[:, 0] * 2.0 - 1.0
    np.testing.assert_array_equal(U, np.column_stack([s, m, n]))
    assert timing["s_per_call_median"] > 0


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (("acc := 0.0;", "WHILE acc < 1.0 DO acc := 1.0; END_WHILE;"), "not declared"),
        (("acc : LREAL;", "acc : REAL;"), "expected LREAL"),
        (("acc := 0.0;", "acc := 0;"), "cannot assign an integer to a real"),
        (("acc := 0.0;", "i := 0.0;"), "cannot assign a real to an integer"),
        (("acc := 0.0;", "K[1, 3] := 0.0;"), "K is a constant"),
        (("acc := 0.0;", "a := 0.0;"), "a is an input"),
        (("-4.5E+00]", "-4.5E+00, 1.0]"), "4 elements, 5 initial values"),
        (("K[i, j] * a", "K[i] * a"), "2 indices, 1 given"),
        (("K[i, j] * a", "K[i, 1.0] * a"), "index must be an integer"),
        (("acc := 0.0;", "acc := 0.0 + i;"), "arithmetic on a real and an integer"),
        (("acc := 0.0;", "acc := SIN(0.0);"), "not declared"),
        (("acc := 0.0;", "acc := 1.0 ** 2.0;"), "expected"),
        (("IF b >= 0.0", "IF b"), "must be a comparison"),
        (("acc := acc + K[i, j] * a;", "j := 4;"), "j is the variable of a FOR loop"),
        (("FOR j := 3 TO 4 DO", "FOR i := 3 TO 4 DO"), "i is the variable of an enclosing"),
        (("END_FUNCTION_BLOCK", "END_FUNCTION_BLOCK x"), "text after"),
    ],
)
def test_translator_refuses_what_is_outside_the_subset(
    change: tuple[str, str], message: str
) -> None:
    with pytest.raises(ValueError, match=re.escape(message)):
        st_to_c.translate(DEMO.replace(*change, 1))


@needs_cc
def test_translated_index_checks_stop_an_out_of_range_access(tmp_path: Path) -> None:
    text = DEMO.replace("FOR j := 3 TO 4 DO", "FOR j := 3 TO 5 DO")
    build = st_to_c.compile_translation(st_to_c.translate(text), tmp_path)
    with pytest.raises(RuntimeError, match=r"index 5 of K outside \[3, 4\]"):
        st_to_c.run(build, np.zeros((1, 2)))


# -- export: failure and no compiler ------------------------------------------------------------
def test_a_failed_check_writes_nothing(
    shipped: DNNModel, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def wrong(*args: object, **kwargs: object) -> dict:
        return {"max_abs_error": 1.0, "max_rel_error": 0.1, "n_inputs": 10}

    monkeypatch.setattr(ex, "check_st", wrong)
    with pytest.raises(RuntimeError, match="does not reproduce the model.*nothing written"):
        ex.export(shipped, "st", tmp_path, "nn-2-25", n=10)
    assert list(tmp_path.iterdir()) == []


def test_without_a_c_compiler_the_st_is_written_unchecked(
    shipped: DNNModel, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(st_to_c, "find_compiler", lambda: None)
    rec = ex.export(shipped, "st", tmp_path, "nn-2-25", n=10)
    assert rec["checked"] is False and not rec["passed"] and "no C compiler" in rec["reason"]
    assert (tmp_path / "nn-2-25.st").is_file()


# -- command line ---------------------------------------------------------------------------
@needs_cc
def test_cli_exports_st_and_prints_the_record(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "new" / "folder"
    assert main(["dnn", "export", "--format", "st", "--model", "nn-2-25", "--out", str(out),
                 "--n", "300", "--json"]) == 0  # fmt: skip
    rec = json.loads(capsys.readouterr().out)
    assert rec["path"] == str(out / "nn-2-25.st") and rec["n_inputs"] == 300 and rec["passed"]
    assert rec["size_bytes"] == (out / "nn-2-25.st").stat().st_size
    assert rec["model"].endswith("nn-2-25.npz") and rec["model_bytes"] > 0
    assert rec["function_block"] == "FB_NN_2_25" and rec["c_inference_us_per_call"] > 0


def test_cli_exports_onnx(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("onnx")
    pytest.importorskip("onnxruntime")
    assert main(["dnn", "export", "--format", "onnx", "--out", str(tmp_path), "--n", "300"]) == 0
    printed = capsys.readouterr().out
    assert f"path: {tmp_path / 'nn-2-25.onnx'}" in printed and "max_rel_error" in printed


def test_cli_export_rejects_bad_options(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    a_file = tmp_path / "f"
    a_file.write_text("")
    for argv, message in [
        (["--format", "st", "--out", str(tmp_path), "--n", "0"], "--n must be in [1, 1000000]"),
        (["--format", "st", "--out", str(tmp_path), "--seed", "-1"], "--seed must be >= 0"),
        (["--format", "st", "--out", str(tmp_path), "--model", "no-such-model"], "--model: no DNN"),
        (["--format", "st", "--out", str(a_file)], "--out: "),
        (["--format", "st", "--out", str(a_file / "sub")], "--out: cannot write"),
    ]:
        assert main(["dnn", "export", *argv]) == 2
        assert message in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["dnn", "export", "--format", "pdf", "--out", str(tmp_path)])
    assert list(tmp_path.iterdir()) == [a_file]
