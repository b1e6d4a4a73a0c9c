"""What a long wait of the command line is doing: one tqdm bar on a terminal, plain lines
otherwise (a log file, CI, a pipe).

:class:`Tracker` counts the ``total`` parts of a job: ``start(what)`` says which one is
under way, ``advance(what)`` that one more is done. On a terminal that is one bar with
done/total, the elapsed time and the ETA, and the part's name beside it; otherwise one
line per part as it starts (``  build [3/10]: NNHybridController.fmu``), or as it ends
where parts are not announced (``  runs: 3/14 done``), so a log shows the same.
``nnhfc build``, ``compare``, ``sweep`` and ``study`` use it; ``run``'s progress is the
master's observer (:class:`cosim.observers.Progress`).

Parts may end with an outcome (``advance(outcome="ok")``): the bar then shows the count of
each outcome, and the plain lines too. With ``every`` (seconds), plain lines come at most
that often (the first part done at once: the first ETA), and at the end, each with the
counts and the ETA (a study of 10^5 runs must not print 10^5 lines).
"""

from __future__ import annotations

import sys
import time

__all__ = ["Tracker", "on_terminal"]


def on_terminal(stream=None) -> bool:
    stream = stream or sys.stderr
    return bool(getattr(stream, "isatty", lambda: False)())


class Tracker:
    """Progress of ``total`` parts of a job called ``label`` (on ``stream``, default stderr)."""

    def __init__(self, total: int, label: str, stream=None, enabled: bool = True, every=None,
                 outcomes=(), initial=0):
        self.total, self.label, self.done = int(total), label, int(initial)
        self._initial = self.done                   # done before this tracker (a resumed job)
        self.every = every
        self.counts = {k: 0 for k in outcomes}     # outcome -> parts that ended with it
        self._t0 = self._last = time.monotonic()
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.bar = None
        self._announced = False      # start() printed the part now under way (plain lines)
        self._started = False        # a part is under way
        if enabled and on_terminal(self.stream):
            from tqdm import tqdm
            self.bar = tqdm(total=self.total, initial=self.done, desc=label, file=self.stream, leave=False,
                            bar_format="{desc}: {n_fmt}/{total_fmt} |{bar}| {elapsed}<{remaining} {postfix}")

    def start(self, what: str) -> None:
        """``what`` is under way (shown beside the bar; a line where there is none). A part
        started before and not yet advanced counts as done: stages may just start."""
        if self._started:
            self.advance()
        self._started = True
        if not self.enabled:
            return
        if self.bar is not None:
            self.bar.set_postfix_str(what)
        else:
            print(f"  {self.label} [{self.done + 1}/{self.total}]: {what}", file=self.stream, flush=True)
            self._announced = True

    def show(self) -> None:
        """The state now, at once: a plain line (``  runs: 0/1000000 done (ok 0, ...)``)
        where there is no bar (a bar shows itself). A long job calls it as it starts, so
        that its progress shows from the first second, before any part is done."""
        if self.enabled and self.bar is None:
            self._last = time.monotonic()
            print(f"  {self.label}: {self.done}/{self.total} done"
                  + (f" ({self.counts_text()})" if self.counts else ""), file=self.stream, flush=True)

    def counts_text(self) -> str:
        """``ok 12, unstable 1, failed 0``: the parts done so far by outcome."""
        return ", ".join(f"{k} {v}" for k, v in self.counts.items())

    def eta(self) -> float | None:
        """Seconds left at the mean rate so far (None before the first part)."""
        if self.done <= self._initial:
            return None
        return (time.monotonic() - self._t0) / (self.done - self._initial) * (self.total - self.done)

    def advance(self, what: str = "", outcome: str | None = None) -> None:
        """One more part is done (with ``outcome``, counted)."""
        self.done += 1
        self._started = False
        if outcome is not None:
            self.counts[outcome] = self.counts.get(outcome, 0) + 1
        if not self.enabled:
            return
        if self.bar is not None:
            self.bar.update(1)
            if self.counts:
                self.bar.set_postfix_str(self.counts_text())
            elif what:
                self.bar.set_postfix_str(what)
        elif self.every is not None:
            now = time.monotonic()
            first = self.done == self._initial + 1          # the first ETA, at once
            if first or now - self._last >= self.every or self.done == self.total:
                self._last = now
                eta = self.eta()
                print(f"  {self.label}: {self.done}/{self.total} done"
                      + (f" ({self.counts_text()})" if self.counts else "")
                      + (f", ETA {_duration(eta)}" if eta is not None and self.done < self.total else ""),
                      file=self.stream, flush=True)
        elif not self._announced:
            print(f"  {self.label}: {self.done}/{self.total} done" + (f" ({what})" if what else ""),
                  file=self.stream, flush=True)
        self._announced = False

    def close(self) -> None:
        if self._started:
            self.advance()
        if self.bar is not None:
            self.bar.close()
            self.bar = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _duration(seconds: float) -> str:
    """``1h 02m``, ``3m 05s``, ``12s``."""
    s = int(round(seconds))
    if s >= 3600:
        return f"{s // 3600}h {s % 3600 // 60:02d}m"
    if s >= 60:
        return f"{s // 60}m {s % 60:02d}s"
    return f"{s}s"
