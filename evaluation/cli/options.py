"""What every ``cryo-gym`` subcommand shares: its error for a bad option, range checks, the
``--option KEY=VALUE`` value parser and the output-path checks made before any work."""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

from cryo_gym.fileio import quote


class OptionError(ValueError):
    """A command-line option out of its range, or a request with no answer in range: the
    command prints the message and exits with status 2."""


def in_range(option: str, value: float | None, lo: float, hi: float, unit: str) -> None:
    """OptionError naming ``option`` unless ``value`` (None: not given) is in [lo, hi]."""
    if value is not None and not lo <= value <= hi:
        span = f"[{lo}, {hi}]" if isinstance(hi, int) else f"[{lo:g}, {hi:g}]"
        unit = f" {unit}" if unit else ""
        raise OptionError(f"{option} must be in {span}{unit}, got {value:g}")


def parse_option_value(text: str) -> Any:
    """The value of ``--option KEY=VALUE``: an int, else a float, else the string."""
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return text


def parse_options(items: list[str], flag: str = "--option") -> dict[str, Any]:
    """``KEY=VALUE`` strings as a dict of parsed values; OptionError for a malformed one."""
    options = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise OptionError(f"{flag} must be KEY=VALUE, got {quote(item)}")
        options[key] = parse_option_value(value)
    return options


def add_import_option(parser: Any) -> None:
    """``--import MODULE`` (repeatable): modules imported before the command runs, whose
    import registers controllers or scenarios (``register_controller``, ...)."""
    parser.add_argument(
        "--import", dest="imports", action="append", default=[], metavar="MODULE",
        help="import MODULE first (its registrations of controllers and scenarios take "
        "effect, also in every worker); repeatable",
    )  # fmt: skip


def add_executor_options(parser: Any, imports: bool = True) -> None:
    """The sweep executor's options (``cryo_gym.evaluation.executor``): ``--backend``,
    ``--address``, ``--fresh`` and (``imports``) ``--import``."""
    parser.add_argument(
        "--backend", choices=["process", "ray"], default="process",
        help="where the episodes run: local worker processes (default) or a Ray cluster "
        "(pip install 'cryo-gym[ray]')",
    )  # fmt: skip
    parser.add_argument("--address", help="Ray cluster address (with --backend ray)")
    parser.add_argument(
        "--fresh", action="store_true",
        help="rerun every episode (ignore the results an earlier run kept in OUT/episodes)",
    )  # fmt: skip
    if imports:
        add_import_option(parser)


def check_png_path(option: str, name: str) -> None:
    """Before the work runs: ``name`` is a writable .png file whose directory exists (or is
    a single missing directory inside an existing one, created now, as ``out/`` in
    ``--plot out/pi.png``); nothing else is created. OptionError naming ``option``."""
    path = Path(name)
    if path.suffix.lower() != ".png":
        raise OptionError(f"{option} must name a .png file, got {name!r}")
    if path.is_dir():
        raise OptionError(f"{option}: {name!r} is a directory; name a .png file")
    parent = path.parent
    if not parent.exists():
        if not parent.parent.is_dir():
            raise OptionError(f"{option}: directory {str(parent.parent)!r} does not exist")
        try:
            parent.mkdir()
        except OSError as err:
            raise OptionError(f"{option}: cannot create directory {str(parent)!r}: {err}") from err
    elif not parent.is_dir():
        raise OptionError(f"{option}: {str(parent)!r} is not a directory")
    existed = path.exists()
    try:
        with open(path, "ab"):
            pass
    except OSError as err:
        raise OptionError(f"{option}: cannot write {name!r}: {err.strerror}") from err
    if not existed:
        path.unlink()


def writable_folder(option: str, folder: str) -> Path:
    """``folder``, created if missing, after a test file was written in it; OptionError
    naming ``option`` otherwise."""
    path = Path(folder)
    if path.exists() and not path.is_dir():
        raise OptionError(f"{option}: {quote(folder)} is not a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as err:
        why = err.strerror or err
        raise OptionError(f"{option}: cannot write in {quote(folder)}: {why}") from err
    return path


__all__ = [
    "OptionError",
    "add_executor_options",
    "add_import_option",
    "check_png_path",
    "in_range",
    "parse_option_value",
    "parse_options",
    "writable_folder",
]
