"""dexqp.hand.clearance: pad orientation and link clearance, their rows against finite
differences, the constrained IK, the seating, the step terms and the result block."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from dexqp.errors import InputError
from dexqp.geometry.analytic import Sphere
from dexqp.hand.clearance import (
    PAD_LENGTH,
    ClearanceSettings,
    HandClearance,
    box_signed_distance,
    pad_normals,
    seat_hand,
    signed_distance,
    sphere_kinematics,
    spheres,
)
from dexqp.hand.ik import solve_ik
from dexqp.hand.model import HandDescription, utah_mit_hand

#: the sphere the Utah/MIT hand reaches with its palm at the origin (the URDF README)
CENTRE = np.array([0.09, -0.01, 0.07])
RADIUS = 0.035
FLEX = {f"{d}_flex{k}": 0.6 for d in ("index", "middle", "ring") for k in (1, 2, 3)}


@pytest.fixture(scope="module")
def hand():
    return utah_mit_hand()


def _q(hand, joints=None):
    return hand.configuration((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), joints or FLEX)


def test_sphere_cover_contains_the_collision_shapes(hand):
    cover = spheres(hand, 5e-4)
    # every cylinder's axis is covered end to end, spacing <= 2 sqrt(r^2 - (r - dip)^2)
    for name in ("index_proximal_0", "thumb_medial_0"):
        rows = [i for i, n in enumerate(cover.link) if n == name]
        c = cover.centre[rows]
        step = np.linalg.norm(np.diff(c, axis=0), axis=1)
        assert step.max() <= 2 * math.sqrt(0.01**2 - (0.01 - 5e-4) ** 2) + 1e-12
    prox = [i for i, n in enumerate(cover.link) if n == "index_proximal_0"]
    span = cover.centre[prox][:, 0]
    assert span.min() == pytest.approx(0.0, abs=1e-9) and span.max() == pytest.approx(0.05)
    assert set(cover.digit[prox]) == {0} and set(cover.depth[prox]) == {1}
    assert "palm_0" not in cover.link  # boxes are kept whole


def test_box_signed_distance_is_exact():
    half = np.array([0.05, 0.045, 0.015])
    pts = np.array([[0.0, 0.0, 0.02], [0.0, 0.0, 0.01], [0.06, 0.05, 0.0], [0.0, 0.0, 0.0]])
    d, g = box_signed_distance(half, pts)
    np.testing.assert_allclose(d, [0.005, -0.005, math.hypot(0.01, 0.005), -0.015])
    np.testing.assert_allclose(g[0], [0, 0, 1])
    np.testing.assert_allclose(g[2], np.array([0.01, 0.005, 0]) / math.hypot(0.01, 0.005))


def test_signed_distance_of_a_sphere():
    s = Sphere(RADIUS, CENTRE)
    x = CENTRE + np.array([[0.05, 0, 0], [0, 0.01, 0], [0, 0, -0.035]])
    d, g = signed_distance(s, x)
    np.testing.assert_allclose(d, [0.015, -0.025, 0.0], atol=1e-12)
    np.testing.assert_allclose(g, [[1, 0, 0], [0, 1, 0], [0, 0, -1]], atol=1e-12)


def _fd_check(hand, cons, q, atol=1e-7):
    """Every row's Jacobian against central differences of its part's values."""
    rows = cons.rows(q)
    assert rows.values.size
    rng = np.random.default_rng(3)
    dq = rng.normal(size=hand.nv) * np.r_[np.full(3, 0.01), np.ones(hand.nv - 3)]
    eps = 1e-6
    plus = cons.values(hand.integrate(q, eps * dq))
    minus = cons.values(hand.integrate(q, -eps * dq))
    fd = np.array(
        [
            (plus[p][1][i] - minus[p][1][i]) / (2 * eps)
            for p, i in zip(rows.part, rows.index, strict=True)
        ]
    )
    np.testing.assert_allclose(rows.jacobian @ dq, fd, atol=atol, rtol=1e-4)
    return rows


def test_rows_match_finite_differences(hand):
    q = _q(hand)
    # a sphere the fingers pass through, and one under the palm: every kind of row
    for surface in (Sphere(RADIUS, CENTRE), Sphere(0.03, [0.0, 0.0, 0.035])):
        normals = np.tile([0.0, 0.0, 1.0], (4, 1))
        cons = HandClearance(
            hand, surface, hand.finger_names, normals, ClearanceSettings(activation=1.0)
        )
        rows = _fd_check(hand, cons, q)
        assert {"pad", "object", "self"} <= set(rows.kinds)


def test_pad_normal_and_its_rows(hand):
    q = _q(hand)
    A, Jw = pad_normals(hand, q)
    # the Utah/MIT pad normal is (x + z)/sqrt(2) of the tip frame (45 deg from the palmar
    # side towards the tip): at zero abduction it lies in the finger's flexion plane (palm
    # x-z), at 45 deg plus the flexion sum from palm +x towards +z
    assert A[0][1] == pytest.approx(0.0, abs=1e-12)
    theta = 3 * 0.6 + math.pi / 4
    np.testing.assert_allclose(A[0], [math.cos(theta), 0.0, math.sin(theta)], atol=1e-12)
    n = np.tile([1.0, 0.0, 0.0], (4, 1))
    cons = HandClearance(hand, Sphere(RADIUS, CENTRE), hand.finger_names, n)
    cos = cons.pad_cosines(q)
    np.testing.assert_allclose(cos, -A @ [1.0, 0.0, 0.0])
    g = [v for k, v in cons.values(q) if k == "pad"][0]
    np.testing.assert_allclose(g, PAD_LENGTH * (cos - math.cos(math.radians(45.0))))


def test_ik_with_the_constraints_seats_the_pads_within_the_cone(hand):
    surface = Sphere(RADIUS, CENTRE)
    q0 = _q(hand)
    fingers = ("index", "middle", "thumb")
    tips = hand.fingertip_positions(q0)[[0, 1, 3]]
    sites = [surface.locate(p) for p in surface.project(tips)]
    settings = ClearanceSettings()
    plain = HandClearance(hand, surface, fingers, np.array([p.normal for p in sites]), settings)
    assert plain.violation(q0) > 1e-3  # the preshape's pads do not face the sphere
    seat = seat_hand(hand, q0, sites, surface, fingers, settings=settings)
    assert seat.converged, (seat.residuals, seat.violation)
    normals = np.array([p.normal for p in seat.sites])
    cons = HandClearance(hand, surface, fingers, normals, settings)
    report = cons.report(seat.q)
    for f in fingers:
        assert report["fingers"][f]["pad_angle_deg"] <= settings.pad_cone + 0.01
    # the Utah/MIT pads roll (pad_radius 1 cm): each pad centre is one radius out along
    # its site's normal, and the links stay out of the sphere to the cover's 0.5 mm (the
    # distal link touches it at the site), unlike a contact held at the tip frame, whose
    # link may dip r (1 - cos theta) = 2.9 mm at 45 degrees
    centres = hand.pad_centres(seat.q)[[0, 1, 3]]
    points = np.array([p.position for p in seat.sites])
    np.testing.assert_allclose(centres, points + 0.01 * normals, atol=2e-5)
    np.testing.assert_allclose(np.linalg.norm(points - CENTRE, axis=1), RADIUS, atol=1e-9)
    assert cons.violation(seat.q) <= 2e-5
    for f in fingers:  # the pad link within the cover's resolution (max_dip), not 2.9 mm
        assert report["fingers"][f]["clearance_m"] >= -settings.max_dip - 2e-5


def test_clearance_rows_push_a_link_out_of_a_sphere(hand):
    q = _q(hand, {"index_flex1": 0.3})
    C, _ = sphere_kinematics(hand, spheres(hand), q, jacobians=False)
    cover = spheres(hand)
    k = [i for i, n in enumerate(cover.link) if n == "index_proximal_0"][5]
    # a 1 cm ball centred 4 mm off the proximal link's axis: 16 mm inside the link
    centre = C[k] + np.array([0.0, 0.0, 0.004])
    surface = Sphere(0.01, centre)
    settings = ClearanceSettings(self_collision=False)
    cons = HandClearance(hand, surface, (), None, settings)
    assert cons.violation(q) > 0.015
    ik = solve_ik(hand, q, hand.fingertip_positions(q), constraints=cons, max_iterations=200)
    assert ik.violation <= ik.tolerance
    clear = cons._parts(ik.q)[2]
    assert clear.min() >= settings.margin - 2 * ik.tolerance
    # the palm box stays out too
    assert min(g.min() for kind, g in cons.values(ik.q) if kind == "object") >= -ik.tolerance


def test_settings_and_description_checks(tmp_path):
    with pytest.raises(InputError, match="pad_cone"):
        ClearanceSettings(pad_cone=0.0)
    with pytest.raises(InputError, match="margin"):
        ClearanceSettings(margin=-1.0)
    urdf = Path(utah_mit_hand().description.urdf)
    data = {"urdf": str(urdf), "fingers": {"a": {"tip_frame": "index_tip", "pad_normal": [0, 0]}}}
    with pytest.raises(InputError, match="fingers.a.pad_normal"):
        HandDescription.from_dict(data)
    data["fingers"]["a"]["pad_normal"] = [0, 0, 2]
    assert HandDescription.from_dict(data).fingers[0].pad_normal == (0.0, 0.0, 1.0)


def test_step_terms_rows_match_finite_differences():
    from dexqp.io.taskfile import load_task
    from dexqp.planning.planner import Planner
    from dexqp.planning.starts import project_starts
    from dexqp.planning.state import PlanContext, evaluate
    from dexqp.planning.terms import LinkClearance, PadOrientation, StepPoint, _clearance_rows

    tasks = Path(__file__).resolve().parents[1] / "examples" / "tasks"
    problem = load_task(tasks / "utah_mit_sphere.toml")
    wide = replace(problem.hand.clearance, activation=1.0)
    problem = replace(problem, hand=replace(problem.hand, clearance=wide))
    pts = project_starts(problem)
    q = Planner(problem).initial_configuration(pts)
    ctx = PlanContext.from_problem(problem)
    point = StepPoint.at(evaluate(ctx, pts, q, ctx.thresholds, 0.004, "start"))
    lay = point.layout
    cons, rows = _clearance_rows(point)
    z = np.random.default_rng(5).normal(size=lay.nz)
    x = np.zeros(lay.nx)
    x[: lay.nz] = z
    eps = 1e-6

    def values(sign):
        y, u = z[lay.y], z[lay.u]
        q1 = ctx.hand.hand.integrate(point.state.q, sign * eps * point.hand_scale * u)
        pts1 = ctx.move(point.state.sites, sign * eps * point.rho * y.reshape(-1, 2))
        c1 = ctx.hand.constraints(problem.surface, np.stack([p.normal for p in pts1]))
        return c1.values(q1)

    plus, minus = values(1), values(-1)
    fd = np.array(
        [(plus[p][1][i] - minus[p][1][i]) / (2 * eps) for p, i in zip(rows.part, rows.index)]
    )
    kinds = np.array(rows.kinds)
    for term, sel in ((PadOrientation(), kinds == "pad"), (LinkClearance(), kinds != "pad")):
        c = term.contribute(point)
        assert sel.any()
        np.testing.assert_allclose(c.h, np.maximum(rows.values[sel], 0.0))
        np.testing.assert_allclose(-(c.G @ x), fd[sel], rtol=1e-4, atol=1e-8)


def test_result_json_records_pad_angles_and_clearances():
    from dexqp.io.taskfile import load_task
    from dexqp.planning.planner import plan

    tasks = Path(__file__).resolve().parents[1] / "examples" / "tasks"
    problem = load_task(tasks / "utah_mit_sphere.toml")
    problem = problem.with_settings(max_iterations=2)
    block = plan(problem).to_json()["hand"]["clearance"]
    assert block["enforced"] is True
    assert set(block["fingers"]) == set(problem.hand.fingers)
    for entry in block["fingers"].values():
        assert 0.0 <= entry["pad_angle_deg"] <= 180.0
        assert entry["clearance_m"] > -0.01
    assert block["pad_cone_deg"] == problem.hand.clearance.pad_cone
    assert block["violation_m"] <= problem.hand.reach_tolerance


def test_links_are_kept_out_of_the_solid_not_its_fingertip_offset(hand):
    """A mesh planned on its fingertip offset surface (``object.fingertip_radius``): the
    links' clearance is measured to the faceted mesh itself, the same values as for the
    plain mesh (locating a link point on the offset surface used to raise, or to give
    the distance to the offset)."""
    from dexqp.geometry.mesh import MeshSurface
    from dexqp.geometry.offset import OffsetMeshSurface

    mesh = MeshSurface.from_file(Path(__file__).parents[1] / "examples" / "meshes" / "egg.stl")
    offset = OffsetMeshSurface(mesh, 0.01)
    q = hand.configuration(tuple(-CENTRE), (0.0, 0.0, 0.0, 1.0), FLEX)  # fingers in the egg
    normals = np.tile([0.0, 0.0, 1.0], (4, 1))
    settings = ClearanceSettings(activation=1.0)
    plain = HandClearance(hand, mesh, hand.finger_names, normals, settings).rows(q)
    on_offset = HandClearance(hand, offset, hand.finger_names, normals, settings).rows(q)
    assert (plain.values[np.asarray(plain.kinds) == "object"] < 0).any()  # links inside
    np.testing.assert_array_equal(on_offset.values, plain.values)
    np.testing.assert_array_equal(on_offset.jacobian, plain.jacobian)


def test_rows_jacobians_match_the_sphere_kinematics(hand):
    """The rows' Jacobians (the centres' Jacobians gathered for several joints at once)
    against the straightforward per-joint computation of :func:`sphere_kinematics`:
    ``grad d(c_k)^T J_c,k`` for the object rows, ``u^T (J_c,k - J_c,l)`` for the pairs."""
    q = _q(hand)
    surface = Sphere(RADIUS, CENTRE)
    normals = np.tile([0.0, 0.0, 1.0], (4, 1))
    cons = HandClearance(
        hand, surface, hand.finger_names, normals, ClearanceSettings(activation=1.0)
    )
    rows = cons.rows(q)
    C, J = sphere_kinematics(hand, cons.cover, q, jacobians=True)
    _, grad = signed_distance(surface, C)
    a, b = cons.pairs
    checked = set()
    for r in range(rows.values.size):
        k = int(rows.index[r])
        if rows.part[r] == 0:  # the spheres against the object
            ref = grad[k] @ J[k]
        elif rows.kinds[r] == "self" and rows.part[r] == 2:  # digit against digit
            v = C[a[k]] - C[b[k]]
            ref = (v / np.linalg.norm(v)) @ (J[a[k]] - J[b[k]])
        else:
            continue
        checked.add(int(rows.part[r]))
        np.testing.assert_allclose(rows.jacobian[r], ref, rtol=1e-12, atol=1e-15)
    assert checked == {0, 2}


def test_constraints_are_shared_per_site_set():
    """HandSetup.constraints: the same object for the same surface and normals (a copy of
    them), another for other normals; its values and rows are those of a new
    HandClearance at every q."""
    from dexqp.hand.setup import CONSTRAINT_MEMO, HandSetup

    h = utah_mit_hand()
    setup = HandSetup(
        h, (0.0, 0.0, 0.0), fingers=("index", "middle", "thumb"), clearance=ClearanceSettings()
    )
    surface = Sphere(RADIUS, CENTRE)
    normals = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    first = setup.constraints(surface, normals)
    assert setup.constraints(surface, normals.copy()) is first
    assert setup.constraints(surface, normals[::-1]) is not first
    assert setup.constraints(Sphere(RADIUS, CENTRE), normals) is not first
    for extra in range(CONSTRAINT_MEMO):  # pushed out by newer site sets
        setup.constraints(surface, normals + 0.1 * (extra + 1))
    assert setup.constraints(surface, normals) is not first
    shared = setup.constraints(surface, normals)
    fresh = HandClearance(h, surface, setup.fingers, normals, setup.clearance)
    for q in (_q(h), _q(h, {"index_flex1": 0.9, "thumb_flex2": 0.7})):
        mine, ref = shared.rows(q), fresh.rows(q)
        np.testing.assert_array_equal(mine.values, ref.values)
        np.testing.assert_array_equal(mine.jacobian, ref.jacobian)
        assert shared.penalty(q) == fresh.penalty(q)


def test_seat_is_memoised_on_its_inputs(monkeypatch):
    """HandSetup.seat: a second call with the same inputs returns the first answer
    without seating again (for any cap the first run finished under), and the answer is
    seat_hand's; another start seats again."""
    import dexqp.hand.setup as setup_module
    from dexqp.hand.setup import HandSetup

    h = utah_mit_hand()
    fingers = ("index", "middle", "thumb")
    setup = HandSetup(h, (0.0, 0.0, 0.0), fingers=fingers, clearance=ClearanceSettings())
    surface = Sphere(RADIUS, CENTRE)
    q0 = _q(h)
    tips = h.fingertip_positions(q0)[[0, 1, 3]]
    sites = [surface.locate(p) for p in surface.project(tips)]
    calls = []
    original = setup_module.seat_hand

    def counted(*args, **kwargs):
        calls.append(kwargs.get("max_iterations"))
        return original(*args, **kwargs)

    monkeypatch.setattr(setup_module, "seat_hand", counted)
    first = setup.seat(q0, sites, surface, max_iterations=100)
    assert first.iterations < 100 and calls == [100]
    # equal inputs in new objects (copies: locating a site's position again may differ
    # from it in the last bit)
    again = setup.seat(q0.copy(), [replace(p) for p in sites], surface)
    assert calls == [100]  # served by the memo (cap 300 >= the iterations it took)
    np.testing.assert_array_equal(again.q, first.q)
    np.testing.assert_array_equal(again.residuals, first.residuals)
    again.q[:] = 0.0  # the caller's copy: the memo keeps its own
    direct = original(
        h,
        q0,
        sites,
        surface,
        fingers,
        settings=setup.clearance,
        tolerance=0.1 * setup.reach_tolerance,
        max_iterations=300,
    )
    np.testing.assert_array_equal(setup.seat(q0, sites, surface).q, direct.q)
    setup.seat(_q(h, {"index_flex1": 0.5}), sites, surface)
    assert len(calls) == 2


