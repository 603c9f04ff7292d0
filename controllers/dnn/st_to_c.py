"""A translator of a small subset of IEC 61131-3 Structured Text to C, and a harness that
compiles and runs the translation: the independent check of ``cryo-gym dnn export --format
st`` (``cryo_gym.controllers.dnn.export``).

The subset is the one the exporter emits, and nothing more; anything else is refused with
a ValueError naming the line:

- one ``FUNCTION_BLOCK name ... END_FUNCTION_BLOCK``;
- declaration blocks ``VAR_INPUT``, ``VAR_OUTPUT``, ``VAR``, ``VAR CONSTANT`` (``END_VAR``)
  of ``name {, name} : type [:= init];`` with type ``LREAL`` (C ``double``), ``DINT``
  (``int32_t``), ``INT`` (``int16_t``) or ``ARRAY[lo..hi {, lo..hi}] OF LREAL``; an
  initialiser is a signed literal, or for an array ``[v, v, ...]`` with exactly one value
  per element, the rightmost index varying fastest (IEC 61131-3's order, C's too);
- statements: assignment ``target := expr;`` (a variable or an array element),
  ``FOR i := a TO b DO ... END_FOR;`` (step 1, both bounds inclusive) and
  ``IF c THEN ... {ELSIF c THEN ...} [ELSE ...] END_IF;``;
- expressions: real and integer literals, variables, array elements ``a[i]`` and
  ``a[i, j]``, unary minus, ``+ - * /``, the comparisons ``= <> < > <= >=``, parentheses
  and the standard functions ``EXP``, ``MIN`` and ``MAX`` (two arguments).

Types are checked as a Structured Text compiler would: arithmetic and comparisons take two
operands of one kind (real or integer, no implicit conversion), an array index is an
integer, a real is never assigned to an integer nor the other way round, constants and
inputs are never assigned. Identifiers and keywords are case-insensitive, as in ST (every
use is spelled in C as declared). Comments ``(* ... *)`` are skipped.

The C keeps the evaluation order of the text: every binary operation is parenthesised as
parsed, and ``compile_translation`` compiles with ``-ffp-contract=off`` (no fused
multiply-add), so the double arithmetic is the text's, operation by operation. Array
accesses subtract the declared lower bound; with ``bounds_check=True`` every access is
checked against the declared range and an out-of-range index aborts the program naming
the array and the line.

The function block becomes a struct ``fb_<name>_t`` (inputs, outputs and local variables as
members ``v_<name>``, zero-initialised like a PLC instance) and a function
``fb_<name>_call(fb_<name>_t *)``; the constants are file-scope ``static const`` arrays
``c_<name>``. The variable of a FOR loop is never assigned inside the loop (as ST
requires). ``run`` feeds rows of inputs to the block in the order of its ``VAR_INPUT``
declarations, returns its outputs in the order of ``VAR_OUTPUT`` and the time per call (the
C harness's clock, the inputs written to and the outputs read from the instance included).
"""

from __future__ import annotations

import re
import subprocess
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cryo_gym.numerics.codegen import find_compiler

KEYWORDS = {
    "FUNCTION_BLOCK", "END_FUNCTION_BLOCK", "VAR_INPUT", "VAR_OUTPUT", "VAR", "CONSTANT",
    "END_VAR", "ARRAY", "OF", "LREAL", "DINT", "INT", "FOR", "TO", "DO", "END_FOR", "IF",
    "THEN", "ELSIF", "ELSE", "END_IF", "EXP", "MIN", "MAX",
}  # fmt: skip
"""The words of the subset (an identifier may not be one of them)."""
FUNCTIONS = {"EXP": 1, "MIN": 2, "MAX": 2}
"""The standard functions of the subset and their argument counts."""
SCALARS = {"LREAL": ("double", "real"), "DINT": ("int32_t", "int"), "INT": ("int16_t", "int")}
"""ST elementary type -> (C type, kind)."""
KINDS = {"real": "a real", "int": "an integer", "bool": "a comparison"}
"""How messages name the kinds of an expression."""
C_FLAGS = ["-O2", "-std=c99", "-ffp-contract=off", "-Wall", "-Wextra", "-Werror"]
"""Flags of the translation's build: no fused multiply-add, every warning an error."""

