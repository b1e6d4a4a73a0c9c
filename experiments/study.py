"""Robustness studies: Monte Carlo samples and grids of parameters, each at every step.

``nnhfc study SPEC.toml`` answers whether the controller and its co-simulation stay
good when the plant is not what was assumed. A study is

* a **spec** (:class:`StudySpec`, a TOML file): the system, ``stop``, the communication
  ``steps``, ``samples`` and ``seed``, fixed settings ``[set]`` and varied ones
  ``[vary]`` (random axes ``uniform``, ``loguniform``, ``normal``, ``integers``; grid
  axes ``values``);
* its **parameter sets** (:meth:`StudySpec.parameter_sets`): for Monte Carlo sample
  ``i`` the random axes are drawn, in the spec's order, from a stream of its own
  (``numpy.random.SeedSequence(seed, spawn_key=(i,))``), so a value never depends on
  how many workers there are or in which order runs finish; every sample is crossed
  with every point of the grid axes (common random numbers: the grid points of one
  sample share its draws);
* its **runs**: every parameter set at every step, numbered ``run = set * len(steps) +
  step index``. Each run gives one row (:data:`FIGURES`, the names ``nnhfc run --json``
  writes, over the same window), its outcome (``ok``, ``unstable`` with the time and the
  signal, ``failed`` with the FMU's message), the predicted stability limit of that
  parameter set (:mod:`experiments.stability`) and, with ``reference = true``, the error
  against the monolithic reference of that set on the steps' common grid.

Only figures travel back from a worker, never time series. Rows are written to
``DIR/runs.csv`` as they arrive; ``--resume`` runs only what is missing, and the table
is sorted by run at the end, so an interrupted and resumed study ends with the table
an uninterrupted one gives (the :data:`MEASURED` columns aside: wall time and real-time factor).

Workers are local processes (:func:`experiments.parallel.process_pool`) or a dask.distributed
cluster. Either way a worker opens the system once and keeps its FMU instances between
runs (:class:`cosim.master.InstancePool`, ``fmi2Reset``): the same figures, to the
last bit, as fresh instances (``tests/test_study.py``).
"""

from __future__ import annotations

import hashlib
import os
import time
from pathlib import Path

from .study_spec import (
    BATCH_S,
    DEFAULT_SYSTEM,
    IN_FLIGHT,
    MAX_BATCH,
    OUTCOMES,
    SpecError,
    StudyInterrupted,
    StudySpec,
    check_spec,
)
from .study_table import RunTable

__all__ = ["run_study", "check_study", "run_one", "run_task", "run_batch", "Batcher"]


# -- a worker's runs ---------------------------------------------------------------------
_WORKER = {}        # this process's open systems and its InstancePool


def _at_exit(fn, priority):
    """``fn`` run when this process ends: a local pool's worker ends through
    multiprocessing (``util._exit_function``, where ``atexit`` does not run: its
    extracted SSP and FMUs were left in the temporary folder), a Dask worker or the
    caller's own process through ``atexit``. Higher ``priority`` runs first."""
    import atexit
    from multiprocessing import util
    util.Finalize(None, fn, exitpriority=priority)
    atexit.register(fn)


def _worker_system(path, variant):
    """The system, opened once per process (closed when the process ends: :func:`_at_exit`)."""
    from ssp.ssd import open_system
    key = (str(path), variant)
    systems = _WORKER.setdefault("systems", {})
    if key not in systems:
        ssd = open_system(path, variant)
        _at_exit(ssd.close, 10)
        systems[key] = ssd
    return systems[key]


def _worker_pool():
    from cosim.master import InstancePool
    if "pool" not in _WORKER:              # the first task of this process (a Dask worker's too)
        from .parallel import one_blas_thread
        one_blas_thread()
        _WORKER["pool"] = InstancePool()
        _at_exit(_WORKER["pool"].close, 20)       # the instances before the system's folder
    return _WORKER["pool"]


def _row(outcome="ok", message=""):
    """A row's outcome cells (the figures come with a run that finished)."""
    return {"outcome": outcome, "unstable_t": "", "unstable_signal": "", "message": message}


class _StepTimer:
    """An observer that times the stepping (``started`` to ``finished``)."""

    stride = None

    def started(self, master):
        self.t0 = time.perf_counter()

    def stepped(self, master):
        pass

    def finished(self, master):
        self.seconds = time.perf_counter() - self.t0


