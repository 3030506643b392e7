"""dexqp batch: the spec, the seeds, the store, resuming, workers and Ray (docs/batch.md).

The batches here plan 4 free sites on two small meshes (the example's egg and capsule)
with the local migration (``guidance = "off"``: each grasp's sites then depend on its
seed, so equal answers across workers test the seeding) and at most 40 steps: a few
milliseconds to a few tenths of a second a grasp, with mixed statuses.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import time
import types
from dataclasses import replace
from importlib.machinery import ModuleSpec

import numpy as np
import pytest
from conftest import EXAMPLES, ROOT

from dexqp.io import batch_run
from dexqp.io.batch_spec import grasp_seed, load_spec
from dexqp.io.batch_store import BatchStore
from dexqp.io.cli import main

SPEC = """
[batch]
objects = ["*.stl"]
grasps_per_object = {n}
seed = 3
sites = 4
[task]
robustness = 0.5
[planner]
metrics_linf = "never"
guidance = "off"
max_iterations = 40
"""


def make_batch(folder, n=5, text=SPEC):
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copy(EXAMPLES / "meshes" / "egg.stl", folder / "egg.stl")
    shutil.copy(EXAMPLES / "batch" / "capsule.stl", folder / "capsule.stl")
    path = folder / "spec.toml"
    path.write_text(text.format(n=n))
    return path


def grasps(store_path) -> dict:
    """(object, idx) -> (status, sites) of a store."""
    store = BatchStore(store_path, create=False)
    try:
        return {(r["object"], r["idx"]): (r["status"], r["sites"]) for r in store.rows()}
    finally:
        store.close()


def assert_same(a: dict, b: dict):
    assert a.keys() == b.keys()
    for key in a:
        assert a[key][0] == b[key][0], key
        np.testing.assert_allclose(a[key][1], b[key][1], rtol=0, atol=1e-12)


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    """A batch of 2 objects x 5 grasps run in this process: (spec path, its grasps)."""
    folder = tmp_path_factory.mktemp("batch")
    spec = make_batch(folder)
    out = batch_run.run_batch(load_spec(spec), folder / "clean.sqlite", workers=0, progress=False)
    assert out.finished and out.stored == 10 and not out.interrupted
    return spec, grasps(folder / "clean.sqlite")


# ------------------------------------------------------------------------ seeds and starts


def test_grasp_seed_is_the_documented_formula():
    digest = hashlib.sha256(b"some mesh").hexdigest()
    words = [int(digest[8 * k : 8 * k + 8], 16) for k in range(8)]  # big-endian 32-bit
    expected = int(np.random.SeedSequence([7, *words, 12]).generate_state(1, np.uint64)[0]) >> 1
    assert grasp_seed(7, digest, 12) == expected
    assert 0 <= expected < 2**63
    seeds = {grasp_seed(s, d, i) for s in (0, 1) for d in (digest, "0" * 64) for i in range(50)}
    assert len(seeds) == 200  # every (spec seed, object, index) its own


def test_random_starts_lie_on_the_surface_as_the_formula_says():
    from dexqp.geometry.mesh import MeshSurface
    from dexqp.planning.starts import random_starts, start_radius

    surface = MeshSurface.from_file(EXAMPLES / "meshes" / "egg.stl")
    c = surface.default_center_of_mass()
    pts = random_starts(surface, c, 4, np.random.default_rng(5))
    g = np.random.default_rng(5).normal(size=(4, 3))
    x = c + start_radius(surface) * g / np.linalg.norm(g, axis=1, keepdims=True)
    np.testing.assert_allclose(pts, surface.project(x), atol=0)
    assert np.abs(surface.distance(pts)).max() < 1e-9
    ext = surface.vertices.max(axis=0) - surface.vertices.min(axis=0)
    assert start_radius(surface) == pytest.approx(0.5 * ext.max())  # 45 mm semi-axis
    assert start_radius(surface) == pytest.approx(0.045, rel=0.02)


def test_the_store_holds_the_seed_and_the_seeded_starts(clean):
    spec_path, _ = clean
    spec = load_spec(spec_path)
    store = BatchStore(spec_path.parent / "clean.sqlite", create=False)
    rows = list(store.rows())
    store.close()
    for row in rows:
        obj = next(o for o in spec.objects if o.name == row["object"])
        assert obj.sha256 == hashlib.sha256(obj.path.read_bytes()).hexdigest()
        assert row["seed"] == grasp_seed(3, obj.sha256, row["idx"])
        problem = batch_run.grasp_problem(spec, batch_run.GraspJob(obj, row["idx"], row["seed"]))
        start = np.array(row["result"]["history"][0]["sites"])
        np.testing.assert_allclose(start, [s.start for s in problem.sites], atol=1e-12)
    assert len({json.dumps(r["sites"]) for r in rows}) == len(rows)  # seeded: all differ


# ------------------------------------------------------------------------ bad specs


@pytest.mark.parametrize(
    "label, text, key",
    [
        ("no batch table", "[task]\nrobustness = 0.5\n", "batch"),
        ("zero grasps", SPEC.replace("{n}", "0"), "batch.grasps_per_object"),
        ("glob matches nothing", SPEC.replace("*.stl", "*.obj"), "batch.objects[0]"),
        ("missing file", SPEC.replace('"*.stl"', '"nope.stl"'), "batch.objects[0]"),
        ("unknown batch key", SPEC.replace("seed = 3", "sed = 3"), "batch.sed"),
        ("negative seed", SPEC.replace("seed = 3", "seed = -1"), "batch.seed"),
        ("sites list", SPEC + "[[sites]]\nstart = [0, 0, 0]\n", "sites"),
        ("object file", SPEC + '[object]\nfile = "a.stl"\n', "object.file"),
        ("no sites", SPEC.replace("sites = 4", ""), "batch.sites"),
        ("bad task key", SPEC.replace("robustness", "robust"), "task.robust"),
        ("bad friction", SPEC + "[contact]\nfriction = -1\n", "contact.friction"),
        ("bad planner value", SPEC.replace('"off"', '"sometimes"'), "planner.guidance"),
        ("sites with a hand", SPEC + '[hand]\ndescription = "utah_mit"\n', "batch.sites"),
    ],
)
def test_bad_specs_exit_2_with_one_line(tmp_path, capsys, label, text, key):
    spec = make_batch(tmp_path, text=text.replace("{n}", "2"))
    assert main(["batch", str(spec), "--workers", "0", "--store", str(tmp_path / "s")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"dexqp: error: {spec}: {key}: expected "), err
    assert "\n" not in err
    assert not (tmp_path / "s").exists() or not grasps(tmp_path / "s")


def test_a_hand_spec_seeds_each_grasp_s_approach(tmp_path):
    text = (
        '[batch]\nobjects = ["egg.stl"]\ngrasps_per_object = 3\n[hand]\ndescription = "utah_mit"\n'
    )
    spec = load_spec(make_batch(tmp_path, text=text))
    assert spec.sites is None and spec.planned == 3
    jobs = batch_run.pending_jobs(spec, {("egg.stl", 1)})
    assert [j.index for j in jobs] == [0, 2]
    for job in jobs:
        problem = batch_run.grasp_problem(spec, job)
        assert problem.settings.seed == job.seed == grasp_seed(0, job.object.sha256, job.index)
        assert problem.hand.approach == "auto"
        assert [s.name for s in problem.sites] == list(problem.hand.fingers)


def test_validate_true_stores_each_grasps_simulated_validation(tmp_path):
    """``validate = true`` with the real dexqp.validation (MuJoCo): every grasp's row (the
    converged ones and the others) holds a dexqp.validation/1 block whose ``held`` is the
    row's ``held``."""
    pytest.importorskip("mujoco")
    spec = make_batch(tmp_path, n=1, text=SPEC.replace("sites = 4", "sites = 4\nvalidate = true"))
    out = batch_run.run_batch(load_spec(spec), tmp_path / "v.sqlite", workers=0, progress=False)
    assert out.stored == 2
    store = BatchStore(tmp_path / "v.sqlite", create=False)
    rows = list(store.rows())
    report = store.report()
    store.close()
    for row in rows:
        v = row["validation"]
        assert v["schema"] == "dexqp.validation/1" and v["mode"] == "fingertips"
        assert len(v["directions"]) == 6 and bool(row["held"]) == v["held"]
        assert v["held"] == all(d["held"] for d in v["directions"]) or v["reason"]
    assert report["validated"] == len(rows)