_TOKEN = re.compile(
    r"(?P<ws>\s+)|(?P<comment>\(\*.*?\*\))|(?P<real>\d+\.\d+(?:[eE][+-]?\d+)?)"
    r"|(?P<int>\d+)|(?P<ident>[A-Za-z_][A-Za-z0-9_]*)"
    r"|(?P<op>:=|\.\.|<=|>=|<>|[-+*/()\[\],;:=<>])",
    re.DOTALL,
)


@dataclass
class Token:
    kind: str  # real, int, ident, op, eof
    text: str
    line: int


def tokenize(text: str) -> list[Token]:
    """The tokens of ``text`` (comments and white space dropped); ValueError at the first
    character outside the subset."""
    tokens, pos, line = [], 0, 1
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        if m is None:
            raise ValueError(f"line {line}: {text[pos : pos + 20]!r} is not in the ST subset")
        kind = m.lastgroup
        if kind not in ("ws", "comment"):
            tokens.append(Token(kind, m.group(), line))
        line += m.group().count("\n")
        pos = m.end()
    tokens.append(Token("eof", "", line))
    return tokens


@dataclass
class Variable:
    """A declared variable: name as declared, section, scalar type, array ranges."""

    name: str
    section: str  # input, output, local, constant
    scalar: str  # LREAL, DINT, INT
    dims: list[tuple[int, int]] = field(default_factory=list)
    init: list[str] | None = None  # C literals, flat, row-major

    @property
    def kind(self) -> str:
        return SCALARS[self.scalar][1]

    @property
    def size(self) -> int:
        return int(np.prod([hi - lo + 1 for lo, hi in self.dims])) if self.dims else 1


@dataclass
class Translation:
    """The C source of one function block, and its interface."""

    name: str
    c_source: str
    inputs: list[str]
    outputs: list[str]
    variables: dict[str, Variable]


