"""Shared pieces of the property-based suites (tests/test_fuzz_*.py, hypothesis).

- :func:`examples`: the bounded number of examples per property (the whole fuzz suite
  runs in well under a minute); ``DEXQP_FUZZ_EXAMPLES=N`` runs N per property instead.
- :func:`valid_tables`: valid task tables (four analytic objects, random sites and
  parameters inside the documented limits, guidance off, a few steps).
- :func:`mutated_tables`: a valid table with one to three mutations: a value replaced by
  a wrong type, a huge, tiny or non-finite number, a huge integer or a deep nesting; a key
  removed; an unknown key added.
- :func:`valid_motions`, :func:`mutated_motions`: a manipulation's ``[motion]`` table,
  valid or mutated the same way (added to a task with a hand).
- :func:`to_toml`: a table as TOML text (inline tables), for both file formats.
- :func:`assert_one_error_line`: the CLI's contract for bad input.
"""

from __future__ import annotations

import copy
import json
import math
import os

from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

#: examples per property unless DEXQP_FUZZ_EXAMPLES is set
DEFAULT_EXAMPLES = 40


def examples(default: int = DEFAULT_EXAMPLES) -> settings:
    """Bounded hypothesis settings: ``default`` examples (or DEXQP_FUZZ_EXAMPLES), no
    deadline (a plan's time varies with the machine), derandomised so CI is repeatable
    unless more examples are asked for."""
    env = os.environ.get("DEXQP_FUZZ_EXAMPLES")
    n = int(env) if env else default
    return settings(
        max_examples=n,
        deadline=None,
        derandomize=not env,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
        database=None,
    )


# -- values -----------------------------------------------------------------------------------

finite = st.floats(min_value=-1e3, max_value=1e3, allow_nan=False)
weird_numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([1e300, -1e300, 1e-300, 5e-324, 0.0, -0.0, 1e6, 1e7, 2.5]),
    st.integers(min_value=-(10**30), max_value=10**30),
    st.sampled_from([10**400, -(10**400), 2**63, 2**64 + 1, 10**20]),
)
texts = st.text(alphabet=st.characters(blacklist_categories=("Cs",)), max_size=12)


def nested(depth: int):
    value: object = [1.0]
    for _ in range(depth):
        value = [value]
    return value


weird_values = st.one_of(
    weird_numbers,
    st.booleans(),
    texts,
    st.lists(weird_numbers, max_size=4),
    st.lists(texts, max_size=2),
    st.dictionaries(texts, weird_numbers, max_size=2),
    st.integers(min_value=1, max_value=60).map(nested),
)


# -- tables -----------------------------------------------------------------------------------


@st.composite
def valid_tables(draw):
    """A valid task table: a random analytic object, 2-3 sites, parameters in range."""
    kind = draw(st.sampled_from(["sphere", "ellipsoid", "infinite_cylinder", "cylinder"]))
    r = draw(st.floats(0.01, 0.2))
    obj: dict = {"type": kind}
    if kind == "ellipsoid":
        obj["radii"] = [r, draw(st.floats(0.01, 0.2)), draw(st.floats(0.01, 0.2))]
    else:
        obj["radius"] = r
    if kind == "cylinder":
        obj["height"] = draw(st.floats(0.02, 0.4))
    n = draw(st.integers(2, 3))
    sites = []
    for i in range(n):
        angle = 2 * math.pi * i / n + draw(st.floats(-0.3, 0.3))
        a, b = obj["radii"][:2] if kind == "ellipsoid" else (r, r)  # on the surface
        sites.append({"name": f"s{i}", "start": [a * math.cos(angle), b * math.sin(angle), 0.0]})
    return {
        "name": draw(texts.filter(bool) | st.just("fuzz")),
        "object": obj,
        "contact": {
            "friction": draw(st.floats(0.1, 1.5)),
            "cone_edges": draw(st.integers(3, 8)),
        },
        "task": {"robustness": draw(st.floats(0.0, 1.0))},
        "sites": sites,
        "planner": {"guidance": "off", "max_iterations": draw(st.integers(1, 6))},
    }


