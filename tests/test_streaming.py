"""Results that stream: ``nnhfc run`` writes its CSV as it goes and computes its figures on
the fly, in memory that does not grow with ``--stop``; Ctrl-C and SIGTERM keep the rows and
the figures so far (issue 29)."""

import math
import os
import re
import signal
import subprocess
import sys
import time
from fractions import Fraction

import numpy as np
import pytest

import cosim.system
from cosim.results import CsvWriter, Results, WriteError
from experiments.runs import run_system, stream_system
from experiments.summary import ExactSum, OnlineSummary, robot_view, summary
from tests.conftest import ROOT

SSP_NAME = "HybridForceControl.ssp"


@pytest.fixture(scope="module")
def ssp(dist):
    return dist / SSP_NAME


def cli(*args):
    return subprocess.run([sys.executable, "-m", "nnhfc.cli", *args], capture_output=True, text=True,
                          cwd=ROOT)


def test_an_exact_sum_is_the_correctly_rounded_sum_whatever_the_blocks():
    """``ExactSum`` of values in blocks equals ``math.fsum`` of them all (the correctly
    rounded sum, an independent computation), for values over 30 orders of magnitude and
    blocks of 1, 7 and 1000; numpy's pairwise sum is not always that."""
    rng = np.random.default_rng(29)
    x = rng.standard_normal(5000) * 10.0 ** rng.integers(-15, 15, 5000)
    exact = math.fsum(x.tolist())
    for block in (1, 7, 1000, 5000):
        s = ExactSum()
        for i in range(0, len(x), block):
            s.add(x[i:i + block])
        assert s.value == exact, block
    assert ExactSum().add([1.0, math.inf]).value == math.inf
    assert math.isnan(ExactSum().add([math.inf, -math.inf]).value)
    assert ExactSum().value == 0.0


def _exact(x):
    """The correctly rounded sum of the doubles ``x`` by fractions (nan beyond the doubles),
    with IEEE's NaN and infinities: computed apart from the accumulator's limbs."""
    if np.isnan(x).any() or (np.isposinf(x).any() and np.isneginf(x).any()):
        return math.nan
    if np.isinf(x).any():
        return math.inf if np.isposinf(x).any() else -math.inf
    total = sum(Fraction(float(v)) for v in x)
    try:
        return float(total)
    except OverflowError:
        return math.nan


def test_the_accumulator_in_c_and_in_numpy_hold_the_same_limbs_and_the_exact_sum():
    """Random bit patterns (NaNs, infinities, subnormals, every exponent) and normal values
    over 600 orders of magnitude, in one to three blocks: ``exact_sum.c``'s accumulator and
    its numpy twin hold the same 71 integers, and the value is the fractions' correctly
    rounded sum, and ``math.fsum``'s where fsum cannot overflow on the way."""
    from experiments import summary as S
    assert S.exact_sum_library() is not None, S._why
    rng = np.random.default_rng(41)
    for trial in range(1500):
        k = int(rng.integers(1, 60))
        x = np.where(rng.random(k) < 0.4, rng.integers(0, 2 ** 64, size=k, dtype=np.uint64).view(np.float64),
                     rng.standard_normal(k) * 10.0 ** rng.integers(-320, 300, k))
        c, py = ExactSum(), ExactSum()
        for part in np.array_split(x, int(rng.integers(1, 4))):
            c.add(part)
            S._add_numpy(py.acc, np.ascontiguousarray(part))
        assert c.acc.tobytes() == py.acc.tobytes(), trial
        want = _exact(x)
        assert c.value == want or (math.isnan(want) and math.isnan(c.value)), (trial, c.value, want)
        if np.isfinite(x).all() and np.abs(x).max() < 1e300:
            assert c.value == math.fsum(x.tolist())


