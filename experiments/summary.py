"""The benchmark's figures of a run (docs/benchmark.md, "The figures"): the tracking error,
the force error, the torques and the weight norms over a time window, of a whole table
(:func:`summary`) or of rows as they stream (:class:`OnlineSummary`), to the same bits.

Column names follow the FMUs with the component prefixes dropped (``e[1]``,
``lambda_true[1]``, ``tau[2]``: :func:`robot_view`).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from cosim.results import Results

__all__ = ["summary", "OnlineSummary", "ExactSum", "exact_sum_library", "robot_view"]


def robot_view(res: Results) -> Results:
    """Drop the ``ctrl.``/``plant.`` prefixes (the FMUs' output names do not collide)."""
    names = ["time"] + [n.split(".", 1)[1] for n in res.names[1:]]
    return Results(names, res.data, res.meta)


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

    The sums of squares are exact (:class:`ExactSum`, rounded once), so the figures do
    not depend on the order of the rows: :class:`OnlineSummary`, given the same rows in
    blocks, gives the same bits.
    """
    t = res.time
    w = _window(t, t_from, t_to)
    e = res.family("e")[w]
    out = {
        "t_from": float(t[w][0]),
        "t_to": float(t[w][-1]),
        "max_abs_e": float(np.max(np.abs(e))),
        "rms_e": _rms(ExactSum().add(e ** 2).value, e.size),
    }
    lam_d = res.family("lambda_d")[w]
    for key, base in (("rms_lambda_err", "lambda_true"), ("rms_lambda_err_measured", "lambda")):
        lam = res.family(base)[w]
        if lam.size and lam_d.size:
            d = (lam_d - lam) ** 2
            out[key] = _rms(ExactSum().add(d).value, d.size)
    tau = res.family("tau")[w]
    if tau.size:
        out["rms_tau"] = _rms(ExactSum().add(tau ** 2).value, tau.size)
        out["max_abs_tau"] = float(np.max(np.abs(tau)))
    for name in ("W_norm", "V_norm"):
        if name in res:
            out[name + "_final"] = float(res[name][-1])
            out[name + "_max"] = float(np.max(res[name]))
    if "phi" in res:
        out["max_abs_phi"] = float(np.max(np.abs(res["phi"])))
    return out


def _rms(total: float, n: int) -> float:
    return math.sqrt(total / n) if n else math.nan


#: the accumulator of ``exact_sum.c``: 68 limbs of 32 bits of the sum in units of 2^-1074,
#: then the counts of NaN, +inf and -inf
SUM_LIMBS = 68
SUM_SLOTS = SUM_LIMBS + 3
_SOURCE = Path(__file__).with_name("exact_sum.c")
_lib = None
_why = None                     # why the C accumulator is not available (None: not tried, or it is)


def exact_sum_library():
    """``exact_sum.c`` compiled (on first use, into the user's cache) and loaded, or None
    where it cannot be (:class:`ExactSum` then adds in numpy, to the same accumulator)."""
    global _lib, _why
    if _lib is None and _why is None:
        try:
            import ctypes

            from cosim.ccompiler import shared_library, user_cache
            lib = ctypes.CDLL(str(shared_library(_SOURCE, [], user_cache(), prune=False)))
            lib.nnhfc_sum_add.restype = None
            lib.nnhfc_sum_add.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int64]
            lib.nnhfc_sum_slots.restype = ctypes.c_int64
            if lib.nnhfc_sum_slots() != SUM_SLOTS:
                raise RuntimeError(f"exact_sum.c has {lib.nnhfc_sum_slots()} slots, not {SUM_SLOTS}")
        except Exception as exc:  # noqa: BLE001 - no compiler, a failed compile or load: numpy
            _why = f"{type(exc).__name__}: {exc}"
            return None
        _lib = lib
    return _lib


def _add_numpy(acc, x):
    """``nnhfc_sum_add`` of ``exact_sum.c`` in numpy: the same accumulator, the same bits."""
    bits = x.view(np.uint64)
    e = ((bits >> np.uint64(52)) & np.uint64(0x7FF)).astype(np.int64)
    m = bits & np.uint64((1 << 52) - 1)
    special = e == 0x7FF
    negative = (bits >> np.uint64(63)) != 0
    acc[SUM_LIMBS] += int(np.count_nonzero(special & (m != 0)))
    acc[SUM_LIMBS + 1] += int(np.count_nonzero(special & (m == 0) & ~negative))
    acc[SUM_LIMBS + 2] += int(np.count_nonzero(special & (m == 0) & negative))
    keep = ~special & ((e != 0) | (m != 0))
    e, m, negative = e[keep], m[keep], negative[keep]
    normal = e != 0
    m = m | np.where(normal, np.uint64(1 << 52), np.uint64(0))
    b = np.where(normal, e - 1, 0)
    i, s = b >> 5, (b & 31).astype(np.uint64)
    mask = np.uint64(0xFFFFFFFF)
    lo = (m << s) & mask
    mid = np.where(s > 0, m >> (np.uint64(32) - s), m >> np.uint64(32)) & mask
    hi = np.where(s > 0, m >> (np.uint64(64) - s), np.uint64(0))
    sign = np.where(negative, -1, 1)
    for k, part in enumerate((lo, mid, hi)):
        np.add.at(acc, i + k, sign * part.astype(np.int64))
    for j in range(SUM_LIMBS - 1):            # the carry pass of exact_sum.c
        c = int(acc[j]) >> 32
        acc[j] -= c << 32
        acc[j + 1] += c


class ExactSum:
    """A sum of floats in blocks, exact until it is read: each block goes into one
    fixed-point accumulator of the sum in units of 2^-1074, the smallest double's
    (``exact_sum.c``, one call a block, without the GIL; the same in numpy where it cannot
    be compiled), and :attr:`value` rounds it once. So the result is the correctly rounded
    sum of every value added, whatever the blocks and their order (it differs from numpy's
    pairwise sum by at most an ulp): ``math.fsum`` of them all, but where that overflows on
    the way (``[1e308, 1e308, -1e308]``), the exact sum. NaN where a value is NaN, where
    both infinities were added, or where the sum is beyond the doubles; an infinity where
    only that infinity was added; +0.0 for a sum that is zero."""

    def __init__(self):
        self.acc = np.zeros(SUM_SLOTS, dtype=np.int64)

    def add(self, values) -> ExactSum:
        x = np.ascontiguousarray(values, dtype=np.float64).ravel()
        if x.size:
            lib = exact_sum_library()
            if lib is not None:
                lib.nnhfc_sum_add(self.acc.ctypes.data, x.ctypes.data, x.size)
            else:
                _add_numpy(self.acc, x)
        return self

    @property
    def value(self) -> float:
        nan, pinf, ninf = (int(v) for v in self.acc[SUM_LIMBS:])
        if nan or (pinf and ninf):
            return math.nan
        if pinf or ninf:
            return math.inf if pinf else -math.inf
        total = 0
        for j, limb in enumerate(self.acc[:SUM_LIMBS].tolist()):
            total += limb << (32 * j)
        try:
            return total / (1 << 1074)            # int / int: correctly rounded
        except OverflowError:
            return math.nan


class _Window:
    """The running figures of the rows in one time window (see :func:`summary`)."""

    def __init__(self):
        self.t_first = self.t_last = None
        self.max_e = self.max_tau = -math.inf
        self.sums = {k: ExactSum() for k in ("e", "rms_lambda_err", "rms_lambda_err_measured", "tau")}
        self.counts = dict.fromkeys(self.sums, 0)

    def add(self, rows, cols):
        if not len(rows):
            return
        if self.t_first is None:
            self.t_first = float(rows[0, 0])
        self.t_last = float(rows[-1, 0])
        e = rows[:, cols["e"]]
        self.max_e = float(np.maximum(self.max_e, np.max(np.abs(e)))) if e.size else self.max_e
        self._sum("e", e ** 2)
        lam_d = rows[:, cols["lambda_d"]]
        for key, base in (("rms_lambda_err", "lambda_true"), ("rms_lambda_err_measured", "lambda")):
            lam = rows[:, cols[base]]
            if lam.size and lam_d.size:
                self._sum(key, (lam_d - lam) ** 2)
        tau = rows[:, cols["tau"]]
        if tau.size:
            self._sum("tau", tau ** 2)
            self.max_tau = float(np.maximum(self.max_tau, np.max(np.abs(tau))))

    def _sum(self, key, squares):
        self.sums[key].add(squares)
        self.counts[key] += squares.size

    def figures(self, cols) -> dict:
        out = {"t_from": self.t_first, "t_to": self.t_last, "max_abs_e": self.max_e,
               "rms_e": _rms(self.sums["e"].value, self.counts["e"])}
        for key in ("rms_lambda_err", "rms_lambda_err_measured"):
            if self.counts[key]:
                out[key] = _rms(self.sums[key].value, self.counts[key])
        if self.counts["tau"]:
            out["rms_tau"] = _rms(self.sums["tau"].value, self.counts["tau"])
            out["max_abs_tau"] = self.max_tau
        return out


class OnlineSummary:
    """:func:`summary` of a run whose rows arrive in blocks (a :class:`~cosim.observers.Recorder`'s
    sink), in memory that does not grow with the run: the same figures, to the bit, as
    :func:`summary` of the whole table over the same window.

    Parameters
    ----------
    t_from, t_to : float, optional
        The window; by default the run's last half, from ``0.5 * (t_end + t_start)`` of
        the master's grid (:meth:`begin`) to its end, as :func:`summary`'s.

    :meth:`figures` of a run cut short (Ctrl-C) is over the window up to its last row,
    or, if it never reached ``t_from``, over every row it has (``t_from`` says which).
    """

    def __init__(self, t_from: float | None = None, t_to: float | None = None):
        self.t_from, self.t_to = t_from, t_to
        self.names = None
        self.window, self.whole = _Window(), _Window()
        self.final, self.max = {}, {}
        self.rows = 0
        self.t_last = None            # the time of the last row given

    def begin(self, names, master=None):
        """The columns (``time`` first; component prefixes ``ctrl.``, ``plant.`` dropped) and
        the master whose grid gives the default window."""
        if self.t_from is None:
            t_end = master.t0 + master.n_steps * master.h         # the grid's last point, as the loop computes it
            self.t_from = 0.5 * (t_end + master.t0)
        self.names = ["time"] + [n.split(".", 1)[-1] for n in names[1:]]
        index = {n: i for i, n in enumerate(self.names)}
        self.cols = {base: [i for n, i in index.items() if n.startswith(base + "[")]
                     for base in ("e", "lambda_d", "lambda_true", "lambda", "tau")}
        self.single = {n: index[n] for n in ("W_norm", "V_norm", "phi") if n in index}

    def write(self, rows, first):
        if not len(rows):
            return
        self.rows += len(rows)
        t = rows[:, 0]
        self.t_last = float(t[-1])
        w = t >= self.t_from - 1e-9
        if self.t_to is not None:
            w &= t <= self.t_to + 1e-9
        self.window.add(rows[w], self.cols)
        if self.window.t_first is None or not w[0]:   # only used while the window has no row
            self.whole.add(rows, self.cols)
        for name, j in self.single.items():
            col = rows[:, j]
            self.final[name] = float(col[-1])
            self.max[name] = float(np.maximum(self.max.get(name, -math.inf),
                                              np.max(np.abs(col) if name == "phi" else col)))

    @property
    def has_figures(self) -> bool:
        return bool(self.rows) and bool(self.cols["e"])

    def figures(self) -> dict:
        """The figures so far (empty before the first row, or for a system without ``e``)."""
        if not self.has_figures:
            return {}
        out = (self.window if self.window.t_first is not None else self.whole).figures(self.cols)
        for name in ("W_norm", "V_norm"):
            if name in self.final:
                out[name + "_final"] = self.final[name]
                out[name + "_max"] = self.max[name]
        if "phi" in self.max:
            out["max_abs_phi"] = self.max["phi"]
        return out