def test_validate_calls_dexqp_validation_on_every_result(tmp_path, monkeypatch):
    """The hook against the documented signature ``validate(result_dict, mode=None)``
    returning ``.held`` and ``.to_json()``: a stand-in module records its calls."""
    calls = []

    class Report:
        def __init__(self, held):
            self.held = held

        def to_json(self):
            return {"held": self.held, "check": "stand-in"}

    def validate(result, mode=None):
        calls.append((result["schema"], mode))
        return Report(result["converged"])

    module = types.ModuleType("dexqp.validation")
    module.__spec__ = ModuleSpec("dexqp.validation", None)
    module.validate = validate
    monkeypatch.setitem(sys.modules, "dexqp.validation", module)
    spec = make_batch(tmp_path, n=2, text=SPEC.replace("sites = 4", "sites = 4\nvalidate = true"))
    out = batch_run.run_batch(load_spec(spec), tmp_path / "v.sqlite", workers=0, progress=False)
    assert out.stored == 4 and calls == [("dexqp.result/1", None)] * 4
    store = BatchStore(tmp_path / "v.sqlite", create=False)
    for row in store.rows():
        assert row["held"] == row["converged"]
        assert row["validation"] == {"held": row["converged"], "check": "stand-in"}
    report = store.report()
    store.close()
    assert report["validated"] == 4 and report["held"] == report["converged"]


