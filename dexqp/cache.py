"""The on-disk cache of computed models: one ``.npz`` file per content key.

Models that are costly to build and depend only on their input's content (the mesh
model of :mod:`dexqp.geometry.mesh`, the surface sample of
:mod:`dexqp.grasp.object_model`, the contact bound of :mod:`dexqp.grasp.bounds`) are
stored as ``{kind}-{key}.npz`` in :func:`cache_directory`, where ``key`` is a SHA-256 of
the content and of the format version.

Trust. A file is read back only if it is a regular file (``os.stat``: a FIFO, device or
directory in its place is never opened, so nothing can block), its stored key and version
match, and its content digest matches: ``digest`` = SHA-256 over the stored arrays, each
by name, dtype, shape and bytes (:func:`content_digest`), written beside them. Any
mismatch reads as None and the caller rebuilds (and checks the shapes, dtypes and
finiteness its own model needs). Writes are atomic (a temporary file in the same folder,
then a rename) and silently skipped when the folder is not writable.

Size. The folder holds at most :func:`size_limit` bytes (``$DEXQP_CACHE_MAX_MB``
megabytes, default :data:`DEFAULT_MAX_MB`): after each write the least recently used
entries (oldest modification time; a read refreshes it) are removed until the total
fits; an entry larger than the whole limit is not written. ``dexqp cache info`` and
``dexqp cache clear`` (:func:`cache_info`, :func:`clear_cache`) show and empty it.
Imports only numpy and the standard library.
"""

from __future__ import annotations

import hashlib
import io
import os
import re
import stat
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dexqp.errors import InputError

__all__ = [
    "DEFAULT_MAX_MB",
    "CacheInfo",
    "cache_directory",
    "cache_info",
    "cache_path",
    "clear_cache",
    "content_digest",
    "load_arrays",
    "save_arrays",
    "size_limit",
]

#: Default size bound of the cache folder [MB] (10^6 bytes). Measured entries: a mesh model
#: takes about 0.35 kB per face (7.1 MB for an icosphere of 20480 faces, 451 MB for one of
#: 1.3M), an object-model sample of 2000 points 0.3 MB, a contact bound 2 kB: 2000 MB keeps
#: the models of several meshes at the planning face budget of dexqp.geometry.mesh and
#: hundreds of typical ones.
DEFAULT_MAX_MB = 2000.0
#: the file names the cache writes: entries and the temporary files of atomic writes
_ENTRY = re.compile(r"^[a-z][a-z0-9-]*-[0-9a-f]{64}\.npz$")
_TEMP = re.compile(r"^\.[a-z][a-z0-9-]*-.*\.npz$")
#: names stored beside the arrays (not covered by the digest)
_META = ("format_version", "key", "digest")


def cache_directory() -> Path:
    """Directory of the on-disk cache: ``$DEXQP_CACHE_DIR`` or ``~/.cache/dexqp``."""
    env = os.environ.get("DEXQP_CACHE_DIR")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "dexqp"


def cache_path(kind: str, key: str) -> Path:
    """The file of model ``kind`` (e.g. "mesh") with content key ``key``."""
    return cache_directory() / f"{kind}-{key}.npz"


def size_limit() -> int:
    """The cache folder's size bound [bytes]: ``$DEXQP_CACHE_MAX_MB`` megabytes (a number
    >= 0; 0 disables writing), default :data:`DEFAULT_MAX_MB`."""
    env = os.environ.get("DEXQP_CACHE_MAX_MB")
    if env is None or not env.strip():
        return int(DEFAULT_MAX_MB * 1e6)
    try:
        mb = float(env)
    except ValueError:
        mb = float("nan")
    if not np.isfinite(mb) or mb < 0:
        raise InputError("DEXQP_CACHE_MAX_MB", "a number of megabytes >= 0", env)
    return int(mb * 1e6)


