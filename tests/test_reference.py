"""The examples' answers are unchanged: every task file in examples/tasks, both step
formulations, two backends, against the reference results in tests/reference/
(written by tests/reference/generate.py before the package was reorganised)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent / "reference"))
from generate import FORMULATIONS, OUT, SOLVERS, TASKS, case_name, reference_record  # noqa: E402

from dexqp.solvers import available_solvers  # noqa: E402

CASES = [
    pytest.param(t, f, s, id=case_name(t, f, s))
    for t in TASKS
    for f in FORMULATIONS
    for s in SOLVERS
]


@pytest.mark.parametrize("task,formulation,solver", CASES)
def test_result_matches_reference(task, formulation, solver):
    if solver not in available_solvers():
        pytest.skip(f"{solver} is not installed")
    ref = json.loads((OUT / f"{case_name(task, formulation, solver)}.json").read_text())
    rec = reference_record(task, formulation, solver)
    assert rec["status"] == ref["status"]
    assert rec["iterations"] == ref["iterations"]
    np.testing.assert_allclose(rec["sites"], ref["sites"], rtol=0, atol=1e-9)
    if ref["q"] is not None:
        np.testing.assert_allclose(rec["q"], ref["q"], rtol=0, atol=1e-7)