def test_the_exact_sum_at_its_edges():
    """Cancellation to zero (+0.0), the subnormals, a sum that fsum overflows on the way
    but that is a double, one beyond the doubles (nan, as fsum's OverflowError gave), and
    2^21 values in one block (the carry pass inside a call)."""
    tiny = 5e-324
    assert ExactSum().add([1e-300, -1e-300, -0.0]).value == 0.0
    assert math.copysign(1.0, ExactSum().add([-0.0, -0.0]).value) == 1.0
    assert ExactSum().add([tiny] * 3).add([-tiny]).value == 2 * tiny
    assert ExactSum().add([1e308, 1e308]).add([-1e308]).value == 1e308
    assert math.isnan(ExactSum().add([1e308, 1e308]).value)
    assert ExactSum().add([-1.7e308]).add([1.7e308, -1e-320]).value == -1e-320
    n = 2 ** 21 + 3
    assert ExactSum().add(np.full(n, 0.1)).value == float(Fraction(0.1) * n)
    assert ExactSum().add(np.full(n, -2.0 ** 1023)).acc[-3:].tolist() == [0, 0, 0]


@pytest.mark.parametrize("native, background", [(None, False), (False, False), (None, True)],
                         ids=["C loop", "Python loop", "C loop, sinks in a thread"])
def test_a_streamed_run_writes_the_bytes_and_figures_of_a_whole_one(ssp, tmp_path, monkeypatch, native,
                                                                    background):
    """A window of 64 points (the run has 501), the C loop's reads re-aimed at each move
    or the Python loop's, the sinks in the master's thread or in their own: the CSV is
    byte for byte ``Results.to_csv`` of the run kept whole, and the figures computed block
    by block are ``summary`` of the whole table, to the bit."""
    monkeypatch.setattr(cosim.system, "WINDOW", 64)
    whole, _ = run_system(ssp, stop=0.5)
    whole.to_csv(tmp_path / "whole.csv")
    writer, figures = CsvWriter(tmp_path / "streamed.csv"), OnlineSummary()
    meta, master = stream_system(ssp, stop=0.5, sinks=[writer, figures], native=native,
                                 background=background)
    writer.close()
    assert (tmp_path / "streamed.csv").read_bytes() == (tmp_path / "whole.csv").read_bytes()
    assert writer.rows == 501 == master.n_steps + 1
    assert figures.figures() == summary(robot_view(whole))
    assert meta["system"] == whole.meta["system"]
    assert meta["stepping"] == ("C" if native is None else "Python (native=False)")


class _FailingSink:
    """Keeps the rows it is given, and fails at its block ``fail_at`` (a full disk)."""

    def __init__(self, fail_at, delay=0.0):
        self.fail_at, self.delay, self.blocks = fail_at, delay, []

    def write(self, rows, first):
        time.sleep(self.delay)
        if len(self.blocks) == self.fail_at:
            raise WriteError(f"--out x.csv: cannot write after {first} rows (No space left on device)")
        self.blocks.append((first, rows.copy()))


@pytest.mark.parametrize("background", [False, True], ids=["in the master's thread", "in a thread"])
def test_a_sink_that_fails_stops_the_run_with_its_error_and_keeps_the_blocks_before(ssp, monkeypatch,
                                                                                   background):
    """A sink that fails at its third block (a window of 128 points): the run ends in that
    ``WriteError`` (not a later one, not a divergence) with or without the thread, and the
    sink has the two blocks before, the first points once each on the grid. The other sink,
    given each block first, got the failing block too, then no more."""
    monkeypatch.setattr(cosim.system, "WINDOW", 128)
    failing, other = _FailingSink(2, delay=0.002), _FailingSink(10 ** 9)
    with pytest.raises(WriteError) as caught:
        stream_system(ssp, stop=1.0, sinks=[other, failing], background=background)
    kept = np.concatenate([rows for _, rows in failing.blocks])
    assert [first for first, _ in failing.blocks] == [0, len(failing.blocks[0][1])]
    np.testing.assert_allclose(kept[:, 0], np.arange(len(kept)) * 1e-3, rtol=0, atol=1e-12)
    assert str(caught.value) == f"--out x.csv: cannot write after {len(kept)} rows (No space left on device)"
    assert len(other.blocks) == 3 and other.blocks[2][0] == len(kept)
    assert all((a[1] == b[1]).all() for a, b in zip(other.blocks, failing.blocks))


