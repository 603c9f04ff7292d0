"""A trained control-law network (``DNNModel``) as an ONNX graph or an IEC 61131-3 Structured
Text function block, each checked against the Python model (``cryo-gym dnn export``).

Both compute ``DNNModel.__call__``: the input standardisation (z - x_mean) / x_std, the
sigmoid hidden layers, the linear output layer, the output de-standardisation
y * y_std + y_mean and the projection on the output bounds, min(., u_hi) then max(., u_lo).
The standardisation is written out, not folded into the first and last layers: the inputs
span five orders of magnitude (a pressure of 1.6e6 Pa beside a level of 60 %), and the
constants stay readable as the training data's mean and deviation.

- **ONNX** (``onnx_model``): input ``z``, float32, (n_in,) or a batch (n, n_in); output
  ``u``, float32, (n_out,) or (n, n_out), plant units. The graph casts z to double and
  computes in double (the weights are stored as double), then casts u to float32: in
  float32 throughout, the round-off reaches 2.4e-3 W (9.9e-2 relative) on inputs drawn in
  the training box, whose standardised values reach 36 deviations; in double the only
  round-off is float32's at the two ends. The file's metadata name the inputs and outputs
  in order with their units.
- **Structured Text** (``st_source``): one ``FUNCTION_BLOCK`` with one LREAL input per
  entry of z and one LREAL output per entry of u, named after the model's names
  (``st_identifier``), each with a comment naming the original name, its unit and its
  scaling; the weights, biases, scalings and bounds as ``VAR CONSTANT`` arrays; FOR loops,
  assignments, ``EXP``, ``IF`` (a sigmoid that never overflows) and ``MIN``/``MAX`` (the
  projection); no pointers, no dynamic memory, no state kept between calls.

The checks (``check_onnx``, ``check_st``) evaluate the export on ``validation_inputs``
(drawn uniformly in the model's training input box z_lo..z_hi, seeded, rounded to float32
so that every evaluation sees the same numbers) and compare with the model in float64:
``max_abs_error`` (plant units) and ``max_rel_error``, the error over max(|u|, 1e-6 of the
output's span u_hi - u_lo), so that an output projected on 0 W counts by its absolute
error. The ONNX file is run by onnxruntime; the ST text is translated to C by
``cryo_gym.controllers.dnn.st_to_c`` (a translator of exactly the emitted subset), compiled with the
system C compiler and run, which also times it.
"""

from __future__ import annotations

import json
import re
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from cryo_gym import signals
from cryo_gym.controllers.dnn import st_to_c
from cryo_gym.controllers.dnn.model import DNNModel

FORMATS = ("onnx", "st")
SUFFIX = {"onnx": ".onnx", "st": ".st"}
TOLERANCE_REL = 1e-5
"""The largest relative error a check accepts."""
N_VALIDATION = 10_000
OPSET = 17
IR_VERSION = 8
"""ONNX opset 17 and IR version 8 (onnx >= 1.12, onnxruntime >= 1.12)."""
ST_RESERVED = {
    # IEC 61131-3 keywords and standard names an identifier must not take
    "ABS", "ACTION", "AND", "ANY", "ARRAY", "AT", "BOOL", "BY", "BYTE", "CASE", "CONFIGURATION",
    "CONSTANT", "DATE", "DINT", "DO", "DT", "DWORD", "ELSE", "ELSIF", "END_ACTION", "END_CASE",
    "END_CONFIGURATION", "END_FOR", "END_FUNCTION", "END_FUNCTION_BLOCK", "END_IF",
    "END_PROGRAM", "END_REPEAT", "END_RESOURCE", "END_STEP", "END_STRUCT", "END_TRANSITION",
    "END_TYPE", "END_VAR", "END_WHILE", "EN", "ENO", "EXIT", "EXP", "FALSE", "FOR", "FUNCTION",
    "FUNCTION_BLOCK", "IF", "IN", "INT", "LIMIT", "LINT", "LN", "LOG", "LREAL", "LWORD", "MAX",
    "MIN", "MOD", "NOT", "OF", "ON", "OR", "PROGRAM", "READ_ONLY", "READ_WRITE", "REAL",
    "REPEAT", "RESOURCE", "RETAIN", "RETURN", "SINT", "SQRT", "STEP", "STRING", "STRUCT",
    "TASK", "THEN", "TIME", "TO", "TOD", "TRANSITION", "TRUE", "TYPE", "UDINT", "UINT", "ULINT",
    "UNTIL", "USINT", "VAR", "VAR_ACCESS", "VAR_CONFIG", "VAR_EXTERNAL", "VAR_GLOBAL",
    "VAR_INPUT", "VAR_IN_OUT", "VAR_OUTPUT", "VAR_TEMP", "WHILE", "WITH", "WORD", "XOR",
    # the block's own names
    "ZS", "ACC", "E", "I", "J", "X_MEAN", "X_STD", "Y_MEAN", "Y_STD", "U_LO", "U_HI",
}  # fmt: skip
"""Upper-case words an input or output name of the block never takes (the keywords, the
standard functions and the block's own variables; W<k>, B<k>, H<k> are avoided by rule)."""


