"""experiments.parallel: stopping a pool at once, and the process exiting after it."""

import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

from conftest import ROOT

#: a worker that has begun to send a result and is ended before the rest: the first bytes
#: of a message of 10**6 bytes (multiprocessing's 4-byte length, then the payload) are
#: written on the pool's result pipe, as a worker ended mid-send leaves them
HALF_SENT = textwrap.dedent("""
    import os, struct, sys, time
    sys.path.insert(0, {root!r})
    from experiments.parallel import process_pool, stop_pool

    def half_send(marker):
        frame = sys._getframe()
        while "result_queue" not in frame.f_locals:          # concurrent.futures' _process_worker
            frame = frame.f_back
        os.write(frame.f_locals["result_queue"]._writer.fileno(), struct.pack("!i", 10**6) + b"x" * 1000)
        open(marker, "w").close()
        time.sleep(600)

    if __name__ == "__main__":
        pool = process_pool(1)
        pool.submit(half_send, sys.argv[1])
        while not os.path.exists(sys.argv[1]):
            time.sleep(0.01)
        time.sleep(0.2)                                       # the manager thread is in recv()
        stop_pool(pool)
        print("stopped", flush=True)
""")


def _wait_until_running(future, timeout=30):
    """Until a worker has taken ``future``'s task (or ``timeout`` seconds)."""
    deadline = time.monotonic() + timeout
    while not future.running() and time.monotonic() < deadline:
        time.sleep(0.01)


def test_a_pool_stopped_mid_send_lets_the_process_exit(tmp_path):
    """A worker ended while sending a result (half a message in the pipe) used to leave the
    pool's manager thread in recv() for ever, and the interpreter's exit joined it: the sweep
    hung after Ctrl-C. After :func:`stop_pool` the process exits 0 within seconds."""
    script = tmp_path / "half_sent.py"
    script.write_text(HALF_SENT.format(root=str(ROOT)))
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, str(script), str(tmp_path / "sending")], capture_output=True,
                       text=True, timeout=30)
    took = time.monotonic() - t0
    assert r.returncode == 0 and r.stdout == "stopped\n", r.stderr[-2000:]
    assert took < 20, took


def test_stop_pool_ends_a_running_worker_and_cancels_the_rest():
    """``stop_pool`` on a pool with one task running (for ten minutes) and two waiting: the
    worker process is gone within its grace times (2 x 0.25 s, then SIGKILL), and the waiting
    tasks are cancelled or failed (the pool broken), none run."""
    from experiments.parallel import _alive, process_pool, stop_pool

    pool = process_pool(1)
    running = pool.submit(time.sleep, 600)
    waiting = [pool.submit(time.sleep, 600) for _ in range(2)]
    _wait_until_running(running)
    procs = list(pool._processes.values())
    assert running.running() and len(procs) == 1 and _alive(procs[0].pid)
    t0 = time.monotonic()
    stop_pool(pool)
    # by pid, as stop_pool looks: Process.is_alive hears of a forked worker's end from the fork
    # server, which can come later (once, under the whole suite's load, is_alive was still True)
    assert not any(_alive(p.pid) for p in procs)
    assert time.monotonic() - t0 < 5
    for f in waiting:
        assert f.cancelled() or f.exception(timeout=10) is not None


def test_a_signal_during_a_workers_start_leaves_no_worker_behind(monkeypatch):
    """Ctrl-C or SIGTERM (the command line's, delivered through cosim.interrupts) arriving
    right after a worker's fork, before the pool has it in its table: the worker is in the
    table when the signal is raised, so that :func:`stop_pool` ends it. (Before, it lived on
    unknown: ``nnhfc sweep --stop 300 | cat``, SIGTERM at 3 s, left a worker that ran its
    300 s step, then blocked sending its result, and ``cat`` waited for ever.)"""
    import multiprocessing.context

    import pytest

    from cosim.interrupts import deliver
    from experiments.parallel import process_pool, stop_pool

    started = []
    original = multiprocessing.context.ForkServerProcess.start

    def start_then_signal(self):
        original(self)
        started.append(self)
        deliver(KeyboardInterrupt())          # as the command line's SIGINT handler does

    monkeypatch.setattr(multiprocessing.context.ForkServerProcess, "start", start_then_signal)
    pool = process_pool(1)
    with pytest.raises(KeyboardInterrupt):
        pool.submit(time.sleep, 600)
    assert len(started) == 1 and list(pool._processes.values()) == started
    stop_pool(pool)
    assert not started[0].is_alive()


