"""A thinned copy of a few columns of a streamed run, in memory bounded whatever its length:
what ``nnhfc run --plot`` draws (:func:`experiments.plots.run_plot`), and the runs of
``nnhfc compare`` its plots are drawn from.

:class:`ThinnedRows` is a sink of :func:`cosim.system.stream_system` (``begin(names, master)``,
``write(rows, first)``). It keeps the points ``k`` (the master's grid index) with
``k % stride == 0``, and the last point given. ``stride`` starts at 1 and doubles whenever
more than ``2 * limit`` points are kept (those off the new stride are dropped), so at most
``2 * limit + 1`` rows of the chosen columns are held, and at least ``limit`` once the run
has more points than that: a 20 s run at 1 ms keeps every 2nd point of its 20 001
(``limit`` 6000), a run of 10^9 steps the same few thousand.
"""

from __future__ import annotations

import numpy as np

__all__ = ["ThinnedRows", "PLOT_COLUMNS", "PLOT_ROWS"]

#: the rows of a run kept for a plot of all its columns (``nnhfc compare``'s cases, the
#: sweep's time history): every point up to 2 x this many (the default 20 s at 1 ms, 20 001,
#: whole), every 2nd, 4th, ... of a longer run
PLOT_ROWS = 12_000

#: the columns (prefixes ``ctrl.``/``plant.`` dropped) :func:`experiments.plots.run_plot` draws
PLOT_COLUMNS = ("lambda_true[1]", "lambda[1]", "lambda_d[1]", "W_norm", "V_norm")


class ThinnedRows:
    """Every ``stride``-th row of ``time``, the ``e[k]`` and :data:`PLOT_COLUMNS` (those the
    run has; ``every_column``: all its columns), ``stride`` doubling to keep at most
    ``2 * limit`` of them."""

    def __init__(self, limit: int = 6000, every_column: bool = False):
        if limit < 1:
            raise ValueError(f"limit {limit!r}: must be >= 1")
        self.limit, self.stride = int(limit), 1
        self.every_column = every_column        # all the run's columns, not only those drawn
        self.names, self._cols = None, None
        self._k = np.zeros(0, dtype=np.int64)         # grid index of each kept row
        self._rows = None
        self._last = None                             # (k, row) of the last row given

    def begin(self, names, master=None):
        short = ["time"] + [n.split(".", 1)[-1] for n in names[1:]]
        wanted = [i for i, n in enumerate(short)
                  if i == 0 or self.every_column or n.startswith("e[") or n in PLOT_COLUMNS]
        self._cols = np.array(wanted)
        self.names = [short[i] for i in wanted]
        self._rows = np.zeros((0, len(wanted)))

    def write(self, rows, first):
        if not len(rows):
            return
        rows = np.asarray(rows)[:, self._cols]
        k = np.arange(first, first + len(rows))
        self._last = (int(k[-1]), rows[-1].copy())
        keep = k % self.stride == 0
        self._k = np.concatenate([self._k, k[keep]])
        self._rows = np.concatenate([self._rows, rows[keep]])
        while len(self._k) > 2 * self.limit:
            self.stride *= 2
            keep = self._k % self.stride == 0
            self._k, self._rows = self._k[keep], self._rows[keep]

    @property
    def kept(self) -> int:
        """Rows held now (the last one given not counted)."""
        return len(self._k)

    def results(self, meta=None):
        """The rows kept, and the last one given, as :class:`cosim.results.Results`."""
        from cosim.results import Results

        rows = self._rows
        if self._last is not None and (not len(self._k) or self._k[-1] != self._last[0]):
            rows = np.vstack([rows, self._last[1]])
        return Results(self.names, rows, meta)

    def close(self):
        pass
