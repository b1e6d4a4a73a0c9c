"""Running tasks in parallel, for the sweep and the study: local processes that fork from a
warm server, or a Dask cluster; SSPs shipped to workers that share no file system; and
stopping all of it at once on Ctrl-C or SIGTERM, keeping what is finished.
"""

from __future__ import annotations

import importlib.util
import multiprocessing
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed

__all__ = ["Shipped", "local_path", "worker_count", "process_pool", "exit_cleanly_on_sigterm",
           "stop_processes", "one_blas_thread", "stop_pool", "interrupted", "pool_map", "dask_client"]


class Shipped:
    """An SSP that travels with the task (for workers that do not share the file system)."""

    def __init__(self, path):
        file, sep, variant = str(path).partition(".ssp:")
        file = file + ".ssp" if sep else file
        with open(file, "rb") as fh:
            self.data = fh.read()
        self.name = os.path.basename(file)
        self.suffix = f":{variant}" if sep else ""
        import hashlib
        self.digest = hashlib.sha256(self.data).hexdigest()[:16]

    def materialize(self):
        """The SSP's path on this machine (written once per content)."""
        import tempfile
        folder = os.path.join(tempfile.gettempdir(), "nnhfc_shipped", self.digest)
        target = os.path.join(folder, self.name)
        if not os.path.exists(target):
            os.makedirs(folder, exist_ok=True)
            tmp = f"{target}.{os.getpid()}.tmp"
            with open(tmp, "wb") as fh:
                fh.write(self.data)
            os.replace(tmp, target)
        return target + self.suffix


def local_path(path):
    """The path of ``path`` on this machine (a :class:`Shipped` SSP is written out once)."""
    return path.materialize() if isinstance(path, Shipped) else path


#: imported once by the fork server, so that its workers start with them (not the
#: project's packages: an FMU's script must import its own copy from its resources)
_PRELOAD = ["numpy", "scipy.linalg", "fmpy", "fmpy.fmi2", "numba", "experiments.warm"]


def worker_count(workers):
    """``workers`` processes, all cores for None; a ValueError for anything but an int >= 1."""
    if workers is None:
        return os.cpu_count() or 1
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers = {workers!r}: must be an integer >= 1")
    return workers


def process_pool(workers, initializer=None):
    """A pool of fresh processes: every co-simulation loads its FMUs in a process
    of its own, never in the caller (pythonfmu FMUs loaded and freed many times in
    one process have corrupted its heap at exit here).

    Workers fork from a server that has imported :data:`_PRELOAD` (numba alone
    takes a third of a second to import; :mod:`experiments.warm` builds numba's
    compiler contexts and loads the master's C loop), where the platform has
    one; else they are spawned.
    """
    if "forkserver" in multiprocessing.get_all_start_methods() and _fork_server_fits():
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload([m for m in _PRELOAD if importlib.util.find_spec(m.split(".")[0])])
    else:
        ctx = multiprocessing.get_context("spawn")
    return _Pool(max_workers=workers, mp_context=ctx, initializer=initializer or exit_cleanly_on_sigterm)


#: the longest path of an AF_UNIX socket (``sun_path``: 108 bytes on Linux, 104 elsewhere)
SOCKET_PATH_MAX = 108 if sys.platform.startswith("linux") else 104


def _fork_server_fits() -> bool:
    """Whether the fork server's socket fits in ``sun_path``: multiprocessing puts it at
    ``<its temporary folder>/listener-XXXXXXXX`` (the folder ``pymp-XXXXXXXX`` in ``TMPDIR``),
    and a longer path made the pool's start fail with ``OSError: AF_UNIX path too long``,
    naming nothing. Where it does not fit, the workers are spawned instead (pipes, no
    socket; each imports what it needs itself), and one line on stderr says why."""
    from multiprocessing import util
    folder = util.get_temp_dir()           # multiprocessing's own, made once per process
    length = len(os.fsencode(os.path.join(folder, "listener-XXXXXXXX")))
    if length <= SOCKET_PATH_MAX:
        return True
    global _SAID_SPAWN
    if not _SAID_SPAWN:
        _SAID_SPAWN = True
        print(f"nnhfc: TMPDIR {os.path.dirname(folder)!r} is too long for the workers' fork server "
              f"(its socket's path would be {length} bytes, more than {SOCKET_PATH_MAX}): workers are "
              "spawned instead, each starting its own Python (a shorter TMPDIR starts them faster)",
              file=sys.stderr)
    return False


_SAID_SPAWN = False


class _Pool(ProcessPoolExecutor):
    """A :class:`~concurrent.futures.ProcessPoolExecutor` whose ``submit`` is not cut short
    by the command line's Ctrl-C or SIGTERM (:func:`cosim.interrupts.atomic`): ``submit``
    starts worker processes, and a signal raised between a worker's fork and its entry in
    the pool's table left a worker nobody knew of: :func:`stop_pool` could not end it, it
    ran its task and then waited for ever to send the result, holding the command's output
    pipe open (``nnhfc sweep ... | cat`` never ended). The signal is raised once the worker
    is in the table."""

    def submit(self, fn, /, *args, **kwargs):
        from cosim.interrupts import atomic
        with atomic():
            return super().submit(fn, *args, **kwargs)


