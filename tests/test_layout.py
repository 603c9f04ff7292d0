"""The floor plan, checked: which package may import which, public names only, no import
cycles, one source for the constants (docs/architecture.md).

The layers: ``cryo_gym`` (the env and its model) imports nothing from ``controllers`` or
``evaluation``; ``controllers`` imports nothing from ``evaluation``; ``evaluation`` (the
command line, the runner, the benchmarks) sits on top. Imports inside functions count.
The folders ``controllers/`` and ``evaluation/`` install as ``cryo_gym.controllers`` and
``cryo_gym.evaluation`` (pyproject.toml); the top-level names are never imported.
"""

from __future__ import annotations

import ast
import io
import re
import tokenize
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("cryo_gym", "controllers", "evaluation")  # the folders
INSTALLED = {"cryo_gym": "cryo_gym", "controllers": "cryo_gym.controllers",
             "evaluation": "cryo_gym.evaluation"}  # fmt: skip


def _layer(module: str) -> str:
    """The folder (``PACKAGES``) of an installed module name."""
    for folder in ("controllers", "evaluation"):
        if module == INSTALLED[folder] or module.startswith(INSTALLED[folder] + "."):
            return folder
    return module.split(".")[0]


def _sources(*folders: str) -> list[Path]:
    return sorted(p for f in folders for p in (ROOT / f).rglob("*.py"))


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    parts[0] = INSTALLED[parts[0]]
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_name(p): p for p in _sources(*PACKAGES)}


def _imports(path: Path) -> list[tuple[str, list[str], int]]:
    """(module, imported names, line) of every absolute import of the project's packages in
    ``path``, at module level or inside functions. ``from pkg import sub`` of a submodule
    counts as an import of the submodule."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] in PACKAGES:
                    out.append((a.name, [], node.lineno))
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module.split(".")[0] not in PACKAGES:
                continue
            names = []
            for a in node.names:
                sub = f"{node.module}.{a.name}"
                if sub in MODULES:
                    out.append((sub, [], node.lineno))
                else:
                    names.append(a.name)
            if names:
                out.append((node.module, names, node.lineno))
    return out


def test_the_env_package_imports_neither_controllers_nor_evaluation() -> None:
    bad = [
        f"{p.relative_to(ROOT)}:{line} imports {m}"
        for p in _sources("cryo_gym")
        for m, _names, line in _imports(p)
        if _layer(m) in ("controllers", "evaluation")
    ]
    assert not bad, "\n".join(bad)


def test_controllers_do_not_import_evaluation() -> None:
    bad = [
        f"{p.relative_to(ROOT)}:{line} imports {m}"
        for p in _sources("controllers")
        for m, _names, line in _imports(p)
        if _layer(m) == "evaluation"
    ]
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("folder", [*PACKAGES, "scripts", "tests", "examples"])
def test_no_module_imports_controllers_or_evaluation_by_their_folder_names(folder: str) -> None:
    """``import controllers`` would load a second copy of the package (two registries) in
    the repository, and a user's own ``controllers.py`` elsewhere: every import says
    ``cryo_gym.controllers`` / ``cryo_gym.evaluation``."""
    bad = [
        f"{p.relative_to(ROOT)}:{line} imports {m}"
        for p in _sources(folder)
        if "build" not in p.relative_to(ROOT).parts
        for m, _names, line in _imports(p)
        if m.split(".")[0] in ("controllers", "evaluation")
    ]
    assert not bad, "\n".join(bad)


def test_pyproject_installs_every_package_folder_under_its_name() -> None:
    """The explicit ``[tool.setuptools] packages`` list holds every folder with an
    ``__init__.py`` under its installed name, and maps the two moved folders."""
    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    folders = sorted(_module_name(p) for f in PACKAGES for p in (ROOT / f).rglob("__init__.py"))
    assert sorted(cfg["packages"]) == folders
    assert cfg["package-dir"] == {v: k for k, v in INSTALLED.items() if k != v}


@pytest.mark.parametrize("folder", [*PACKAGES, "scripts", "tests"])
def test_no_module_imports_an_underscore_name_from_another(folder: str) -> None:
    bad = [
        f"{p.relative_to(ROOT)}:{line} imports {n} from {m}"
        for p in _sources(folder)
        for m, names, line in _imports(p)
        for n in names
        if n.startswith("_") and not n.startswith("__")
    ]
    assert not bad, "\n".join(bad)


def test_no_two_modules_import_each_other() -> None:
    edges = {name: {m for m, _n, _l in _imports(path)} for name, path in MODULES.items()}
    pairs = sorted(
        f"{a} <-> {b}" for a, deps in edges.items() for b in deps if a < b and a in edges.get(b, ())
    )
    assert not pairs, "\n".join(pairs)


def _numbers(path: Path) -> list[tuple[int, str, str]]:
    """(line, number token, the line's code without strings and comments) of every number
    literal in the code of ``path`` (docstrings and comments are prose, not literals)."""
    tokens = list(tokenize.generate_tokens(io.StringIO(path.read_text()).readline))
    code: dict[int, list[str]] = {}
    for t in tokens:
        if t.type not in (tokenize.STRING, tokenize.COMMENT):
            code.setdefault(t.start[0], []).append(t.string)
    return [
        (t.start[0], t.string, " ".join(code.get(t.start[0], [])))
        for t in tokens
        if t.type == tokenize.NUMBER
    ]


def test_the_reference_drop_and_the_heater_range_are_spelled_in_signals_only() -> None:
    """``0.72e5``, ``0.72 * BAR``, 0.7212 and a heater bound of 55 W are numbers of
    ``cryo_gym/signals.py`` alone (every other module reads NOMINAL_DP156, REFERENCE_DP156,
    HEATER_RANGE or INPUTS)."""
    bad = []
    for p in _sources(*PACKAGES, "scripts"):
        if p == ROOT / "cryo_gym" / "signals.py":
            continue
        for line, number, code in _numbers(p):
            drop = number in ("0.72e5", "0.7212") or (
                number == "0.72" and re.search(r"0\.72 \* BAR", code)
            )
            heater = float(number) == 55.0 and re.search(r"heater|NCR22_a|HEATER", code)
            if drop or heater:
                bad.append(f"{p.relative_to(ROOT)}:{line}: {code}")
    assert not bad, "\n".join(bad)


def test_a_users_own_evaluation_and_controllers_modules_do_not_shadow_the_packages(
    tmp_path: Path,
) -> None:
    """A user's ``evaluation.py`` and ``controllers.py`` beside their script stay theirs,
    and the project's packages (``cryo_gym.evaluation``, ``cryo_gym.controllers``) still
    import and run."""
    import importlib.util
    import subprocess
    import sys

    for name in ("evaluation", "controllers"):
        (tmp_path / f"{name}.py").write_text("MINE = True\n")
    rl = "import cryo_gym.controllers.rl.train\n" if importlib.util.find_spec("torch") else ""
    code = (
        "import evaluation, controllers\n"
        "import cryo_gym.evaluation.runner, cryo_gym.evaluation.cli\n" + rl
        + "from cryo_gym.controllers import make_controller\n"
        "assert evaluation.MINE and controllers.MINE\n"
        "print(type(make_controller('pi', period=2.0)).__name__)\n"
    )  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                         text=True, timeout=300)  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "DecentralizedPI"