# -- names and units ------------------------------------------------------------------------
def feature_unit(name: str) -> str:
    """The unit of a model input or output named ``name`` (``FeatureSpec`` names such as
    "r:LTB131", "x:P_bath", "v_in[0]:T_H[2->1]", "d[3]:NCR22_w", "u[0]:CV155"); "" if the
    name follows none of the project's conventions."""
    prefix, _, base = name.rpartition(":")
    base = base.split("[")[0]
    if base in signals.SETPOINT_UNITS:
        return signals.SETPOINT_UNITS[base]
    if base in signals.OUTPUTS:
        return signals.OUTPUTS[base]
    if base in signals.INPUTS:
        return signals.INPUTS[base].plant_unit
    if base == signals.LOAD_NAME:
        return signals.LOAD_UNIT
    rules = (("h_", "J/kg"), ("P_", "Pa"), ("T_", "K"))
    for start, unit in rules:
        if base.startswith(start):
            return unit
    if base.startswith("M_"):  # a state M_bath is a mass; a signal M_* a mass flow
        return "kg" if prefix == "x" else "kg/s"
    return ""


def st_identifier(name: str) -> str:
    """``name`` as an IEC 61131-3 identifier: letters, digits and single underscores, no
    leading digit or underscore, no trailing underscore ("v_in[0]:T_H[2->1]" ->
    "v_in_0_T_H_2_1")."""
    s = re.sub(r"[^A-Za-z0-9]+", "_", name).strip("_")
    s = re.sub(r"_+", "_", s)
    if not s:
        s = "v"
    if s[0].isdigit():
        s = "v_" + s
    return s


def st_identifiers(names: list[str]) -> list[str]:
    """Identifiers for ``names`` (``st_identifier``), unique without regard to case (ST is
    case-insensitive) and clear of ``ST_RESERVED`` and the block's W<k>, B<k>, H<k>: a
    clash gets a suffix _2, _3, ..."""
    out: list[str] = []
    taken = set(ST_RESERVED)
    for n in names:
        base = st_identifier(n)
        s, k = base, 2
        while s.upper() in taken or re.fullmatch(r"[WBH]\d+", s.upper()):
            s, k = f"{base}_{k}", k + 1
        taken.add(s.upper())
        out.append(s)
    return out


def model_names(model: DNNModel) -> tuple[list[str], list[str]]:
    """The model's input and output names (``z[i]``/``u[j]`` where it records none)."""
    ins = list(model.meta.get("input_names") or [f"z[{i}]" for i in range(model.n_in)])
    outs = list(model.meta.get("output_names") or [f"u[{j}]" for j in range(model.n_out)])
    if len(ins) != model.n_in or len(outs) != model.n_out:
        raise ValueError(
            f"the model names {len(ins)} inputs and {len(outs)} outputs, its network has "
            f"{model.n_in} and {model.n_out}"
        )
    return ins, outs