def test_progress_is_a_bar_on_a_terminal_and_plain_lines_otherwise():
    from dexqp.io.batch_store import GraspRow

    row = GraspRow("a", 0, 1, "converged", True, 0.0, 0.1, True, [], None, 0.0, 0.0, 0.0, "w",
                   None, None, {})  # fmt: skip
    for bar in (True, False):
        stream = io.StringIO()
        p = batch_run.Progress(total=3, done=1, stream=stream, bar=bar)
        p.update(row)
        p.update(replace(row, converged=False, status="stalled"))
        p.close()
        text = stream.getvalue()
        if bar:  # tqdm: count, rate, the converged count as a postfix
            assert "3/3" in text and "grasp/s" in text and "converged=1" in text
        else:
            assert text == text.strip() + "\n" and text.startswith("dexqp batch: 3/3 grasps stored")
            assert "(1 converged this run)" in text


def test_the_example_spec_runs_reports_and_exports(tmp_path, capsys):
    spec = EXAMPLES / "batch" / "spec.toml"
    store = tmp_path / "example.sqlite"
    assert main(["batch", str(spec), "--workers", "0", "--store", str(store)]) == 0
    assert capsys.readouterr().err.strip().splitlines()[-1].startswith("dexqp batch: done: 8/8")
    assert main(["batch", str(spec), "--store", str(store), "--report"]) == 0
    out = capsys.readouterr().out
    assert "8/8 grasps stored" in out and "../meshes/egg.stl" in out and "capsule.stl" in out
    assert main(["batch", str(spec), "--store", str(store), "--export", str(tmp_path / "g")]) == 0
    lines = [json.loads(x) for x in (tmp_path / "g").read_text().splitlines()]
    assert len(lines) == 8 and {"object", "index", "status", "result"} <= set(lines[0])


def test_ray_missing_is_one_line(tmp_path, capsys, monkeypatch):
    spec = make_batch(tmp_path, n=1)
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    assert main(["batch", str(spec), "--ray", "local", "--store", str(tmp_path / "s")]) == 2
    err = capsys.readouterr().err.strip()
    assert (
        err
        == "dexqp: error: --ray: expected the ray package (pip install 'dexqp[ray]'), got 'local'"
    )


# ------------------------------------------------------------------------ the store


