"""Reading the text files users give cryo-gym (scenario files, hyperparameter files),
quoting their values in error messages, and writing files atomically.

- ``read_text``: a file as UTF-8 text, at most ``MAX_TEXT_BYTES``; a missing file, a
  directory, an unreadable file, a binary or non-UTF-8 file or one over the limit is a
  ``TextFileError`` (a ValueError) naming the file.
- ``load_yaml``: YAML read once by libyaml (``yaml.CSafeLoader``) when PyYAML has it: a
  document of plain mappings, sequences and untagged scalars is built straight from the
  parser's events (about 300,000 [t, value] points per second of CPU); one with anchors,
  aliases or tags goes through the safe loader. Both give the safe loader's values. A
  mapping with the same key twice is refused (the key and both lines named), and so is a
  document whose aliases repeat more than ``MAX_ALIAS_EXPANSION`` values in all (the
  "billion laughs"; a recursive alias is refused too).
- ``quote``: the repr of a value, bounded in length and depth (an error message never
  builds the repr of a huge or deeply shared structure).
- ``atomic_write``: a file written to a temporary name in its folder, flushed to disk and
  renamed over the target, so a reader (or a rerun after a kill) sees the old file or the
  new one, never half of one; it gets the mode a new file gets under the user's umask.
"""

from __future__ import annotations

import os
import re
import reprlib
import stat
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import yaml

MAX_TEXT_BYTES = 64 * 2**20  # 64 MiB: about 3.5 million [t, value] profile points
MAX_ALIAS_EXPANSION = 10_000  # values an alias may repeat, over the whole document
QUOTE_CHARS = 120

_repr = reprlib.Repr()
_repr.maxlevel = 3
_repr.maxlist = _repr.maxtuple = _repr.maxset = _repr.maxdict = 6
_repr.maxstring = _repr.maxother = 60
_repr.maxlong = 40


class TextFileError(ValueError):
    """A user's text file that cannot be read as text (the message names the file)."""


def quote(value: Any, limit: int = QUOTE_CHARS) -> str:
    """``repr(value)``, shortened: at most 6 items per container, 3 levels deep, and
    ``limit`` characters in all (the cost is bounded whatever the value)."""
    try:
        text = _repr.repr(value)
    except (ValueError, RecursionError):  # e.g. an int too long to convert to text
        text = f"<{type(value).__name__}>"
    return text if len(text) <= limit else text[: limit - 3] + "..."


def quote_names(items: Any) -> str:
    """``items`` (keys of any type) quoted by ``quote``, sorted, as ``[a, b, ...]``."""
    return "[" + ", ".join(sorted(quote(k) for k in items)) + "]"


def read_text(path: str | Path, what: str = "file", max_bytes: int = MAX_TEXT_BYTES) -> str:
    """The UTF-8 text of ``path`` (a ``what``, e.g. "scenario file", in the messages);
    TextFileError naming the file if it is missing, a directory or another non-regular file
    (a FIFO would block), unreadable, larger than ``max_bytes``, binary or not UTF-8."""
    path = Path(path)
    if path.is_dir():
        raise TextFileError(f"{what} {str(path)!r} is a directory, not a file")
    if not path.exists():
        raise TextFileError(f"{what} {str(path)!r} does not exist")
    if not path.is_file():  # a FIFO, a socket or a device would block or never end
        raise TextFileError(f"{what} {str(path)!r} is not a regular file")
    try:
        size = path.stat().st_size
        if size > max_bytes:
            raise TextFileError(
                f"{what} {str(path)!r} is {size / 2**20:.1f} MiB, over the limit of "
                f"{max_bytes / 2**20:g} MiB"
            )
        data = path.read_bytes()
    except OSError as err:
        raise TextFileError(f"{what} {str(path)!r} cannot be read: {err.strerror}") from err
    if b"\x00" in data:
        raise TextFileError(f"{what} {str(path)!r} is a binary file, not text")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as err:
        line = data[: err.start].count(b"\n") + 1
        raise TextFileError(
            f"{what} {str(path)!r} is not UTF-8 text (byte 0x{data[err.start]:02x} at "
            f"offset {err.start}, line {line})"
        ) from None


