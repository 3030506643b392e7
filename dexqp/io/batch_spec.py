"""Batch specs (``dexqp batch SPEC.toml``): many objects, many grasps per object.

A spec is a task file (docs/taskfile.md) whose ``[object]`` and ``[[sites]]`` are
replaced by a ``[batch]`` table::

    [batch]
    objects = ["meshes/*.stl", "../meshes/egg.stl"]  # files or globs, relative to the spec
    grasps_per_object = 100                           # integer >= 1
    seed = 0                                          # integer >= 0
    sites = 4                                         # free sites with seeded random starts
    validate = false                                  # dexqp validate every grasp (when built)

    [task]                                            # every other task-file section
    robustness = 0.5                                  # applies to each grasp
    [planner]
    metrics_linf = "never"

Either ``batch.sites`` (a number of free sites) or a ``[hand]`` table (one site per
finger, and then the task file's ``[[sites]]`` may fix or place fingers) says what
grasps. An ``[object]`` table may give the mesh keys common to every object (``scale``,
``center_of_mass``, ``torque_scale``); ``type`` and ``file`` come from ``batch.objects``.
Every task section is read by the task-file parser
(:func:`dexqp.io.taskfile.problem_from_table`) with the object and the sites added:
:meth:`BatchSpec.task_table`.

Grasp seeds (docs/batch.md). Grasp ``i`` of an object whose file has SHA-256 ``H``
(32 bytes, read as eight big-endian 32-bit words ``w_0 .. w_7``) in a spec with seed
``S`` has the seed

    seed(S, H, i) = SeedSequence([S, w_0, ..., w_7, i]).generate_state(1, uint64)[0] >> 1

(numpy's ``SeedSequence``; the shift keeps it in SQLite's signed 64-bit INTEGER). The
file's content, not its name, enters the seed: moving or renaming an object keeps its
grasps. Its random start set is :func:`dexqp.planning.starts.random_starts` with the
generator ``numpy.random.default_rng(seed)``; with a hand the seed is the grasp's
``planner.seed`` (the approach search's lattice rotation).

Every problem is one line ``FILE: KEY: expected WHAT, got GOT`` (:class:`InputError`,
exit 2).
"""

from __future__ import annotations

import glob
import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dexqp.errors import InputError
from dexqp.io.taskfile import TOP_KEYS, _bool, _check_keys, _integer, read_table

#: keys of the [batch] table
BATCH_KEYS = {"objects", "grasps_per_object", "seed", "sites", "validate"}
#: keys an [object] table of a spec may hold (the mesh keys shared by every object)
OBJECT_KEYS = {"scale", "center_of_mass", "torque_scale"}
#: file suffixes a glob keeps (the mesh formats of dexqp.geometry.mesh)
MESH_SUFFIXES = (".stl", ".obj", ".ply", ".glb")
#: version of the seed formula and of what the settings hash covers; raised whenever a
#: default changes what a grasp becomes (2: planner.diversity "starts" and
#: task.min_epsilon "auto"; 3: task.hold "auto" and a mesh's fingertip_radius "auto"),
#: so that a store begun before is refused, not mixed
SPEC_FORMAT = 3


def grasp_seed(spec_seed: int, object_sha256: str, index: int) -> int:
    """The seed of grasp ``index`` of an object (module docstring): a 63-bit integer."""
    words = np.frombuffer(bytes.fromhex(object_sha256), dtype=">u4").tolist()
    state = np.random.SeedSequence([int(spec_seed), *words, int(index)]).generate_state(
        1, np.uint64
    )
    return int(state[0] >> np.uint64(1))


