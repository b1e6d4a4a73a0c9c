"""Observers of a co-simulation: recording, progress, divergence detection.

Each has ``started(master)``, ``stepped(master)`` and ``finished(master)``;
the master calls them and knows nothing else about them.
"""

from __future__ import annotations

import math
import queue
import sys
import threading
import time

import numpy as np

from .interrupts import atomic
from .master import REAL_TYPES, DivergenceError, RealPort, SetupError
from .results import MAX_TABLE_BYTES, Results, size_text  # noqa: F401 (MAX_TABLE_BYTES, size_text: here too)

__all__ = ["Recorder", "BackgroundSinks", "Progress", "DivergenceDetector", "MAX_TABLE_BYTES", "size_text"]



class Recorder:
    """Records every output of every component, as ``comp.name``, at each point.

    The master reads them (:meth:`~cosim.master.Master.tap`), straight into
    the rows of :attr:`data`, in the loop that steps; fixed variables are read
    once.

    Without ``window`` the rows are the whole run (``n_steps + 1`` of them, refused
    beyond :data:`MAX_TABLE_BYTES`). With ``window = W`` they are a window of ``W``
    points that moves on: once it is half full, each of ``sinks`` is given its rows
    (``sink.write(rows, first)``: ``rows[i]`` is point ``first + i``, column 0 the
    time), and the window starts again at the next point. Memory then does not grow
    with the run's length. :attr:`before_flush` are called with the master first (the
    divergence check of rows about to leave).

    Parameters
    ----------
    variables : dict, optional
        ``component -> list of names`` to record instead of all outputs.
    extra : dict, optional
        ``component -> list of names`` recorded as well, where they exist.
    window : int, optional
        Points held at a time (at least 2 and more than twice the master's block).
    sinks : list, optional
        Objects with ``write(rows, first)``, given every row once, in order.
    """

    stride = None                     # nothing to do at a step: the master reads

    def __init__(self, variables=None, extra=None, window=None, sinks=()):
        self.variables = variables
        self.extra = extra or {}
        self.results = None
        self.window = window
        self.sinks = list(sinks)
        self.before_flush = []
        self.first = 0                # the point of data[0]
        self.flushed = 0              # the points given to the sinks
        if window is not None:
            if window < 2:
                raise ValueError(f"window = {window!r}: must be >= 2")
            self.stride = window // 2     # never more steps between two looks than half of it

    def started(self, master):
        taps = []                     # (first column, port) of the variables read at every point
        fixed = []                    # (first column, port) of the fixed ones, read once
        names = ["time"]
        for cname, c in master.comps.items():
            wanted = (self.variables.get(cname, []) if self.variables is not None
                      else [o for o in c.outputs if c.vars[o].type in REAL_TYPES
                            and not getattr(c.vars[o], "dimensions", None)])
            wanted += [n for n in self.extra.get(cname, []) if n in c.vars and n not in wanted]
            for is_fixed in (False, True):
                part = [n for n in wanted if (c.vars[n].variability in ("constant", "fixed")) == is_fixed]
                if part:
                    (fixed if is_fixed else taps).append(
                        (len(names), RealPort(c, [c.vr(n) for n in part])))
                    names += [f"{cname}.{n}" for n in part]
        self.names = names
        rows = master.n_steps + 1 if self.window is None else min(self.window, master.n_steps + 1)
        if self.window is None and rows * len(names) * 8 > MAX_TABLE_BYTES:
            raise SetupError(f"stop = {master.stop:g} s at h = {master.h:g} s: the {rows} points "
                             f"of {len(names)} signals would take {size_text(rows * len(names) * 8)} "
                             f"in memory (at most {size_text(MAX_TABLE_BYTES)} for a run whose results "
                             "are kept whole: nnhfc run streams them)")
        self.first = self.flushed = master.k
        for sink in self.sinks:
            if hasattr(sink, "begin"):
                sink.begin(names, master)
        self.data = np.full((rows, len(names)), np.nan)
        self._fixed = [(j, port.read()) for j, port in fixed]
        for j, values in self._fixed:
            self.data[:, j:j + len(values)] = values
        master.tap_time(self.data[:, 0], self.first)
        for j, port in taps:
            master.tap(port, self.data[:, j:j + port.n], self.first)

    def rows(self, k0, k1):
        """The rows of points ``k0 .. k1`` (a view; those still in memory)."""
        if k0 < self.first:
            raise ValueError(f"rows {k0}..{k1}: points before {self.first} have left the window")
        return self.data[k0 - self.first:k1 - self.first + 1]

    def stepped(self, master):
        if self.window is not None and master.k - self.first + 1 >= self.stride:
            self.flush(master)

    def flush(self, master, upto=None):
        """Give the rows of the points up to ``upto`` (default: the master's current one) to
        the sinks, and start the window at the next point."""
        k = master.k if upto is None else upto
        if k < self.flushed:
            return
        for fn in self.before_flush:
            fn(master)
        block = self.data[self.flushed - self.first:k - self.first + 1]
        if self.window is not None and k < master.n_steps:
            # the window moves on first, and the sinks get a copy last: handed to a thread
            # (BackgroundSinks), the rows wake it, and the master, holding the GIL for the
            # window's move meanwhile, was made to wait for it (0.2 ms a switch, a few a
            # block: 3x the time between blocks on a loaded machine)
            block = block.copy()
            self.first = k + 1
            self.data[:, 1:] = np.nan
            for j, values in self._fixed:
                self.data[:, j:j + len(values)] = values
            master.move_taps(self.first)
        with atomic():                # every sink gets the block once, or none of it
            for sink in self.sinks:
                sink.write(block, self.flushed)
            self.flushed = k + 1

    def finished(self, master):
        if self.window is not None:
            self.flush(master)

    def result(self, upto=None):
        if self.window is not None:
            raise ValueError("result: a recorder with a window keeps no whole run (its sinks got the rows)")
        k = len(self.data) if upto is None else upto + 1
        return Results(self.names, self.data[:k])


