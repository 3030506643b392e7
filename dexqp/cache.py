"""The on-disk cache of computed models: one ``.npz`` file per content key.

Models that are costly to build and depend only on their input's content (the mesh
model of :mod:`dexqp.geometry.mesh`, the surface sample of
:mod:`dexqp.grasp.object_model`) are stored as ``{kind}-{key}.npz`` in
:func:`cache_directory`, where ``key`` is a SHA-256 of the content and of the format
version. A file is read back only if its stored key and version match; a missing,
unreadable or stale file reads as None (the caller rebuilds). Writes are atomic (a
temporary file in the same folder, then a rename) and silently skipped when the folder
is not writable. Imports only numpy and the standard library.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np


def cache_directory() -> Path:
    """Directory of the on-disk cache: ``$DEXQP_CACHE_DIR`` or ``~/.cache/dexqp``."""
    env = os.environ.get("DEXQP_CACHE_DIR")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "dexqp"


def cache_path(kind: str, key: str) -> Path:
    """The file of model ``kind`` (e.g. "mesh") with content key ``key``."""
    return cache_directory() / f"{kind}-{key}.npz"


def load_arrays(kind: str, key: str, version: int) -> dict[str, np.ndarray] | None:
    """Every array stored for (kind, key), or None if the file is missing, unreadable, or
    holds another key or format version."""
    try:
        with np.load(cache_path(kind, key), allow_pickle=False) as data:
            if int(data["format_version"]) != version or str(data["key"]) != key:
                return None
            return {name: np.array(data[name]) for name in data.files}
    except Exception:  # missing, unreadable or stale file: the caller rebuilds
        return None


def save_arrays(kind: str, key: str, version: int, arrays: dict) -> bool:
    """Write ``arrays`` (names to arrays or scalars) for (kind, key) atomically; False when
    the cache folder is not writable (nothing is written then)."""
    directory = cache_directory()
    try:
        directory.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{kind}-", suffix=".npz", dir=directory)
        try:
            with os.fdopen(fd, "wb") as fh:
                np.savez(fh, format_version=np.int64(version), key=np.str_(key), **arrays)
            os.replace(tmp, cache_path(kind, key))
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    except OSError:
        return False
    return True
