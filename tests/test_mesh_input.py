"""Mesh input that used to crash or pass silently: unreadable files (random bytes,
truncated binary STL, non-UTF-8 OBJ), inconsistent winding without networkx."""

from __future__ import annotations

import struct

import numpy as np
import pytest
import trimesh

from dexqp.errors import InputError
from dexqp.geometry.mesh import MeshSurface, clear_memory_cache

R = 0.05  # [m]


@pytest.fixture(autouse=True)
def _private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("DEXQP_CACHE_DIR", str(tmp_path / "cache"))


@pytest.fixture
def no_optional_modules(monkeypatch):
    """The state after the README's install: neither networkx nor charset_normalizer (not
    dependencies of dexqp; trimesh imports them lazily or wraps their absence)."""
    monkeypatch.setitem(__import__("sys").modules, "charset_normalizer", None)
    monkeypatch.setitem(__import__("sys").modules, "networkx", None)
    missing = trimesh.exceptions.ExceptionWrapper(ImportError("No module named 'networkx'"))
    monkeypatch.setattr(trimesh.repair, "nx", missing)
    monkeypatch.setattr(trimesh.graph, "nx", missing)


def _ball():
    return trimesh.creation.icosphere(subdivisions=2, radius=R)


def _unreadable(path, match):
    with pytest.raises(InputError, match=match) as err:
        MeshSurface.from_file(path)
    text = str(err.value)
    assert err.value.key == "object.file" and str(path) in text
    assert "not a readable mesh" in text and "\n" not in text
    assert "charset_normalizer" not in text and "scene" not in text
    return text


@pytest.mark.parametrize("ext", ["stl", "obj", "ply", "glb"])
def test_random_bytes_are_not_a_readable_mesh(tmp_path, ext, no_optional_modules):
    path = tmp_path / f"noise.{ext}"
    path.write_bytes(np.random.default_rng(1).bytes(3000))
    _unreadable(path, "not a readable mesh")