#: the interpreter's switch interval while :class:`BackgroundSinks` runs (s): a thread that
#: returns from C (the master's loop) waits for the GIL up to one interval, Python's 5 ms
#: default, and the sink thread held it whenever it was in Python
SWITCH_INTERVAL = 2e-4


class BackgroundSinks:
    """A :class:`Recorder`'s sinks fed by a thread of their own: the steps go on while the
    rows of the points before are formatted and written (the master's C loop and the CSV's
    formatter both run without the GIL, so on two cores the two overlap).

    It is one sink to the recorder. Its thread begins the sinks (opening a CSV that exists
    truncates it, 3-10 ms for last run's 3 MB here), while the master initializes; a sink's
    error there is raised as one of its writes would be. :meth:`write` hands over a copy of the rows (the
    recorder's window is reused at once) and returns; the thread gives every block to
    every sink in order, as the recorder would. At most ``depth`` blocks wait: a slower
    sink holds the steps back instead of letting memory grow. :meth:`close` waits until
    every block given is written, then raises the first error of a sink (a full disk) if
    there was one; once a sink has failed, :meth:`write` raises it too, and nothing more is
    written. Signals are not delivered to the thread: a block is written whole, and the
    rows of the points before an interrupt are written once :meth:`close` returns. While the
    thread runs, the interpreter's switch interval is at most :data:`SWITCH_INTERVAL`
    (restored by :meth:`close`): the master's thread, back from a block of steps in C,
    then waits a fraction of a millisecond for the GIL instead of up to 5 ms.
    """

    def __init__(self, sinks, depth=4):
        self.sinks = list(sinks)
        self.error = None
        self._queue = queue.Queue(maxsize=max(1, int(depth)))
        self._thread = None
        self._interval = None

    def begin(self, names, master):
        self._interval = sys.getswitchinterval()
        sys.setswitchinterval(min(self._interval, SWITCH_INTERVAL))
        self._thread = threading.Thread(target=self._work, args=(names, master), name="nnhfc-sinks", daemon=True)
        self._thread.start()

    def write(self, rows, first):
        if self.error is not None:
            raise self.error
        if self._thread is None:          # not begun, or closed: written here
            for sink in self.sinks:
                sink.write(rows, first)
            return
        self._queue.put((np.array(rows), first))

    def _work(self, names, master):
        try:                              # in the thread: truncating last run's CSV takes 3-10 ms
            for sink in self.sinks:
                if hasattr(sink, "begin"):
                    sink.begin(names, master)
        except BaseException as exc:  # noqa: BLE001 - raised in the master's thread
            self.error = exc
        while True:
            item = self._queue.get()
            if item is None:
                return
            if self.error is None:
                try:
                    for sink in self.sinks:
                        sink.write(*item)
                except BaseException as exc:  # noqa: BLE001 - raised in the master's thread
                    self.error = exc

    def close(self):
        """Wait for every block given so far to be written (Ctrl-C deferred meanwhile), then
        raise the first error of a sink, if any."""
        thread, self._thread = self._thread, None
        if thread is not None:
            try:
                with atomic():
                    self._queue.put(None)
                    thread.join()
            finally:                      # a Ctrl-C deferred by atomic() is raised as it ends
                sys.setswitchinterval(self._interval)
        if self.error is not None:
            raise self.error


