"""Time-series results and their CSV output: what the engine records.

Column names follow the FMUs (``q[1]``, ``lambda_true[1]``, ``tau[2]``, ...),
so results from the reference and from a co-simulation compare by name.
"""

from __future__ import annotations

import csv
import io
import locale
from collections.abc import Iterable

import numpy as np

from .csv_format import OutputBuffer, format_rows

__all__ = ["Results", "format_summary", "CsvWriter", "WriteError", "MAX_TABLE_BYTES", "size_text"]


#: the most memory a table of results kept whole takes (2 GiB): a run's without a window
#: (:class:`cosim.observers.Recorder`), a reference, a sweep's references
MAX_TABLE_BYTES = 2 * 2 ** 30


def size_text(n):
    """``7.28 TiB``, ``2.7 GiB``, ``512 MiB``: a size in memory, in the unit it reads best in."""
    for unit, scale in (("TiB", 2 ** 40), ("GiB", 2 ** 30)):
        if n >= scale:
            return f"{n / scale:.3g} {unit}"
    return f"{n / 2 ** 20:.3g} MiB"


class Results:
    """A table of signals sampled on a time grid.

    Parameters
    ----------
    names : list of str
        Column names; the first is ``"time"``.
    data : ndarray, shape (len(time), len(names))
    """

    def __init__(self, names: list[str], data: np.ndarray, meta: dict | None = None):
        self.names = list(names)
        self.data = np.asarray(data, dtype=float)
        self.meta = dict(meta or {})
        self._index = {n: i for i, n in enumerate(self.names)}

    @property
    def time(self) -> np.ndarray:
        return self.data[:, 0]

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.data[:, self._index[name]]
        except KeyError:
            raise KeyError(f"no signal {name!r}; have {', '.join(self.names)}") from None

    def __contains__(self, name: str) -> bool:
        return name in self._index

    def family(self, base: str) -> np.ndarray:
        """All columns ``base[1]``, ``base[2]``, ... stacked, shape (len(time), k)."""
        cols = [n for n in self.names if n.startswith(base + "[")]
        return np.column_stack([self[c] for c in cols]) if cols else np.zeros((len(self.time), 0))

    def to_csv(self, path) -> None:
        """The table as CSV: the names, then each row's ``repr(float)`` of every value
        (:func:`cosim.csv_format.format_rows`)."""
        with open(path, "wb") as fh:
            fh.write(_header(self.names))
            fh.write(format_rows(self.data))

    @classmethod
    def from_csv(cls, path) -> Results:
        with open(path, newline="") as fh:
            rows = list(csv.reader(fh))
        return cls(rows[0], np.array(rows[1:], dtype=float))


def _header(names) -> bytes:
    """The CSV's first line, as ``csv.writer`` writes it to a file opened with
    ``open(path, "w", newline="")`` (the locale's encoding)."""
    out = io.StringIO(newline="")
    csv.writer(out).writerow(names)
    return out.getvalue().encode(locale.getpreferredencoding(False))


class WriteError(OSError):
    """A results file that cannot be written: one line naming it."""


class CsvWriter:
    """A results CSV written as the rows come (a :class:`~cosim.observers.Recorder`'s sink),
    flushed after each block: an interrupted run keeps every row written.

    The cells are those of :meth:`Results.to_csv` (``repr`` of each float, formatted in C
    by :mod:`cosim.csv_format`, or by ``repr`` itself with ``native=False`` or where no C
    compiler is present: the same bytes), so a run written whole and one written in
    blocks are the same bytes. With ``every = m`` only the points ``k`` with
    ``k % m == 0`` are written, and the last one (``last``).

    The file is opened by :meth:`begin` (the header), once the run has started: a run
    refused before that leaves a file of the same name as it was.
    """

    def __init__(self, path, every: int = 1, last: int | None = None, label: str = "",
                 native: bool = True):
        self.path, self.every, self.last = str(path), int(every), last
        self.label = label or self.path
        self.native = native
        self.rows = 0
        self.fh = None
        self._buffer = OutputBuffer()

    def begin(self, names, master=None):
        if self.last is None and master is not None:
            self.last = master.n_steps
        try:
            self.fh = open(self.path, "wb")
            self.fh.write(_header(names))
            self.fh.flush()
        except OSError as exc:
            raise WriteError(f"{self.label}: cannot write ({exc.strerror or exc})") from None

    def write(self, rows, first):
        if self.every != 1:
            k = np.arange(first, first + len(rows))
            rows = rows[(k % self.every == 0) | (k == self.last)]
        try:
            self.fh.write(format_rows(rows, self.native, self._buffer))
            self.fh.flush()
        except OSError as exc:
            raise WriteError(f"{self.label}: cannot write after {self.rows} rows "
                             f"({exc.strerror or exc})") from None
        self.rows += len(rows)

    def close(self):
        if self.fh is not None and not self.fh.closed:
            try:
                self.fh.close()
            except OSError as exc:
                raise WriteError(f"{self.label}: cannot write ({exc.strerror or exc})") from None


def format_summary(figures: dict, keys: Iterable[str] | None = None) -> str:
    """One line per figure, aligned, for printing."""
    keys = list(keys) if keys is not None else list(figures)
    width = max(len(k) for k in keys)
    lines = []
    for k in keys:
        v = figures[k]
        lines.append(f"{k:<{width}}  {v:.6g}" if isinstance(v, float) else f"{k:<{width}}  {v}")
    return "\n".join(lines)
