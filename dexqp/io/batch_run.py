"""Running a batch: the grasps of a spec planned by worker processes or Ray, stored as they
finish (docs/batch.md).

One grasp, anywhere (:func:`plan_grasp`): the object's template problem (the spec's task
sections, the object and placeholder sites, read by
:func:`dexqp.io.taskfile.problem_from_table`; built once per worker process and
object), its sites from the grasp's seed (:func:`dexqp.io.batch_spec.grasp_seed`,
:func:`dexqp.planning.starts.random_starts`, read by :func:`dexqp.io.taskfile.plain_sites`),
:func:`dexqp.plan`, and the row (:class:`dexqp.io.batch_store.GraspRow`). A grasp
depends only on (spec, object file, index): the same statuses and sites whichever
worker, process pool or Ray cluster ran it.

The run (:func:`run_batch`):

1. The store's stored (object, idx) are skipped: a finished batch plans nothing, not
   even the objects' models.
2. The parent builds each object that has grasps left once (the mesh model and, with
   global guidance, the object model: both go to dexqp's disk cache,
   :mod:`dexqp.cache`), so that the workers load them instead of each building them,
   and checks the backends and the starts (an :class:`InputError` before any work).
3. The grasps go to the workers (``workers`` local processes; ``0`` plans in this
   process; or Ray tasks) with at most :data:`IN_FLIGHT_PER_WORKER` per worker in flight;
   each finished grasp is stored by this process in one transaction.
4. Ctrl-C (KeyboardInterrupt): no grasp is started any more, the running ones are
   stored as they finish (a second Ctrl-C drops them; on Ray they are cancelled), and
   the outcome says ``interrupted``. A SIGKILL loses the running grasps only: they are
   planned again by the next run.
"""

from __future__ import annotations

import os
import signal
import socket
import sys
import time
from collections import OrderedDict
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace

import numpy as np

from dexqp.errors import DexqpError, InputError
from dexqp.io.batch_spec import BatchObject, BatchSpec, grasp_seed
from dexqp.io.batch_store import BatchStore, GraspRow

#: grasps queued per worker beyond the one it plans: keeps every worker busy while the
#: parent stores, and bounds what an interruption leaves unfinished
IN_FLIGHT_PER_WORKER = 2
#: modules the worker processes' fork server imports once, before forking them
WORKER_PRELOAD = ("dexqp.io.batch_run", "dexqp.planning.planner", "dexqp.geometry.mesh")
#: plain progress lines (no terminal) at most this often [s]
PLAIN_PROGRESS_S = 5.0


@dataclass(frozen=True)
class GraspJob:
    """One grasp to plan: the object, its index and seed."""

    object: BatchObject
    index: int
    seed: int


def pending_jobs(spec: BatchSpec, done: set[tuple[str, int]]) -> list[GraspJob]:
    """The spec's grasps not in ``done``, by object then index."""
    return [
        GraspJob(obj, i, grasp_seed(spec.seed, obj.sha256, i))
        for obj in spec.objects
        for i in range(spec.grasps_per_object)
        if (obj.name, i) not in done
    ]


# ------------------------------------------------------------------------- one grasp

#: template problems built in this process: (settings hash, name, file sha256) -> problem,
#: the most recently used :data:`TEMPLATES_KEPT` (the grasps come object by object)
_TEMPLATES: OrderedDict[tuple[str, str, str], object] = OrderedDict()
TEMPLATES_KEPT = 8


def template_problem(spec: BatchSpec, obj: BatchObject):
    """The object's problem with placeholder sites (module docstring), built once per
    process."""
    from dexqp.io.taskfile import problem_from_table

    key = (spec.settings_sha256, obj.name, obj.sha256)
    problem = _TEMPLATES.get(key)
    if problem is None:
        problem = problem_from_table(spec.task_table(obj), spec.base_dir, source=str(spec.path))
        _TEMPLATES[key] = problem
        while len(_TEMPLATES) > TEMPLATES_KEPT:
            _TEMPLATES.popitem(last=False)
    _TEMPLATES.move_to_end(key)
    return problem


def grasp_problem(spec: BatchSpec, job: GraspJob):
    """The problem of one grasp: the template with the grasp's seeded sites (free sites),
    or with ``planner.seed`` = the grasp's seed (a hand)."""
    from dexqp.io.taskfile import plain_sites

    template = template_problem(spec, job.object)
    if spec.sites is None:
        return template.with_settings(seed=job.seed)
    from dexqp.planning.starts import random_starts

    starts = random_starts(
        template.surface, template.center, spec.sites, np.random.default_rng(job.seed)
    )
    sites = plain_sites(spec.task_table(job.object, starts)["sites"])
    return replace(template, sites=tuple(sites))