class Progress:
    """A line on stderr every ``every`` seconds of wall time (for long runs)."""

    #: steps between two looks at the clock: the master's longest block (a block ends at
    #: each look, and 100 made nnhfc run's 20,000 steps 200 blocks, 0.056 s more than 20);
    #: a line is then at most 1,000 steps late, 1 s at a millisecond a step
    stride = 1000

    def __init__(self, every=2.0, stream=None):
        self.every = every
        self.stream = stream or sys.stderr

    def started(self, master):
        self._t0 = self._last = time.perf_counter()

    def stepped(self, master):
        now = time.perf_counter()
        if now - self._last >= self.every:
            self._last = now
            frac = master.k / master.n_steps
            eta = (now - self._t0) * (1 - frac) / max(frac, 1e-12)
            print(f"  t = {master.time:8.3f} s  {100 * frac:5.1f} %  eta {eta:5.1f} s",
                  file=self.stream, flush=True)

    def finished(self, master):
        pass


class DivergenceDetector:
    """Stops the run when a recorded signal is non-finite or exceeds ``limit``.

    Reads the values a :class:`Recorder` stored. It checks the rows of the
    last ``every`` points together (one numpy reduction instead of one per
    step), at the start, at the end, and when an FMU call fails
    (:meth:`failing`): a blow-up that makes an FMU refuse its inputs is
    reported as the divergence it is, at the first point it shows.
    """

    def __init__(self, recorder: Recorder, limit=1e6, every=10):
        self.recorder = recorder
        self.limit = limit
        self.every = max(1, int(every))
        self._watched = False

    @property
    def stride(self):
        """The master may run ``every`` steps between two checks; any number once it
        watches the values for this check (:meth:`~cosim.master.Master.watch`: a block
        then ends at the first of those points after a value above the limit)."""
        return None if self._watched else self.every

    def started(self, master):
        watch = getattr(master, "watch", None)      # a master without one: blocks of every
        if watch is not None:
            watch(self.limit, self.every)
        self._watched = watch is not None
        self._checked = master.k - 1            # the last point checked
        if self.check not in self.recorder.before_flush:
            self.recorder.before_flush.append(self.check)
        self.check(master)

    def stepped(self, master):
        if master.k - self._checked >= self.every:
            self.check(master)

    def failing(self, master):
        """Called by the master before it reports a failed FMU call."""
        if hasattr(self, "_checked"):           # not before the run has started
            self.check(master)

    def check(self, master):
        rec = self.recorder
        k0, k = self._checked + 1, min(master.k, rec.first + len(rec.data) - 1)
        if k < k0:
            return
        self._checked = k
        rows = rec.rows(k0, k)
        block = rows[:, 1:]
        # max |x| <= limit without |x|'s copy of the block; False for NaN too (max and min
        # propagate it)
        if not block.size or (block.max() <= self.limit and -block.min() <= self.limit):
            return
        bad = ~np.isfinite(block) | (np.abs(block) > self.limit)
        i, j = (int(v) for v in np.argwhere(bad)[0])
        name, value = rec.names[j + 1], block[i, j]
        t = rows[i, 0]
        raise DivergenceError(
            f"diverged at t = {t:.6g} s: {name} = {value:.6g}"
            + ("" if not math.isfinite(value) else f" (|value| > {self.limit:g})"),
            time=float(t), signal=name, value=float(value))

    def finished(self, master):
        self.check(master)