def test_smallest_is_the_stable_argsort_head():
    """The box rows' deepest samples: the first ``count`` of a stable argsort, ties (by
    index) and short arrays included."""
    from dexqp.hand.clearance import _smallest

    rng = np.random.default_rng(5)
    for trial in range(300):
        v = rng.normal(size=int(rng.integers(1, 80)))
        if trial % 2:
            v = np.round(v, 1)  # many ties
        count = int(rng.integers(1, 7))
        np.testing.assert_array_equal(_smallest(v, count), np.argsort(v, kind="stable")[:count])


def test_shared_setup_and_box_memo_give_the_fresh_answers(hand):
    """The setup shared by the HandClearances of one (hand, surface, fingers, settings)
    and its memo of the palm box's deepest object samples per box pose: rows, values,
    penalty and violation of two constraint sets (other normals) asked at configurations
    with three palm poses, interleaved, equal those of a new HandClearance built after the
    memos are cleared, bit for bit; the box rows are the deepest samples of the whole
    sample's box distances."""
    from dexqp.hand import clearance

    surface = Sphere(RADIUS, CENTRE)
    settings = ClearanceSettings(activation=1.0)
    normals = {
        "up": np.tile([0.0, 0.0, 1.0], (4, 1)),
        "side": np.tile([0.0, -1.0, 0.0], (4, 1)),
    }
    qs = [
        hand.configuration(palm, (0.0, 0.0, 0.0, 1.0), FLEX)
        for palm in ((0.0, 0.0, 0.0), (0.004, -0.002, 0.001), (-0.003, 0.0, 0.006))
    ]
    qs.append(_q(hand, {**FLEX, "index_flex2": 1.1}))

    def answers(cons, q):
        rows = cons.rows(q)
        return (
            rows.values,
            rows.jacobian,
            np.array(rows.kinds),
            rows.index,
            rows.part,
            [v for _, v in cons.values(q)],
            cons.penalty(q),
            cons.violation(q),
        )

    def fresh(name, q):
        clearance._SHARED.clear()
        return answers(HandClearance(hand, surface, hand.finger_names, normals[name], settings), q)

    kept = {
        n: HandClearance(hand, surface, hand.finger_names, v, settings) for n, v in normals.items()
    }
    assert kept["up"]._shared is kept["side"]._shared  # one setup for both
    order = [(0, "up"), (1, "side"), (0, "side"), (2, "up"), (1, "up"), (3, "side"), (0, "up")]
    for i, name in order:
        got, ref = answers(kept[name], qs[i]), fresh(name, qs[i])
        for a, b in zip(got, ref, strict=True):
            if isinstance(a, list):
                for x, y in zip(a, b, strict=True):
                    np.testing.assert_array_equal(x, y)
            else:
                np.testing.assert_array_equal(a, b)
        # the box part: the BOX_ROWS smallest of the box's distances over the whole sample
        cons = kept[name]
        parts, _, _ = cons._parts(qs[i])
        box_values = cons.values(qs[i])[3][1]
        np.testing.assert_array_equal(parts[3].values, np.sort(box_values)[: clearance.BOX_ROWS])


