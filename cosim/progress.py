"""What a long wait of the command line is doing: one tqdm bar on a terminal, plain lines
otherwise (a log file, CI, a pipe).

:class:`Tracker` counts the ``total`` parts of a job: ``start(what)`` says which one is
under way, ``advance(what)`` that one more is done. On a terminal that is one bar with
done/total, the elapsed time and the ETA, and the part's name beside it; otherwise one
line per part as it starts (``  build [3/10]: NNHybridController.fmu``), or as it ends
where parts are not announced (``  runs: 3/14 done``), so a log shows the same.
``nnhfc build``, ``compare`` and ``sweep`` use it; ``run``'s progress is the master's
observer (:class:`cosim.observers.Progress`).
"""

from __future__ import annotations

import sys

__all__ = ["Tracker", "on_terminal"]


def on_terminal(stream=None) -> bool:
    stream = stream or sys.stderr
    return bool(getattr(stream, "isatty", lambda: False)())


class Tracker:
    """Progress of ``total`` parts of a job called ``label`` (on ``stream``, default stderr)."""

    def __init__(self, total: int, label: str, stream=None, enabled: bool = True):
        self.total, self.label, self.done = int(total), label, 0
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.bar = None
        self._announced = False      # start() printed the part now under way (plain lines)
        self._started = False        # a part is under way
        if enabled and on_terminal(self.stream):
            from tqdm import tqdm
            self.bar = tqdm(total=self.total, desc=label, file=self.stream, leave=False,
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

    def advance(self, what: str = "") -> None:
        """One more part is done."""
        self.done += 1
        self._started = False
        if not self.enabled:
            return
        if self.bar is not None:
            self.bar.update(1)
            if what:
                self.bar.set_postfix_str(what)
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
