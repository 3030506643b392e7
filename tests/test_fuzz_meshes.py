"""Property-based tests of mesh files through the CLI, in process.

Valid meshes (boxes, icospheres, cylinders in STL, ASCII STL, OBJ, PLY and GLB) and the
same files damaged (truncated, bytes flipped or inserted, NaN or huge coordinates, faces
reversed or indexing past the vertices, emptied, random bytes): ``dexqp check`` and
``dexqp solve`` give a valid answer, or exit 1 or 2 with one line; a plan that finishes
writes a valid JSON; never a traceback.
"""

from __future__ import annotations

import itertools

from conftest import cli, strict_json
from fuzzing import (
    assert_cli_contract,
    examples,
    mesh_table,
    mutated_meshes,
    to_toml,
    valid_meshes,
)
from hypothesis import given

_counter = itertools.count()


def write_task(tmp_path, mesh) -> tuple:
    suffix, data = mesh
    n = next(_counter)
    mesh_path = tmp_path / f"mesh{n}.{suffix}"
    mesh_path.write_bytes(data)
    task = tmp_path / f"task{n}.toml"
    task.write_text(to_toml(mesh_table(mesh_path.name)), encoding="utf-8")
    return task, tmp_path / f"r{n}.json"


@examples(25)
@given(mesh=valid_meshes())
def test_valid_meshes_pass_check(tmp_path, mesh):
    task, _ = write_task(tmp_path, mesh)
    status, out, err = cli("check", task)
    assert status == 0, err
    assert out.splitlines()[0].endswith(": valid")


@examples(80)
@given(mesh=mutated_meshes())
def test_damaged_meshes_give_check_one_line(tmp_path, mesh):
    task, _ = write_task(tmp_path, mesh)
    assert_cli_contract(*cli("check", task))


@examples(25)
@given(mesh=mutated_meshes())
def test_damaged_meshes_solve_to_one_line_or_a_valid_json(tmp_path, mesh):
    task, out = write_task(tmp_path, mesh)
    status, stdout, err = cli("solve", task, "--json", out, "--quiet")
    assert_cli_contract(status, stdout, err, "solve")
    if status == 2:
        assert not out.exists()
    elif out.exists():
        assert strict_json(out.read_text(encoding="utf-8"))["schema"] == "dexqp.result/1"