class _Parser:
    def __init__(self, text: str, bounds_check: bool) -> None:
        self.toks = tokenize(text)
        self.i = 0
        self.vars: dict[str, Variable] = {}  # upper-case name -> variable
        self.bounds_check = bounds_check
        self.loops = 0
        self.loop_vars: set[str] = set()

    # -- tokens ---------------------------------------------------------------------------
    @property
    def tok(self) -> Token:
        return self.toks[self.i]

    def error(self, msg: str) -> ValueError:
        return ValueError(f"line {self.tok.line}: {msg} (at {self.tok.text or 'end'!r})")

    def word(self) -> str | None:
        return self.tok.text.upper() if self.tok.kind == "ident" else None

    def accept(self, text: str) -> bool:
        t = self.tok
        if (t.kind == "ident" and t.text.upper() == text) or (t.kind == "op" and t.text == text):
            self.i += 1
            return True
        return False

    def expect(self, text: str) -> None:
        if not self.accept(text):
            raise self.error(f"expected {text!r}")

    def ident(self) -> str:
        t = self.tok
        if t.kind != "ident" or t.text.upper() in KEYWORDS:
            raise self.error("expected an identifier")
        self.i += 1
        return t.text

    def integer(self) -> int:
        neg = self.accept("-")
        if self.tok.kind != "int":
            raise self.error("expected an integer literal")
        v = int(self.tok.text)
        self.i += 1
        return -v if neg else v

    # -- declarations ---------------------------------------------------------------------
    def function_block(self) -> tuple[str, list[str]]:
        self.expect("FUNCTION_BLOCK")
        name = self.ident()
        sections = {"VAR_INPUT": "input", "VAR_OUTPUT": "output"}
        while self.word() in ("VAR_INPUT", "VAR_OUTPUT", "VAR"):
            w = self.word()
            self.i += 1
            section = sections.get(w, "local")
            if w == "VAR" and self.accept("CONSTANT"):
                section = "constant"
            while not self.accept("END_VAR"):
                self.declaration(section)
        body = self.statements(("END_FUNCTION_BLOCK",))
        self.expect("END_FUNCTION_BLOCK")
        if self.tok.kind != "eof":
            raise self.error("text after END_FUNCTION_BLOCK")
        return name, body

    def declaration(self, section: str) -> None:
        names = [self.ident()]
        while self.accept(","):
            names.append(self.ident())
        self.expect(":")
        dims: list[tuple[int, int]] = []
        if self.accept("ARRAY"):
            self.expect("[")
            while True:
                lo = self.integer()
                self.expect("..")
                hi = self.integer()
                if hi < lo:
                    raise self.error(f"empty range {lo}..{hi}")
                dims.append((lo, hi))
                if not self.accept(","):
                    break
            self.expect("]")
            self.expect("OF")
            if self.word() != "LREAL":
                raise self.error("arrays of LREAL only")
        scalar = self.word()
        if scalar not in SCALARS:
            raise self.error("expected LREAL, DINT or INT")
        self.i += 1
        init = None
        if self.accept(":="):
            init = self.initialiser(scalar, dims)
        self.expect(";")
        if section == "constant" and init is None:
            raise self.error("a constant needs an initial value")
        for n in names:
            if n.upper() in self.vars:
                raise self.error(f"{n} is declared twice")
            var = Variable(n, section, scalar, dims, init)
            if init is not None and len(init) != var.size:
                raise self.error(f"{n} has {var.size} elements, {len(init)} initial values")
            self.vars[n.upper()] = var

    def literal(self, scalar: str) -> str:
        neg = self.accept("-")
        t = self.tok
        kind = SCALARS[scalar][1]
        if (kind == "real" and t.kind != "real") or (kind == "int" and t.kind != "int"):
            raise self.error(f"expected a{'' if kind == 'int' else ' real'} literal of {scalar}")
        self.i += 1
        return ("-" if neg else "") + t.text

    def initialiser(self, scalar: str, dims: list[tuple[int, int]]) -> list[str]:
        if not dims:
            return [self.literal(scalar)]
        self.expect("[")
        values = [self.literal(scalar)]
        while self.accept(","):
            values.append(self.literal(scalar))
        self.expect("]")
        return values

    # -- statements -----------------------------------------------------------------------
    def statements(self, until: tuple[str, ...], depth: int = 1) -> list[str]:
        out = []
        while self.word() not in until:
            if self.tok.kind == "eof":
                raise self.error(f"expected {' or '.join(until)}")
            out += self.statement(depth)
        return out

    def statement(self, depth: int) -> list[str]:
        pad = "    " * depth
        if self.accept("FOR"):
            var = self.variable(self.ident())
            if var.dims or var.kind != "int" or var.section != "local":
                raise self.error(f"the FOR variable {var.name} must be a local integer")
            self.expect(":=")
            a, ka = self.expression()
            self.expect("TO")
            b, kb = self.expression()
            if ka != "int" or kb != "int":
                raise self.error("FOR bounds must be integers")
            self.expect("DO")
            v, end = f"self->v_{var.name}", f"st_end_{self.loops}"
            self.loops += 1
            if var.name in self.loop_vars:
                raise self.error(f"{var.name} is the variable of an enclosing FOR loop")
            self.loop_vars.add(var.name)
            body = self.statements(("END_FOR",), depth + 1)
            self.loop_vars.discard(var.name)
            self.expect("END_FOR")
            self.expect(";")
            # the end value evaluated once, before the first pass
            return [f"{pad}{{ const long {end} = {b};",
                    f"{pad}for ({v} = {a}; {v} <= {end}; {v}++) {{", *body,
                    f"{pad}}} }}"]  # fmt: skip
        if self.accept("IF"):
            out = []
            head = "if"
            while True:
                c, kc = self.expression()
                if kc != "bool":
                    raise self.error("an IF condition must be a comparison")
                self.expect("THEN")
                body = self.statements(("ELSIF", "ELSE", "END_IF"), depth + 1)
                out += [f"{pad}{head} ({c}) {{", *body]
                if not self.accept("ELSIF"):
                    break
                head = "} else if"
            if self.accept("ELSE"):
                out += [f"{pad}}} else {{", *self.statements(("END_IF",), depth + 1)]
            self.expect("END_IF")
            self.expect(";")
            return [*out, f"{pad}}}"]
        target, kt = self.designator(assign=True)
        self.expect(":=")
        value, kv = self.expression()
        if kt != kv:
            raise self.error(f"cannot assign {KINDS[kv]} to {KINDS[kt]}")
        self.expect(";")
        return [f"{pad}{target} = {value};"]

    # -- expressions: (C text, kind) with kind real, int or bool ---------------------------
    def variable(self, name: str) -> Variable:
        var = self.vars.get(name.upper())
        if var is None:
            raise self.error(f"{name} is not declared")
        return var

    def designator(self, assign: bool = False) -> tuple[str, str]:
        line = self.tok.line
        var = self.variable(self.ident())
        if assign and var.name in self.loop_vars:
            raise self.error(f"{var.name} is the variable of a FOR loop around it")
        if assign and var.section in ("constant", "input"):
            what = "an input" if var.section == "input" else "a constant"
            raise self.error(f"{var.name} is {what}")
        base = f"c_{var.name}" if var.section == "constant" else f"self->v_{var.name}"
        if not var.dims:
            if self.tok.text == "[":
                raise self.error(f"{var.name} is not an array")
            return base, var.kind
        self.expect("[")
        idx = []
        while True:
            e, k = self.expression()
            if k != "int":
                raise self.error("an array index must be an integer")
            idx.append(e)
            if not self.accept(","):
                break
        self.expect("]")
        if len(idx) != len(var.dims):
            raise self.error(f"{var.name} has {len(var.dims)} indices, {len(idx)} given")
        parts = []
        for e, (lo, hi) in zip(idx, var.dims):
            if self.bounds_check:
                parts.append(f'[st_index({e}, {lo}, {hi}, "{var.name}", {line})]')
            else:
                parts.append(f"[({e}) - ({lo})]")
        return base + "".join(parts), var.kind

    def expression(self) -> tuple[str, str]:
        a, ka = self.additive()
        ops = {"=": "==", "<>": "!=", "<": "<", ">": ">", "<=": "<=", ">=": ">="}
        if self.tok.kind == "op" and self.tok.text in ops:
            op = ops[self.tok.text]
            self.i += 1
            b, kb = self.additive()
            if ka != kb or ka == "bool":
                raise self.error("a comparison takes two numbers of one kind")
            return f"({a} {op} {b})", "bool"
        return a, ka

    def additive(self) -> tuple[str, str]:
        a, ka = self.term()
        while self.tok.kind == "op" and self.tok.text in ("+", "-"):
            op = self.tok.text
            self.i += 1
            b, kb = self.term()
            a, ka = f"({a} {op} {b})", self.same(ka, kb)
        return a, ka

    def term(self) -> tuple[str, str]:
        a, ka = self.unary()
        while self.tok.kind == "op" and self.tok.text in ("*", "/"):
            op = self.tok.text
            self.i += 1
            b, kb = self.unary()
            ka = self.same(ka, kb)
            if op == "/" and ka == "int":
                raise self.error("integer division is not in the subset")
            a = f"({a} {op} {b})"
        return a, ka

    def same(self, ka: str, kb: str) -> str:
        if ka != kb or ka == "bool":
            raise self.error(f"arithmetic on {KINDS[ka]} and {KINDS[kb]}")
        return ka

    def unary(self) -> tuple[str, str]:
        if self.accept("-"):
            a, k = self.unary()
            if k == "bool":
                raise self.error("negation of a comparison")
            return f"(-{a})", k
        return self.primary()

    def primary(self) -> tuple[str, str]:
        t = self.tok
        if t.kind in ("real", "int"):
            self.i += 1
            return t.text, "real" if t.kind == "real" else "int"
        if self.accept("("):
            e = self.expression()
            self.expect(")")
            return e
        w = self.word()
        if w in FUNCTIONS:
            self.i += 1
            self.expect("(")
            args = [self.expression()]
            while self.accept(","):
                args.append(self.expression())
            self.expect(")")
            if len(args) != FUNCTIONS[w] or any(k != "real" for _, k in args):
                raise self.error(f"{w} takes {FUNCTIONS[w]} LREAL argument(s)")
            return f"st_{w.lower()}({', '.join(a for a, _ in args)})", "real"
        return self.designator()