def run_one(ssd, settings, h, stop, every=None, ref=None, options=None, instances=None):
    """One run of an open system: ``(row, stats)``. ``row`` has the outcome, the
    figures and the predicted limit; ``stats`` how the run went (not part of the table:
    ``step_s``, the stepping's seconds). Never raises for a run that fails."""
    from cosim.master import DivergenceError, MasterError

    from .runs import stream_ssd
    from .stability import force_loop_for, stability_limit
    from .summary import OnlineSummary
    from .sweep import ContactWatch, GridRows, grid_errors, scenario_of

    row = _row()
    try:
        sc, ideal = scenario_of(ssd, settings)
        row["predicted_limit_s"] = float(stability_limit(force_loop_for(sc, ideal)))
    except Exception:  # noqa: BLE001 - not the project's controller and plant
        row["predicted_limit_s"] = ""
    timer = _StepTimer()
    figures, contact = OnlineSummary(), ContactWatch()
    grid = GridRows(h, every) if ref is not None else None
    sinks = [figures, contact] + ([grid] if grid is not None else [])
    t0 = time.perf_counter()
    master = None
    try:
        _, master = stream_ssd(ssd, settings, h, stop, sinks=sinks, observers=[timer],
                               instances=instances, **(options or {}))
    except DivergenceError as exc:
        row.update(outcome="unstable", unstable_t=exc.time if exc.time is not None else "",
                   unstable_signal=exc.signal or "", message=str(exc))
    except MasterError as exc:
        row.update(outcome="failed", message=str(exc))
    except Exception as exc:  # noqa: BLE001 - a bug must not stop the study: the row says it
        row.update(outcome="failed", message=f"{type(exc).__name__}: {exc}")
    wall = time.perf_counter() - t0
    if master is not None:
        if contact.loss:
            row.update(outcome="unstable", unstable_t=contact.loss["time"],
                       unstable_signal=contact.loss["signal"], message=contact.loss["message"])
        row.update(figures.figures())
        row["steps"] = master.n_steps
        if ref is not None:
            row.update(grid_errors(grid.result(), ref))
    row["wall_time_s"] = wall
    if master is not None:
        row["real_time_factor"] = stop / wall          # as nnhfc run --json: simulated s per wall s
    return row, {"step_s": getattr(timer, "seconds", 0.0), "wall_s": wall}


def run_task(system, task):
    """A worker's task: the runs of one parameter set (all its steps when the reference
    is wanted, else one), as ``[(run, row, stats)]``. ``system`` is a path or a
    :class:`~experiments.parallel.Shipped` SSP (a Dask worker gets it once, not per task)."""
    from .parallel import local_path
    from .sweep import reference_task, scenario_of
    path = local_path(system)
    ssd = _worker_system(path, task["variant"])
    pool = _worker_pool()
    ref = None
    if task["reference"]:
        sc, _ = scenario_of(ssd, task["settings"])
        sc.stop_time = task["stop"]
        try:
            ref = reference_task((sc, task["every"]))
        except Exception as exc:  # noqa: BLE001
            ref = exc
    out = []
    before = (pool.loaded, pool.reused)
    for run, h in task["runs"]:
        if isinstance(ref, Exception):
            row, stats = dict(_row("failed", f"the reference failed: {ref}"), wall_time_s=0.0), {}
        else:
            row, stats = run_one(ssd, task["settings"], h, task["stop"], task["every"], ref,
                                 instances=pool)
        out.append((run, row, stats))
    if out:
        out[-1][2].update(loaded=pool.loaded - before[0], reused=pool.reused - before[1],
                          worker=f"{os.uname().nodename}:{os.getpid()}")
    return out


def run_batch(system, batch):
    """A worker's task of a batch of :func:`run_task`'s tasks: their outs, in order."""
    return [run_task(system, task) for task in batch]