def test_report_export_and_rerun_that_plans_nothing(clean, tmp_path, capsys, monkeypatch):
    spec, reference = clean
    store = spec.parent / "clean.sqlite"
    db = sqlite3.connect(store)
    assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    stamps = db.execute("SELECT created_at FROM grasps ORDER BY object, idx").fetchall()
    db.close()

    assert main(["batch", str(spec), "--store", str(store), "--report", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    statuses = [s for s, _ in reference.values()]
    assert (r["planned"], r["done"]) == (10, 10)
    assert r["converged"] == statuses.count("converged")
    assert r["statuses"] == {s: statuses.count(s) for s in set(statuses)}
    assert r["objects"] == {
        o: {
            "planned": 5,
            "done": 5,
            "converged": sum(s == "converged" for (n, _), (s, _) in reference.items() if n == o),
        }
        for o in ("capsule.stl", "egg.stl")
    }
    assert r["grasps_per_second"] > 0 and r["runs"] == 1

    out = tmp_path / "g.jsonl"
    assert main(["batch", str(spec), "--store", str(store), "--export", str(out)]) == 0
    lines = [json.loads(x) for x in out.read_text().splitlines()]
    assert [(x["object"], x["index"]) for x in lines] == sorted(reference)
    for x in lines:
        assert x["status"] == reference[(x["object"], x["index"])][0] == x["result"]["status"]
        assert x["result"]["schema"] == "dexqp.result/1"

    planned = []
    monkeypatch.setattr(batch_run, "plan_grasp", lambda *a: planned.append(a))
    monkeypatch.setattr(batch_run, "warm", lambda *a: planned.append(a))
    assert main(["batch", str(spec), "--store", str(store), "--workers", "0"]) == 0
    assert "nothing to do" in capsys.readouterr().err
    assert planned == []  # no model built, no grasp planned
    db = sqlite3.connect(store)
    assert db.execute("SELECT created_at FROM grasps ORDER BY object, idx").fetchall() == stamps
    db.close()


def test_a_store_of_other_settings_or_a_changed_object_is_refused(clean, tmp_path, capsys):
    spec, _ = clean
    folder = tmp_path / "b"
    other = make_batch(folder, n=2)
    store = folder / "s.sqlite"
    assert main(["batch", str(other), "--workers", "0", "--store", str(store)]) == 0
    capsys.readouterr()
    other.write_text(SPEC.format(n=2).replace("seed = 3", "seed = 4"))
    assert main(["batch", str(other), "--workers", "0", "--store", str(store)]) == 2
    assert "--store: expected the store of a batch with the same settings" in (
        capsys.readouterr().err
    )
    other.write_text(SPEC.format(n=3))  # more grasps per object: the batch grows
    assert main(["batch", str(other), "--workers", "0", "--store", str(store)]) == 0
    assert len(grasps(store)) == 6
    capsys.readouterr()
    (folder / "egg.stl").write_bytes((folder / "capsule.stl").read_bytes())
    assert main(["batch", str(other), "--workers", "0", "--store", str(store)]) == 2
    err = capsys.readouterr().err
    assert "batch.objects: expected the file whose 3 grasps are stored" in err


# ------------------------------------------------------------------------ where it runs


def test_two_worker_processes_give_the_same_grasps(clean, tmp_path):
    spec, reference = clean
    rows = []
    out = batch_run.run_batch(
        load_spec(spec), tmp_path / "p.sqlite", workers=2, progress=False, on_row=rows.append
    )
    assert out.stored == 10 and out.where == "2 local processes"
    assert len({r.worker for r in rows}) == 2  # both workers planned
    assert all(r.worker.split(":")[1] != str(os.getpid()) for r in rows)
    assert_same(grasps(tmp_path / "p.sqlite"), reference)


def test_ray_local_gives_the_same_grasps(clean, tmp_path):
    ray = pytest.importorskip("ray")
    spec, reference = clean
    ray.init(num_cpus=2, include_dashboard=False)
    try:
        out = batch_run.run_batch(load_spec(spec), tmp_path / "r.sqlite", ray="local")
    finally:
        ray.shutdown()
    assert out.stored == 10 and out.where.startswith("Ray")
    assert_same(grasps(tmp_path / "r.sqlite"), reference)


# ------------------------------------------------------------------------ killed and resumed


def start_batch(spec, store, workers=1):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen(
        [sys.executable, "-m", "dexqp", "batch", str(spec), "--store", str(store)]
        + ["--workers", str(workers)],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group: the signal reaches its workers
    )


def wait_for_rows(proc, store, count, timeout=120.0) -> int:
    """Poll the store (a reader beside the running batch) until it holds ``count`` rows."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if store.exists():
            try:
                s = BatchStore(store, create=False)
                done = s.report()["done"]
                s.close()
            except Exception:  # the batch is still creating the file
                done = 0
            if done >= count:
                return done
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.01)
    raise AssertionError("the batch stored no rows in time")


def test_sigkill_mid_run_then_resume_stores_every_grasp_once(clean, tmp_path):
    spec, reference = clean
    store = tmp_path / "k.sqlite"
    proc = start_batch(spec, store)
    wait_for_rows(proc, store, 2)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    at_kill = grasps(store)
    assert 2 <= len(at_kill) < 10  # killed mid-run
    proc = start_batch(spec, store, workers=2)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    db = sqlite3.connect(store)
    assert db.execute(
        "SELECT COUNT(*), COUNT(DISTINCT object || '/' || idx) FROM grasps"
    ).fetchone() == (10, 10)
    db.close()
    assert_same(grasps(store), reference)
    for key, value in at_kill.items():  # what was stored before the kill is kept as it was
        assert grasps(store)[key][0] == value[0]


def test_ctrl_c_stops_with_one_line_and_status_130(clean, tmp_path):
    spec, reference = clean
    store = tmp_path / "i.sqlite"
    proc = start_batch(spec, store)
    wait_for_rows(proc, store, 1)
    os.killpg(proc.pid, signal.SIGINT)  # as a terminal's Ctrl-C: the whole group
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert last.startswith("dexqp batch: interrupted: ") and "again to continue" in last
    stored = grasps(store)
    assert 1 <= len(stored) < 10
    for key, value in stored.items():
        assert value[0] == reference[key][0]
