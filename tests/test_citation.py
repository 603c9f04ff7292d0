"""LICENSE and CITATION.cff agree with pyproject.toml."""

from __future__ import annotations

import sys
from pathlib import Path

import yaml

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]


def test_license_and_citation_match_pyproject() -> None:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert project["license"]["text"] == "MIT"
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License") and "Copyright (c) 2026 the cryo-gym authors" in text
    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text(encoding="utf-8"))
    assert cff["cff-version"] == "1.2.0"
    assert cff["version"] == project["version"] and cff["license"] == "MIT"
    assert cff["authors"] == [{"name": "the cryo-gym authors"}]
    (paper,) = cff["references"]
    assert [a["family-names"] for a in paper["authors"]] == ["Pham", "Alamir", "Bonne"]
    assert paper["title"].startswith("Investigation of fast-NMPC and deep learning approach")