# -- validation -----------------------------------------------------------------------------
def validation_inputs(model: DNNModel, n: int = N_VALIDATION, seed: int = 0) -> np.ndarray:
    """(n, n_in) inputs drawn uniformly in the training box z_lo..z_hi
    (``default_rng(seed)``), rounded to float32 (and kept inside the box), as float64."""
    if not 1 <= n <= 1_000_000:
        raise ValueError(f"n must be in [1, 1000000] validation inputs, got {n}")
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    rng = np.random.default_rng(seed)
    Z32 = (model.z_lo + rng.random((n, model.n_in)) * (model.z_hi - model.z_lo)).astype(np.float32)
    # the float32 numbers closest inside the box's ends (where the box is that wide)
    lo32, hi32 = model.z_lo.astype(np.float32), model.z_hi.astype(np.float32)
    lo32 = np.where(lo32 < model.z_lo, np.nextafter(lo32, np.float32(np.inf)), lo32)
    hi32 = np.where(hi32 > model.z_hi, np.nextafter(hi32, np.float32(-np.inf)), hi32)
    ok = lo32 <= hi32
    Z32 = np.where(ok, np.clip(Z32, np.where(ok, lo32, -np.inf), np.where(ok, hi32, np.inf)), Z32)
    return Z32.astype(np.float64)


def reference(model: DNNModel, Z: np.ndarray) -> np.ndarray:
    """``model(z)`` (float64, projected) for every row of ``Z``."""
    return np.array([model(z) for z in np.asarray(Z, float)])


def errors(model: DNNModel, U: np.ndarray, U_ref: np.ndarray) -> dict[str, float]:
    """max_abs_error (plant units) and max_rel_error (over max(|u_ref|, 1e-6 of the
    output's span)) of ``U`` against ``U_ref``, both (n, n_out)."""
    U, U_ref = np.asarray(U, float), np.asarray(U_ref, float)
    d = np.abs(U - U_ref)
    floor = 1e-6 * np.maximum(model.u_hi - model.u_lo, np.finfo(float).tiny)
    rel = d / np.maximum(np.abs(U_ref), floor)
    if not np.all(np.isfinite(U)):
        return {"max_abs_error": float("inf"), "max_rel_error": float("inf")}
    return {"max_abs_error": float(d.max()), "max_rel_error": float(rel.max())}


