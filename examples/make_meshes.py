"""Write the meshes the examples ship (examples/meshes/), from trimesh.creation.

    python examples/make_meshes.py

``egg.stl``: an icosphere (subdivision 3, 642 vertices) stretched to semi-axes
45 x 36 x 32 mm and made egg-shaped by widening its +x half (y and z scaled
by 1 + 0.15 x / 0.045), so that no two principal curvatures are equal and the surface
has no symmetry the planner could lean on.

``../batch/capsule.stl`` (the batch example's second object): a capsule of radius 18 mm
and cylinder length 40 mm (trimesh.creation.capsule, 16 x 16 segments).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

OUT = Path(__file__).resolve().parent / "meshes"
BATCH = Path(__file__).resolve().parent / "batch"


def egg() -> trimesh.Trimesh:
    m = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    v = m.vertices * np.array([0.045, 0.036, 0.032])  # [m]
    v[:, 1:] *= 1.0 + 0.15 * v[:, :1] / 0.045
    return trimesh.Trimesh(v, m.faces, process=True)


def capsule() -> trimesh.Trimesh:
    return trimesh.creation.capsule(height=0.04, radius=0.018, count=[16, 16])


if __name__ == "__main__":
    OUT.mkdir(exist_ok=True)
    mesh = egg()
    assert mesh.is_watertight
    mesh.export(OUT / "egg.stl")
    print(
        f"wrote {OUT / 'egg.stl'}: {len(mesh.vertices)} vertices, {len(mesh.faces)} faces, "
        f"centre of mass {np.round(mesh.center_mass, 5).tolist()} m"
    )
    cap = capsule()
    assert cap.is_watertight
    cap.export(BATCH / "capsule.stl")
    print(f"wrote {BATCH / 'capsule.stl'}: {len(cap.vertices)} vertices, {len(cap.faces)} faces")
