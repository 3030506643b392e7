"""Reading a task or result file: one checked reader for TOML and JSON documents.

:func:`read_document` is the only place dexqp parses a document, so every file gets
the same checks (docs/limits.md): a regular file (never a FIFO or a device, which
could block), at most :data:`dexqp.limits.TEXT_FILE_MAX` bytes, UTF-8 text (a binary
file is named as such), valid TOML or JSON, no duplicate JSON key (JSON parsers
silently keep the last one; dexqp names it), and at most
:data:`dexqp.limits.NESTING_MAX` levels of nested lists and tables (deeper nesting
exhausts the parser's recursion: reported, never a traceback).
"""

from __future__ import annotations

import json
import os
import stat
import sys
from pathlib import Path

from dexqp import limits as L
from dexqp.errors import InputError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


def _no_duplicates(pairs):
    """``object_pairs_hook`` of :func:`json.loads`: a duplicate key is an error."""
    out = {}
    for key, value in pairs:
        if key in out:
            raise InputError(key, "each key once in its JSON object (duplicate key)", key)
        out[key] = value
    return out


def nesting_depth(data) -> int:
    """Levels of nested lists and tables (dicts) in ``data``: 0 for a scalar, 1 for a
    flat table; iterative, so any depth is measured without recursion."""
    deepest, stack = 0, [(data, 1)]
    while stack:
        value, depth = stack.pop()
        if isinstance(value, dict):
            items = value.values()
        elif isinstance(value, list):
            items = value
        else:
            continue
        deepest = max(deepest, depth)
        stack.extend((v, depth + 1) for v in items if isinstance(v, (dict, list)))
    return deepest


def parse_text(text: str, kind: str, file: str | None = None) -> object:
    """The document of ``text``, ``kind`` "json" or "toml" (NaN and Infinity are read as
    floats, for the number checks to name them)."""
    nesting = InputError(
        "", f"at most {L.NESTING_MAX} levels of nested lists and tables ({L.DOC})", file=file
    )
    try:
        if kind == "json":
            data = json.loads(text, parse_constant=float, object_pairs_hook=_no_duplicates)
        else:
            data = tomllib.loads(text)
    except RecursionError:
        raise nesting from None
    except json.JSONDecodeError as exc:
        raise InputError("", f"valid JSON ({exc.msg} at line {exc.lineno})", file=file) from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError("", f"valid TOML ({exc})", file=file) from None
    except InputError as exc:  # a duplicate key
        if file:
            exc.with_file(file)
        raise
    except ValueError as exc:  # e.g. an integer literal beyond Python's digit limit
        raise InputError("", f"valid {kind.upper()} ({exc})", file=file) from None
    if nesting_depth(data) > L.NESTING_MAX:
        raise nesting
    return data


def read_document(path: str | os.PathLike, what: str = "task file") -> dict:
    """The top-level table of the TOML (``.toml``) or JSON (``.json``) file ``path``."""
    path = Path(path)
    file = str(path)
    try:
        info = path.stat()
    except (OSError, ValueError):
        info = None
    if info is None or not stat.S_ISREG(info.st_mode):
        raise InputError("", f"an existing {what}", file, file=file)
    if info.st_size > L.TEXT_FILE_MAX:
        raise InputError(
            "", f"a {what} of at most {L.TEXT_FILE_MAX} bytes ({L.DOC})", info.st_size, file=file
        )
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise InputError("", f"a readable {what} ({exc.strerror})", file=file) from None
    if b"\x00" in raw:
        raise InputError("", f"a UTF-8 text {what} (this file is binary)", file=file)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(
            "", f"a UTF-8 text {what} (byte {exc.start} is not UTF-8)", file=file
        ) from None
    data = parse_text(text, "json" if path.suffix.lower() == ".json" else "toml", file)
    if not isinstance(data, dict):
        raise InputError(
            "", "a table (JSON object) at the top level", type(data).__name__, file=file
        )
    return data
