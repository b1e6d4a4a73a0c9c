"""Observers of a co-simulation: recording, progress, divergence detection.

Each has ``started(master)``, ``stepped(master)`` and ``finished(master)``;
the master calls them and knows nothing else about them.
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np

from .master import REAL_TYPES, DivergenceError, RealPort
from .results import Results

__all__ = ["Recorder", "Progress", "DivergenceDetector"]


class Recorder:
    """Records every output of every component, as ``comp.name``, at each point.

    The master reads them (:meth:`~cosim.master.Master.tap`), straight into
    the rows of :attr:`data`, in the loop that steps; fixed variables are read
    once.

    Parameters
    ----------
    variables : dict, optional
        ``component -> list of names`` to record instead of all outputs.
    extra : dict, optional
        ``component -> list of names`` recorded as well, where they exist.
    """

    stride = None                     # nothing to do at a step: the master reads

    def __init__(self, variables=None, extra=None):
        self.variables = variables
        self.extra = extra or {}
        self.results = None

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
        self.data = np.full((master.n_steps + 1, len(names)), np.nan)
        for j, port in fixed:
            self.data[:, j:j + port.n] = port.read()
        master.tap_time(self.data[:, 0])
        for j, port in taps:
            master.tap(port, self.data[:, j:j + port.n])

    def stepped(self, master):
        pass

    def finished(self, master):
        pass

    def result(self, upto=None):
        k = len(self.data) if upto is None else upto + 1
        return Results(self.names, self.data[:k])


class Progress:
    """A line on stderr every ``every`` seconds of wall time (for long runs)."""

    stride = 100                      # steps between two looks at the clock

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

    @property
    def stride(self):
        """The master may run ``every`` steps between two checks."""
        return self.every

    def started(self, master):
        self._checked = -1            # the last row checked
        self.check(master)

    def stepped(self, master):
        if master.k - self._checked >= self.every:
            self.check(master)

    def failing(self, master):
        """Called by the master before it reports a failed FMU call."""
        if hasattr(self, "_checked"):           # not before the run has started
            self.check(master)

    def check(self, master):
        k0, k = self._checked + 1, min(master.k, len(self.recorder.data) - 1)
        self._checked = k
        block = self.recorder.data[k0:k + 1, 1:]
        if not block.size or np.max(np.abs(block)) <= self.limit:     # False for NaN too
            return
        bad = ~np.isfinite(block) | (np.abs(block) > self.limit)
        i, j = (int(v) for v in np.argwhere(bad)[0])
        name, value = self.recorder.names[j + 1], block[i, j]
        t = self.recorder.data[k0 + i, 0]
        raise DivergenceError(
            f"diverged at t = {t:.6g} s: {name} = {value:.6g}"
            + ("" if not math.isfinite(value) else f" (|value| > {self.limit:g})"),
            time=float(t), signal=name, value=float(value))

    def finished(self, master):
        self.check(master)