def test_truncated_binary_stl_names_the_missing_bytes(tmp_path, no_optional_modules):
    path = tmp_path / "cut.stl"
    _ball().export(str(path))  # binary STL: 84-byte header, 50 bytes per triangle
    data = path.read_bytes()
    count = struct.unpack("<I", data[80:84])[0]
    assert len(data) == 84 + 50 * count
    path.write_bytes(data[: len(data) // 2])
    text = _unreadable(path, "not a readable mesh")
    assert f"{count} triangles" in text and str(84 + 50 * count) in text
    path.write_bytes(data[:40])
    _unreadable(path, "header")


def test_obj_that_is_not_utf8_text(tmp_path, no_optional_modules):
    path = tmp_path / "latin.obj"
    path.write_bytes(b"v 0 0 0\nv 1 0 0\nv 0 1 0\n# caf\xe9\nf 1 2 3\n")
    _unreadable(path, "UTF-8")


def test_ascii_stl_and_valid_files_still_load(tmp_path, no_optional_modules):
    ball = _ball()
    path = tmp_path / "ascii.stl"
    path.write_text(trimesh.exchange.stl.export_stl_ascii(ball))
    m = MeshSurface.from_file(path)
    assert m.watertight and len(m.faces) == len(ball.faces)


def _flipped_faces(faces: np.ndarray) -> np.ndarray:
    f = faces.copy()
    f[::3] = f[::3, ::-1]  # every third face wound the other way
    return f


def test_obj_with_flipped_faces_is_oriented_outward(tmp_path, no_optional_modules):
    ball = trimesh.creation.icosphere(subdivisions=3, radius=R)
    path = tmp_path / "flipped.obj"
    path.write_text(
        "".join(f"v {x:.17g} {y:.17g} {z:.17g}\n" for x, y, z in ball.vertices)
        + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in _flipped_faces(ball.faces))
    )
    clear_memory_cache()
    m = MeshSurface.from_file(path)
    assert m.watertight and len(m.faces) == len(ball.faces)
    centroids = m.vertices[m.faces].mean(axis=1)
    assert np.min(np.sum(m.face_normals * centroids, axis=1)) > 0  # every face outward
    radial = m.vertices / np.linalg.norm(m.vertices, axis=1, keepdims=True)
    assert np.min(np.sum(m.vertex_normals * radial, axis=1)) > 0.999
    assert np.isclose(m.mesh.volume, ball.volume, rtol=1e-12)  # volume > 0: outward


def test_two_pieces_with_mixed_winding(no_optional_modules):
    a = trimesh.creation.icosphere(subdivisions=2, radius=R)
    b = trimesh.creation.box(extents=[0.02, 0.02, 0.02])
    b.apply_translation([0.2, 0.0, 0.0])
    v = np.vstack([a.vertices, b.vertices])
    f = np.vstack([_flipped_faces(a.faces), _flipped_faces(b.faces)[:, ::-1] + len(a.vertices)])
    m = MeshSurface.from_arrays(v, f)
    split = m.mesh.split(only_watertight=False)
    assert len(split) == 2
    for part in split:
        assert part.is_winding_consistent and part.volume > 0


def test_open_mesh_with_flipped_faces_is_consistent(no_optional_modules):
    ball = trimesh.creation.icosphere(subdivisions=3, radius=R)
    keep = ball.triangles_center[:, 2] < 0.8 * R
    with pytest.warns(UserWarning):
        m = MeshSurface.from_arrays(ball.vertices, _flipped_faces(ball.faces[keep]))
    assert m.mesh.is_winding_consistent
    centroids = m.vertices[m.faces].mean(axis=1)
    assert np.min(np.sum(m.face_normals * centroids, axis=1)) > 0


def test_no_networkx_import_when_planning_a_mesh(tmp_path):
    """A fresh interpreter without networkx (an import hook refuses it) loads a mesh with
    inconsistent winding."""
    ball = trimesh.creation.icosphere(subdivisions=2, radius=R)
    path = tmp_path / "f.obj"
    trimesh.Trimesh(ball.vertices, _flipped_faces(ball.faces), process=False).export(str(path))
    code = (
        "import sys\n"
        "class Block:\n"
        "    def find_spec(self, name, *a):\n"
        "        if name.split('.')[0] in ('networkx', 'charset_normalizer'):\n"
        "            raise ImportError('No module named ' + repr(name))\n"
        "sys.meta_path.insert(0, Block())\n"
        "from dexqp.geometry.mesh import MeshSurface\n"
        f"m = MeshSurface.from_file({str(path)!r})\n"
        "print(m.watertight, len(m.faces))\n"
    )
    from conftest import run_python

    proc = run_python("-c", code, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["True", str(len(ball.faces))]


def _cyclic(faces: np.ndarray) -> set:
    """Faces as a set of oriented triangles (each rotated to start at its smallest index)."""
    k = np.argmin(faces, axis=1)
    rolled = np.stack([np.roll(f, -i) for f, i in zip(faces, k)])
    return set(map(tuple, rolled.tolist()))


def test_winding_repair_matches_trimesh_networkx_repair():
    """Against trimesh's networkx-based fix_winding (an independent BFS), where installed;
    face 0 keeps its winding, so ours is the original ball's."""
    pytest.importorskip("networkx")
    from dexqp.geometry.mesh import _consistent_winding

    ball = trimesh.creation.icosphere(subdivisions=3, radius=R)
    faces = ball.faces.copy()
    rng = np.random.default_rng(5)
    flip = rng.random(len(faces)) < 0.4
    flip[0] = False  # both keep face 0 as it is
    faces[flip] = faces[flip][:, ::-1]
    mixed = trimesh.Trimesh(ball.vertices, faces, process=False)
    assert not mixed.is_winding_consistent
    ours = _consistent_winding(faces, mixed.face_adjacency, mixed.face_adjacency_edges)
    trimesh.repair.fix_winding(mixed)  # consistent, from its own start face: either sign
    theirs = np.asarray(mixed.faces) if mixed.volume > 0 else np.asarray(mixed.faces)[:, ::-1]
    assert _cyclic(ours) == _cyclic(theirs) == _cyclic(ball.faces)
