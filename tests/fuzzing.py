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
    return mutate(draw, draw(valid_tables()))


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
    return mutate(draw, {"motion": draw(valid_motions())})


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


# -- meshes -----------------------------------------------------------------------------------

MESH_FORMATS = ("stl", "stl_ascii", "obj", "ply", "glb")


@st.composite
def valid_meshes(draw):
    """A closed, consistently wound mesh of a box, an icosphere or a cylinder of 2-10 cm,
    randomly rotated, as ``(suffix, bytes)`` in one of :data:`MESH_FORMATS`."""
    import numpy as np
    import trimesh

    kind = draw(st.sampled_from(["box", "icosphere", "cylinder"]))
    size = draw(st.floats(0.02, 0.1))
    if kind == "box":
        mesh = trimesh.creation.box(extents=[size, draw(st.floats(0.02, 0.1)), size / 2])
    elif kind == "icosphere":
        mesh = trimesh.creation.icosphere(subdivisions=draw(st.integers(1, 2)), radius=size / 2)
    else:
        mesh = trimesh.creation.cylinder(
            radius=size / 2, height=draw(st.floats(0.02, 0.1)), sections=draw(st.integers(6, 24))
        )
    angles = draw(st.lists(st.floats(-math.pi, math.pi), min_size=3, max_size=3))
    mesh.apply_transform(trimesh.transformations.euler_matrix(*angles))
    fmt = draw(st.sampled_from(MESH_FORMATS))
    if fmt == "stl_ascii":
        return "stl", trimesh.exchange.stl.export_stl_ascii(mesh).encode()
    data = mesh.export(file_type=fmt)
    data = data.encode() if isinstance(data, str) else bytes(data)
    assert np.isfinite(mesh.vertices).all()
    return fmt, data


def _mutate_text_mesh(draw, suffix: str, data: bytes) -> bytes:
    """A text mesh (OBJ, OFF, ASCII STL/PLY) with lines changed: a coordinate made NaN,
    infinite or huge, a face's winding reversed or its indices out of range, lines
    dropped or duplicated."""
    lines = data.decode("utf-8", errors="replace").splitlines()
    numeric = [i for i, ln in enumerate(lines) if ln.strip()[:1] in "v-0123456789f"]
    if not numeric:
        return data
    i = draw(st.sampled_from(numeric))
    words = lines[i].split()
    action = draw(st.sampled_from(["number", "reverse", "index", "drop", "duplicate"]))
    if action == "number" and len(words) > 1:
        j = draw(st.integers(1, len(words) - 1))
        words[j] = draw(st.sampled_from(["nan", "inf", "-inf", "1e300", "1e-300", "x", "0"]))
        lines[i] = " ".join(words)
    elif action == "reverse" and len(words) > 3:
        lines[i] = " ".join([words[0], *reversed(words[1:])])
    elif action == "index" and len(words) > 1:
        words[-1] = draw(st.sampled_from(["0", "-1", "999999", "2147483648", "1.5"]))
        lines[i] = " ".join(words)
    elif action == "drop":
        del lines[i]
    else:
        lines.insert(i, lines[i])
    return ("\n".join(lines) + "\n").encode()


@st.composite
def mutated_meshes(draw):
    """A valid mesh (:func:`valid_meshes`) with 1 to 3 mutations of its bytes: truncated,
    bytes flipped or inserted, its text lines changed (:func:`_mutate_text_mesh`),
    emptied, replaced by random bytes, or scaled to millimetres."""
    suffix, data = draw(valid_meshes())
    for _ in range(draw(st.integers(1, 3))):
        action = draw(
            st.sampled_from(["truncate", "flip", "insert", "text", "text", "empty", "random"])
        )
        if action == "truncate" and data:
            data = data[: draw(st.integers(0, len(data) - 1))]
        elif action == "flip" and data:
            b = bytearray(data)
            for _ in range(draw(st.integers(1, 8))):
                b[draw(st.integers(0, len(b) - 1))] = draw(st.integers(0, 255))
            data = bytes(b)
        elif action == "insert":
            at = draw(st.integers(0, len(data)))
            data = data[:at] + draw(st.binary(min_size=1, max_size=16)) + data[at:]
        elif action == "text":
            data = _mutate_text_mesh(draw, suffix, data)
        elif action == "empty":
            data = b""
        elif action == "random":
            data = draw(st.binary(min_size=0, max_size=400))
    return suffix, data