_Base = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
_MERGE_TAG = "tag:yaml.org,2002:merge"
_STR_TAG = "tag:yaml.org,2002:str"
# Plain scalars that the YAML 1.1 resolver reads as an int or a float with no special
# syntax (no sign '+', underscores, octal, base 60, exponent, inf or nan): built directly,
# exactly as the safe loader builds them.
_FAST_INT = re.compile(r"-?(?:0|[1-9][0-9]*)\Z")
_FAST_FLOAT = re.compile(r"-?(?:0|[1-9][0-9]*)\.[0-9]+\Z")
_SIMPLE_TAGS = {f"tag:yaml.org,2002:{t}" for t in ("null", "bool", "int", "float", "timestamp")}


class _Loader(_Base):  # type: ignore[misc, valid-type]
    """The safe loader (libyaml's when present), refusing duplicate keys."""

    def construct_mapping(self, node: Any, deep: bool = False) -> dict:
        if isinstance(node, yaml.MappingNode):
            seen: dict[Any, int] = {}
            for key_node, _ in node.value:
                if key_node.tag == _MERGE_TAG:
                    continue
                key = self.construct_object(key_node, deep=True)
                try:
                    first = seen.get(key)
                except TypeError:  # unhashable: the base constructor names it
                    continue
                if first is not None:
                    raise yaml.constructor.ConstructorError(
                        None, None,
                        f"duplicate key {quote(key)} (first given on line {first + 1})",
                        key_node.start_mark,
                    )  # fmt: skip
                seen[key] = key_node.start_mark.line
        return super().construct_mapping(node, deep=deep)


class _FallbackError(Exception):
    """The document uses what ``_load_plain`` leaves to the full loader."""


_NO_KEY = object()  # a mapping waiting for its next key
_resolver = yaml.resolver.Resolver()
_constructor = yaml.constructor.SafeConstructor()


def _scalar(event: Any) -> Any:
    value = event.value
    if event.anchor is not None or event.tag not in (None, "!"):
        raise _FallbackError
    if event.implicit[0]:
        if _FAST_FLOAT.match(value):
            return float(value)
        if _FAST_INT.match(value):
            return int(value)
    tag = _resolver.resolve(yaml.ScalarNode, value, event.implicit)
    if tag == _STR_TAG:
        return value
    if tag not in _SIMPLE_TAGS:
        raise _FallbackError  # e.g. a merge key "<<"
    return _constructor.yaml_constructors[tag](_constructor, yaml.ScalarNode(tag, value))


def _load_plain(text: str) -> Any:
    """One YAML document of mappings, sequences and untagged scalars, built straight from
    libyaml's events (about 5 times faster than composing nodes first); ``_FallbackError`` for
    anything else (anchors, aliases, tags, merge keys, complex keys, several documents)."""
    E = yaml.events
    stack: list[list[Any]] = []  # [container, pending key or _NO_KEY, is a mapping]
    root: Any = None
    documents = 0
    for event in yaml.parse(text, Loader=_Base):
        kind = event.__class__
        if kind is E.ScalarEvent:
            value = _scalar(event)
        elif kind is E.SequenceStartEvent or kind is E.MappingStartEvent:
            if event.anchor is not None or event.tag not in (None, "!"):
                raise _FallbackError
            mapping = kind is E.MappingStartEvent
            stack.append([{} if mapping else [], _NO_KEY, mapping])
            continue
        elif kind is E.SequenceEndEvent or kind is E.MappingEndEvent:
            value = stack.pop()[0]
        elif kind is E.DocumentStartEvent:
            documents += 1
            if documents > 1:
                raise _FallbackError
            continue
        elif kind is E.AliasEvent:
            raise _FallbackError
        else:
            continue
        if not stack:
            root = value
            continue
        top = stack[-1]
        if not top[2]:
            top[0].append(value)
        elif top[1] is _NO_KEY:
            if isinstance(value, (dict, list)):
                raise _FallbackError
            top[1] = value
        else:
            key, top[1] = top[1], _NO_KEY
            if key in top[0]:
                raise _FallbackError  # the full loader names both lines
            top[0][key] = value
    return root