_PRELUDE = """\
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

static inline double st_exp(double x) { return exp(x); }
static inline double st_min(double a, double b) { return b < a ? b : a; }
static inline double st_max(double a, double b) { return b > a ? b : a; }
static inline long st_index(long i, long lo, long hi, const char *name, int line) {
    if (i < lo || i > hi) {
        fprintf(stderr, "ST line %d: index %ld of %s outside [%ld, %ld]\\n", line, i, name, lo, hi);
        exit(3);
    }
    return i - lo;
}
"""

_HARNESS = """\
static double now_s(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

static int compare_doubles(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

/* usage: prog INPUTS OUTPUTS REPEATS; INPUTS: rows of N_IN doubles (native byte order);
   writes the rows of N_OUT outputs; prints the median and min time per call over REPEATS
   passes over all rows (seconds). */
int main(int argc, char **argv) {
    if (argc != 4) return 2;
    FILE *f = fopen(argv[1], "rb");
    if (!f) return 2;
    fseek(f, 0, SEEK_END);
    long bytes = ftell(f);
    fseek(f, 0, SEEK_SET);
    long n = bytes / (long)(sizeof(double) * N_IN);
    long repeats = atol(argv[3]);
    double *in = malloc(sizeof(double) * N_IN * (size_t)(n > 0 ? n : 1));
    double *out = malloc(sizeof(double) * N_OUT * (size_t)(n > 0 ? n : 1));
    double *times = malloc(sizeof(double) * (size_t)(repeats > 0 ? repeats : 1));
    if (!in || !out || !times || fread(in, sizeof(double) * N_IN, (size_t)n, f) != (size_t)n)
        return 2;
    fclose(f);
    static FB_TYPE inst; /* zero-initialised, like a PLC instance */
    for (long k = 0; k < n; k++) {
        set_inputs(&inst, in + k * N_IN);
        FB_CALL(&inst);
        get_outputs(&inst, out + k * N_OUT);
    }
    f = fopen(argv[2], "wb");
    if (!f || fwrite(out, sizeof(double) * N_OUT, (size_t)n, f) != (size_t)n) return 2;
    fclose(f);
    for (long r = 0; r < repeats; r++) {
        double t0 = now_s();
        for (long k = 0; k < n; k++) {
            set_inputs(&inst, in + k * N_IN);
            FB_CALL(&inst);
            get_outputs(&inst, out + k * N_OUT);
        }
        times[r] = (now_s() - t0) / (double)(n > 0 ? n : 1);
    }
    double check = 0.0;
    for (long k = 0; k < n * N_OUT; k++) check += out[k];
    if (repeats > 0) {
        qsort(times, (size_t)repeats, sizeof(double), compare_doubles);
        printf("%.9e %.9e %.17g\\n", times[repeats / 2], times[0], check);
    }
    free(in); free(out); free(times);
    return 0;
}
"""