def test_background_sinks_get_copies_of_rows_the_recorder_reuses():
    """``BackgroundSinks.write`` returns at once and the caller may overwrite its rows (the
    recorder's window is reused): each sink still gets the rows as they were given, every
    block in order, all of them by ``close``; a sink that is slower than the writer holds
    the writer back at ``depth`` blocks instead of letting them pile up. The switch
    interval is short while the thread runs, and the one before after ``close``."""
    from cosim.observers import SWITCH_INTERVAL, BackgroundSinks
    slow = _FailingSink(10 ** 9, delay=0.01)
    pipe = BackgroundSinks([slow], depth=2)
    before = sys.getswitchinterval()
    pipe.begin(["time", "x"], None)
    assert sys.getswitchinterval() == pytest.approx(min(before, SWITCH_INTERVAL), rel=1e-6)   # microseconds inside
    rows = np.empty((5, 2))
    t0 = time.perf_counter()
    for k in range(8):
        rows[:] = k                          # the same buffer, overwritten after each write
        pipe.write(rows, 5 * k)
    handed = time.perf_counter() - t0
    pipe.close()
    assert sys.getswitchinterval() == before
    assert [first for first, _ in slow.blocks] == [5 * k for k in range(8)]
    assert all((block == k).all() for k, (_, block) in enumerate(slow.blocks))
    assert handed >= 0.01 * (8 - 2 - 1)      # 8 blocks, 2 waiting and 1 being written: 5 waits


def test_a_ctrl_c_while_the_sinks_drain_is_raised_after_the_last_block_and_restores_the_interval():
    """Ctrl-C while ``close`` waits for the thread (``cosim.interrupts.deliver``, as the command
    line's handler calls it; here from the sink, while its last block is written): every
    block is written first, then ``close`` raises the KeyboardInterrupt, and the switch
    interval is the one from before ``begin``."""
    from cosim.interrupts import deliver
    from cosim.observers import BackgroundSinks

    class Interrupted(_FailingSink):
        def write(self, rows, first):
            super().write(rows, first)
            if first == 10:
                deliver(KeyboardInterrupt)

    sink = Interrupted(10 ** 9, delay=0.01)
    pipe = BackgroundSinks([sink])
    before = sys.getswitchinterval()
    pipe.begin(["time", "x"], None)
    for k in range(3):
        pipe.write(np.full((5, 2), float(k)), 5 * k)
    with pytest.raises(KeyboardInterrupt):
        pipe.close()
    assert [first for first, _ in sink.blocks] == [0, 5, 10]
    assert sys.getswitchinterval() == before


def test_output_interval_writes_every_mth_point_and_the_figures_do_not_move(ssp, tmp_path):
    """``--output-interval 0.01`` at h = 1 ms: the rows of points 0, 10, 20, ... of the full
    CSV, the same lines; the printed figures are of every step either way."""
    full, thin = tmp_path / "full.csv", tmp_path / "thin.csv"
    a = cli("run", str(ssp), "--stop", "0.25", "--quiet", "--out", str(full))
    b = cli("run", str(ssp), "--stop", "0.25", "--quiet", "--out", str(thin), "--output-interval", "0.01")
    assert a.returncode == 0 and b.returncode == 0, b.stderr
    lines = full.read_text().splitlines()
    assert thin.read_text().splitlines() == [lines[0]] + lines[1::10]
    assert b.stdout.splitlines()[-1] == f"wrote {thin} (a row every 0.01 s)"
    figures = [ln for ln in a.stdout.splitlines() if not ln.startswith(("wall_time_s", "real_time", "wrote"))]
    assert figures == [ln for ln in b.stdout.splitlines() if not ln.startswith(("wall_time_s", "real_time", "wrote"))]
    bad = cli("run", str(ssp), "--stop", "0.25", "--quiet", "--out", str(tmp_path / "x.csv"),
              "--output-interval", "0.0015")
    assert bad.returncode == 1
    assert bad.stderr == "nnhfc: error: --output-interval 0.0015: must be a whole number of steps h = 0.001 s\n"


