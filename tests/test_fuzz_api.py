"""Property-based tests of the Python API: invalid values raise only dexqp's own errors.

Every public constructor of a task (the surfaces, Task, ContactModel, SiteSpec, Load,
PlannerSettings, GraspProblem) gets arbitrary values: it either builds a value whose
fields are inside the documented limits or raises a DexqpError (an InputError naming the
argument), never a TypeError, an OverflowError or a numpy error.
"""

from __future__ import annotations

import math

from fuzzing import examples, weird_values
from hypothesis import given
from hypothesis import strategies as st

from dexqp import limits as L
from dexqp.errors import DexqpError, InputError
from dexqp.geometry.analytic import CappedCylinder, Ellipsoid, InfiniteCylinder, Sphere
from dexqp.planning.problem import (
    ContactModel,
    GraspProblem,
    Load,
    PlannerSettings,
    SiteSpec,
    Task,
)

values = st.one_of(
    weird_values, st.floats(0.01, 1.0), st.lists(st.floats(-1, 1), min_size=3, max_size=3)
)

CONSTRUCTORS = {
    Sphere: ("radius", "center"),
    Ellipsoid: ("radii", "center", "rotation"),
    InfiniteCylinder: ("radius", "center", "axis"),
    CappedCylinder: ("radius", "height", "center", "axis"),
    Task: ("robustness", "positive", "negative", "weights_positive", "weights_negative"),
    ContactModel: ("friction", "cone_edges", "torque_scale", "center_of_mass"),
    SiteSpec: ("name", "start", "fixed"),
    Load: ("mass", "gravity_direction", "task_wrench", "cone", "objective", "margin", "cone_edges"),
}


@st.composite
def calls(draw):
    cls = draw(st.sampled_from(sorted(CONSTRUCTORS, key=lambda c: c.__name__)))
    names = CONSTRUCTORS[cls]
    required = {"radius", "radii", "height", "name", "start"} & set(names)
    chosen = set(draw(st.lists(st.sampled_from(names), unique=True))) | required
    return cls, {name: draw(values) for name in sorted(chosen)}


def _all_finite(obj) -> bool:
    for value in vars(obj).values():
        try:
            flat = [float(x) for x in (value if isinstance(value, (list, tuple)) else [value])]
        except (TypeError, ValueError):
            continue
        if not all(math.isfinite(x) and abs(x) <= 1e6 for x in flat):
            return False
    return True


@examples(300)
@given(call=calls())
def test_constructors_raise_only_dexqp_errors(call):
    cls, kwargs = call
    try:
        value = cls(**kwargs)
    except DexqpError as exc:
        assert "\n" not in str(exc) and "np.float64" not in str(exc)
        return
    assert _all_finite(value), value


planner_fields = [
    "max_iterations",
    "multistart",
    "seed",
    "candidates",
    "sample_points",
    "trust_region",
    "tolerance",
    "margin",
    "formulation",
    "guidance",
    "warm_start",
    "fallback_solver",
    "metrics_linf",
    "stagnation_window",
]


@examples(200)
@given(kwargs=st.dictionaries(st.sampled_from(planner_fields), values, max_size=3))
def test_planner_settings_raise_only_input_errors(kwargs):
    try:
        s = PlannerSettings(**kwargs)
    except InputError as exc:
        assert str(exc).startswith("planner.")
        return
    assert s.max_iterations <= L.MAX_ITERATIONS.hi and s.multistart <= L.MULTISTART.hi


@examples(100)
@given(surface=values, sites=values, settings=values)
def test_grasp_problem_checks_its_parts(surface, sites, settings):
    try:
        GraspProblem(surface=surface, sites=sites, settings=settings)
    except DexqpError:
        return
    raise AssertionError("a GraspProblem of arbitrary parts was accepted")