# -- ONNX -----------------------------------------------------------------------------------
def onnx_model(model: DNNModel, name: str = "dnn") -> Any:
    """The ``onnx.ModelProto`` of ``model`` (ImportError without the onnx package)."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    ins, outs = model_names(model)
    inits, nodes = [], []

    def const(key: str, a: np.ndarray) -> str:
        inits.append(numpy_helper.from_array(np.asarray(a, np.float64), key))
        return key

    def node(op: str, inputs: list[str], output: str, **attrs: Any) -> str:
        nodes.append(helper.make_node(op, inputs, [output], name=output, **attrs))
        return output

    a = node("Cast", ["z"], "z_double", to=TensorProto.DOUBLE)
    a = node("Sub", [a, const("x_mean", model.x_mean)], "z_centred")
    a = node("Div", [a, const("x_std", model.x_std)], "z_standardised")
    last = len(model.weights) - 1
    for k, (W, b) in enumerate(model.weights, start=1):
        a = node("MatMul", [a, const(f"W{k}_T", W.T)], f"layer{k}_matmul")
        a = node("Add", [a, const(f"b{k}", b)], f"layer{k}_pre" if k <= last else "y")
        if k <= last:
            a = node("Sigmoid", [a], f"h{k}")
    a = node("Mul", [a, const("y_std", model.y_std)], "u_scaled")
    a = node("Add", [a, const("y_mean", model.y_mean)], "u_unprojected")
    a = node("Min", [a, const("u_hi", model.u_hi)], "u_below_hi")
    a = node("Max", [a, const("u_lo", model.u_lo)], "u_double")
    node("Cast", [a], "u", to=TensorProto.FLOAT)
    doc = (
        f"cryo-gym DNN {name}, architecture {model.architecture}: u = max(min(y * y_std + "
        "y_mean, u_hi), u_lo), y the network of sigmoid layers on (z - x_mean) / x_std; "
        f"z float32 (n_in,) or (n, n_in), n_in = {model.n_in}; u float32 (n_out,) or "
        f"(n, n_out), n_out = {model.n_out}, plant units; computed in double."
    )
    # No shape on z and u: (n_in,) and (n, n_in) both run (IR: an input without a shape
    # takes any shape). onnx.checker wants a shape on the main graph's inputs and outputs;
    # check_onnx checks a copy that declares the batch shape.
    graph = helper.make_graph(
        nodes, st_identifier(name), [helper.make_tensor_value_info("z", TensorProto.FLOAT, None)],
        [helper.make_tensor_value_info("u", TensorProto.FLOAT, None)], inits, doc_string=doc,
    )  # fmt: skip
    m = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)],
                          ir_version=IR_VERSION, producer_name="cryo-gym",
                          doc_string=doc)  # fmt: skip
    meta = {
        "input_names": json.dumps(ins), "output_names": json.dumps(outs),
        "input_units": json.dumps([feature_unit(n) for n in ins]),
        "output_units": json.dumps([feature_unit(n) for n in outs]),
        "architecture": json.dumps(model.architecture),
        "data_hash": str(model.meta.get("data_hash")),
        "source_format": str(model.meta.get("format")),
    }  # fmt: skip
    helper.set_model_props(m, meta)
    onnx.checker.check_model(with_batch_shape(m, model.n_in, model.n_out), full_check=True)
    return m


def with_batch_shape(m: Any, n_in: int, n_out: int) -> Any:
    """A copy of the ONNX model ``m`` whose input and output declare the batch shapes
    (n, n_in) and (n, n_out): what ``onnx.checker`` accepts."""
    from onnx import TensorProto, helper

    c = type(m)()
    c.CopyFrom(m)
    for vi, n in ((c.graph.input[0], n_in), (c.graph.output[0], n_out)):
        vi.CopyFrom(helper.make_tensor_value_info(vi.name, TensorProto.FLOAT, ["n", n]))
    return c


def check_onnx(path: str | Path, model: DNNModel, Z: np.ndarray) -> dict[str, Any]:
    """Run the ONNX file at ``path`` by onnxruntime on the rows of ``Z`` (as float32: one
    batch (n, n_in), and the first row alone as (n_in,), counted with the rest) and compare
    with ``model``."""
    import onnxruntime as ort

    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    Z32 = np.asarray(Z, np.float32)
    U = sess.run(["u"], {"z": Z32})[0]
    u1 = sess.run(["u"], {"z": Z32[0]})[0]
    if U.shape != (len(Z32), model.n_out) or u1.shape != (model.n_out,):
        raise RuntimeError(f"{path}: output shapes {U.shape} and {u1.shape}")
    if U.dtype != np.float32 or u1.dtype != np.float32:
        raise RuntimeError(f"{path}: output type {U.dtype}, not float32")
    U_ref = reference(model, Z32.astype(np.float64))
    rec = errors(model, np.vstack([U, u1]), np.vstack([U_ref, U_ref[:1]]))
    return {**rec, "n_inputs": int(len(Z32)), "onnxruntime": ort.__version__}


# -- Structured Text ------------------------------------------------------------------------
def st_literal(v: float) -> str:
    """An LREAL literal of ``v``, exact (17 significant digits): d.dddE+xx."""
    v = float(v)
    if not np.isfinite(v):
        raise ValueError(f"a constant of the model is not finite: {v}")
    return f"{v:.16E}"


def _comment(text: str) -> str:
    return "(* " + text.replace("(*", "( *").replace("*)", "* )") + " *)"


def _array(name: str, a: np.ndarray, note: str, per_line: int = 4) -> list[str]:
    a = np.asarray(a, float)
    dims = ", ".join(f"0..{n - 1}" for n in a.shape)
    vals = [st_literal(v) for v in a.ravel()]
    rows = [", ".join(vals[k : k + per_line]) for k in range(0, len(vals), per_line)]
    return [f"    {_comment(note)}", f"    {name} : ARRAY[{dims}] OF LREAL := [",
            *("        " + r + ("," if i < len(rows) - 1 else "") for i, r in enumerate(rows)),
            "    ];"]  # fmt: skip


def _g(v: float) -> str:
    return f"{float(v):.6g}"


def st_block_name(name: str) -> str:
    """The function block's name for a model called ``name``: FB_<NAME>."""
    return "FB_" + st_identifier(name).upper()