def test_a_run_stopped_after_its_half_names_its_last_row_and_window(ssp, tmp_path):
    """Stopped after t_from (the figures then are of the window t_from .. the last row):
    ``t_last`` is the last row's time, not the window's start."""
    from experiments.summary import OnlineSummary
    o = OnlineSummary(t_from=0.5)
    rows = np.column_stack([np.arange(0, 1001) * 1e-3, np.ones(1001)])
    o.begin(["time", "ctrl.e[1]"])
    for i in range(0, 801, 100):
        o.write(rows[i:i + 100], i)
    assert o.t_last == 0.899 and o.figures()["t_from"] == 0.5 and o.figures()["t_to"] == 0.899


def _start_long_run(ssp, out, *extra):
    proc = subprocess.Popen([sys.executable, "-m", "nnhfc.cli", "run", str(ssp), "--stop", "1000",
                             "--quiet", "--out", str(out), *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    deadline = time.monotonic() + 300
    while not (out.exists() and out.stat().st_size > 300_000):     # some thousand rows
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.2)
    return proc


@pytest.mark.parametrize("signum, word, code", [(signal.SIGINT, "interrupted", 130),
                                                (signal.SIGTERM, "terminated", 143)])
def test_a_signal_keeps_the_rows_and_the_figures_so_far(ssp, tmp_path, signum, word, code):
    """A run of 10^6 steps stopped after a few thousand: exit 130 (Ctrl-C) or 143
    (SIGTERM), one line on stderr that says which and how many rows the CSV has, each row
    once and whole on the grid, and the printed figures those of the rows in the CSV
    (computed here from the CSV)."""
    out = tmp_path / "run.csv"
    proc = _start_long_run(ssp, out)
    proc.send_signal(signum)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == code, stderr
    m = re.fullmatch(rf"nnhfc: {word}: {re.escape(str(out))} has its (\d+) rows to t = (\S+) s; "
                     rf"the figures above are of t = 0 \.\. (\S+) s\n", stderr)
    assert m, stderr
    res = Results.from_csv(out)
    assert len(res.time) == int(m.group(1)) > 1000
    np.testing.assert_array_equal(res.time, np.arange(len(res.time)) * 1e-3)   # each point once
    assert float(m.group(2)) == float(m.group(3)) == pytest.approx(res.time[-1], abs=5e-7)
    printed = dict(re.findall(r"^(\w+) +(\S+)$", stdout, re.M))
    view = robot_view(res)
    expected = summary(view, t_from=0.0)
    for key in ("max_abs_e", "rms_e", "rms_lambda_err", "max_abs_tau", "W_norm_final"):
        assert printed[key] == f"{expected[key]:.6g}", key


def test_a_run_that_fails_keeps_its_rows_and_says_so(ssp, tmp_path):
    """A run that diverges (Kf = 1e6 at h = 10 ms) reports the divergence in one line with
    the rows the CSV has up to it."""
    out = tmp_path / "run.csv"
    r = cli("run", str(ssp), "--stop", "5", "--step", "0.01", "--quiet", "--out", str(out),
            "--set", "ctrl.Kf=1e6")
    assert r.returncode == 1
    m = re.fullmatch(rf"nnhfc: error: diverged at t = (\S+) s: .* \({re.escape(str(out))} has the "
                     rf"(\d+) rows before it\)\n", r.stderr)
    assert m, r.stderr
    res = Results.from_csv(out)
    assert len(res.time) == int(m.group(2))
    assert res.time[-1] <= float(m.group(1)) + 1e-9


def _peak_rss_mib(*args):
    proc = subprocess.Popen([sys.executable, "-m", "nnhfc.cli", *args], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    err = proc.stderr.read().decode()
    proc.stderr.close()
    assert os.waitstatus_to_exitcode(status) == 0, err
    return usage.ru_maxrss / 1024


def test_the_memory_of_a_run_does_not_grow_with_its_length(ssp, tmp_path):
    """Peak RSS of ``--stop 2000 --output-interval 0.1`` (2 x 10^6 steps) within 20 % of
    ``--stop 20``'s (before the results streamed: 534 MiB against 169 MiB,
    benchmarks/results/long_run.json)."""
    short = _peak_rss_mib("run", str(ssp), "--stop", "20", "--quiet", "--out", str(tmp_path / "a.csv"))
    long = _peak_rss_mib("run", str(ssp), "--stop", "2000", "--output-interval", "0.1", "--quiet",
                         "--out", str(tmp_path / "b.csv"))
    assert abs(long - short) <= 0.2 * short, (short, long)
    assert len((tmp_path / "b.csv").read_text().splitlines()) == 1 + 20001


def test_run_plot_draws_the_run_and_refuses_a_file_that_is_not_png(ssp, tmp_path):
    """``nnhfc run --plot FILE.png``: one PNG of the run (three panels; 8 x 8.5 inches at
    110 dpi, widened by the legends beside the axes), the CSV the same bytes as without
    it; ``--plot`` naming anything but a .png is one line before the run."""
    png, out = tmp_path / "run.png", tmp_path / "run.csv"
    r = cli("run", str(ssp), "--stop", "2", "--quiet", "--out", str(out), "--plot", str(png))
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines()[-1] == f"wrote {png}"
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    w, h = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    assert 800 <= w <= 1200 and 850 <= h <= 1000, (w, h)
    plain = tmp_path / "plain.csv"
    assert cli("run", str(ssp), "--stop", "2", "--quiet", "--out", str(plain)).returncode == 0
    assert out.read_bytes() == plain.read_bytes()
    r = cli("run", str(ssp), "--stop", "2", "--quiet", "--out", str(tmp_path / "x.csv"),
            "--plot", str(tmp_path / "run.jpg"))
    assert r.returncode == 1 and r.stderr == f"nnhfc: error: --plot {tmp_path / 'run.jpg'}: must name a .png file\n"
    assert not (tmp_path / "x.csv").exists()


def test_the_sinks_begin_in_the_thread_and_a_failed_begin_is_raised_writing_nothing():
    """``begin`` returns at once (a sink that takes long to open, as truncating a big CSV
    does, holds the steps back no more), the sinks begin before their first block; a
    sink that fails to begin writes nothing, and its error is raised by ``close``."""
    from cosim.observers import BackgroundSinks

    class Slow:
        def __init__(self, fail=False):
            self.events, self.fail = [], fail

        def begin(self, names, master):
            time.sleep(0.3)
            if self.fail:
                raise ValueError("--out x.csv: cannot be opened")
            self.events.append(("begin", tuple(names)))

        def write(self, rows, first):
            self.events.append(("write", first))

    sink = Slow()
    pipe = BackgroundSinks([sink])
    t0 = time.perf_counter()
    pipe.begin(["time", "x"], None)
    assert time.perf_counter() - t0 < 0.2
    pipe.write(np.zeros((2, 2)), 0)
    pipe.write(np.zeros((2, 2)), 2)
    pipe.close()
    assert sink.events == [("begin", ("time", "x")), ("write", 0), ("write", 2)]
    bad = Slow(fail=True)
    pipe = BackgroundSinks([bad])
    pipe.begin(["time", "x"], None)
    pipe.write(np.zeros((2, 2)), 0)
    with pytest.raises(ValueError, match="cannot be opened"):
        pipe.close()
    assert bad.events == []