def _c_array(var: Variable) -> str:
    """The C declaration of a constant: nested braces, row-major."""
    vals = var.init or []
    if not var.dims:
        return f"static const {SCALARS[var.scalar][0]} c_{var.name} = {vals[0]};"
    shape = [hi - lo + 1 for lo, hi in var.dims]

    def nest(flat: list[str], dims: list[int], indent: str) -> str:
        if len(dims) == 1:
            rows = [", ".join(flat[k : k + 4]) for k in range(0, len(flat), 4)]
            return "{\n" + ",\n".join(indent + "    " + r for r in rows) + "\n" + indent + "}"
        step = len(flat) // dims[0]
        inner = [nest(flat[k * step:(k + 1) * step], dims[1:], indent + "    ")
                 for k in range(dims[0])]  # fmt: skip
        return "{\n" + ",\n".join(indent + "    " + s for s in inner) + "\n" + indent + "}"

    dims = "".join(f"[{n}]" for n in shape)
    return f"static const double c_{var.name}{dims} = {nest(vals, shape, '')};"


def translate(text: str, bounds_check: bool = True) -> Translation:
    """The C translation of the function block in the Structured Text ``text`` with a
    ``main`` that runs it on rows of inputs (ValueError for anything outside the subset)."""
    p = _Parser(text, bounds_check)
    name, body = p.function_block()
    variables = list(p.vars.values())
    inputs = [v for v in variables if v.section == "input"]
    outputs = [v for v in variables if v.section == "output"]
    for v in inputs + outputs:
        if v.dims or v.kind != "real":
            raise ValueError(f"{v.name}: inputs and outputs must be LREAL scalars")
    if not inputs or not outputs:
        raise ValueError(f"{name} declares no {'inputs' if not inputs else 'outputs'}")
    members = [v for v in variables if v.section != "constant"]
    lines = [_PRELUDE]
    lines += [_c_array(v) for v in variables if v.section == "constant"]
    lines.append("typedef struct {")
    for v in members:
        dims = "".join(f"[{hi - lo + 1}]" for lo, hi in v.dims)
        lines.append(f"    {SCALARS[v.scalar][0]} v_{v.name}{dims};  /* {v.section} */")
    lines.append(f"}} fb_{name}_t;")
    lines.append(f"static void fb_{name}_call(fb_{name}_t *self) {{")
    lines += body
    lines.append("}")
    lines.append(f"static void set_inputs(fb_{name}_t *self, const double *z) {{")
    lines += [f"    self->v_{v.name} = z[{k}];" for k, v in enumerate(inputs)]
    lines.append("}")
    lines.append(f"static void get_outputs(const fb_{name}_t *self, double *u) {{")
    lines += [f"    u[{k}] = self->v_{v.name};" for k, v in enumerate(outputs)]
    lines.append("}")
    lines += [f"#define N_IN {len(inputs)}", f"#define N_OUT {len(outputs)}"]
    lines += [f"#define FB_TYPE fb_{name}_t", f"#define FB_CALL fb_{name}_call", _HARNESS]
    return Translation(name, "\n".join(lines), [v.name for v in inputs],
                       [v.name for v in outputs], p.vars)  # fmt: skip