def st_source(model: DNNModel, name: str = "dnn", source: str = "") -> str:
    """The IEC 61131-3 Structured Text of ``model`` as one function block ``FB_<NAME>``."""
    ins, outs = model_names(model)
    idn_in, idn_out = st_identifiers(ins), st_identifiers(outs)
    n_in, n_out = model.n_in, model.n_out
    sizes = model.architecture
    L = len(model.weights)
    fb = st_block_name(name)
    hidden = " -> ".join(str(s) for s in sizes)
    out_layer = f"W{L} {'H' + str(L - 1) if L > 1 else 'ZS'} + B{L}"
    lines = [
        _comment(f"{fb}: the cryo-gym control-law network {name} ({source or 'DNNModel'}), "
                 "IEC 61131-3 Structured Text"),
        _comment(f"Generated by cryo-gym dnn export --format st. Layers {hidden}: sigmoid "
                 "hidden layers, linear output layer; data hash "
                 f"{model.meta.get('data_hash')}."),
        _comment(f"u = MAX(MIN(A * Y_STD + Y_MEAN, U_HI), U_LO) with A = {out_layer}, "
                 "H_k = sigmoid(W_k H_(k-1) + B_k) for the hidden layers k, H0 = ZS = "
                 "(z - X_MEAN) / X_STD; W_k[i, j] weighs input j of layer k's unit i."),
        _comment("Inputs and outputs in plant units (SI; % for the level and the valve), "
                 "LREAL throughout; no dynamic memory, no pointers, no state kept between "
                 "calls: one call evaluates the network once."),
        *([_comment(f"Names: r: set-point, x: state, v_in[k]: coupling input, d[k]: "
                    f"disturbance and u[k]: input, over move k of the horizon (moves of "
                    f"{_g(model.meta['step'])} s; u[0] is the move applied now).")]
          if model.meta.get("step") else []),
        f"FUNCTION_BLOCK {fb}",
        "VAR_INPUT",
    ]  # fmt: skip
    for i, (idn, orig) in enumerate(zip(idn_in, ins)):
        unit = feature_unit(orig)
        lines.append(f"    {idn} : LREAL; " + _comment(
            f"input {i} = {orig} [{unit or 'SI'}]; ZS[{i}] = (z - X_MEAN[{i}]) / X_STD[{i}] = "
            f"(z - {_g(model.x_mean[i])}) / {_g(model.x_std[i])}; trained on "
            f"{_g(model.z_lo[i])} .. {_g(model.z_hi[i])}"))  # fmt: skip
    lines += ["END_VAR", "VAR_OUTPUT"]
    for j, (idn, orig) in enumerate(zip(idn_out, outs)):
        unit = feature_unit(orig)
        lines.append(f"    {idn} : LREAL; " + _comment(
            f"output {j} = {orig} [{unit or 'SI'}] = A[{j}] * Y_STD[{j}] + Y_MEAN[{j}] = "
            f"A[{j}] * {_g(model.y_std[j])} + {_g(model.y_mean[j])} (A = {out_layer}), "
            f"projected on [U_LO[{j}], U_HI[{j}]] = [{_g(model.u_lo[j])}, "
            f"{_g(model.u_hi[j])}]"))  # fmt: skip
    lines += ["END_VAR", "VAR", f"    ZS : ARRAY[0..{n_in - 1}] OF LREAL; "
              + _comment("standardised inputs")]  # fmt: skip
    for k in range(1, L):
        lines.append(f"    H{k} : ARRAY[0..{sizes[k] - 1}] OF LREAL; "
                     + _comment(f"hidden layer {k} (sigmoid)"))  # fmt: skip
    lines += [
        f"    Y : ARRAY[0..{n_out - 1}] OF LREAL; " + _comment("outputs in plant units, projected"),
        "    i : DINT;",
        "    j : DINT;",
        "    acc : LREAL;",
        "    e : LREAL;",
        "END_VAR",
        "VAR CONSTANT",
    ]  # fmt: skip
    lines += _array("X_MEAN", model.x_mean, "input standardisation: mean (plant units)")
    lines += _array("X_STD", model.x_std, "input standardisation: deviation (plant units)")
    for k, (W, b) in enumerate(model.weights, start=1):
        what = "output layer" if k == L else f"hidden layer {k}"
        lines += _array(f"W{k}", W, f"{what}: weights [{W.shape[0]} units, {W.shape[1]} inputs]")
        lines += _array(f"B{k}", b, f"{what}: biases")
    lines += _array("Y_STD", model.y_std, "output de-standardisation: deviation (plant units)")
    lines += _array("Y_MEAN", model.y_mean, "output de-standardisation: mean (plant units)")
    lines += _array("U_LO", model.u_lo, "output bounds: lower (plant units)")
    lines += _array("U_HI", model.u_hi, "output bounds: upper (plant units)")
    lines += ["END_VAR", "", _comment("inputs, standardised")]
    lines += [f"ZS[{i}] := {idn};" for i, idn in enumerate(idn_in)]
    lines += [f"FOR i := 0 TO {n_in - 1} DO",
              "    ZS[i] := (ZS[i] - X_MEAN[i]) / X_STD[i];", "END_FOR;"]  # fmt: skip
    prev, n_prev = "ZS", n_in
    for k in range(1, L):
        lines += [
            _comment(f"hidden layer {k}: H{k} = sigmoid(W{k} {prev} + B{k}), the sigmoid "
                     "written so that EXP never overflows"),
            f"FOR i := 0 TO {sizes[k] - 1} DO",
            f"    acc := B{k}[i];",
            f"    FOR j := 0 TO {n_prev - 1} DO",
            f"        acc := acc + W{k}[i, j] * {prev}[j];",
            "    END_FOR;",
            "    IF acc >= 0.0 THEN",
            f"        H{k}[i] := 1.0 / (1.0 + EXP(-acc));",
            "    ELSE",
            "        e := EXP(acc);",
            f"        H{k}[i] := e / (1.0 + e);",
            "    END_IF;",
            "END_FOR;",
        ]  # fmt: skip
        prev, n_prev = f"H{k}", sizes[k]
    lines += [
        _comment("output layer, de-standardised and projected on [U_LO, U_HI]"),
        f"FOR i := 0 TO {n_out - 1} DO",
        f"    acc := B{L}[i];",
        f"    FOR j := 0 TO {n_prev - 1} DO",
        f"        acc := acc + W{L}[i, j] * {prev}[j];",
        "    END_FOR;",
        "    Y[i] := MAX(MIN(acc * Y_STD[i] + Y_MEAN[i], U_HI[i]), U_LO[i]);",
        "END_FOR;",
        _comment("outputs"),
    ]  # fmt: skip
    lines += [f"{idn} := Y[{j}];" for j, idn in enumerate(idn_out)]
    lines += ["END_FUNCTION_BLOCK", ""]
    return "\n".join(lines)