def test_workers_are_ended_when_the_fork_server_is_gone():
    """SIGTERM to the whole process group (``timeout``, ``kill -TERM -PGID``) ends the fork
    server too, and then every one of its workers looked dead to ``Process.is_alive`` (it
    learns of a worker's end through the server): :func:`stop_pool` skipped a live worker,
    which lived on, orphaned. Workers are now looked at by pid: the worker is gone (or a
    zombie nobody reaps) after ``stop_pool``."""
    import os
    import signal
    from multiprocessing import forkserver

    from experiments.parallel import _alive, process_pool, stop_pool

    pool = process_pool(1)
    running = pool.submit(time.sleep, 600)
    _wait_until_running(running)
    (worker,) = pool._processes.values()
    server = forkserver._forkserver._forkserver_pid
    assert server and _alive(worker.pid)
    os.kill(server, signal.SIGKILL)
    deadline = time.monotonic() + 10
    while worker.is_alive() and time.monotonic() < deadline:
        time.sleep(0.01)
    # the lie: it looks dead and, unless the pool's own broken-pool handling got to it first
    # (seen once under the whole suite's load), lives on
    assert not worker.is_alive()
    stop_pool(pool)
    assert not _alive(worker.pid)


POOL_IN_TMPDIR = textwrap.dedent("""
    import os, sys
    sys.path.insert(0, {root!r})
    from experiments.parallel import process_pool

    if __name__ == "__main__":
        pool = process_pool(1)
        print(pool._mp_context.get_start_method(), pool.submit(os.getpid).result(timeout=120) != os.getpid())
        pool.shutdown()
""")


def _pool_in(tmpdir, tmp_path):
    script = tmp_path / "pool.py"
    script.write_text(POOL_IN_TMPDIR.format(root=str(ROOT)))
    env = {k: v for k, v in os.environ.items() if k != "TMPDIR"}
    return subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300,
                          env={**env, "TMPDIR": str(tmpdir)})


def test_a_temporary_folder_too_long_for_the_fork_servers_socket_spawns_the_workers(tmp_path):
    """With a ``TMPDIR`` whose fork-server socket path (``TMPDIR/pymp-XXXXXXXX/listener-XXXXXXXX``)
    passes ``sun_path``'s 108 bytes, the pool's start failed with ``OSError: AF_UNIX path too
    long``; now its workers are spawned, the task runs in another process, and one line on
    stderr names the folder and the length. Nothing is left in the folder."""
    from experiments.parallel import SOCKET_PATH_MAX
    long = tmp_path / ("a" * 60) / ("b" * 50)
    long.mkdir(parents=True)
    length = len(str(long)) + len("/pymp-XXXXXXXX/listener-XXXXXXXX")
    assert length > SOCKET_PATH_MAX
    r = _pool_in(long, tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.split() == ["spawn", "True"]
    said = [line for line in r.stderr.splitlines() if line.startswith("nnhfc:")]
    assert len(said) == 1 and repr(str(long)) in said[0] and f"{length} bytes" in said[0], r.stderr
    assert list(long.iterdir()) == []


def test_a_short_temporary_folder_keeps_the_fork_server(tmp_path):
    """The same pool in a short ``TMPDIR`` forks from the server, saying nothing."""
    import tempfile
    short = Path(tempfile.mkdtemp(prefix="nnhfc_t", dir="/tmp"))
    try:
        r = _pool_in(short, tmp_path)
    finally:
        import shutil
        shutil.rmtree(short, ignore_errors=True)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.split() == ["forkserver", "True"] and "nnhfc:" not in r.stderr
