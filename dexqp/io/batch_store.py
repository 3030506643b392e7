"""The store of a batch: one SQLite database, one row per grasp (docs/batch.md).

Why SQLite: it is in Python's standard library (no new dependency), a single file that
pandas (``read_sql``), polars, DuckDB and the ``sqlite3`` shell read directly, and it
gives what resuming needs: a transaction per grasp (a row is there whole or not at
all, whatever moment the process is killed) and a UNIQUE key ``(object, idx)`` (no
grasp stored twice). The journal is in WAL mode (write-ahead log): readers see the last
committed rows without blocking the writer, so ``dexqp batch SPEC --report`` reads a
store that a running batch is writing. ``synchronous = NORMAL``: with WAL a committed
row survives the process being killed (SIGKILL); only a power cut may lose the last
transactions, and never half a row.

Tables:

- ``grasps``: one row per finished grasp (:data:`GRASP_COLUMNS`); ``result`` holds the
  full ``dexqp.result/1`` JSON beside the queryable columns.
- ``objects``: name, SHA-256 of the file, grasps planned, model build time of the last
  run that built it [s].
- ``runs``: one row per ``dexqp batch`` run: start and last-write times (unix seconds),
  workers, where it ran, grasps stored.
- ``meta``: key/value: ``schema``, ``spec`` (the spec's path), ``settings_sha256``.

Only the process that runs the batch writes (the workers send their rows to it).
"""

from __future__ import annotations

import json
import sqlite3
import time
from dataclasses import dataclass
from pathlib import Path

from dexqp.errors import InputError

SCHEMA = "dexqp.batch-store/1"

#: columns of the grasps table: (name, SQL type, meaning)
GRASP_COLUMNS = (
    ("object", "TEXT NOT NULL", "the object's name (path relative to the spec)"),
    ("idx", "INTEGER NOT NULL", "the grasp's index 0 .. grasps_per_object - 1"),
    ("seed", "INTEGER NOT NULL", "the grasp's seed (docs/batch.md)"),
    ("status", "TEXT NOT NULL", "converged, stalled, max_iterations, infeasible or error"),
    ("converged", "INTEGER NOT NULL", "1 if converged, else 0"),
    ("objective", "REAL", "final Phi [N^2] (NULL for an error)"),
    ("epsilon_l1", "REAL", "Ferrari-Canny epsilon (L1) of the final sites [N]"),
    ("force_closure", "INTEGER", "1 if the final sites are in force closure"),
    ("sites", "TEXT", "JSON [[x, y, z], ...] final site positions [m]"),
    ("q", "TEXT", "JSON hand configuration (7 + m) or NULL without a hand"),
    ("total_s", "REAL", "planning wall time (timing.total_s) [s]"),
    ("wall_s", "REAL", "the worker's wall time for the whole grasp [s]"),
    ("cpu_s", "REAL", "the worker's CPU time (user + system) for the whole grasp [s]"),
    ("worker", "TEXT", "host:pid of the process that planned it"),
    ("run", "INTEGER", "the runs.id of the run that stored it"),
    ("created_at", "REAL NOT NULL", "when it was stored (unix seconds, UTC)"),
    ("validation", "TEXT", "JSON of dexqp validate's report, NULL when not validated"),
    ("held", "INTEGER", "1 if validation says the grasp holds, NULL when not validated"),
    ("result", "TEXT NOT NULL", "the dexqp.result/1 JSON ({'error': ...} for an error)"),
)
COLUMN_NAMES = tuple(c[0] for c in GRASP_COLUMNS)


@dataclass(frozen=True)
class GraspRow:
    """One grasp as stored (:data:`GRASP_COLUMNS` but ``run`` and ``created_at``, which
    the store sets)."""

    object: str
    idx: int
    seed: int
    status: str
    converged: bool
    objective: float | None
    epsilon_l1: float | None
    force_closure: bool | None
    sites: list | None
    q: list | None
    total_s: float | None
    wall_s: float
    cpu_s: float
    worker: str
    validation: dict | None
    held: bool | None
    result: dict


def _json(value) -> str | None:
    return None if value is None else json.dumps(value, allow_nan=False)


def _int(value) -> int | None:
    return None if value is None else int(bool(value))