def file_sha256(path: Path) -> str:
    """SHA-256 (hex) of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@dataclass(frozen=True)
class BatchObject:
    """One object of a batch: ``name`` (its key in the store: the path relative to the
    spec's folder, POSIX separators), the file and the SHA-256 of its bytes."""

    name: str
    path: Path
    sha256: str


@dataclass(frozen=True)
class BatchSpec:
    """A validated spec (module docstring).

    Attributes:
        path: the spec file.
        objects: the objects, in the order of ``batch.objects`` (each pattern's matches
            sorted), each once.
        grasps_per_object: grasps planned per object (indices 0 .. n-1).
        seed: the spec seed S of :func:`grasp_seed`.
        sites: the number of free sites with random starts, or None with a ``[hand]``.
        validate: validate every grasp (``dexqp.validation``).
        task: the task sections (everything but ``[batch]``), as read.
    """

    path: Path
    objects: tuple[BatchObject, ...]
    grasps_per_object: int
    seed: int
    sites: int | None
    validate: bool
    task: dict

    @property
    def base_dir(self) -> Path:
        return self.path.resolve().parent

    @property
    def planned(self) -> int:
        """Grasps the spec asks for."""
        return len(self.objects) * self.grasps_per_object

    @property
    def settings_sha256(self) -> str:
        """SHA-256 of what makes a grasp (everything but the object list and the number of
        grasps per object, which may grow between runs): a store refuses another."""
        text = json.dumps(
            {
                "format": SPEC_FORMAT,
                "seed": self.seed,
                "sites": self.sites,
                "validate": self.validate,
                "task": self.task,
            },
            sort_keys=True,
        )
        return hashlib.sha256(text.encode()).hexdigest()

    def task_table(self, obj: BatchObject, starts=None) -> dict:
        """The task table of a grasp of ``obj``: the spec's sections, the object as a
        mesh, and the sites: free sites named ``site0 ..`` at ``starts`` ((n, 3) [m];
        the origin as a placeholder when None) or, with a hand, the spec's own."""
        table = {k: v for k, v in self.task.items() if k not in ("object", "sites")}
        table["object"] = {"type": "mesh", "file": str(obj.path), **self.task.get("object", {})}
        if self.sites is None:
            table["sites"] = self.task.get("sites", [])
        else:
            pts = np.zeros((self.sites, 3)) if starts is None else np.asarray(starts)
            table["sites"] = [
                {"name": f"site{i}", "start": [float(v) for v in p]} for i, p in enumerate(pts)
            ]
        return table


def _objects(patterns, base: Path) -> tuple[BatchObject, ...]:
    if isinstance(patterns, str):
        patterns = [patterns]
    if not isinstance(patterns, list) or not patterns:
        raise InputError("batch.objects", "a non-empty list of mesh files or globs", patterns)
    seen, out = set(), []
    for i, pattern in enumerate(patterns):
        key = f"batch.objects[{i}]"
        if not isinstance(pattern, str) or not pattern:
            raise InputError(key, "a mesh file or a glob (relative to the spec)", pattern)
        full = pattern if os.path.isabs(pattern) else str(base / pattern)
        if glob.has_magic(pattern):
            files = [
                Path(f)
                for f in sorted(glob.glob(full, recursive=True))
                if Path(f).is_file() and Path(f).suffix.lower() in MESH_SUFFIXES
            ]
            if not files:
                raise InputError(key, f"a glob that matches mesh files {MESH_SUFFIXES}", pattern)
        else:
            if not Path(full).is_file():
                raise InputError(key, "an existing mesh file (relative to the spec)", pattern)
            files = [Path(full)]
        for f in files:
            resolved = f.resolve()
            if resolved in seen:
                continue
            seen.add(resolved)
            name = Path(os.path.relpath(resolved, base)).as_posix()
            try:
                digest = file_sha256(resolved)
            except OSError as exc:
                raise InputError(key, f"a readable file ({exc.strerror})", name) from None
            out.append(BatchObject(name, resolved, digest))
    return tuple(out)


def _validation_available() -> bool:
    """Whether ``dexqp validate`` can run here: MuJoCo (the ``[sim]`` extra) importable."""
    import importlib.util

    try:
        return importlib.util.find_spec("mujoco") is not None
    except (ImportError, ValueError):
        return False


def spec_from_table(data: dict, path: Path) -> BatchSpec:
    """Validate a spec's table (read from ``path``) and build the :class:`BatchSpec`."""
    path = Path(path)
    try:
        return _spec(data, path)
    except InputError as exc:
        exc.with_file(str(path))
        raise


def _spec(data: dict, path: Path) -> BatchSpec:
    _check_keys(data, TOP_KEYS | {"batch"}, "")
    if "batch" not in data:
        raise InputError("batch", "a [batch] table (objects, grasps_per_object, ...)", None)
    batch = data["batch"]
    _check_keys(batch, BATCH_KEYS, "batch")
    base = path.resolve().parent
    if "objects" not in batch:
        raise InputError("batch.objects", "a list of mesh files or globs", None)
    objects = _objects(batch["objects"], base)
    count = _integer(batch.get("grasps_per_object", 1), "batch.grasps_per_object", 1)
    seed = _integer(batch.get("seed", 0), "batch.seed", 0)
    validate = _bool(batch.get("validate", False), "batch.validate")
    if validate and not _validation_available():
        raise InputError(
            "batch.validate",
            'false (dexqp validate needs MuJoCo: pip install "dexqp[sim]")',
            True,
        )
    obj = data.get("object", {})
    _check_keys(obj, OBJECT_KEYS, "object")
    if "hand" in data:
        if "sites" in batch:
            raise InputError(
                "batch.sites", "no value with a [hand] (one site per finger)", batch["sites"]
            )
        sites = None
    else:
        if "sites" not in batch:
            raise InputError("batch.sites", "a number of free sites >= 1 (or a [hand])", None)
        sites = _integer(batch["sites"], "batch.sites", 1)
        if "sites" in data:
            raise InputError(
                "sites",
                "no [[sites]] list without a [hand] (batch.sites is the number of free sites)",
                data["sites"],
            )
    task = {k: v for k, v in data.items() if k != "batch"}
    return BatchSpec(path, objects, count, seed, sites, validate, task)


def load_spec(path: str | os.PathLike) -> BatchSpec:
    """Read and validate a batch spec (TOML or JSON)."""
    path = Path(path)
    return spec_from_table(read_table(path), path)