def mesh_table(file_name: str, extent: float = 0.05) -> dict:
    """A task table on the mesh ``file_name`` (beside the task file): three sites started
    around the origin, guidance off, a few steps."""
    return {
        "name": "fuzz_mesh",
        "object": {"type": "mesh", "file": file_name},
        "contact": {"friction": 0.5, "cone_edges": 4},
        "task": {"robustness": 0.3, "min_epsilon": 0.0},
        "sites": [
            {"name": "s0", "start": [extent, 0.0, 0.0]},
            {"name": "s1", "start": [-extent, extent, 0.0]},
            {"name": "s2", "start": [-extent, -extent, 0.0]},
        ],
        # the starts project from any distance: the meshes' sizes vary
        "planner": {"guidance": "off", "max_iterations": 4, "max_start_distance": 100.0},
    }


# -- hands ------------------------------------------------------------------------------------

#: the Utah/MIT hand's preshape joints (their limits are in its URDF)
UTAH_MIT_FLEX = [f"{f}_flex{i}" for f in ("index", "middle", "ring", "thumb") for i in (1, 2, 3)]


@st.composite
def hand_tables(draw, description: str = "utah_mit", joints=UTAH_MIT_FLEX):
    """A valid task table with a ``[hand]`` (the given description, a given palm pose
    near the example's, preshape angles in [0, 1] rad for some joints, optional task
    velocities and forces), on a sphere of 3-4 cm; a few steps."""
    palm = [
        -0.09 + draw(st.floats(-0.01, 0.01)),
        draw(st.floats(-0.01, 0.01)),
        -0.07 + draw(st.floats(-0.01, 0.01)),
    ]
    preshape = {j: draw(st.floats(0.0, 1.0)) for j in draw(st.lists(st.sampled_from(joints)))}
    hand: dict = {
        "description": description,
        "palm_position": palm,
        "approach": "given",
        "manipulability_weight": draw(st.floats(0.0, 2.0)),
        "contact_force": draw(st.floats(0.1, 5.0)),
        "clearance": draw(st.booleans()),
    }
    if preshape:
        hand["preshape"] = preshape
    if draw(st.booleans()):
        speed = draw(st.floats(0.01, 0.1)) * draw(st.sampled_from([-1.0, 1.0]))
        hand["task_velocities"] = {"index": [[0.0, 0.0, speed]]}
    return {
        "name": "fuzz_hand",
        "object": {"type": "sphere", "radius": draw(st.floats(0.03, 0.04))},
        "contact": {"friction": draw(st.floats(0.3, 1.0)), "cone_edges": 4},
        "task": {"robustness": draw(st.floats(0.0, 1.0))},
        "hand": hand,
        "planner": {"max_iterations": draw(st.integers(1, 3)), "max_start_distance": 5.0},
    }


def mutate(draw, table: dict, under: tuple = ()) -> dict:
    """``table`` with 1 to 3 mutations (replace, delete, add a key) of what lies under the
    path ``under`` (the whole table by default)."""
    table = copy.deepcopy(table)
    root = table
    for step in under:
        root = root[step]
    for _ in range(draw(st.integers(1, 3))):
        paths = [p for p in _paths(root) if p]
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent = _parent(root, path)
        action = draw(st.sampled_from(["replace", "replace", "delete", "add"]))
        if action == "replace":
            parent[path[-1]] = draw(weird_values)
        elif action == "delete":
            del parent[path[-1]]
        elif isinstance(parent, dict):
            parent[draw(texts.filter(bool))] = draw(weird_values)
    return table


@st.composite
def mutated_hand_tables(draw):
    """A valid :func:`hand_tables` table with 1 to 3 mutations inside its ``[hand]``."""
    return mutate(draw, draw(hand_tables()), ("hand",))


def assert_cli_contract(status, out: str, err: str, command: str = "check") -> None:
    """Any input: valid (0), a computation that failed (1, one stderr line), a plan that
    finished without converging (1, ``solve``: its status line on stdout, only warnings
    on stderr) or bad input (2, :func:`assert_one_error_line`); never a traceback."""
    warnings_only = all(line.startswith("dexqp: warning:") for line in err.splitlines())
    if status == 2:
        assert_one_error_line(status, out, err)
    elif status == 1 and command == "solve" and out and warnings_only:
        assert out.count("\n") == 1 and ": " in out, out
    elif status == 1:
        assert err.count("\n") == 1 and err.startswith("dexqp: "), err
    else:
        assert status == 0, (status, out, err)
        assert "Traceback" not in err, err
        if command == "check":
            assert "valid" in out, out
