"""The model cache (dexqp.cache): digests, sound shapes, special files, the size bound
and ``dexqp cache info|clear``."""

from __future__ import annotations

import os

import numpy as np
import pytest
import trimesh
from conftest import run_cli, run_python

from dexqp import cache
from dexqp.geometry.mesh import CACHE_FORMAT_VERSION, MeshSurface, clear_memory_cache
from dexqp.grasp import bounds as boundsmod
from dexqp.grasp import object_model

R = 0.05  # [m]


@pytest.fixture(autouse=True)
def _private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("DEXQP_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.delenv("DEXQP_CACHE_MAX_MB", raising=False)
    clear_memory_cache()


def _ball(seed: int) -> trimesh.Trimesh:
    tm = trimesh.creation.icosphere(subdivisions=2, radius=R)
    tm.vertices += np.random.default_rng(seed).normal(scale=1e-5, size=tm.vertices.shape)
    return tm


def _stored(key: str) -> dict:
    with np.load(cache.cache_path("mesh", key)) as data:
        return {name: np.array(data[name]) for name in data.files}


def _rewrite(key: str, arrays: dict) -> None:
    """Write ``arrays`` as the entry of ``key`` bypassing save_arrays (its digest kept)."""
    with open(cache.cache_path("mesh", key), "wb") as fh:
        np.savez(fh, **arrays)


def test_entry_with_the_right_key_but_negated_normals_is_rebuilt():
    tm = _ball(1)
    key = MeshSurface(tm).cache_key
    data = _stored(key)
    data["vertex_normals"] = -data["vertex_normals"]
    data["face_normals"] = -data["face_normals"]
    _rewrite(key, data)  # the right key, version and an old digest
    clear_memory_cache()
    m = MeshSurface(tm)
    assert m.cache_source == "built"
    radial = m.vertices / np.linalg.norm(m.vertices, axis=1, keepdims=True)
    assert np.min(np.sum(m.vertex_normals * radial, axis=1)) > 0.99
    clear_memory_cache()
    assert MeshSurface(tm).cache_source == "disk"  # the rebuilt entry replaced it


@pytest.mark.parametrize("damage", ["negated", "shape", "nan", "dtype", "index"])
def test_unsound_arrays_with_a_valid_digest_are_rebuilt(damage):
    """Content that passes the digest (written through save_arrays) but is not a model."""
    tm = _ball(2)
    key = MeshSurface(tm).cache_key
    data = _stored(key)
    for meta in ("format_version", "key", "digest"):
        data.pop(meta)
    if damage == "negated":
        data["vertex_normals"] = -data["vertex_normals"]
    elif damage == "shape":
        data["curvature"] = data["curvature"][:-1]
    elif damage == "nan":
        data["curvature"][0, 0, 0] = np.nan
    elif damage == "dtype":
        data["faces"] = data["faces"].astype(np.float64)
    else:
        data["faces"][0, 0] = len(data["vertices"])
    assert cache.save_arrays("mesh", key, CACHE_FORMAT_VERSION, data)
    assert cache.load_arrays("mesh", key, CACHE_FORMAT_VERSION) is not None  # digest holds
    clear_memory_cache()
    m = MeshSurface(tm)
    assert m.cache_source == "built"
    assert m.locate([0.0, 0.0, 2 * R]).normal[2] > 0.99


def test_digest_detects_any_changed_array(tmp_path):
    arrays = {"a": np.arange(6.0).reshape(2, 3), "b": np.int64(3)}
    assert cache.save_arrays("thing", "k" * 64, 1, arrays)
    back = cache.load_arrays("thing", "k" * 64, 1)
    assert np.array_equal(back["a"], arrays["a"]) and int(back["b"]) == 3
    d = cache.content_digest(arrays)
    assert d != cache.content_digest({"a": arrays["a"].reshape(3, 2), "b": np.int64(3)})
    assert d != cache.content_digest({"a": arrays["a"].astype(np.float32), "b": np.int64(3)})
    with open(cache.cache_path("thing", "k" * 64), "wb") as fh:
        np.savez(fh, format_version=np.int64(1), key=np.str_("k" * 64), **arrays)  # no digest
    assert cache.load_arrays("thing", "k" * 64, 1) is None


def test_object_model_and_bound_entries_are_checked():
    m = MeshSurface(_ball(3))
    key, _ = object_model._sample_key(m, 200, 0)
    object_model.ObjectModel.build(m, 200, 0)
    data = cache.load_arrays(object_model.CACHE_KIND, key, object_model.SAMPLING_VERSION)
    assert data is not None
    good = {k: v for k, v in data.items() if k not in ("format_version", "key")}
    bad = dict(good, spacing=np.float64(np.nan))
    cache.save_arrays(object_model.CACHE_KIND, key, object_model.SAMPLING_VERSION, bad)
    assert object_model._load_disk(key) is None
    bad = dict(good, normal=good["normal"][:, :2])
    cache.save_arrays(object_model.CACHE_KIND, key, object_model.SAMPLING_VERSION, bad)
    assert object_model._load_disk(key) is None
    good_bound = {
        "best": np.ones(12),
        "sampled": np.ones(12),
        "resolution": np.zeros(12),
        "cells": np.int64(3),
        "method": np.str_("x"),
        "time_s": np.float64(0.1),
    }
    assert boundsmod._bound_is_sound(good_bound, 12)
    assert not boundsmod._bound_is_sound(dict(good_bound, best=np.ones(11)), 12)
    assert not boundsmod._bound_is_sound(dict(good_bound, sampled=np.full(12, np.nan)), 12)


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs on this system")
def test_a_fifo_in_place_of_the_cache_file_does_not_hang(tmp_path):
    """In a fresh interpreter (a hang would be killed by the timeout): the FIFO is never
    opened, the model is built and written over it."""
    tm = _ball(4)
    key = MeshSurface(tm).cache_key
    path = cache.cache_path("mesh", key)
    path.unlink()
    os.mkfifo(path)
    code = (
        "import numpy as np, trimesh\n"
        "from dexqp.geometry.mesh import MeshSurface\n"
        "from dexqp.cache import load_arrays\n"
        f"assert load_arrays('mesh', {key!r}, 1) is None\n"
        "tm = trimesh.creation.icosphere(subdivisions=2, radius=0.05)\n"
        "tm.vertices += np.random.default_rng(4).normal(scale=1e-5, size=tm.vertices.shape)\n"
        "print(MeshSurface(tm).cache_source)\n"
    )
    env_dir = os.environ["DEXQP_CACHE_DIR"]
    proc = run_python(
        "-c", f"import os; os.environ['DEXQP_CACHE_DIR'] = {env_dir!r}\n" + code, timeout=60
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "built"
    assert path.is_file()  # the FIFO was replaced by the entry


def test_size_bound_evicts_the_least_recently_used(monkeypatch):
    entry = {"a": np.zeros(25_000)}  # 200 kB of data
    keys = [f"{i:064x}" for i in range(4)]
    for i, k in enumerate(keys[:3]):
        assert cache.save_arrays("blob", k, 1, entry)
        os.utime(cache.cache_path("blob", k), (1000.0 + i, 1000.0 + i))
    assert cache.load_arrays("blob", keys[0], 1) is not None  # the oldest, used now
    size = cache.cache_path("blob", keys[0]).stat().st_size
    monkeypatch.setenv("DEXQP_CACHE_MAX_MB", str(3.5 * size / 1e6))
    assert cache.save_arrays("blob", keys[3], 1, entry)  # 4 entries > 3.5: one goes
    left = sorted(p.name[5:-4] for p in cache.cache_directory().glob("blob-*.npz"))
    assert left == sorted([keys[0], keys[2], keys[3]])  # keys[1]: least recently used
    monkeypatch.setenv("DEXQP_CACHE_MAX_MB", str(0.5 * size / 1e6))
    assert not cache.save_arrays("blob", "f" * 64, 1, entry)  # larger than the whole bound
    assert not cache.cache_path("blob", "f" * 64).exists()
    monkeypatch.setenv("DEXQP_CACHE_MAX_MB", "lots")
    with pytest.raises(cache.InputError, match="DEXQP_CACHE_MAX_MB"):
        cache.save_arrays("blob", keys[0], 1, entry)


def test_cache_info_and_clear_commands(tmp_path):
    MeshSurface(_ball(5))
    MeshSurface(_ball(6))
    other = cache.cache_directory() / "notes.txt"
    other.write_text("not the cache's")
    info = cache.cache_info()
    assert info.entries == {"mesh": 2} and info.directory == cache.cache_directory()
    assert info.total_bytes == sum(
        p.stat().st_size for p in cache.cache_directory().glob("mesh-*.npz")
    )
    status, out, err = run_cli("cache", "info")
    assert status == 0, err
    assert str(cache.cache_directory()) in out and "entries: 2 (mesh 2)" in out
    assert f"{info.total_bytes / 1e6:.1f} MB" in out
    status, out, err = run_cli("cache", "clear")
    assert status == 0, err
    assert "removed 2 entries" in out
    assert not list(cache.cache_directory().glob("*.npz")) and other.is_file()
    status, out, _ = run_cli("cache", "info")
    assert "entries: 0" in out
