"""Mesh input that used to crash or pass silently: unreadable files (random bytes,
truncated binary STL, non-UTF-8 OBJ), inconsistent winding without networkx."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
import trimesh
from conftest import cli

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
        "            raise ModuleNotFoundError('No module named ' + repr(name), name=name)\n"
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


# ----------------------------------------------------------------------------- units, repairs


def _obj_text(vertices, faces) -> str:
    return "".join(f"v {x:.17g} {y:.17g} {z:.17g}\n" for x, y, z in vertices) + "".join(
        f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces
    )


def test_nan_vertex_names_the_mesh_vertices_not_the_centre_of_mass(tmp_path):
    ball = _ball()
    v = ball.vertices.copy()
    v[3] = [np.nan, 0.0, np.inf]
    path = tmp_path / "nan.obj"
    path.write_text(_obj_text(v, ball.faces))
    with pytest.raises(InputError) as err:
        MeshSurface.from_file(path)
    text = str(err.value)
    assert err.value.key == "object.file" and str(path) in text
    assert "finite vertex coordinates" in text and f"of the mesh's {len(v)} vertices" in text
    assert "vertex 3" in text and "center_of_mass" not in text
    with pytest.raises(InputError, match="object.vertices"):
        MeshSurface.from_arrays(v, ball.faces)


def _warnings_of(make):
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        m = make()
    return m, [str(w.message) for w in caught]


def test_a_mesh_in_millimetres_warns_and_suggests_scale():
    ball = trimesh.creation.icosphere(subdivisions=2, radius=45.0)  # 90 "m": millimetres
    m, shown = _warnings_of(lambda: MeshSurface(ball))
    assert len(m.warnings) == 1 and m.warnings[0] in shown
    assert "90 m across" in m.warnings[0] and "object.scale = 0.001" in m.warnings[0]
    m, _ = _warnings_of(lambda: MeshSurface(ball, scale=0.001))
    assert m.warnings == ()


def test_a_mesh_smaller_than_a_fingertip_warns():
    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.001)  # 2 mm across
    m, _ = _warnings_of(lambda: MeshSurface(ball))
    assert len(m.warnings) == 1 and "smaller than a fingertip" in m.warnings[0]
    assert "0.002 m across" in m.warnings[0] and "object.scale" in m.warnings[0]


def test_a_mesh_closed_by_the_cleaning_says_so_and_counts_dropped_faces():
    ball = _ball()
    extra = np.vstack([ball.faces, ball.faces[:2], [[0, 0, 1]]])  # 2 duplicates, 1 degenerate
    m, shown = _warnings_of(lambda: MeshSurface.from_arrays(ball.vertices, extra))
    assert m.watertight and len(m.faces) == len(ball.faces)
    dropped = [w for w in m.warnings if "faces dropped" in w]
    assert dropped == [f"the mesh: 3 of {len(extra)} faces dropped (duplicate or degenerate)"]
    closed = [w for w in m.warnings if "closed it" in w]
    assert len(closed) == 1 and "centre of mass is computed" in closed[0]
    assert set(m.warnings) <= set(shown)
    clear_memory_cache()  # the same notes from the disk cache
    again, _ = _warnings_of(lambda: MeshSurface.from_arrays(ball.vertices, extra))
    assert again.cache_source == "disk" and again.warnings == m.warnings
    clean, _ = _warnings_of(lambda: MeshSurface(ball))
    assert clean.warnings == ()


def test_open_mesh_with_bad_faces_and_a_given_centre_counts_them(tmp_path):
    from conftest import run_cli

    ball = trimesh.creation.icosphere(subdivisions=2, radius=R)
    keep = ball.triangles_center[:, 2] < 0.8 * R
    faces = np.vstack([ball.faces[keep], [[0, 0, 1], [2, 2, 2]]])
    (tmp_path / "open.obj").write_text(_obj_text(ball.vertices, faces))
    task = tmp_path / "t.toml"
    task.write_text(
        '[object]\ntype = "mesh"\nfile = "open.obj"\ncenter_of_mass = [0, 0, 0]\n'
        "[[sites]]\nstart = [0.05, 0, 0]\n[[sites]]\nstart = [-0.05, 0, 0]\n"
        '[planner]\nguidance = "off"\nmax_iterations = 3\n'
    )
    status, out, err = run_cli("solve", task, "--json", tmp_path / "r.json", "--quiet")
    assert status in (0, 1), err
    import json

    result = json.loads((tmp_path / "r.json").read_text())
    dropped = f"2 of {len(faces)} faces dropped (duplicate or degenerate)"
    assert any(dropped in w for w in result["warnings"])
    assert any("not watertight" in w for w in result["warnings"])
    assert result["model"]["center_of_mass_given"] is True
    lines = [ln for ln in err.splitlines() if ln.startswith("dexqp: warning:")]
    assert any(dropped in ln for ln in lines)


def test_centre_of_mass_computed_is_said_in_check_and_json(tmp_path):
    from conftest import run_cli

    _ball().export(str(tmp_path / "ball.stl"))
    task = tmp_path / "t.toml"
    task.write_text(
        '[object]\ntype = "mesh"\nfile = "ball.stl"\n'
        "[[sites]]\nstart = [0.05, 0, 0]\n[[sites]]\nstart = [-0.05, 0, 0]\n"
    )
    status, out, err = run_cli("check", task)
    assert status == 0, err
    assert "(computed)" in out and "warning" not in err


# ----------------------------------------------------------------------------- big meshes


def test_a_mesh_above_the_face_budget_is_decimated_and_says_so(monkeypatch, capsys):
    from dexqp.geometry import mesh as meshmod

    ball = trimesh.creation.icosphere(subdivisions=3, radius=R)  # 1280 faces
    monkeypatch.setattr(meshmod, "PROGRESS_AFTER_S", -1.0)  # every stage reported
    m, _ = _warnings_of(lambda: MeshSurface(ball, face_budget=400))
    assert 300 <= len(m.faces) <= 400 and m.watertight
    note = [w for w in m.warnings if "decimated" in w]
    assert note == [
        f"the mesh has 1280 faces, more than the planning budget of 400 (object.max_faces): "
        f"decimated to {len(m.faces)} faces"
    ]
    err = capsys.readouterr().err
    assert "dexqp: mesh model of the mesh (1280 faces): decimating 1280 faces to 400" in err
    assert "normals and curvature" in err
    # still the ball: on the sphere to the decimation's accuracy, outward, centre of mass 0
    r = np.linalg.norm(m.vertices, axis=1)
    assert np.all(np.abs(r - R) < 0.05 * R)  # 400 faces: coarse
    assert np.linalg.norm(m.default_center_of_mass()) < 5e-3 * R
    centroids = m.vertices[m.faces].mean(axis=1)
    assert np.min(np.sum(m.face_normals * centroids, axis=1)) > 0
    # the budget is part of the key; under it, the mesh is kept whole
    whole, _ = _warnings_of(lambda: MeshSurface(ball))
    assert len(whole.faces) == 1280 and whole.cache_key != m.cache_key
    assert not any("decimated" in w for w in whole.warnings)
    assert MeshSurface(ball, face_budget=5000).cache_key == whole.cache_key
    with pytest.raises(InputError, match="object.max_faces"):
        MeshSurface(ball, face_budget=2)


def test_max_faces_task_key(tmp_path):
    from conftest import run_cli

    trimesh.creation.icosphere(subdivisions=3, radius=R).export(str(tmp_path / "ball.stl"))
    base = '[object]\ntype = "mesh"\nfile = "ball.stl"\n'
    sites = "[[sites]]\nstart = [0.05, 0, 0]\n[[sites]]\nstart = [-0.05, 0, 0]\n"
    (tmp_path / "a.toml").write_text(base + "max_faces = 600\n" + sites)
    status, out, err = run_cli("check", tmp_path / "a.toml")
    assert status == 0, err
    import re

    faces = int(re.search(r"'faces': (\d+)", out).group(1))
    assert "decimated to" in err and 450 <= faces <= 600
    (tmp_path / "b.toml").write_text(base + "max_faces = 2.5\n" + sites)
    status, out, err = run_cli("check", tmp_path / "b.toml")
    assert status == 2 and err.count("\n") == 1 and "object.max_faces" in err


def _open_box_task(tmp_path, center_of_mass=None) -> Path:
    """A task on a box with one face pair removed (not watertight)."""
    box = trimesh.creation.box(extents=[0.06, 0.05, 0.04])
    box.update_faces(np.arange(len(box.faces)) >= 2)
    box.export(tmp_path / "open_box.stl")
    com = "" if center_of_mass is None else f"center_of_mass = {list(center_of_mass)}\n"
    task = tmp_path / "open_box.toml"
    task.write_text(
        '[object]\ntype = "mesh"\nfile = "open_box.stl"\n'
        + com
        + '[[sites]]\nname = "a"\nstart = [0.03, 0.0, 0.0]\n'
        + '[[sites]]\nname = "b"\nstart = [-0.03, 0.0, 0.0]\n'
    )
    return task


def test_an_open_mesh_without_a_centre_of_mass_is_one_error_line(tmp_path):
    """Bad input gives exactly one line: the mesh's "not watertight" warning, which
    the error itself explains, is not printed before it."""
    status, out, err = cli("check", _open_box_task(tmp_path))
    assert status == 2 and out == ""
    assert err.count("\n") == 1 and err.startswith("dexqp: error: ")
    assert "center_of_mass" in err


def test_an_open_mesh_with_a_centre_of_mass_passes_with_its_warning(tmp_path):
    status, out, err = cli("check", _open_box_task(tmp_path, [0.0, 0.0, 0.0]))
    assert status == 0, err
    assert "not watertight" in err and err.startswith("dexqp: warning: ")
