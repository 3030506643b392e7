"""Property-based tests of ``[hand]`` tables and hand description files, in process.

Task files with a hand (the Utah/MIT hand, a given palm pose, random preshapes and task
velocities) and the same with their ``[hand]`` mutated; the three-finger test hand's
description file mutated: ``dexqp check`` gives "valid" or one line; ``dexqp solve`` of a
valid hand task writes a valid JSON whose joints lie within their limits, or (a hand that
cannot be seated on its sites) exits 1 with one line and no file; never a traceback.
"""

from __future__ import annotations

import copy
import itertools
import sys

from conftest import THREE_FINGER, cli, strict_json
from fuzzing import (
    assert_cli_contract,
    examples,
    hand_tables,
    mutate,
    mutated_hand_tables,
    to_toml,
)
from hypothesis import given
from hypothesis import strategies as st

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

_counter = itertools.count()


def write(tmp_path, table, name="task"):
    path = tmp_path / f"{name}{next(_counter)}.toml"
    path.write_text(to_toml(table), encoding="utf-8")
    return path


@examples(60)
@given(table=mutated_hand_tables())
def test_mutated_hand_tables_give_one_line(tmp_path, table):
    assert_cli_contract(*cli("check", write(tmp_path, table)))


@examples(4)
@given(table=hand_tables())
def test_a_hand_plan_writes_valid_json_within_the_joint_limits(tmp_path, table):
    from dexqp.hand.model import utah_mit_hand

    out = tmp_path / f"r{next(_counter)}.json"
    status, stdout, err = cli("solve", write(tmp_path, table), "--json", out, "--quiet")
    assert status in (0, 1), err
    if not out.exists():  # the hand cannot be seated on its sites: one line, exit 1
        assert status == 1 and err.count("\n") == 1 and err.startswith("dexqp: "), err
        assert "no file was written" in err, err
        return
    data = strict_json(out.read_text(encoding="utf-8"))
    assert data["schema"] == "dexqp.result/1"
    hand = utah_mit_hand()
    q = data["hand"]["q_by_joint"]
    for name, lo, hi in zip(hand.joint_names, hand.lower, hand.upper):
        assert lo - 1e-6 <= q[name] <= hi + 1e-6, (name, q[name], lo, hi)


def three_finger_description() -> dict:
    d = tomllib.loads(THREE_FINGER.read_text(encoding="utf-8"))
    d["urdf"] = (THREE_FINGER.parent / d["urdf"]).as_posix()  # the copy lies elsewhere
    return d


@st.composite
def mutated_descriptions(draw):
    return mutate(draw, three_finger_description())


THREE_TASK = {
    "object": {"type": "sphere", "radius": 0.03},
    "task": {"robustness": 0.3},
    "hand": {"palm_position": [0.0, 0.0, -0.1], "clearance": False},
    "planner": {"max_iterations": 2, "max_start_distance": 1.0},
}


@examples(60)
@given(description=mutated_descriptions())
def test_mutated_hand_descriptions_give_one_line(tmp_path, description):
    desc = write(tmp_path, description, "hand")
    table = copy.deepcopy(THREE_TASK)
    table["hand"]["description"] = desc.name
    assert_cli_contract(*cli("check", write(tmp_path, table)))


def test_the_three_finger_description_as_written_here_is_valid(tmp_path):
    """The round trip the mutations start from: the description written by to_toml."""
    desc = write(tmp_path, three_finger_description(), "hand")
    table = copy.deepcopy(THREE_TASK)
    table["hand"]["description"] = desc.name
    status, out, err = cli("check", write(tmp_path, table))
    assert status == 0, err
    assert out.splitlines()[0].endswith(": valid")