def check_st(
    text: str, model: DNNModel, Z: np.ndarray, repeats: int = 10, compiler: str | None = None
) -> dict[str, Any]:
    """Translate the Structured Text ``text`` to C (``st_to_c``), compile it, run it on the
    rows of ``Z`` and compare with ``model``; time it over ``repeats`` passes (a build
    without the index checks). OSError without a C compiler."""
    ins, outs = model_names(model)
    tr = st_to_c.translate(text, bounds_check=True)
    if [s.upper() for s in tr.inputs] != [s.upper() for s in st_identifiers(ins)]:
        raise RuntimeError(f"the block's inputs {tr.inputs} are not the model's {ins}")
    if [s.upper() for s in tr.outputs] != [s.upper() for s in st_identifiers(outs)]:
        raise RuntimeError(f"the block's outputs {tr.outputs} are not the model's {outs}")
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "checked").mkdir()
        (Path(tmp) / "fast").mkdir()
        checked = st_to_c.compile_translation(tr, Path(tmp) / "checked", compiler)
        U, _ = st_to_c.run(checked, Z)
        tr_fast = st_to_c.translate(text, bounds_check=False)
        fast = st_to_c.compile_translation(tr_fast, Path(tmp) / "fast", compiler)
        U_fast, timing = st_to_c.run(fast, Z, repeats=repeats)
    if not np.array_equal(U, U_fast):
        raise RuntimeError("the C translation with and without index checks disagree")
    rec = errors(model, U, reference(model, Z))
    return {
        **rec, "n_inputs": int(len(Z)), "compiler": checked.compiler,
        "c_flags": checked.flags, "c_source_bytes": fast.c_bytes,
        "c_executable_bytes": fast.exe_bytes,
        "c_inference_us_per_call": 1e6 * timing["s_per_call_median"],
        "c_inference_us_per_call_min": 1e6 * timing["s_per_call_min"],
        "c_timing": f"median over {repeats} passes over the {len(Z)} inputs",
    }  # fmt: skip