def _paths(value, prefix=()):
    """Every path (tuple of keys and indices) into a table, containers included."""
    yield prefix
    if isinstance(value, dict):
        for k, v in value.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            yield from _paths(v, (*prefix, i))


def _parent(table, path):
    node = table
    for step in path[:-1]:
        node = node[step]
    return node


@st.composite
def mutated_tables(draw):
    """A valid table with 1 to 3 mutations (replace, delete, add a key)."""
    table = copy.deepcopy(draw(valid_tables()))
    for _ in range(draw(st.integers(1, 3))):
        paths = [p for p in _paths(table) if p]
        path = draw(st.sampled_from(paths))
        parent = _parent(table, path)
        action = draw(st.sampled_from(["replace", "replace", "delete", "add"]))
        if action == "replace":
            parent[path[-1]] = draw(weird_values)
        elif action == "delete":
            del parent[path[-1]]
        elif isinstance(parent, dict):
            parent[draw(texts.filter(bool))] = draw(weird_values)
    return table


@st.composite
def valid_motions(draw):
    """A valid ``[motion]`` table (docs/taskfile.md): a nonzero rotation about a random
    axis, and a random subset of the other keys inside their limits."""
    axis = draw(
        st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3).filter(
            lambda v: sum(x * x for x in v) > 1e-2
        )
    )
    angle = draw(st.floats(1.0, 360.0) | st.floats(-360.0, -1.0))
    motion: dict = {"rotation_axis": axis, "rotation_angle_deg": angle}
    optional = {
        "translation": st.lists(st.floats(-0.05, 0.05), min_size=3, max_size=3),
        "wrench": st.lists(st.floats(-10.0, 10.0), min_size=6, max_size=6),
        "step_deg": st.floats(0.5, 90.0),
        "step_m": st.floats(1e-4, 0.05),
        "min_manipulability": st.floats(0.0, 1.0),
        "min_joint_margin": st.floats(0.0, 0.5),
        "max_events": st.integers(1, 500),
        "tolerance_deg": st.floats(0.01, 5.0),
        "tolerance_m": st.floats(1e-5, 0.01),
        "weights": st.fixed_dictionaries(
            {"A": st.floats(0.1, 10.0)},
            optional={"B": st.floats(0.0, 10.0), "C": st.floats(0.0, 10.0)},
        ),
    }
    for key, strategy in optional.items():
        if draw(st.booleans()):
            motion[key] = draw(strategy)
    return motion


@st.composite
def mutated_motions(draw):
    """``{"motion": a valid [motion]}`` with 1 to 3 mutations inside it (replace, delete,
    add a key), as :func:`mutated_tables` does to a whole table."""
    table = {"motion": draw(valid_motions())}
    for _ in range(draw(st.integers(1, 3))):
        paths = [p for p in _paths(table) if p]
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent = _parent(table, path)
        action = draw(st.sampled_from(["replace", "replace", "delete", "add"]))
        if action == "replace":
            parent[path[-1]] = draw(weird_values)
        elif action == "delete":
            del parent[path[-1]]
        elif isinstance(parent, dict):
            parent[draw(texts.filter(bool))] = draw(weird_values)
    return table


# -- formats ----------------------------------------------------------------------------------


def _toml_string(text: str) -> str:
    """A TOML basic string: quotes, backslashes and control characters escaped."""
    out = []
    for ch in text:
        if ch in '"\\':
            out.append("\\" + ch)
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return _toml_string(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_string(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def to_toml(table: dict) -> str:
    """``table`` as TOML: one ``key = value`` line per top-level key, tables inline."""
    return "".join(f"{_toml_string(k)} = {_toml_value(v)}\n" for k, v in table.items())


def to_json(table: dict) -> str:
    """``table`` as JSON (NaN and infinities as the non-standard constants, which dexqp
    reads in order to name them)."""
    return json.dumps(table)


# -- contracts --------------------------------------------------------------------------------


def assert_one_error_line(status, out: str, err: str) -> None:
    """Bad input: exit 2, nothing on stdout, exactly one stderr line ``dexqp: error: ...``."""
    assert status == 2, (status, out, err)
    assert out == "", out
    assert err.count("\n") == 1 and err.startswith("dexqp: error: "), err
    assert "Traceback" not in err and "np.float64" not in err, err