class BatchStore:
    """A batch's SQLite store (module docstring). ``create`` makes the file and its
    tables if missing; otherwise a missing file is an :class:`InputError` (``--store``)."""

    def __init__(self, path, create: bool = True):
        self.path = Path(path)
        if not create and not self.path.is_file():
            raise InputError("--store", "an existing batch store (run the batch first)", str(path))
        try:
            self.db = sqlite3.connect(str(self.path), timeout=60.0, isolation_level=None)
            self.db.execute("PRAGMA journal_mode = WAL")
            self.db.execute("PRAGMA synchronous = NORMAL")
            if create:
                self._create()
            row = self.db.execute("SELECT value FROM meta WHERE key = 'schema'").fetchone()
        except sqlite3.DatabaseError as exc:
            raise InputError("--store", f"a dexqp batch store ({exc})", str(path)) from None
        if row is None or row[0] != SCHEMA:
            raise InputError("--store", f"a store of schema {SCHEMA}", row and row[0])

    def _create(self) -> None:
        cols = ",\n  ".join(f"{name} {kind}" for name, kind, _ in GRASP_COLUMNS)
        with self.transaction():
            self.db.execute("CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT)")
            self.db.execute(
                "CREATE TABLE IF NOT EXISTS objects (name TEXT PRIMARY KEY, sha256 TEXT NOT NULL,"
                " planned INTEGER NOT NULL, model_s REAL)"
            )
            self.db.execute(
                "CREATE TABLE IF NOT EXISTS runs (id INTEGER PRIMARY KEY, started_at REAL NOT "
                "NULL, finished_at REAL, workers INTEGER, backend TEXT, stored INTEGER NOT "
                "NULL DEFAULT 0)"
            )
            self.db.execute(
                f"CREATE TABLE IF NOT EXISTS grasps (\n  {cols},\n  UNIQUE (object, idx))"
            )
            self.db.execute("INSERT OR IGNORE INTO meta VALUES ('schema', ?)", (SCHEMA,))

    def transaction(self):
        """A context manager: BEGIN IMMEDIATE ... COMMIT (ROLLBACK on an exception)."""
        store = self

        class _Tx:
            def __enter__(self):
                store.db.execute("BEGIN IMMEDIATE")

            def __exit__(self, kind, exc, tb):
                store.db.execute("COMMIT" if kind is None else "ROLLBACK")
                return False

        return _Tx()

    def close(self) -> None:
        self.db.close()

    # -- the batch's identity ------------------------------------------------------------

    def meta(self, key: str) -> str | None:
        row = self.db.execute("SELECT value FROM meta WHERE key = ?", (key,)).fetchone()
        return None if row is None else row[0]

    def bind(self, spec) -> None:
        """Tie the store to ``spec`` (:class:`dexqp.io.batch_spec.BatchSpec`): a new store
        takes its settings; a store of other settings, or whose objects' files changed
        since their grasps were stored, is an :class:`InputError`. Records the objects
        and the number of grasps planned for each."""
        digest = spec.settings_sha256
        with self.transaction():
            stored = self.meta("settings_sha256")
            if stored is not None and stored != digest:
                raise InputError(
                    "--store",
                    f"the store of a batch with the same settings (it was made by a spec "
                    f"whose settings hash {stored[:12]}..., this spec's is {digest[:12]}...;"
                    " give another --store)",
                    str(self.path),
                )
            self.db.execute("INSERT OR REPLACE INTO meta VALUES ('settings_sha256', ?)", (digest,))
            self.db.execute("INSERT OR REPLACE INTO meta VALUES ('spec', ?)", (str(spec.path),))
            for obj in spec.objects:
                row = self.db.execute(
                    "SELECT sha256 FROM objects WHERE name = ?", (obj.name,)
                ).fetchone()
                if row is not None and row[0] != obj.sha256:
                    done = self.db.execute(
                        "SELECT COUNT(*) FROM grasps WHERE object = ?", (obj.name,)
                    ).fetchone()[0]
                    if done:
                        raise InputError(
                            "batch.objects",
                            f"the file whose {done} grasps are stored (its content changed "
                            "since; give another --store)",
                            obj.name,
                        )
                self.db.execute(
                    "INSERT INTO objects (name, sha256, planned) VALUES (?, ?, ?) ON CONFLICT "
                    "(name) DO UPDATE SET sha256 = excluded.sha256, planned = excluded.planned",
                    (obj.name, obj.sha256, spec.grasps_per_object),
                )

    def set_model_time(self, name: str, seconds: float) -> None:
        with self.transaction():
            self.db.execute("UPDATE objects SET model_s = ? WHERE name = ?", (seconds, name))

    def start_run(self, workers: int, backend: str) -> int:
        now = time.time()
        with self.transaction():
            cur = self.db.execute(
                "INSERT INTO runs (started_at, finished_at, workers, backend) VALUES (?, ?, ?, ?)",
                (now, now, workers, backend),
            )
        return int(cur.lastrowid)

    # -- grasps ---------------------------------------------------------------------------

    def done(self) -> set[tuple[str, int]]:
        """Every stored (object, idx)."""
        return {(o, int(i)) for o, i in self.db.execute("SELECT object, idx FROM grasps")}

    def insert(self, row: GraspRow, run: int) -> None:
        """Store one grasp and count it in its run: one transaction."""
        now = time.time()
        values = (
            row.object,
            int(row.idx),
            int(row.seed),
            row.status,
            int(bool(row.converged)),
            row.objective,
            row.epsilon_l1,
            _int(row.force_closure),
            _json(row.sites),
            _json(row.q),
            row.total_s,
            row.wall_s,
            row.cpu_s,
            row.worker,
            run,
            now,
            _json(row.validation),
            _int(row.held),
            json.dumps(row.result, allow_nan=False),
        )
        marks = ", ".join("?" * len(COLUMN_NAMES))
        with self.transaction():
            self.db.execute(
                f"INSERT INTO grasps ({', '.join(COLUMN_NAMES)}) VALUES ({marks})", values
            )
            self.db.execute(
                "UPDATE runs SET stored = stored + 1, finished_at = ? WHERE id = ?", (now, run)
            )

    def rows(self):
        """Every stored grasp as a dict of its columns (JSON columns decoded), ordered by
        (object, idx)."""
        cur = self.db.execute(f"SELECT {', '.join(COLUMN_NAMES)} FROM grasps ORDER BY object, idx")
        for values in cur:
            row = dict(zip(COLUMN_NAMES, values))
            for key in ("sites", "q", "validation", "result"):
                if row[key] is not None:
                    row[key] = json.loads(row[key])
            for key in ("converged", "force_closure", "held"):
                if row[key] is not None:
                    row[key] = bool(row[key])
            yield row

    # -- the summary ------------------------------------------------------------------------

    def report(self) -> dict:
        """The summary (``dexqp.batch-report/1``), read in one transaction: planned, done,
        converged, errors, statuses, per-object counts and the rates.

        Rates: grasps stored / time spent, where the time of a run is from its start to
        its last stored grasp (so the time between runs does not count)."""
        self.db.execute("BEGIN")
        try:
            objects = {
                name: {"planned": int(p), "done": 0, "converged": 0}
                for name, p in self.db.execute("SELECT name, planned FROM objects ORDER BY name")
            }
            statuses: dict[str, int] = {}
            held = 0
            validated = 0
            for name, status, conv, h, n in self.db.execute(
                "SELECT object, status, converged, held, COUNT(*) FROM grasps "
                "GROUP BY object, status, converged, held"
            ):
                o = objects.setdefault(name, {"planned": 0, "done": 0, "converged": 0})
                o["done"] += n
                o["converged"] += n if conv else 0
                statuses[status] = statuses.get(status, 0) + n
                if h is not None:
                    validated += n
                    held += n if h else 0
            runs = self.db.execute(
                "SELECT COUNT(*), SUM(stored), SUM(finished_at - started_at) FROM runs"
            ).fetchone()
        finally:
            self.db.execute("COMMIT")
        done = sum(o["done"] for o in objects.values())
        converged = sum(o["converged"] for o in objects.values())
        stored, seconds = int(runs[1] or 0), float(runs[2] or 0.0)
        rate = stored / seconds if seconds > 0 else None
        conv_rate = None if rate is None or not done else rate * converged / done
        return {
            "schema": "dexqp.batch-report/1",
            "store": str(self.path),
            "planned": sum(o["planned"] for o in objects.values()),
            "done": done,
            "converged": converged,
            "errors": statuses.get("error", 0),
            "statuses": dict(sorted(statuses.items())),
            "validated": validated,
            "held": held if validated else None,
            "objects": objects,
            "runs": int(runs[0]),
            "seconds": seconds,
            "grasps_per_second": rate,
            "converged_per_second": conv_rate,
        }