def validate_result(result: dict):
    """(validation JSON, held) of ``dexqp.validation.validate(result, mode=None)`` (the
    hand mode when the result has a hand, else fingertips; docs/validation.md). Loaded
    when used: it needs MuJoCo, and a spec with ``validate = true`` is refused without it
    (:func:`dexqp.io.batch_spec.spec_from_table`)."""
    import importlib

    # the module as registered (sys.modules): a test may stand one in
    validation = importlib.import_module("dexqp.validation")
    report = validation.validate(result, mode=None)
    return report.to_json(), bool(report.held)


def worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def plan_grasp(spec: BatchSpec, job: GraspJob) -> GraspRow:
    """Plan one grasp and return its row. A grasp that raises is stored with status
    "error" and the message (``result = {"error": ...}``): a dataset run does not stop at
    one bad grasp, and a rerun does not retry it (delete its row to retry)."""
    from dexqp.planning.planner import plan

    t0, c0 = time.perf_counter(), time.process_time()
    try:
        result = plan(grasp_problem(spec, job))
        data = result.to_json()
        validation, held = validate_result(data) if spec.validate else (None, None)
    except Exception as exc:  # stored as the grasp's outcome, see the docstring
        message = f"{type(exc).__name__}: {exc}".splitlines()[0]
        return GraspRow(
            job.object.name, job.index, job.seed, "error", False, None, None, None, None, None,
            None, time.perf_counter() - t0, time.process_time() - c0, worker_name(), None, None,
            {"error": message},
        )  # fmt: skip
    m = result.metrics
    return GraspRow(
        object=job.object.name,
        idx=job.index,
        seed=job.seed,
        status=result.status,
        converged=result.converged,
        objective=float(result.objective),
        epsilon_l1=None if m is None else float(m.epsilon_l1),
        force_closure=None if m is None else bool(m.force_closure),
        sites=result.positions().tolist(),
        q=None if result.q is None else np.asarray(result.q).tolist(),
        total_s=float(result.timing.total_s),
        wall_s=time.perf_counter() - t0,
        cpu_s=time.process_time() - c0,
        worker=worker_name(),
        validation=validation,
        held=held,
        result=data,
    )


def warm(spec: BatchSpec, obj: BatchObject) -> float:
    """Build the object's models in this process, and so in the disk cache: the mesh
    model, the task's contact bound (:mod:`dexqp.planning.bounds`, which every plan
    computes first) and, with global guidance, the object model; this checks the backends
    and the starts of its first grasp too. Returns the seconds it took."""
    from dexqp.planning.planner import guided, task_bounds_of

    t0 = time.perf_counter()
    problem = grasp_problem(spec, GraspJob(obj, 0, grasp_seed(spec.seed, obj.sha256, 0)))
    if guided(problem):
        from dexqp.grasp.object_model import ObjectModel

        ObjectModel.build(problem.surface, problem.settings.sample_points, problem.settings.seed)
    task_bounds_of(problem)  # prepare(problem) first: backends and starts
    return time.perf_counter() - t0


# ------------------------------------------------------------------------- executors


