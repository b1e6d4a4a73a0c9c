"""Time-series results, CSV output and the summary figures of ``benchmark.md``.

Column names follow the FMUs (``q[1]``, ``lambda_true[1]``, ``tau[2]``, ...),
so results from the reference and from a co-simulation compare by name.
"""

from __future__ import annotations

import csv
import math
from typing import Iterable

import numpy as np

__all__ = ["Results", "summary", "format_summary"]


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
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(self.names)
            for row in self.data:
                w.writerow([repr(float(v)) for v in row])

    @classmethod
    def from_csv(cls, path) -> "Results":
        with open(path, newline="") as fh:
            rows = list(csv.reader(fh))
        return cls(rows[0], np.array(rows[1:], dtype=float))


def _window(t: np.ndarray, t_from: float | None, t_to: float | None) -> np.ndarray:
    if t_from is None:
        t_from = 0.5 * (t[-1] + t[0])
    w = t >= t_from - 1e-9
    if t_to is not None:
        w &= t <= t_to + 1e-9
    return w


def summary(res: Results, t_from: float | None = None, t_to: float | None = None) -> dict:
    """Figures of ``benchmark.md`` over ``t_from <= t <= t_to`` (default: the last half).

    ``max_abs_e``: max over time and coordinates of ``|q1d - q1|`` (rad).
    ``rms_lambda_err``: rms of ``lambda_d - lambda_true`` (N), the physical force error.
    ``rms_lambda_err_measured``: the same of the measured force ``lambda``.
    """
    t = res.time
    w = _window(t, t_from, t_to)
    e = res.family("e")[w]
    out = {
        "t_from": float(t[w][0]),
        "t_to": float(t[w][-1]),
        "max_abs_e": float(np.max(np.abs(e))),
        "rms_e": float(math.sqrt(np.mean(e ** 2))),
    }
    lam_d = res.family("lambda_d")[w]
    for key, base in (("rms_lambda_err", "lambda_true"), ("rms_lambda_err_measured", "lambda")):
        lam = res.family(base)[w]
        if lam.size and lam_d.size:
            out[key] = float(math.sqrt(np.mean((lam_d - lam) ** 2)))
    tau = res.family("tau")[w]
    if tau.size:
        out["rms_tau"] = float(math.sqrt(np.mean(tau ** 2)))
        out["max_abs_tau"] = float(np.max(np.abs(tau)))
    for name in ("W_norm", "V_norm"):
        if name in res:
            out[name + "_final"] = float(res[name][-1])
            out[name + "_max"] = float(np.max(res[name]))
    if "phi" in res:
        out["max_abs_phi"] = float(np.max(np.abs(res["phi"])))
    return out


def format_summary(figures: dict, keys: Iterable[str] | None = None) -> str:
    """One line per figure, aligned, for printing."""
    keys = list(keys) if keys is not None else list(figures)
    width = max(len(k) for k in keys)
    lines = []
    for k in keys:
        v = figures[k]
        lines.append(f"{k:<{width}}  {v:.6g}" if isinstance(v, float) else f"{k:<{width}}  {v}")
    return "\n".join(lines)