# -- export ---------------------------------------------------------------------------------
def export(
    model: DNNModel, fmt: str, out_dir: str | Path, name: str, source: str = "",
    n: int = N_VALIDATION, seed: int = 0, repeats: int = 10,
) -> dict[str, Any]:  # fmt: skip
    """Write ``out_dir/<name>.onnx`` or ``.st`` and check it on ``n`` validation inputs
    (``seed``). The file is written (atomically) only if the check passes: a failed
    check raises RuntimeError with the errors. ST without a C compiler is written unchecked
    (``checked`` False). Returns the record: path, size_bytes, the check's errors."""
    if fmt not in FORMATS:
        raise ValueError(f"format must be one of {FORMATS}, got {fmt!r}")
    out_dir = Path(out_dir)
    path = out_dir / f"{name}{SUFFIX[fmt]}"
    Z = validation_inputs(model, n, seed)
    with tempfile.TemporaryDirectory(dir=out_dir) as tmp:
        tmp_path = Path(tmp) / path.name
        rec: dict[str, Any] = {"format": fmt, "model_name": name}
        if fmt == "onnx":
            import onnx

            onnx.save(onnx_model(model, name), str(tmp_path))
            chk = check_onnx(tmp_path, model, Z)
            rec |= {"onnx": onnx.__version__, "opset": OPSET, "ir_version": IR_VERSION}
        else:
            text = st_source(model, name, source)
            tmp_path.write_text(text)
            try:
                chk = check_st(text, model, Z, repeats=repeats)
            except OSError as err:
                chk = {"checked": False, "reason": str(err)}
            rec["function_block"] = st_block_name(name)
        checked = chk.pop("checked", True)
        passed = checked and chk["max_rel_error"] <= TOLERANCE_REL
        if checked and not passed:
            raise RuntimeError(
                f"the {fmt} export of {name} does not reproduce the model: max abs error "
                f"{chk['max_abs_error']:.3g}, max rel error {chk['max_rel_error']:.3g} > "
                f"{TOLERANCE_REL:g} on {chk['n_inputs']} inputs; nothing written"
            )
        tmp_path.replace(path)
    return {
        **rec, "path": str(path), "size_bytes": path.stat().st_size, "checked": checked,
        "passed": passed, "tolerance_rel": TOLERANCE_REL, "seed": seed, **chk,
    }  # fmt: skip


__all__ = [
    "FORMATS", "N_VALIDATION", "TOLERANCE_REL", "check_onnx", "check_st", "errors", "export",
    "feature_unit", "model_names", "onnx_model", "reference", "st_block_name", "st_literal",
    "st_identifier", "st_identifiers", "st_source", "validation_inputs", "with_batch_shape",
]  # fmt: skip
