"""Writing the files a command produces: checked before any work, written atomically.

Every command that writes (``solve``, ``compare``, ``metrics``: ``--json OUT`` and
``--plot OUT.png``) goes through these functions:

- :func:`check_output` before it reads or plans anything: OUT is not a directory, its
  folder exists and is writable, and OUT is none of the command's inputs (the task
  file, a result being read): ``--json task.json`` never replaces the task.
- :func:`write_json_atomic` / :func:`write_atomic` at the end: the data go to a
  temporary file in OUT's folder, which is flushed to disk and then renamed over OUT
  (:func:`os.replace`, atomic on POSIX and Windows). A write that fails part-way (a full
  disk, a file-size limit) removes the temporary file and leaves an existing OUT as it
  was; no reader ever sees a half-written file.
- JSON numbers are finite: a NaN or an infinity is written as ``null`` and its path
  listed under the top-level key ``non_finite`` (:func:`dexqp.limits.finite_json`).
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path

from dexqp import limits as L
from dexqp.errors import InputError


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def check_output(path, inputs: Iterable = (), option: str = "--json") -> Path:
    """Check that ``path`` can be written by ``option``, before any work is done.

    Raises :class:`InputError` (one line naming ``option``) when ``path`` is a
    directory, its folder is missing or not writable, or it is one of ``inputs``
    (the files the command reads).
    """
    out = Path(path)
    if out.is_dir():
        raise InputError(option, "a file path (this is a directory)", str(out))
    folder = out.parent if str(out.parent) else Path(".")
    if not folder.is_dir():
        raise InputError(
            option, f"a path in an existing folder ({folder} does not exist)", str(out)
        )
    if not os.access(folder, os.W_OK | os.X_OK):
        raise InputError(option, f"a path in a writable folder ({folder} is not)", str(out))
    for source in inputs:
        if source is not None and (
            _same_file(out, Path(source)) or out.resolve() == Path(source).resolve()
        ):
            raise InputError(
                option,
                f"a path other than the input {source} (dexqp never overwrites it)",
                str(out),
            )
    return out


def _mode_of(out: Path) -> int:
    """The permissions OUT gets: those of the file it replaces, else what a plain
    ``open(OUT, "w")`` would give (0o666 less the umask; a temporary file is 0o600)."""
    try:
        return out.stat().st_mode & 0o7777
    except OSError:
        umask = os.umask(0)
        os.umask(umask)
        return 0o666 & ~umask


def write_atomic(path, write: Callable[[Path], None], option: str = "--json") -> Path:
    """Run ``write(tmp)`` on a temporary file in ``path``'s folder, then rename it to
    ``path``; on any failure the temporary file is removed and ``path`` is untouched.

    ``write`` receives the temporary path (with ``path``'s suffix, for writers that
    choose the format by it, as matplotlib does).
    """
    out = Path(path)
    folder = out.parent if str(out.parent) else Path(".")
    try:
        fd, tmp = tempfile.mkstemp(
            prefix=f".{out.stem[:40]}.", suffix=f".tmp{out.suffix}", dir=folder
        )
    except OSError as exc:
        raise InputError(option, f"a writable path ({exc.strerror})", str(out)) from None
    os.close(fd)
    try:
        write(Path(tmp))
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.chmod(tmp, _mode_of(out))
        os.replace(tmp, out)
    except OSError as exc:
        raise InputError(
            option, f"a writable path ({exc.strerror}; {out} was left as it was)", str(out)
        ) from None
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return out


def json_text(data) -> str:
    """The JSON text dexqp writes: indented, finite numbers only (NaN and infinities as
    ``null``, listed under ``non_finite``), one trailing newline."""
    data = L.finite_json(data)
    return json.dumps(data, indent=1, allow_nan=False) + "\n"


def write_json_atomic(path, data, option: str = "--json") -> Path:
    """Write ``data`` as JSON (:func:`json_text`) to ``path`` atomically (:func:`write_atomic`)."""
    text = json_text(data)
    return write_atomic(path, lambda tmp: tmp.write_text(text, encoding="utf-8"), option)