class Batcher:
    """Batches of tasks sized from their measured cost: each batch as many tasks as take
    about ``target_s`` at the mean wall time per task so far (one task until the first
    results), at most :data:`MAX_BATCH`, and no more than the tasks left spread over
    ``slots`` (so that the last batches keep every worker busy)."""

    def __init__(self, tasks, target_s, slots, total):
        self.tasks, self.target_s, self.slots = iter(tasks), target_s, max(1, slots)
        self.left = total                # runs not yet drawn (an upper bound of the tasks left)
        self.cost, self.measured = 0.0, 0       # the runs' wall seconds, and tasks measured
        self.exhausted = False

    def observe(self, outs):
        """The results of a batch (lists of ``(run, row, stats)``, one per task)."""
        for out in outs:
            self.cost += sum(stats.get("wall_s", 0.0) for _, _, stats in out)
            self.measured += 1

    def size(self) -> int:
        if not self.measured or self.cost <= 0:
            return 1
        per_task = self.cost / self.measured
        n = int(self.target_s / per_task) or 1
        return max(1, min(n, MAX_BATCH, -(-self.left // self.slots)))

    def next(self):
        """The next batch (a list of tasks), or None when there is none."""
        batch = []
        for _ in range(self.size()):
            task = next(self.tasks, None)
            if task is None:
                self.exhausted = True
                break
            batch.append(task)
            self.left -= len(task["runs"])
        return batch or None


# -- the driver ------------------------------------------------------------------------------
def _tasks(spec, pending, sets=None):
    """The tasks for the runs for which ``pending(run)`` is true (or that are in it, a
    set), in order and drawn lazily: one per run, or one per parameter set (all its
    pending steps) when the reference is wanted."""
    base = {"variant": spec.variant, "stop": spec.stop, "every": spec.every,
            "reference": spec.reference}
    wanted = pending.__contains__ if not callable(pending) else pending
    n = len(spec.steps)
    points = spec.grid_points()
    for s in range(spec.n_sets()):
        runs = [(s * n + j, h) for j, h in enumerate(spec.steps) if wanted(s * n + j)]
        if not runs:
            continue                  # done (a resumed study): not even drawn
        values = sets[s] if sets is not None else spec.parameter_set(s, points)
        groups = [runs] if spec.reference else [[r] for r in runs]
        for g in groups:
            yield dict(base, runs=g, settings=spec.settings(values), set=s, values=values)


def _study_worker_init():
    """A local worker as the sweep's (SIGTERM exits through every ``finally``, BLAS on one
    thread), and Ctrl-C is the driver's: it stops the workers itself."""
    import signal

    from .parallel import exit_cleanly_on_sigterm
    exit_cleanly_on_sigterm()
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _run_local(system, tasks, workers, on_result, max_attempts=3, total=None):
    """Run ``tasks`` (an iterable, drawn as there is room) on ``workers`` local processes,
    in batches (:class:`Batcher`, :data:`BATCH_S`), at most :data:`IN_FLIGHT` batches per
    worker in flight; ``on_result(task, out)`` for each task. A worker that dies costs only
    its batches in flight: the pool is rebuilt and their tasks run again, one a batch (a
    task that kills its worker ``max_attempts`` times is given up as failed)."""
    from concurrent.futures import FIRST_COMPLETED, wait
    from concurrent.futures.process import BrokenProcessPool

    from .parallel import process_pool, stop_pool

    batches = Batcher(tasks, BATCH_S["local"], IN_FLIGHT * workers, total if total is not None else 1 << 62)
    retry = []                               # (task, attempts) whose worker died
    while retry or not batches.exhausted:
        pool = process_pool(max(1, workers), initializer=_study_worker_init)
        broken = False
        try:
            futs = {}
            while True:
                while len(futs) < IN_FLIGHT * workers and not broken:
                    if retry:
                        task, attempts = retry.pop(0)
                        batch = [task]
                    elif not batches.exhausted:
                        batch, attempts = batches.next(), 0
                        if batch is None:
                            break
                    else:
                        break
                    futs[pool.submit(run_batch, system, batch)] = (batch, attempts)
                if not futs:
                    break
                done, _ = wait(list(futs), timeout=0.5, return_when=FIRST_COMPLETED)
                for f in done:
                    batch, attempts = futs.pop(f)
                    try:
                        outs = f.result()
                    except BrokenProcessPool:
                        broken = True
                        if len(batch) > 1:                 # which task killed it: one by one
                            retry += [(task, attempts) for task in batch]
                            continue
                        if attempts + 1 >= max_attempts:
                            outs = [[(run, _row("failed", f"its worker process died {attempts + 1} times"), {})
                                     for run, _ in batch[0]["runs"]]]
                        else:
                            retry.append((batch[0], attempts + 1))
                            continue
                    else:
                        batches.observe(outs)
                    for task, out in zip(batch, outs):
                        on_result(task, out)
                if broken and not futs:
                    break
        except BaseException:
            stop_pool(pool)
            raise
        else:
            pool.shutdown()


def _run_dask(client, system, tasks, on_result, total=None):
    """Run ``tasks`` (an iterable, drawn as there is room: :data:`IN_FLIGHT` batches per
    worker thread, :class:`Batcher`, :data:`BATCH_S`) on a Dask cluster: the SSP is
    scattered once to every worker; a worker that dies costs its batches in flight, which
    the scheduler runs again elsewhere."""
    from distributed import as_completed as dask_completed

    from .parallel import Shipped
    shipped = client.scatter(Shipped(system), broadcast=True, hash=False)
    slots = IN_FLIGHT * max(1, sum(client.nthreads().values()))
    batches = Batcher(tasks, BATCH_S["dask"], slots, total if total is not None else 1 << 62)
    futs = {}

    def submit():
        batch = batches.next()
        if batch is None:
            return None
        key = f"nnhfc-study-{shipped.key[-8:]}-{batch[0]['runs'][0][0]}"
        f = client.submit(run_batch, shipped, batch, key=key, pure=False)
        futs[f] = batch
        return f

    first = [f for f in (submit() for _ in range(slots)) if f is not None]
    try:
        queue = dask_completed(first)
        for f in queue:
            batch, outs = futs.pop(f), f.result()
            batches.observe(outs)
            for task, out in zip(batch, outs):
                on_result(task, out)
            more = submit()
            if more is not None:
                queue.add(more)
    except BaseException:
        client.cancel(list(futs))
        raise


def _sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def check_study(spec: StudySpec) -> str:
    """Open the spec's system and :func:`check_spec` it: the system's name, or a
    :class:`SpecError` before anything is written or run."""
    from ssp.ssd import SSPError, open_system

    if spec.system == DEFAULT_SYSTEM and not Path(spec.system).exists():
        raise SpecError(f"system: {spec.system}: no such file: run `nnhfc build` first (it writes dist/)")
    try:
        with open_system(spec.system, spec.variant) as ssd:
            check_spec(spec, ssd)
            return ssd.system.name
    except SSPError as exc:
        raise SpecError(f"system: {exc}") from None


def run_study(spec: StudySpec, out, workers=None, dask=None, resume=False, progress=True,
              stream=None, command="", system_name=None):
    """Run (or finish, with ``resume``) a study into ``out``; returns the summary
    (:func:`experiments.study_report.summarize`) after writing ``runs.csv``, ``summary.json``,
    ``report.md`` and the plots.

    The runs are drawn and scheduled as there is room for them (:func:`_tasks`,
    :data:`IN_FLIGHT` per worker): the driver's memory does not grow with ``samples``
    beyond one byte a run (:class:`_Outcomes`). Progress shows from the start (a line
    at once, then every 10 s with the ETA from the runs so far).

    Raises
    ------
    SpecError
        Before anything runs (``system_name`` given: :func:`check_study` was called).
    StudyInterrupted
        On Ctrl-C: the finished runs are in ``runs.csv``.
    """
    from .parallel import dask_client, worker_count
    from .progress import Tracker

    if system_name is None:
        system_name = check_study(spec)
    workers = worker_count(workers)
    client = dask_client(dask) if dask is not None else None
    table = RunTable(out, spec, resume, _sha256(spec.system))
    total = spec.n_runs()
    done_before = len(table.done)
    tasks = _tasks(spec, lambda run: run not in table.done)
    point_count = len(spec.grid_points())
    n_steps = len(spec.steps)
    execution = {"loaded": 0, "reused": 0, "step_s": 0.0, "run_wall_s": 0.0, "workers": set()}
    t0 = time.perf_counter()
    tracker = Tracker(total, "runs", stream=stream, enabled=progress, every=10.0,
                      outcomes=OUTCOMES, initial=done_before)
    for outcome, count in table.done.counts().items():
        tracker.counts[outcome] += count
    tracker.show()                          # a line at once: the plan is under way

    def on_result(task, results):
        for run, row, stats in results:
            s = run // n_steps
            values = dict(row, run=run, sample=s // point_count, point=s % point_count,
                          h=spec.steps[run % n_steps], **task["values"])
            table.append(run, values)
            tracker.advance(outcome=row["outcome"])
            execution["step_s"] += stats.get("step_s", 0.0)
            execution["run_wall_s"] += stats.get("wall_s", 0.0)
            execution["loaded"] += stats.get("loaded", 0)
            execution["reused"] += stats.get("reused", 0)
            if "worker" in stats:
                execution["workers"].add(stats["worker"])

    try:
        with tracker:
            if client is not None:
                _run_dask(client, spec.system, tasks, on_result, total - done_before)
            else:
                _run_local(spec.system, tasks, workers, on_result, total=total - done_before)
    except KeyboardInterrupt:
        raise StudyInterrupted(len(table.done), total, table.path) from None
    finally:
        table.close()
        ran_on = (f"dask {client.scheduler.address}" if client is not None
                  else f"{workers} local processes")
        if client is not None and client is not dask:      # ours: closed, not left reconnecting
            client.close()
    table.finish()
    wall = time.perf_counter() - t0
    execution.update(wall_s=wall, runs_this_session=total - done_before,
                     workers=sorted(execution["workers"]), ran_on=ran_on)
    from .study_report import write_report
    return write_report(spec, table.path, Path(out), system_name, execution, command)