@dataclass
class Build:
    """A compiled translation: the executable and what went into it."""

    exe: Path
    translation: Translation
    compiler: str
    flags: list[str]
    c_bytes: int
    exe_bytes: int


def compile_translation(tr: Translation, folder: str | Path, compiler: str | None = None) -> Build:
    """Compile ``tr`` in ``folder`` with the system C compiler (``find_compiler``) and
    ``C_FLAGS``; OSError without a compiler, RuntimeError with the compiler's message."""
    cc = compiler or find_compiler()
    if cc is None:
        raise OSError("no C compiler found (set CC, or install gcc or cc)")
    folder = Path(folder)
    src = folder / f"{tr.name}.c"
    src.write_text(tr.c_source)
    exe = folder / tr.name
    res = subprocess.run([cc, *C_FLAGS, str(src), "-o", str(exe), "-lm"],
                         capture_output=True, text=True)  # fmt: skip
    if res.returncode != 0:
        raise RuntimeError(f"the C translation of {tr.name} does not compile:\n{res.stderr}")
    return Build(exe, tr, cc, list(C_FLAGS), src.stat().st_size, exe.stat().st_size)


def run(build: Build, Z: np.ndarray, repeats: int = 0) -> tuple[np.ndarray, dict[str, float]]:
    """Outputs (n, n_out) of the compiled block for the rows of ``Z`` (n, n_in), and with
    ``repeats`` > 0 the time per call over that many passes (``s_per_call_median``,
    ``s_per_call_min``)."""
    Z = np.ascontiguousarray(np.atleast_2d(np.asarray(Z, dtype=np.float64)))
    n_in, n_out = len(build.translation.inputs), len(build.translation.outputs)
    if Z.shape[1] != n_in:
        raise ValueError(f"{build.translation.name} takes {n_in} inputs, got {Z.shape[1]}")
    with tempfile.TemporaryDirectory() as tmp:
        fin, fout = Path(tmp) / "in.bin", Path(tmp) / "out.bin"
        Z.tofile(fin)
        res = subprocess.run([str(build.exe), str(fin), str(fout), str(int(repeats))],
                             capture_output=True, text=True)  # fmt: skip
        if res.returncode != 0:
            raise RuntimeError(
                f"the C translation of {build.translation.name} failed "
                f"(status {res.returncode}): {res.stderr.strip()}"
            )
        U = np.fromfile(fout, dtype=np.float64).reshape(Z.shape[0], n_out)
    timing: dict[str, float] = {}
    if repeats > 0:
        med, best, _ = res.stdout.split()
        timing = {"s_per_call_median": float(med), "s_per_call_min": float(best)}
    return U, timing


__all__ = [
    "C_FLAGS", "FUNCTIONS", "KEYWORDS", "Build", "Token", "Translation", "Variable",
    "compile_translation", "run", "tokenize", "translate",
]  # fmt: skip
