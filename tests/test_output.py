"""Writing outputs (dexqp.io.output): checked before planning, atomic, never an input."""

from __future__ import annotations

import json
import os

import pytest
from conftest import SPHERE_TASK, cli, strict_json, write_task

from dexqp.errors import InputError
from dexqp.io.output import check_output, write_atomic, write_json_atomic

LOCAL = SPHERE_TASK + '[planner]\nguidance = "off"\nmax_iterations = 5\n'


def test_a_write_that_fails_part_way_leaves_the_old_file(tmp_path):
    out = tmp_path / "r.json"
    out.write_text('{"old": 1}\n')

    def half_then_fail(tmp):
        tmp.write_text('{"new": ')  # a partial file, as a full disk would leave
        raise OSError(28, "No space left on device")

    with pytest.raises(InputError, match="No space left on device"):
        write_atomic(out, half_then_fail)
    assert json.loads(out.read_text()) == {"old": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.json"]  # no temporary left


def test_json_is_written_whole_and_finite(tmp_path):
    out = write_json_atomic(tmp_path / "x.json", {"a": [1.0, float("inf")], "b": float("nan")})
    data = strict_json(out.read_text())
    assert data == {"a": [1.0, None], "b": None, "non_finite": {"a[1]": "inf", "b": "nan"}}


def test_check_output_refuses_inputs_directories_and_missing_folders(tmp_path):
    task = write_task(tmp_path, LOCAL)
    with pytest.raises(InputError, match="--json: expected a path other than the input"):
        check_output(task, [task])
    (tmp_path / "link.toml").symlink_to(task)
    for alias in (tmp_path / "." / "task.toml", tmp_path / "link.toml"):
        with pytest.raises(InputError, match="other than the input"):
            check_output(alias, [str(task)])
    with pytest.raises(InputError, match="this is a directory"):
        check_output(tmp_path, [task])
    with pytest.raises(InputError, match="does not exist"):
        check_output(tmp_path / "nope" / "r.json", [task])
    assert check_output(tmp_path / "r.json", [task]) == tmp_path / "r.json"


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_check_output_refuses_a_read_only_folder(tmp_path):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o500)
    try:
        with pytest.raises(InputError, match="not writable|writable folder"):
            check_output(folder / "r.json")
    finally:
        folder.chmod(0o700)


def test_solve_never_replaces_its_task_file(tmp_path):
    task = write_task(tmp_path, LOCAL)
    before = task.read_text()
    status, out, err = cli("solve", task, "--json", task)
    assert status == 2 and out == ""
    assert err.count("\n") == 1 and "--json" in err and "no file was written" in err
    assert task.read_text() == before


def test_output_is_checked_before_planning(tmp_path):
    """OUT a directory: the error comes at once, before the plan (nothing on stdout)."""
    task = write_task(tmp_path, LOCAL)
    status, out, err = cli("solve", task, "--json", tmp_path)
    assert status == 2 and out == "" and "directory" in err
    status, out, err = cli("solve", task, "--plot", tmp_path / "fig.unknownformat")
    assert status == 2 and out == "" and "--plot" in err


def test_bad_input_leaves_an_existing_output_and_says_so(tmp_path):
    out = tmp_path / "r.json"
    out.write_text('{"old": 1}\n')
    task = write_task(tmp_path, LOCAL.replace("radius = 0.05", "radius = -1"))
    status, _, err = cli("solve", task, "--json", out)
    assert status == 2 and "object.radius" in err and "no file was written" in err
    assert json.loads(out.read_text()) == {"old": 1}


def test_metrics_never_replaces_the_result_it_reads(tmp_path):
    task = write_task(tmp_path, LOCAL)
    result = tmp_path / "r.json"
    assert cli("solve", task, "--json", result)[0] in (0, 1)
    before = result.read_text()
    status, _, err = cli("metrics", result, "--json", result)
    assert status == 2 and "other than the input" in err
    assert result.read_text() == before
    status, _, err = cli("metrics", result, "--json", tmp_path / "m.json")
    assert status == 0, err
    assert "epsilon_l1" in strict_json((tmp_path / "m.json").read_text())


def test_an_atomic_write_keeps_the_usual_permissions(tmp_path):
    """A new OUT gets 0o666 less the umask (not the temporary file's 0o600); a replaced
    OUT keeps its own mode."""
    umask = os.umask(0o022)
    try:
        new = write_json_atomic(tmp_path / "new.json", {"a": 1})
        assert new.stat().st_mode & 0o777 == 0o644
        old = tmp_path / "old.json"
        old.write_text("{}")
        old.chmod(0o640)
        write_json_atomic(old, {"a": 2})
        assert old.stat().st_mode & 0o777 == 0o640 and json.loads(old.read_text()) == {"a": 2}
    finally:
        os.umask(umask)


def test_a_file_size_limit_leaves_the_old_file(tmp_path):
    """The issue's case: a file-size limit (RLIMIT_FSIZE) stops the write part-way; the
    earlier OUT stays whole and the error is one InputError (in a child process, so that
    the limit binds nothing else)."""
    from conftest import run_python

    out = tmp_path / "r.json"
    out.write_text('{"old": 1}\n')
    script = (
        "import resource\n"
        "hard = resource.getrlimit(resource.RLIMIT_FSIZE)[1]\n"
        "resource.setrlimit(resource.RLIMIT_FSIZE, (4096, hard))\n"
        "from dexqp.errors import InputError\n"
        "from dexqp.io.output import write_json_atomic\n"
        "try:\n"
        f"    write_json_atomic({str(out)!r}, {{'big': list(range(100000))}})\n"
        "except InputError as exc:\n"
        "    print(exc)\n"
    )
    proc = run_python("-c", script)
    assert proc.returncode == 0, proc.stderr
    assert "--json: expected a writable path" in proc.stdout and "left as it was" in proc.stdout
    assert json.loads(out.read_text()) == {"old": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.json"]