def exit_cleanly_on_sigterm():
    """In a worker: SIGTERM (the pool shutting down, the user's kill) exits through every
    ``with`` and ``finally``, so that the extracted archives and FMUs are removed; BLAS on
    one thread (:func:`one_blas_thread`).

    The first SIGTERM raises SystemExit and puts SIGTERM's default back: a worker's task
    loop (concurrent.futures) catches a SystemExit raised inside a task as the task's
    error and waits for the next one, so a worker signalled mid-run unwound the run and
    lived on, and a study interrupted then hung at exit joining it. A second SIGTERM
    (:func:`stop_processes`) ends it."""
    import signal

    def stop(signum, frame):
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        sys.exit(143)

    signal.signal(signal.SIGTERM, stop)
    one_blas_thread()


def stop_processes(procs, grace=0.25):
    """End the worker processes ``procs`` now: SIGTERM (each unwinds its run, removing its
    extracted files: :func:`exit_cleanly_on_sigterm`), then, for any still alive after
    ``grace`` seconds in all, SIGTERM again (the default action now) and, failing that,
    SIGKILL. Unwinding a run takes milliseconds; a worker that unwound it waits for its
    next task and is alive at ``grace``.

    Workers are signalled and looked at by pid (:func:`_alive`), not by
    ``Process.is_alive``: a worker forked by the fork server learns of its end through the
    server, and a server ended with the rest of the process group (``timeout``'s SIGTERM,
    ``kill -TERM -PGID``) made every worker look dead while it lived on, orphaned, holding
    the command's output pipe."""
    import signal

    pids = [p.pid for p in procs if p.pid]
    for again in (signal.SIGTERM, signal.SIGTERM, signal.SIGKILL):
        alive = [pid for pid in pids if _alive(pid)]
        for pid in alive:
            try:
                os.kill(pid, again)
            except OSError:  # gone already
                pass
        deadline = time.monotonic() + grace
        while alive and time.monotonic() < deadline:
            for p in procs:                  # reaps the workers that are the caller's children
                p.join(0)
            alive = [pid for pid in alive if _alive(pid)]
            if alive:
                time.sleep(0.01)
        if not alive:
            return


def _alive(pid) -> bool:
    """Process ``pid`` exists and is no zombie (an orphaned worker's end is reaped by init,
    or by nobody)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:                          # another user's: not ours, and alive
        return True
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:                          # no /proc (macOS): exists, then
        return True


def one_blas_thread():
    """numpy's BLAS on one thread in this (worker) process.

    OpenBLAS starts a thread per core and keeps them spinning after each call; with one
    worker per core, the spinning threads of each worker took the other's core: two
    workers of a 200-run study ran at 0.6 times the rate of one (stepping 50 -> 110 ms a
    run; ``benchmarks/bench_study.py``). The matrices here are far below OpenBLAS's
    threading threshold, so no result changes (tests/test_study.py replays a worker's
    run in the main process, bit for bit). Dask's nanny sets ``OPENBLAS_NUM_THREADS=1``
    for its workers itself; this covers workers started without one."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - a dependency; a worker without it runs as before
        return
    import numpy  # noqa: F401 - numpy and scipy carry a BLAS each: both loaded, then both limited
    import scipy.linalg  # noqa: F401
    threadpool_limits(1)


def stop_pool(pool):
    """Stop a local pool now: pending tasks cancelled, running workers ended
    (:func:`stop_processes`); its ``with`` would wait for the running tasks to finish."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    results = getattr(pool, "_result_queue", None)        # shutdown(wait=False) forgets it
    pool.shutdown(wait=False, cancel_futures=True)
    stop_processes(procs)
    # A worker ended while it was sending a result (more than a pipe holds) leaves half a
    # message in the result pipe: the pool's manager thread then waits in recv() for the
    # rest, which only end-of-file ends, and the interpreter's exit joins that thread for
    # ever (concurrent.futures' _python_exit; seen as a sweep that hung after Ctrl-C, one
    # time in 21). This process holds the pipe's last write end: closing it gives the
    # thread its end-of-file, it takes the pool for broken and exits.
    writer = getattr(results, "_writer", None)
    if writer is not None:
        writer.close()


def interrupted(exc) -> bool:
    """``exc`` is Ctrl-C or the command line's SIGTERM (a BaseException that is no Exception),
    on which a command keeps what is finished."""
    return isinstance(exc, BaseException) and not isinstance(exc, Exception)


def pool_map(fn, jobs, workers, progress=True, label="runs", client=None, results=None):
    """``[fn(job) for job in jobs]`` on a Dask cluster or local processes; ``results`` (a
    list as long as ``jobs``), when given, is filled as they finish, so that a caller
    interrupted keeps those finished. Ctrl-C or SIGTERM stops the pool at once."""
    from .progress import Tracker
    results = [None] * len(jobs) if results is None else results
    with Tracker(len(jobs), label, enabled=progress) as tracker:
        if client is not None:                  # a Dask cluster
            from distributed import as_completed as dask_completed
            futs = {f: i for i, f in enumerate(client.map(fn, jobs, pure=False))}
            try:
                for f in dask_completed(list(futs)):
                    results[futs[f]] = f.result()
                    tracker.advance("dask")
            except BaseException:
                client.cancel(list(futs))
                raise
            return results
        pool = process_pool(max(1, min(workers, len(jobs))))
        try:
            futs = {pool.submit(fn, j): i for i, j in enumerate(jobs)}
            for f in as_completed(futs):
                results[futs[f]] = f.result()
                tracker.advance()
        except BaseException:
            stop_pool(pool)
            raise
        pool.shutdown()
    return results


def dask_client(dask):
    try:
        from distributed import Client
    except ImportError:
        raise ValueError("--dask needs dask.distributed: pip install 'dask[distributed]'") from None
    return dask if isinstance(dask, Client) else Client(dask)
