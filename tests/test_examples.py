"""The example scripts run as a user would run them and write what they promise."""

from __future__ import annotations

import sys

import pytest
from conftest import EXAMPLES, run_python


def run(*args, cwd=EXAMPLES):
    """An example script run as a user would: from the examples folder."""
    return run_python(*args, cwd=cwd)


@pytest.mark.parametrize("script", ["fig3_1.py", "fig3_2.py"])
def test_figure_scripts_write_pngs(tmp_path, script):
    pytest.importorskip("matplotlib")
    out = tmp_path / "fig.png"
    proc = run(EXAMPLES / script, out)
    assert proc.returncode == 0, proc.stderr
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "wrote" in proc.stdout


def test_python_api_example(tmp_path):
    pytest.importorskip("matplotlib")
    out = tmp_path / "hand.png"
    proc = run(EXAMPLES / "utah_mit_grasp.py", "--plot", out, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("converged")
    assert "force closure True" in proc.stdout
    assert out.stat().st_size > 1000


def test_shipped_mesh_is_what_make_meshes_writes(tmp_path):
    """examples/meshes/egg.stl is reproducible from examples/make_meshes.py."""
    import numpy as np
    import trimesh

    sys.path.insert(0, str(EXAMPLES))
    try:
        from make_meshes import egg
    finally:
        sys.path.pop(0)
    shipped = trimesh.load(EXAMPLES / "meshes" / "egg.stl")
    made = egg()
    assert len(shipped.faces) == len(made.faces)
    np.testing.assert_allclose(
        np.sort(shipped.vertices, axis=0), np.sort(made.vertices, axis=0), atol=1e-6
    )
