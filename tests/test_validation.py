"""dexqp validate (dexqp.validation): grasps that hold, grasps that do not, the simulated
object (primitives, hulls, convex decompositions, the site check), the JSON and the CLI.

Results are written here as dicts of the dexqp.result/1 keys validate reads, so that every
case is an analytic one (sites on a sphere, a box, an L-shaped prism)."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest
import trimesh
from conftest import ROOT, run_cli

from dexqp.errors import InputError
from dexqp.grasp.internal_forces import tangent_frames

mujoco = pytest.importorskip("mujoco")

from dexqp.validation import validate  # noqa: E402
from dexqp.validation.protocol import DIRECTIONS, DirectionOutcome  # noqa: E402
from dexqp.validation.sim_object import SITE_TOLERANCE, check_sites, sim_object  # noqa: E402

R = 0.03  # sphere radius [m]


def result_dict(positions, normals, mu, obj, mass=None, center=(0.0, 0.0, 0.0)) -> dict:
    """The keys of a dexqp.result/1 that validate reads."""
    n = np.asarray(normals, dtype=float)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    t1, t2 = tangent_frames(n)
    return {
        "schema": "dexqp.result/1",
        "model": {
            "friction": mu,
            "torsional_friction": 0.0,
            "cone_edges": 4,
            "center_of_mass": list(center),
            "torque_scale": 0.03,
        },
        "object": obj,
        "hand": None,
        "load": None if mass is None else {"mass": mass, "gravity_direction": [0, 0, -1]},
        "sites": [
            {
                "name": f"s{i}",
                "position": list(map(float, p)),
                "normal": list(map(float, q)),
                "tangents": [list(a), list(b)],
            }
            for i, (p, q, a, b) in enumerate(zip(positions, n, t1, t2))
        ],
    }


def sphere_result(azimuth_deg, mu, elevation_deg=0.0) -> dict:
    a, e = np.broadcast_arrays(np.radians(azimuth_deg), np.radians(elevation_deg))
    n = np.column_stack([np.cos(a) * np.cos(e), np.sin(a) * np.cos(e), np.sin(e)])
    return result_dict(R * n, n, mu, {"kind": "sphere", "radius": R, "center": [0, 0, 0]})


def held_by_direction(v) -> dict:
    return {d.direction: d.held for d in v.directions}


# ------------------------------------------------------------------ holds, and fails


def test_antipodal_pair_holds_at_mu_half():
    """Friction 2 mu grip = 3 N > m g = 1.47 N in every lateral direction."""
    v = validate(sphere_result([0.0, 180.0], 0.5))
    assert v.held and v.held_count == 6, v.reason
    assert v.penetration_m < 1e-3
    assert v.settle_drift_m < 1e-3
    # the peak contact force is about the grip: 3 N squeeze plus what the push adds
    assert 3.0 <= v.max_contact_force < 3.0 + 9.81 * 0.15
    assert v.disturbance == pytest.approx(0.15 * 9.81)  # the stated default mass
    data = json.loads(json.dumps(v.to_json(), allow_nan=False))
    assert data["schema"] == "dexqp.validation/1" and data["held"] is True
    assert [d["direction"] for d in data["directions"]] == [n for n, _ in DIRECTIONS]
    for key in ("grip_force", "disturbance", "penetration_m", "max_contact_force", "engine"):
        assert key in data
    assert data["engine"] == {"name": "mujoco", "version": mujoco.__version__}


def test_the_squeeze_at_rest_is_the_planned_one_once_the_servos_are_rebased():
    """At rest the object of a symmetric antipodal pair stays put and each fingertip sinks
    into it by the contact's penetration d. Without the re-base its servo pushes
    kp (f / kp - d) = |f| - kp d along the normal; re-based on where the fingertip sits,
    the planned |f|. Measured on MuJoCo's contacts (the realised squeeze), at the site
    (its contact point within the penetration of it), along the planned normal."""
    from dexqp.validation.effectors import Fingertips
    from dexqp.validation.protocol import ProtocolSettings
    from dexqp.validation.realised import OFFSET_TOLERANCE

    grip = 3.0
    result = sphere_result([0.0, 180.0], 0.5)
    plain = validate(result, grip=grip, protocol=ProtocolSettings(rebase_s=()))
    rebased = validate(result, grip=grip)
    expected = Fingertips.KP * plain.penetration_m / grip  # the relative shortfall
    assert 0.05 < expected < 0.5  # the give is not negligible at kp = 2000 N/m
    for v, shortfall, tol in ((plain, expected, 0.05 * expected), (rebased, 0.0, 0.01)):
        rest = v.rest
        assert rest.as_planned and [s.site for s in rest.sites] == ["s0", "s1"]
        assert rest.other == {}
        for s in rest.sites:
            assert s.contacts == 1
            assert s.offset_m < v.penetration_m + v.settle_drift_m < OFFSET_TOLERANCE
            assert s.normal_deviation_deg < 0.5
            assert np.linalg.norm(s.planned_force) == pytest.approx(grip, rel=1e-6)
            assert abs(s.force_error - shortfall) < tol
            assert np.linalg.norm(s.force) == pytest.approx(grip * (1 - shortfall), abs=3 * tol)
    data = json.loads(json.dumps(rebased.to_json(), allow_nan=False))
    assert data["rest"]["as_planned"] is True and len(data["rest"]["sites"]) == 2
    assert data["protocol"]["rebase_s"] == [0.1, 0.2]
    from dexqp.io.validate import single_report

    line = next(x for x in single_report(rebased).splitlines() if "at rest:" in x)
    assert "from their sites" in line and "NOT the planned grasp" not in line


def test_antipodal_pair_slips_laterally_at_mu_tenth():
    """Friction 2 mu grip = 0.6 N < m g: lateral pushes win; along the pair it holds."""
    v = validate(sphere_result([0.0, 180.0], 0.1))
    assert not v.held
    assert held_by_direction(v) == {
        "+x": True,
        "-x": True,
        "+y": False,
        "-y": False,
        "+z": False,
        "-z": False,
    }
    lateral = [d for d in v.directions if d.direction[1] in "yz"]
    assert all(d.displacement_m > 0.02 for d in lateral)
    assert "slipped under" in v.reason


@pytest.mark.parametrize(
    "azimuths, elevation",
    [([0.0], 0.0), ([0.0, 40.0], 0.0), ([0.0, 120.0, 240.0], 50.0)],
    ids=["single contact", "two on one side", "three in a hemisphere"],
)
def test_grasps_without_internal_forces_do_not_hold(azimuths, elevation):
    v = validate(sphere_result(azimuths, 0.5, elevation))
    assert not v.held
    assert v.internal_forces["status"] == "none"
    assert v.reason.startswith("no internal force")
    assert v.held_count < 6  # the normal pushes were simulated and failed too
    json.dumps(v.to_json(), allow_nan=False)


def test_the_mass_of_the_load_sets_the_disturbance():
    data = sphere_result([0.0, 180.0], 0.5)
    data["load"] = {"mass": 0.05, "gravity_direction": [0, 0, -1]}
    v = validate(data)
    assert v.disturbance == pytest.approx(0.05 * 9.81)
    assert v.object["mass_source"] == "load"


def test_an_unstable_simulation_is_not_held_and_writes_no_nan(monkeypatch):
    from dexqp.validation import effectors

    def wild(self, model, data, squeeze):  # MuJoCo flags this control as unstable
        data.ctrl[self._actuators] = 1e30

    monkeypatch.setattr(effectors.Fingertips, "control", wild)
    v = validate(sphere_result([0.0, 180.0], 0.5))
    assert not v.held and "diverged" in v.reason
    assert "MuJoCo: Nan, Inf or huge value in CTRL" in v.reason  # its warning, caught
    out = json.loads(json.dumps(v.to_json(), allow_nan=False))
    assert out["directions"][0]["displacement_m"] is None
    assert DirectionOutcome("+x", False, float("nan"), 1.0).to_json()["displacement_m"] is None


# ------------------------------------------------------------------ the simulated object


def box_mesh(tmp_path, extents=(0.04, 0.06, 0.08)):
    path = tmp_path / "box.stl"
    trimesh.creation.box(extents).export(path)
    return path


def l_prism(a=0.06, w=0.02, h=0.02) -> trimesh.Trimesh:
    """An L-shaped prism (not convex: volume / hull volume = 0.71): the polygon
    (0,0) (a,0) (a,w) (w,w) (w,a) (0,a) extruded by h along z."""
    poly = np.array([(0, 0), (a, 0), (a, w), (w, w), (w, a), (0, a)], dtype=float)
    k = len(poly)
    v = np.vstack([np.c_[poly, np.zeros(k)], np.c_[poly, np.full(k, h)]])
    fan = [(0, i, i + 1) for i in range(1, k - 1)]
    faces = [(k + i, k + j, k + m) for i, j, m in fan] + [(i, m, j) for i, j, m in fan]
    for i in range(k):
        j = (i + 1) % k
        faces += [(i, j, k + j), (i, k + j, k + i)]
    return trimesh.Trimesh(v, faces, process=True)


def mesh_block(path) -> dict:
    return {"kind": "mesh", "file": str(path), "scale": 1.0}


def test_a_convex_mesh_is_its_hull_with_the_box_inertia(tmp_path):
    a, b, c = 0.04, 0.06, 0.08
    data = result_dict(np.zeros((0, 3)), np.zeros((0, 3)), 0.5, mesh_block(box_mesh(tmp_path)))
    obj = sim_object(data)
    assert obj.shape == "hull" and len(obj.parts) == 1
    m = obj.mass
    expected = m / 12.0 * np.diag([b * b + c * c, a * a + c * c, a * a + b * b])
    np.testing.assert_allclose(obj.inertia, expected, rtol=1e-6, atol=1e-12)  # STL: float32
    # signed distance: on a face 0, 1 cm out +1 cm, at the centre minus the half-width
    d = obj.site_distances([[a / 2, 0, 0], [a / 2 + 0.01, 0, 0], [0, 0, 0]])
    np.testing.assert_allclose(d, [0.0, 0.01, -a / 2], atol=1e-8)


def test_a_box_squeezed_across_its_faces_holds(tmp_path):
    p = np.array([[0.02, 0.0, 0.0], [-0.02, 0.0, 0.0]])
    data = result_dict(p, [[1, 0, 0], [-1, 0, 0]], 0.5, mesh_block(box_mesh(tmp_path)))
    v = validate(data)
    assert v.held, v.reason
    assert v.object["shape"] == "hull"


def test_parallel_axis_moves_the_sphere_inertia_to_the_planner_s_centre():
    data = sphere_result([0.0, 180.0], 0.5)
    data["model"]["center_of_mass"] = [0.0, 0.0, 0.01]
    obj = sim_object(data)
    m, d = obj.mass, 0.01
    expected = 0.4 * m * R**2 * np.eye(3) + m * d * d * np.diag([1.0, 1.0, 0.0])
    np.testing.assert_allclose(obj.inertia, expected, rtol=1e-12)


def test_a_non_convex_mesh_is_decomposed_once_and_read_from_the_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("DEXQP_CACHE_DIR", str(tmp_path / "cache"))
    path = tmp_path / "l.stl"
    shape = l_prism()
    shape.export(path)
    assert shape.volume < 0.99 * shape.convex_hull.volume
    # sites across the long arm: on the faces y = 0 and y = w at x = 0.05
    p = np.array([[0.05, 0.0, 0.01], [0.05, 0.02, 0.01]])
    data = result_dict(p, [[0, -1, 0], [0, 1, 0]], 0.5, mesh_block(path), center=(0.02, 0.02, 0.01))
    # "auto" simulates a small non-convex mesh as its facets, a large one decomposed
    auto = sim_object(data)
    assert auto.shape == "facets" and len(auto.parts) == len(shape.faces)
    first = sim_object(data, collision="decomposition")
    assert first.shape == "decomposition" and len(first.parts) >= 2
    assert first.cache_source == "built"
    second = sim_object(data, collision="decomposition")
    assert second.cache_source == "disk" and len(second.parts) == len(first.parts)
    for p1, p2 in zip(first.parts, second.parts):
        np.testing.assert_array_equal(p1.vertices, p2.vertices)
    # the decomposition keeps the notch: the inner corner's neighbourhood is outside
    assert first.site_distances([[0.04, 0.04, 0.01]])[0] > 0.005
    np.testing.assert_allclose(check_sites(first, p, ["s0", "s1"]), 0.0, atol=SITE_TOLERANCE)
    v = validate(data, collision="decomposition")  # the decomposition simulates
    assert v.object["shape"] == "decomposition" and v.object["cache_source"] == "disk"
    json.dumps(v.to_json(), allow_nan=False)


def test_a_site_a_centimetre_off_the_mesh_is_refused(tmp_path):
    p = np.array([[0.03, 0.0, 0.0], [-0.02, 0.0, 0.0]])  # the first 1 cm off the face
    data = result_dict(p, [[1, 0, 0], [-1, 0, 0]], 0.5, mesh_block(box_mesh(tmp_path)))
    with pytest.raises(InputError, match=r"sites\[0\].*'s0' lies \+10\.00 mm"):
        validate(data)


@pytest.mark.parametrize(
    "change, key",
    [
        (lambda d: d.update(schema="dexqp.compare/1"), "schema"),
        (lambda d: d.pop("sites"), "sites"),
        (lambda d: d["model"].update(friction="a lot"), "model.friction"),
        (lambda d: d["object"].update(kind="cube"), "object.kind"),
        (lambda d: d["model"].update(center_of_mass=[0, 0]), "model.center_of_mass"),
        (lambda d: d["object"].update(radius=None), "object.radius"),
    ],
)
def test_bad_results_are_input_errors_naming_the_key(change, key):
    data = sphere_result([0.0, 180.0], 0.5)
    change(data)
    with pytest.raises(InputError, match=key.replace(".", r"\.")):
        validate(data)


def test_an_infinite_cylinder_is_a_finite_one_past_the_sites():
    n = np.array([[1.0, 0, 0], [-1.0, 0, 0]])
    obj = {"kind": "infinite_cylinder", "radius": R, "center": [0, 0, 0], "axis": [0, 0, 1]}
    p = R * n + np.array([0, 0, 0.02])
    shape = sim_object(result_dict(p, n, 0.5, obj))
    assert shape.shape == "finite cylinder"
    assert shape.parts[0].size == pytest.approx((R, 0.02 + 0.03))


def test_hand_mode_needs_a_hand_and_says_what_is_missing(monkeypatch):
    data = sphere_result([0.0, 180.0], 0.5)
    with pytest.raises(InputError, match="hand"):
        validate(data, mode="hand")
    data["hand"] = {"urdf": "x.urdf", "q": []}
    with pytest.raises(InputError, match="hand") as info:
        validate(data)  # the default mode with a hand block: a malformed one is refused
    assert "\n" not in str(info.value)


def test_hand_mode_runs_the_planned_hand_and_judges_the_settling(tmp_path):
    """The Utah/MIT sphere example, validated in its default (hand) mode: six directions
    with finite numbers, and a grasp that moved more than the settle limit while
    squeezing is never reported as held (whatever the six pushes do)."""
    from dexqp import load_task, plan
    from dexqp.validation.protocol import ProtocolSettings

    task = ROOT / "examples" / "tasks" / "utah_mit_sphere.toml"
    result = plan(load_task(task)).to_json()
    v = validate(result)
    assert v.mode == "hand" and len(v.directions) == 6
    assert all(np.isfinite([d.displacement_m, d.rotation_deg]).all() for d in v.directions)
    limits = ProtocolSettings()
    moved = (
        v.settle_drift_m >= limits.max_settle_displacement
        or v.settle_rotation_deg >= limits.max_settle_rotation_deg
    )
    if moved:
        assert not v.held and "while the grip settled" in v.reason
    assert v.to_json()["mode"] == "hand"


def test_missing_mujoco_is_one_line_naming_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "mujoco", None)
    with pytest.raises(InputError, match=r'pip install "dexqp\[sim\]"'):
        validate(sphere_result([0.0, 180.0], 0.5))


# ------------------------------------------------------------------ the command line


def test_cli_one_result_many_results_and_the_exit_statuses(tmp_path):
    good, bad = tmp_path / "runs" / "good.json", tmp_path / "runs" / "slips.json"
    good.parent.mkdir()
    good.write_text(json.dumps(sphere_result([0.0, 180.0], 0.5)))
    bad.write_text(json.dumps(sphere_result([0.0, 180.0], 0.1)))
    (tmp_path / "runs" / "other.json").write_text('{"schema": "dexqp.compare/1"}')

    plot = tmp_path / "one.png"
    status, out, err = run_cli("validate", good, "--json", tmp_path / "one.json", "--plot", plot)
    assert status == 0, err
    assert plot.stat().st_size > 10_000  # the trajectories were drawn
    assert "HELD 6/6" in out and "+x" in out
    one = json.loads((tmp_path / "one.json").read_text())
    assert one["schema"] == "dexqp.validation/1" and one["result"] == str(good)

    status, out, err = run_cli("validate", bad)
    assert status == 1 and "NOT HELD 2/6" in out

    status, out, err = run_cli("validate", tmp_path / "runs", "--json", tmp_path / "b.json")
    assert status == 1, err
    assert "2 results: 1 held 6/6, 1 failed, 0 refused" in out
    assert "1 non-result JSON file(s) skipped" in out
    batch = json.loads((tmp_path / "b.json").read_text())
    assert batch["schema"] == "dexqp.validation_batch/1"
    assert (batch["held"], batch["total"]) == (1, 2)
    assert [r["held"] for r in batch["results"]] == [True, False]  # good.json, slips.json

    status, out, err = run_cli("validate", tmp_path / "runs" / "other.json")
    assert status == 2 and "Traceback" not in err
    assert err.count("\n") == 1 and "other.json: schema" in err


def test_the_squeeze_follows_the_mesh_faces_and_the_deviation_is_reported(tmp_path):
    """Planned normals tilted 30 degrees off the box's faces: the squeeze is along the
    faces' normals (an antipodal pair: pure normal pushes), the deviation is 30 degrees."""
    tilt = np.radians(30.0)
    p = np.array([[0.02, 0.0, 0.0], [-0.02, 0.0, 0.0]])
    n = np.array([[np.cos(tilt), 0.0, np.sin(tilt)], [-np.cos(tilt), 0.0, np.sin(tilt)]])
    data = result_dict(p, n, 0.5, mesh_block(box_mesh(tmp_path)))
    v = validate(data)
    np.testing.assert_allclose(v.normal_deviation_deg, 30.0, atol=1e-6)
    np.testing.assert_allclose(v.internal_forces["forces"], [[-3, 0, 0], [3, 0, 0]], atol=1e-6)
    assert v.held and v.normals == "surface"
    # along the planned normals -n_i points 30 deg below the line of the pair, beyond the
    # 26.6 deg cone of mu 0.5: no internal force, and the normal pushes do not hold
    planned = validate(data, normals="planned")
    assert planned.internal_forces["status"] == "none" and not planned.held


def test_a_result_file_is_read_by_the_one_document_reader(tmp_path):
    """validate reads result files through dexqp.documents (duplicate keys, binary files
    and deep nesting are one-line errors, as for dexqp metrics)."""
    dup = tmp_path / "dup.json"
    dup.write_text('{"schema": "dexqp.result/1", "schema": "dexqp.result/1"}')
    with pytest.raises(InputError, match="duplicate key"):
        validate(dup)
    binary = tmp_path / "bin.json"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00")
    with pytest.raises(InputError, match="binary"):
        validate(binary)


def test_a_results_mesh_file_is_read_by_the_planners_checked_reader(tmp_path):
    """A result whose mesh file was replaced by random bytes: one line naming the file
    (dexqp.geometry.mesh_file, the reader the planner uses), no traceback."""
    bad = tmp_path / "object.stl"
    bad.write_bytes(np.random.default_rng(0).bytes(999))
    data = sphere_result([0.0, 180.0], 0.5)
    data["object"] = {"kind": "mesh", "file": str(bad), "scale": 1.0}
    with pytest.raises(InputError, match="not a readable mesh") as info:
        validate(data)
    assert "\n" not in str(info.value) and "object.stl" in str(info.value)