def test_quadric_normals_alone_are_those_with_the_curvatures():
    """signed_distance takes a quadric's normals from ``_normals`` (without the curvature
    tensors): the numbers of ``_normals_and_curvatures``, bit for bit, and the sphere's
    normals are the radial unit vectors."""
    from dexqp.geometry.analytic import Ellipsoid

    rng = np.random.default_rng(4)
    for surface in (Sphere(RADIUS, CENTRE), Ellipsoid((0.03, 0.05, 0.02), CENTRE)):
        p = surface.project(CENTRE + rng.normal(size=(50, 3)))
        np.testing.assert_array_equal(surface._normals(p), surface._normals_and_curvatures(p)[0])
    s = Sphere(RADIUS, CENTRE)
    p = s.project(CENTRE + rng.normal(size=(20, 3)))
    np.testing.assert_allclose(s._normals(p), (p - CENTRE) / RADIUS, atol=1e-12)


def test_shared_setups_are_bounded_per_surface(hand):
    """One shared setup per (fingers, settings), at most SHARED_MEMO per hand and surface
    (the relocations' pad cones vary): the oldest goes, a kept one is handed out again,
    and an evicted one rebuilt gives the same values."""
    from dexqp.hand import clearance

    surface = Sphere(RADIUS, CENTRE)
    q = _q(hand)
    first = HandClearance(hand, surface, hand.finger_names, None, ClearanceSettings(pad_cone=20.0))
    before = [v.copy() for _, v in first.values(q)]
    for i in range(clearance.SHARED_MEMO + 3):
        HandClearance(hand, surface, hand.finger_names, None, ClearanceSettings(pad_cone=21.0 + i))
    assert len(clearance._SHARED[hand][surface]) == clearance.SHARED_MEMO
    again = HandClearance(hand, surface, hand.finger_names, None, ClearanceSettings(pad_cone=20.0))
    assert again._shared is not first._shared  # evicted, rebuilt
    last = ClearanceSettings(pad_cone=21.0 + clearance.SHARED_MEMO + 2)
    kept = HandClearance(hand, surface, hand.finger_names, None, last)
    assert kept._shared is HandClearance(hand, surface, hand.finger_names, None, last)._shared
    for a, (_, b) in zip(before, again.values(q), strict=True):
        np.testing.assert_array_equal(a, b)