def _repeated_values(root: Any) -> int:
    """The values an alias-expanded copy of ``root`` would hold beyond the distinct
    objects in it; ``MAX_ALIAS_EXPANSION + 1`` for a recursive structure."""
    size: dict[int, int] = {}
    active: set[int] = set()

    def expanded(obj: Any) -> int:
        if isinstance(obj, dict):
            children = [*obj.keys(), *obj.values()]
        elif isinstance(obj, (list, tuple, set)):
            children = list(obj)
        else:
            return 1
        key = id(obj)
        if key in size:
            return size[key]
        if key in active:
            raise RecursionError
        active.add(key)
        total = 1 + sum(expanded(c) for c in children)
        active.discard(key)
        size[key] = total
        return total

    try:
        total = expanded(root)
    except RecursionError:
        return MAX_ALIAS_EXPANSION + 1
    distinct = _count_distinct(root)
    return total - distinct


def _count_distinct(root: Any) -> int:
    seen: set[int] = set()
    count = 0
    stack = [root]
    while stack:
        obj = stack.pop()
        if isinstance(obj, (dict, list, tuple, set)):
            if id(obj) in seen:
                continue
            seen.add(id(obj))
            stack.extend(obj.keys() if isinstance(obj, dict) else obj)
            if isinstance(obj, dict):
                stack.extend(obj.values())
        count += 1
    return count


def bound(text: str, limit: int = 400) -> str:
    """``text`` cut to ``limit`` characters (with "..." when cut)."""
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _yaml_message(source: str, err: yaml.YAMLError) -> str:
    mark = getattr(err, "problem_mark", None)
    problem = getattr(err, "problem", None) or getattr(err, "context", None)
    if mark is None or problem is None:
        return f"{source}: not valid YAML: {bound(str(err))}"
    return f"{source}, line {mark.line + 1}, column {mark.column + 1}: {bound(problem)}"


def load_yaml(text: str, source: str = "<text>") -> Any:
    """The YAML document in ``text`` (``source`` names it in messages): the safe loader
    (libyaml's when present), duplicate keys refused, at most ``MAX_ALIAS_EXPANSION``
    values repeated by aliases. TextFileError (naming ``source``, the line and column)
    for a document that is not valid YAML or breaks these rules."""
    try:
        try:
            return _load_plain(text)
        except _FallbackError:
            pass
        data = yaml.load(text, Loader=_Loader)  # noqa: S506  (a safe loader)
    except yaml.YAMLError as err:
        raise TextFileError(_yaml_message(source, err)) from None
    except RecursionError:
        raise TextFileError(f"{source}: nested too deeply") from None
    except ValueError as err:  # e.g. an int of more than 4300 digits
        raise TextFileError(f"{source}: {bound(str(err))}") from None
    if "&" in text:  # an alias needs an anchor (&name): a cheap test first
        repeated = _repeated_values(data)
        if repeated > MAX_ALIAS_EXPANSION:
            raise TextFileError(
                f"{source}: its aliases (*name) expand to more than {MAX_ALIAS_EXPANSION:,} "
                "repeated values (or refer to themselves); write the values out"
            )
    return data


_UMASK_LOCK = threading.Lock()
_RW_ALL = stat.S_IRUSR | stat.S_IWUSR | stat.S_IRGRP | stat.S_IWGRP | stat.S_IROTH | stat.S_IWOTH


def umask() -> int:
    """The process's umask (read without changing it where the system allows)."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    with _UMASK_LOCK:
        mask = os.umask(stat.S_IWGRP | stat.S_IWOTH)
        os.umask(mask)
    return mask


def atomic_write(path: str | Path, write: Callable[[IO[Any]], None], mode: str = "wb") -> Path:
    """Write ``path`` atomically: ``write(fh)`` fills a temporary file in the same folder
    (opened in ``mode``: "wb", "w+b" or "w"), which is flushed to disk, given the mode
    ``0o666 & ~umask`` and renamed over ``path``; the folder's entry is then flushed too.
    On any error the temporary file is removed and ``path`` is untouched."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, _RW_ALL & ~umask())
        with os.fdopen(fd, mode) as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    try:
        dir_fd = os.open(path.parent, os.O_RDONLY)
    except OSError:
        return path
    try:
        os.fsync(dir_fd)
    except OSError:
        pass
    finally:
        os.close(dir_fd)
    return path


__all__ = [
    "MAX_ALIAS_EXPANSION",
    "MAX_TEXT_BYTES",
    "TextFileError",
    "atomic_write",
    "bound",
    "load_yaml",
    "quote",
    "quote_names",
    "read_text",
    "umask",
]
