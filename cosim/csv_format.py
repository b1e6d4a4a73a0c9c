"""Rows of floats as CSV text whose cells are ``repr(float)``'s bytes, formatted in C.

``csv_format.c`` (compiled on first use by :mod:`cosim.ccompiler`, like the master's
step loop) writes each double as Python's ``repr`` does: the shortest digits that read
back as the same double (Ryu's, vendored in ``ryu_d2s.c``) in Python's layout. It is
about 20 times faster than ``csv.writer`` over ``repr``, the path kept where no C
compiler is present (:func:`format_rows` with ``native=False``): both give the same
bytes (``tests/test_csv_format.py``, against ``repr`` itself).
"""

from __future__ import annotations

import csv
import ctypes
import io
from pathlib import Path

import numpy as np

__all__ = ["format_rows", "format_repr", "OutputBuffer", "library", "unavailable", "SOURCE", "RYU_SOURCE"]

SOURCE = Path(__file__).parent / "csv_format.c"
#: the vendored Ryu source ``csv_format.c`` includes (part of the library's cache key)
RYU_SOURCE = Path(__file__).parent / "ryu_d2s.c"
#: bytes of the longest cell ("-2.2250738585072014e-308"), ``NNHFC_CELL_MAX`` in C
CELL_MAX = 24
#: bytes an output buffer has past its cells (a cell's fixed-size copies write up to 33 bytes
#: from its start), ``NNHFC_SLACK`` in C
SLACK = 16

_lib = None
_why = None                # why the C formatter is not available (None: not tried, or it is)


def library():
    """The compiled ``csv_format.c`` (a ``ctypes.CDLL``, compiled on first use, cached),
    or None where it cannot be compiled or loaded (:func:`unavailable` says why)."""
    global _lib, _why
    if _lib is None and _why is None:
        try:
            from .ccompiler import shared_library, user_cache
            path = shared_library(SOURCE, [], user_cache(), key_extra=RYU_SOURCE.read_bytes(),
                                  prune=False)
            lib = ctypes.CDLL(str(path))
        except Exception as exc:  # noqa: BLE001 - no compiler, a failed compile or load: repr
            _why = f"{type(exc).__name__}: {exc}"
            return None
        lib.nnhfc_csv_rows.restype = ctypes.c_int64
        lib.nnhfc_csv_rows.argtypes = [ctypes.c_void_p, ctypes.c_int64, ctypes.c_int64,
                                       ctypes.c_int64, ctypes.c_void_p, ctypes.c_int64]
        lib.nnhfc_repr_lines.restype = ctypes.c_int64
        lib.nnhfc_repr_lines.argtypes = [ctypes.c_void_p, ctypes.c_int64, ctypes.c_void_p,
                                         ctypes.c_int64]
        _lib = lib
    return _lib


def unavailable():
    """Why the C formatter cannot be used here (after :func:`library` was tried), or None."""
    return _why


class OutputBuffer:
    """A reusable output buffer for the C formatter (grown as needed)."""

    def __init__(self):
        self.buf = None
        self.size = 0

    def get(self, size):
        if size > self.size:
            self.size = max(size, 2 * self.size)
            self.buf = ctypes.create_string_buffer(self.size)
        return self.buf


_shared = OutputBuffer()


def format_rows(rows, native=True, buffer=None) -> bytes:
    """``rows`` (a 2-d float array) as CSV lines: each cell ``repr(float(v))``, joined by
    ``,``, each row ended by ``\\r\\n`` (``csv.writer``'s default dialect, which quotes no
    such cell). In C where it can be (``native``), else with ``repr``; the same bytes."""
    rows = np.asarray(rows, dtype=np.float64)
    if rows.ndim != 2:
        raise ValueError(f"rows: need a 2-d array, got shape {rows.shape}")
    lib = library() if native else None
    if lib is None:
        out = io.StringIO(newline="")
        csv.writer(out).writerows([repr(v) for v in row] for row in rows.tolist())
        return out.getvalue().encode("ascii")
    if not rows.flags.c_contiguous:
        rows = np.ascontiguousarray(rows)
    n, m = rows.shape
    cap = n * (m * (CELL_MAX + 1) + 2) + SLACK
    buf = (buffer or _shared).get(max(cap, 1))
    written = lib.nnhfc_csv_rows(rows.ctypes.data, n, m, m, buf, cap)
    if written < 0:                  # cannot happen: cap is the C side's own bound
        raise RuntimeError(f"nnhfc_csv_rows refused {n} x {m} cells in {cap} bytes")
    return ctypes.string_at(buf, written)


def format_repr(values) -> list[str]:
    """``repr`` of each double of ``values`` as the C formatter writes it (for tests);
    raises RuntimeError where the C formatter is not available."""
    lib = library()
    if lib is None:
        raise RuntimeError(f"the C formatter is not available: {_why}")
    x = np.ascontiguousarray(values, dtype=np.float64).ravel()
    cap = len(x) * (CELL_MAX + 1) + SLACK
    buf = ctypes.create_string_buffer(max(cap, 1))
    written = lib.nnhfc_repr_lines(x.ctypes.data, len(x), buf, cap)
    return ctypes.string_at(buf, written).decode("ascii").split("\n")[:-1]
