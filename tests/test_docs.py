"""The documentation reads as a manual: checks on README.md, docs/*.md and CHANGELOG.md.

Pure file reads, no imports of the package: these run in the default suite in well under a
second. Each failure names the file and line, so that the fix is where the message points.
"""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
IMG = DOCS / "img"

# Absolute machine paths: a doc must not point into one machine's file system.
ABSOLUTE_PATH = re.compile(r"/work/|/root/|/home/|/tmp/|/Users/|C:\\")
# Words of a development log rather than a manual.
LOG_WORDS = re.compile(r"\bissue \d+|\bsession\b|\bhelpers?\b", re.IGNORECASE)
# A line that is only a placeholder for text still to be written.
PLACEHOLDER_LINES = {"RESULTS", "ABLATION", "LIMITS", "RESULTS_SECTION", "TODO", "TBD"}
# A placeholder word inside a line (e.g. SOMETHING_RESULT, @@TABLE@@).
PLACEHOLDER_WORD = re.compile(r"\b[A-Z]+_(?:RESULTS?|SECTION|TABLE|FIGURE)\b|@@\w*@@")
# An image reference in markdown: ![alt](path) or a bare docs/img/... path.
IMAGE_LINK = re.compile(r"!\[[^\]]*\]\(([^)\s]+)\)")
IMAGE_PATH = re.compile(r"(?:docs/)?img/[\w./-]+\.(?:png|svg|jpg|jpeg|gif)")
# What counts as a command beside an image: a line that runs something.
COMMAND_MARKERS = ("cryo-gym ", "python -m ", "python scripts/", ".venv/bin/")
COMMAND_WINDOW = 3  # lines before and after an image reference


def doc_files() -> list[Path]:
    """README.md and every docs/*.md, in a fixed order."""
    return [ROOT / "README.md", *sorted(DOCS.glob("*.md"))]


def lines_of(path: Path) -> list[str]:
    return path.read_text(encoding="utf-8").splitlines()


def where(path: Path, lineno: int, line: str) -> str:
    return f"{path.relative_to(ROOT)}:{lineno}: {line.strip()[:160]}"


def image_targets(path: Path, line: str) -> list[Path]:
    """The docs/img files one line of ``path`` references (resolved; they may not exist):
    relative to the doc, else to the repository root (README's ``docs/img/...``, a command's
    ``--plot docs/img/...``), else to docs/."""
    out = []
    for target in sorted(set(IMAGE_LINK.findall(line)) | set(IMAGE_PATH.findall(line))):
        if "://" in target:
            continue
        candidates = [(base / target).resolve() for base in (path.parent, ROOT, DOCS)]
        inside = [c for c in candidates if IMG.resolve() in c.parents]
        if inside:
            out.append(next((c for c in inside if c.exists()), inside[0]))
    return out


def image_refs(path: Path) -> list[tuple[int, Path]]:
    """(line number, resolved file) of every docs/img image ``path`` references."""
    return [(i, r) for i, line in enumerate(lines_of(path), 1) for r in image_targets(path, line)]


def test_no_absolute_paths_or_log_words() -> None:
    """Guards the docs and the CHANGELOG against machine paths (/work/..., /root/...,
    C:\\...) and the words of a development log (issue N, session, helper): the CHANGELOG
    says what changed for a user, not where the work came from."""
    bad = []
    for path in [*doc_files(), ROOT / "CHANGELOG.md"]:
        for i, line in enumerate(lines_of(path), 1):
            if ABSOLUTE_PATH.search(line):
                bad.append("absolute path: " + where(path, i, line))
            if LOG_WORDS.search(line):
                bad.append("log word: " + where(path, i, line))
    assert not bad, "\n".join(bad)


def test_images_exist_and_are_referenced() -> None:
    """Guards docs/img against orphans (an image no doc shows) and the docs against broken
    image links (a referenced docs/img file that does not exist)."""
    referenced: set[Path] = set()
    missing = []
    for path in doc_files():
        for i, resolved in image_refs(path):
            referenced.add(resolved)
            if not resolved.is_file():
                missing.append(f"{path.relative_to(ROOT)}:{i}: {resolved.relative_to(ROOT)}")
    on_disk = {p.resolve() for p in IMG.iterdir() if p.is_file()}
    orphans = sorted(str(p.relative_to(ROOT)) for p in on_disk - referenced)
    assert not missing, "referenced but missing:\n" + "\n".join(missing)
    assert not orphans, "in docs/img but shown by no doc:\n" + "\n".join(orphans)


def test_every_image_has_its_command() -> None:
    """Guards that every image a doc shows can be regenerated: a command line (cryo-gym,
    python -m, python scripts/, .venv/bin/) within three lines of the reference."""
    bad = []
    for path in doc_files():
        lines = lines_of(path)
        for i, line in enumerate(lines, 1):
            if not IMAGE_LINK.search(line) or not image_targets(path, line):
                continue
            window = lines[max(0, i - 1 - COMMAND_WINDOW) : i + COMMAND_WINDOW]
            if not any(m in w for w in window for m in COMMAND_MARKERS):
                bad.append(where(path, i, line))
    assert not bad, "images without a command beside them:\n" + "\n".join(bad)


def test_no_placeholders() -> None:
    """Guards against unfinished text: a line that is only RESULTS, ABLATION, LIMITS,
    RESULTS_SECTION, TODO or TBD, and any XXX."""
    bad = []
    for path in doc_files():
        for i, line in enumerate(lines_of(path), 1):
            if line.strip() in PLACEHOLDER_LINES or "XXX" in line or PLACEHOLDER_WORD.search(line):
                bad.append(where(path, i, line))
    assert not bad, "placeholders:\n" + "\n".join(bad)


def test_changelog_unreleased_headings_once() -> None:
    """Guards the CHANGELOG's Unreleased section against merged branches' duplicate
    headings: each `### ` heading (Added, Changed, Fixed, ...) at most once."""
    text = (ROOT / "CHANGELOG.md").read_text(encoding="utf-8")
    match = re.search(r"^## Unreleased\s*$(.*?)(?=^## |\Z)", text, re.MULTILINE | re.DOTALL)
    assert match, "CHANGELOG.md has no '## Unreleased' section"
    headings = re.findall(r"^### (.+?)\s*$", match.group(1), re.MULTILINE)
    duplicates = sorted({h for h in headings if headings.count(h) > 1})
    assert not duplicates, f"Unreleased repeats: {duplicates} (headings: {headings})"
