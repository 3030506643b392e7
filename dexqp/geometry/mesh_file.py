"""Reading mesh files: the bytes are checked before trimesh parses them.

trimesh's readers report a bad file in their own ways (a binary STL header error, then a
retry as text that needs the optional ``charset_normalizer``; "Not a ply file!"; a scene
without geometry), so every unreadable file is recognised here first and reported as one
line, ``object.file: expected a readable STL mesh in mesh file PATH (not a readable
mesh: WHAT)``. The checks, per format:

* STL: binary when the size is ``84 + 50 n`` bytes, ``n`` the triangle count stored at
  bytes 80-83 (little-endian uint32); otherwise it must be ASCII STL (UTF-8 text
  starting with ``solid``), else the message states the size a binary STL of ``n``
  triangles needs.
* OBJ: UTF-8 text (decoded in chunks, so the check holds no second copy of the file).
* PLY: an ASCII header ``ply`` ... ``end_header`` (the body may be binary).
* GLB: the magic ``glTF`` and a stored length equal to the file's size.

Imports only trimesh, numpy and the standard library.
"""

from __future__ import annotations

import codecs
import struct
from pathlib import Path

import trimesh

from dexqp.errors import InputError

__all__ = ["read_mesh_file", "unreadable"]

#: binary STL: 80-byte header, uint32 triangle count, 50 bytes per triangle
STL_HEADER, STL_TRIANGLE = 84, 50
#: bytes read at a time when checking that a text file is UTF-8
_CHUNK = 1 << 20
#: longest PLY header accepted [bytes]
_PLY_HEADER_MAX = 1 << 16


def unreadable(path: Path, ext: str, reason: str) -> InputError:
    """The one-line error of a mesh file that cannot be read: ``reason`` says why."""
    return InputError(
        "object.file",
        f"a readable {ext.upper()} mesh in mesh file {path} (not a readable mesh: {reason})",
    )


def _utf8_error(path: Path) -> str | None:
    """Where ``path`` stops being UTF-8 text ("byte 0x.. at offset k"), or None."""
    decoder = codecs.getincrementaldecoder("utf-8")()
    offset = 0
    with open(path, "rb") as fh:
        while True:
            chunk = fh.read(_CHUNK)
            try:
                decoder.decode(chunk, final=not chunk)
            except UnicodeDecodeError as exc:
                at = offset + exc.start
                bad = chunk[exc.start] if exc.start < len(chunk) else 0
                return f"not UTF-8 text (byte 0x{bad:02x} at offset {at})"
            if not chunk:
                return None
            offset += len(chunk)


def _check_stl(path: Path, size: int) -> str | None:
    with open(path, "rb") as fh:
        head = fh.read(STL_HEADER)
    if size >= STL_HEADER:
        count = struct.unpack("<I", head[80:84])[0]
        needed = STL_HEADER + STL_TRIANGLE * count
        if needed == size:
            return None  # binary STL
    if head.lstrip().lower().startswith(b"solid") and _utf8_error(path) is None:
        return None  # ASCII STL
    if size < STL_HEADER:
        return f"{size} bytes: shorter than the {STL_HEADER}-byte binary STL header, not ASCII STL"
    return (
        f"a binary STL of {count} triangles needs {needed} bytes, the file has {size}; "
        "not ASCII STL either"
    )


def _check_ply(path: Path) -> str | None:
    with open(path, "rb") as fh:
        head = fh.read(_PLY_HEADER_MAX)
    if not head.startswith(b"ply"):
        return "no PLY header (the file does not start with 'ply')"
    end = head.find(b"end_header")
    if end < 0:
        return f"no 'end_header' in the first {_PLY_HEADER_MAX} bytes"
    try:
        head[:end].decode("ascii")
    except UnicodeDecodeError as exc:
        return f"the PLY header is not ASCII text (byte at offset {exc.start})"
    return None


def _check_glb(path: Path, size: int) -> str | None:
    with open(path, "rb") as fh:
        head = fh.read(12)
    if len(head) < 12 or head[:4] != b"glTF":
        return "no glTF header (the file does not start with 'glTF')"
    length = struct.unpack("<I", head[8:12])[0]
    if length != size:
        return f"the GLB header gives {length} bytes, the file has {size}"
    return None


def check_mesh_bytes(path: Path, ext: str) -> str | None:
    """Why ``path`` cannot be a mesh of format ``ext`` (module docstring), or None."""
    size = path.stat().st_size
    if size == 0:
        return "the file is empty"
    if ext == "stl":
        return _check_stl(path, size)
    if ext == "obj":
        return _utf8_error(path)
    if ext == "ply":
        return _check_ply(path)
    if ext == "glb":
        return _check_glb(path, size)
    return None


def read_mesh_file(path: Path, ext: str):
    """``trimesh.load`` of ``path`` (format ``ext``, unprocessed: the arrays as written)
    after the checks of the module docstring; any failure is one :class:`InputError`
    (key ``object.file``)."""
    try:
        reason = check_mesh_bytes(path, ext)
    except OSError as exc:
        reason = f"cannot read it ({exc.strerror})"
    if reason is not None:
        raise unreadable(path, ext, reason)
    try:
        return trimesh.load(str(path), file_type=ext, process=False)
    except Exception as exc:  # a parser's own error: its first line, as the reason
        text = str(exc).splitlines()[0][:120] if str(exc) else type(exc).__name__
        raise unreadable(path, ext, text) from None


def as_trimesh(obj, file: str | None) -> trimesh.Trimesh:
    """A Trimesh from what :func:`read_mesh_file` returns: a Trimesh, or a Scene (its
    geometry concatenated, transforms applied); anything else is one InputError."""
    if isinstance(obj, trimesh.Scene):
        meshes = [g for g in obj.dump() if isinstance(g, trimesh.Trimesh)]
        if not meshes:
            if file is not None:
                raise unreadable(Path(file), Path(file).suffix.lstrip("."), "no triangle faces")
            raise InputError("object.file", "a mesh with triangle faces", "a scene without meshes")
        return trimesh.util.concatenate(meshes)
    if isinstance(obj, trimesh.Trimesh):
        return obj
    where = f" in mesh file {file}" if file is not None else ""
    raise InputError("object.file", f"a triangle mesh{where}", type(obj).__name__)


def read_triangle_mesh(path: Path) -> trimesh.Trimesh:
    """The triangle mesh of the file ``path`` as written (unprocessed), after the checks of
    :func:`read_mesh_file`: the one way dexqp reads a mesh file (planning and simulation)."""
    path = Path(path)
    return as_trimesh(read_mesh_file(path, path.suffix.lower().lstrip(".")), str(path))