def _init_worker() -> None:
    """Worker processes ignore SIGINT: the parent handles Ctrl-C and stops them."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class _Serial:
    """Plans in this process (``workers = 0``)."""

    name = "this process"

    def __init__(self, spec):
        self.spec = spec
        self.queue: list[GraspJob] = []

    capacity = 1

    def submit(self, job):
        self.queue.append(job)

    def wait(self) -> list[GraspRow]:
        return [plan_grasp(self.spec, self.queue.pop(0))]

    def in_flight(self) -> int:
        return len(self.queue)

    def drop_queued(self) -> None:
        self.queue.clear()

    def close(self, abandon: bool = False) -> None:
        pass


class _Pool:
    """``workers`` local processes (``forkserver``: each worker is forked from a server
    that has imported the planner once (:data:`WORKER_PRELOAD`), and inherits no threads
    of this process)."""

    def __init__(self, spec, workers: int):
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(list(WORKER_PRELOAD))
        self.spec = spec
        self.name = f"{workers} local processes"
        self.capacity = workers * (1 + IN_FLIGHT_PER_WORKER)
        self.pool = ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker)
        self.pool.submit(os.getpid)  # start the processes now, while the models are built
        self.futures: set = set()

    def submit(self, job):
        self.futures.add(self.pool.submit(plan_grasp, self.spec, job))

    def wait(self) -> list[GraspRow]:
        from concurrent.futures import FIRST_COMPLETED, wait
        from concurrent.futures.process import BrokenProcessPool

        done, self.futures = wait(self.futures, return_when=FIRST_COMPLETED)
        try:
            return [f.result() for f in done if not f.cancelled()]
        except BrokenProcessPool:
            raise DexqpError(
                "batch: a worker process died (killed, or out of memory); the stored grasps "
                "are kept: run the same command again to continue"
            ) from None

    def in_flight(self) -> int:
        return len(self.futures)

    def drop_queued(self) -> None:
        self.futures = {f for f in self.futures if not f.cancel()}

    def close(self, abandon: bool = False) -> None:
        if abandon:  # a second Ctrl-C: stop the running grasps now
            for f in self.futures:
                f.cancel()
            for p in list(getattr(self.pool, "_processes", {}).values()):
                p.terminate()
        self.pool.shutdown(wait=True, cancel_futures=True)


class _Ray:
    """Ray tasks on the cluster at ``address`` (``"local"``: start one on this machine).
    A Ray that is already initialised in this process is used as it is."""

    def __init__(self, spec, address: str, workers: int | None):
        try:
            import ray
        except ImportError:
            raise InputError(
                "--ray", "the ray package (pip install 'dexqp[ray]')", address
            ) from None
        import logging

        self.ray = ray
        self.started = False
        if not ray.is_initialized():
            kwargs = {"include_dashboard": False, "logging_level": logging.WARNING}
            if address == "local":
                if workers:
                    kwargs["num_cpus"] = workers
            else:
                kwargs["address"] = address
            try:
                ray.init(**kwargs)
            except Exception as exc:  # a cluster that cannot be reached
                raise InputError(
                    "--ray", f"a reachable Ray cluster address or 'local' ({exc})", address
                ) from None
            self.started = True
        cpus = int(ray.cluster_resources().get("CPU", 1))
        self.name = f"Ray ({cpus} CPUs)"
        self.capacity = max(1, cpus) * (1 + IN_FLIGHT_PER_WORKER)
        self.task = ray.remote(num_cpus=1)(plan_grasp)
        self.spec_ref = ray.put(spec)
        self.refs: list = []

    def submit(self, job):
        self.refs.append(self.task.remote(self.spec_ref, job))

    def wait(self) -> list[GraspRow]:
        done, self.refs = self.ray.wait(self.refs, num_returns=1)
        return self.ray.get(done)

    def in_flight(self) -> int:
        return len(self.refs)

    def drop_queued(self) -> None:
        for ref in self.refs:
            self.ray.cancel(ref)  # a queued task is dropped; a running one finishes
        self.refs = []

    def close(self, abandon: bool = False) -> None:
        for ref in self.refs:
            self.ray.cancel(ref, force=True)
        if self.started:
            self.ray.shutdown()


# ------------------------------------------------------------------------- progress


class Progress:
    """A tqdm bar (rate, time left) on a terminal, else a plain line on ``stream`` at most
    every :data:`PLAIN_PROGRESS_S` seconds and at the end."""

    def __init__(self, total: int, done: int, stream=None, bar: bool | None = None):
        self.stream = sys.stderr if stream is None else stream
        self.total, self.done, self.converged = total, done, 0
        self.start_done = done
        self.t0 = self.last = time.perf_counter()
        if bar is None:
            bar = bool(getattr(self.stream, "isatty", lambda: False)())
        self.bar = None
        if bar:
            import shutil

            from tqdm import tqdm

            width = shutil.get_terminal_size().columns  # 80 when the terminal reports 0
            self.bar = tqdm(total=total, initial=done, unit="grasp", file=self.stream, ncols=width)

    def update(self, row: GraspRow) -> None:
        self.done += 1
        self.converged += bool(row.converged)
        if self.bar is not None:
            self.bar.update(1)
            self.bar.set_postfix(converged=self.converged, refresh=False)
        elif time.perf_counter() - self.last >= PLAIN_PROGRESS_S:
            self.line()

    def line(self) -> None:
        self.last = now = time.perf_counter()
        rate = (self.done - self.start_done) / max(now - self.t0, 1e-9)
        left = (self.total - self.done) / rate if rate > 0 else float("inf")
        eta = f", about {left:.0f} s left" if np.isfinite(left) and self.done < self.total else ""
        print(
            f"dexqp batch: {self.done}/{self.total} grasps stored ({self.converged} converged "
            f"this run), {rate:.3g} grasps/s{eta}",
            file=self.stream,
            flush=True,
        )

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        elif self.done > self.start_done:
            self.line()


# ------------------------------------------------------------------------- the run


@dataclass
class BatchOutcome:
    """What a run did: grasps planned in all, stored before it, stored by it (of them
    converged and errors), whether Ctrl-C stopped it, and its times [s] (``warm_s``: the
    objects' models built before fanning out; ``store_s``: writing rows)."""

    planned: int
    stored_before: int
    stored: int = 0
    converged: int = 0
    errors: int = 0
    interrupted: bool = False
    elapsed_s: float = 0.0
    warm_s: float = 0.0
    store_s: float = 0.0
    where: str = ""
    rows: list = field(default_factory=list, repr=False)

    @property
    def finished(self) -> bool:
        return self.stored_before + self.stored >= self.planned

    def summary(self) -> str:
        """One line."""
        total = self.stored_before + self.stored
        head = "interrupted" if self.interrupted else "done" if self.finished else "stopped"
        text = (
            f"dexqp batch: {head}: {total}/{self.planned} grasps stored ({self.stored} this run"
            f", {self.converged} converged, {self.errors} errors) in {self.elapsed_s:.1f} s"
        )
        if self.interrupted:
            text += "; run the same command again to continue"
        return text


def run_batch(
    spec: BatchSpec,
    store_path,
    workers: int | None = None,
    ray: str | None = None,
    progress: bool | None = None,
    stream=None,
    on_row: Callable[[GraspRow], None] | None = None,
) -> BatchOutcome:
    """Plan every grasp of ``spec`` not yet in the store at ``store_path`` (module
    docstring). ``workers``: local processes (default ``os.cpu_count()``; 0 plans in this
    process), or with ``ray`` the CPUs of a local Ray (``ray = "local"``). ``progress``:
    a bar (True), plain lines (False) or by whether the stream is a terminal (None).
    ``on_row`` is called with every stored row (tests)."""
    t_start = time.perf_counter()
    if workers is None:
        workers = os.cpu_count() or 1
    if workers < 0:
        raise InputError("--workers", "an integer >= 0", workers)
    store = BatchStore(store_path)
    try:
        store.bind(spec)
        done = store.done()
        jobs = pending_jobs(spec, done)
        stored_before = sum(
            1 for o in spec.objects for i in range(spec.grasps_per_object) if (o.name, i) in done
        )
        outcome = BatchOutcome(spec.planned, stored_before)
        if not jobs:
            outcome.elapsed_s = time.perf_counter() - t_start
            return outcome
        if ray is not None:
            executor = _Ray(spec, ray, workers or None)
        elif workers == 0:
            executor = _Serial(spec)
        else:  # started now: the fork server imports while the models are built
            executor = _Pool(spec, min(workers, len(jobs)))
        outcome.where = executor.name
        try:
            tw = time.perf_counter()
            for obj in dict.fromkeys(j.object for j in jobs):
                store.set_model_time(obj.name, warm(spec, obj))
            outcome.warm_s = time.perf_counter() - tw
            run = store.start_run(workers, executor.name)
            bar = Progress(spec.planned, stored_before, stream, progress)
        except BaseException:
            executor.close(abandon=True)
            raise
        try:
            _drive(executor, iter(jobs), store, run, outcome, bar, on_row)
        finally:
            bar.close()
    finally:
        store.close()
    outcome.elapsed_s = time.perf_counter() - t_start
    return outcome


def _drive(executor, jobs: Iterator[GraspJob], store, run, outcome, bar, on_row) -> None:
    """Keep the executor fed, store what finishes; Ctrl-C as in the module docstring."""

    def keep(rows):
        for row in rows:
            ts = time.perf_counter()
            store.insert(row, run)
            outcome.store_s += time.perf_counter() - ts
            outcome.stored += 1
            outcome.converged += bool(row.converged)
            outcome.errors += row.status == "error"
            bar.update(row)
            if on_row is not None:
                on_row(row)

    abandon = False
    try:
        for job in jobs:
            while executor.in_flight() >= executor.capacity:
                keep(executor.wait())
            executor.submit(job)
        while executor.in_flight():
            keep(executor.wait())
    except KeyboardInterrupt:
        outcome.interrupted = True
        executor.drop_queued()
        try:
            while executor.in_flight():
                keep(executor.wait())
        except KeyboardInterrupt:
            abandon = True
    finally:
        executor.close(abandon=abandon or outcome.interrupted and executor.in_flight() > 0)