def content_digest(arrays: dict) -> str:
    """SHA-256 (hex) over ``arrays`` in name order: each name, dtype, shape and bytes."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}/{a.dtype.str}/{a.shape}/".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _regular_size(path: Path) -> int | None:
    """The size of ``path`` if it is a regular file (symbolic links followed), else None."""
    try:
        st = os.stat(path)
    except OSError:
        return None
    return st.st_size if stat.S_ISREG(st.st_mode) else None


def load_arrays(kind: str, key: str, version: int) -> dict[str, np.ndarray] | None:
    """Every array stored for (kind, key), or None if the file is missing, not a regular
    file, unreadable, holds another key or format version, or fails its digest."""
    path = cache_path(kind, key)
    if _regular_size(path) is None:
        return None
    try:
        # O_NONBLOCK: should a FIFO replace the file after the check, open() still returns
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
        with os.fdopen(fd, "rb") as fh:
            if not stat.S_ISREG(os.fstat(fh.fileno()).st_mode):
                return None
            content = fh.read()  # one read; zipfile on bytes in memory is the fastest
        with np.load(io.BytesIO(content), allow_pickle=False) as data:
            if int(data["format_version"]) != version or str(data["key"]) != key:
                return None
            arrays = {name: data[name] for name in data.files}
        del content
    except Exception:  # missing, unreadable or stale file: the caller rebuilds
        return None
    stored = str(arrays.pop("digest", ""))
    arrays.pop("format_version")
    arrays.pop("key")
    if stored != content_digest(arrays):
        return None
    try:
        os.utime(path)  # used now: the last to be evicted
    except OSError:
        pass
    arrays["format_version"] = np.int64(version)
    arrays["key"] = np.str_(key)
    return arrays


def save_arrays(kind: str, key: str, version: int, arrays: dict) -> bool:
    """Write ``arrays`` (names to arrays or scalars) for (kind, key) atomically, with their
    digest, then evict the least recently used entries beyond :func:`size_limit`; False
    when the cache folder is not writable or the entry alone exceeds the limit (nothing is
    written then)."""
    limit = size_limit()
    bad = [name for name in arrays if name in _META]
    if bad:
        raise ValueError(f"reserved cache array names: {bad}")
    arrays = {name: np.asarray(a) for name, a in arrays.items()}
    nbytes = sum(a.nbytes for a in arrays.values())
    if nbytes > limit:
        return False
    directory = cache_directory()
    target = cache_path(kind, key)
    try:
        directory.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{kind}-", suffix=".npz", dir=directory)
        try:
            with os.fdopen(fd, "wb") as fh:
                np.savez(
                    fh,
                    format_version=np.int64(version),
                    key=np.str_(key),
                    digest=np.str_(content_digest(arrays)),
                    **arrays,
                )
            os.replace(tmp, target)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    except OSError:
        return False
    _evict(directory, limit, keep=target)
    return True


def _entries(directory: Path) -> list[tuple[float, int, Path]]:
    """(modification time, size, path) of every regular cache entry in ``directory``."""
    out = []
    try:
        names = os.listdir(directory)
    except OSError:
        return out
    for name in names:
        if not _ENTRY.match(name):
            continue
        path = directory / name
        try:
            st = os.stat(path)
        except OSError:
            continue
        if stat.S_ISREG(st.st_mode):
            out.append((st.st_mtime, st.st_size, path))
    return out


def _evict(directory: Path, limit: int, keep: Path | None = None) -> int:
    """Remove the least recently used entries until the folder's entries total at most
    ``limit`` bytes (``keep``, the entry just written, last); the count removed."""
    entries = sorted(_entries(directory), key=lambda e: (e[2] == keep, e[0]))
    total = sum(size for _, size, _ in entries)
    removed = 0
    for _, size, path in entries:
        if total <= limit:
            break
        try:
            path.unlink()
        except OSError:
            continue
        total -= size
        removed += 1
    return removed


@dataclass(frozen=True)
class CacheInfo:
    """The cache folder: its path, entries per kind, total size [bytes] and limit [bytes]."""

    directory: Path
    entries: dict
    total_bytes: int
    limit_bytes: int

    @property
    def count(self) -> int:
        return sum(self.entries.values())

    def lines(self) -> list[str]:
        """What ``dexqp cache info`` prints."""
        kinds = ", ".join(f"{k} {n}" for k, n in sorted(self.entries.items())) or "none"
        return [
            f"cache folder {self.directory}",
            f"  entries: {self.count} ({kinds})",
            f"  total size: {self.total_bytes / 1e6:.1f} MB of {self.limit_bytes / 1e6:.0f} MB "
            "(DEXQP_CACHE_MAX_MB)",
        ]


def cache_info() -> CacheInfo:
    """The cache folder's entries (by kind, from their file names) and total size."""
    directory = cache_directory()
    kinds: dict[str, int] = {}
    total = 0
    for _, size, path in _entries(directory):
        kind = path.name[: -len(".npz") - 65]
        kinds[kind] = kinds.get(kind, 0) + 1
        total += size
    return CacheInfo(directory, kinds, total, size_limit())


def clear_cache() -> int:
    """Remove every cache entry (and leftover temporary file) of the folder; the count of
    entries removed. Other files in the folder are left alone."""
    directory = cache_directory()
    removed = 0
    try:
        names = os.listdir(directory)
    except OSError:
        return 0
    for name in names:
        entry = _ENTRY.match(name) is not None
        if not (entry or _TEMP.match(name)):
            continue
        path = directory / name
        if _regular_size(path) is None and not path.is_symlink():
            continue
        try:
            path.unlink()
        except OSError:
            continue
        removed += entry
    return removed
