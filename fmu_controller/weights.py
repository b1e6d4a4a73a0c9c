"""Saving and loading the NN weights (JSON: plain data, never executed).

Format ``nnhfc-weights/1``::

    {"format": "nnhfc-weights/1",
     "n": 2, "p": 1, "N_h": 10,
     "shape_W": [11, 2], "shape_V": [6, 10],
     "W": [[...], ...], "V": [[...], ...],
     "time": 20.0,
     "parameters": {"Kv": 20.0, ...}}

``W`` is ``(N_h + 1) x n`` and ``V`` is ``(5p + 1) x N_h`` (``docs/theory.md`` N2).
"""

from __future__ import annotations

import json
import os
import stat
import tempfile
from pathlib import Path

import numpy as np

__all__ = ["FORMAT", "MAX_BYTES", "WeightsError", "save_weights", "load_weights"]

FORMAT = "nnhfc-weights/1"
#: the largest weights file read (bytes): N_h = 1000 hidden neurons for seven joints is about 1 MB
MAX_BYTES = 16 * 1024 * 1024


class WeightsError(ValueError):
    """A weights file is missing, malformed or of the wrong shape."""


def save_weights(path, W, V, parameters: dict | None = None, time: float | None = None) -> None:
    """Write the weights to ``path`` atomically: into a temporary file beside it, then
    renamed over it, so a full disk or a crash never leaves a truncated file in place
    of a good one. :class:`WeightsError` names the path and why it cannot be written."""
    W, V = np.asarray(W, float), np.asarray(V, float)
    n, Nh = W.shape[1], V.shape[1]
    doc = {"format": FORMAT, "n": n, "p": (V.shape[0] - 1) // 5, "N_h": Nh,
           "shape_W": list(W.shape), "shape_V": list(V.shape),
           "W": W.tolist(), "V": V.tolist(), "time": time,
           "parameters": {k: (v if isinstance(v, (bool, int, str)) else float(v))
                          for k, v in (parameters or {}).items()}}
    text = json.dumps(doc, indent=1)
    target = Path(path)
    tmp = None
    try:
        if target.exists() and not target.is_file():
            raise IsADirectoryError(f"it is {'a directory' if target.is_dir() else 'not a regular file'}")
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
        tmp = None
    except OSError as exc:
        raise WeightsError(f"weights_out = {str(path)!r}: cannot be written ({exc.strerror or exc})") from None
    finally:
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass


def load_weights(path, shape_W, shape_V):
    """``(W, V)`` from ``path``; :class:`WeightsError` names what does not fit.

    Only a regular file of at most :data:`MAX_BYTES` is read, refused at once
    otherwise: a FIFO would block, a device or a sparse file of gigabytes would be
    read until memory runs out."""
    name = f"weights_file = {str(path)!r}"
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except FileNotFoundError:
        raise WeightsError(f"{name}: no such file") from None
    except OSError as exc:
        raise WeightsError(f"{name}: cannot be opened ({exc.strerror or exc})") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            # (a socket never gets here: opening one fails, "No such device or address")
            kind = ("a directory" if stat.S_ISDIR(info.st_mode) else "a FIFO" if stat.S_ISFIFO(info.st_mode)
                    else "a device" if stat.S_ISCHR(info.st_mode) or stat.S_ISBLK(info.st_mode)
                    else "of another kind")
            raise WeightsError(f"{name}: is {kind}, not a regular file")
        if info.st_size > MAX_BYTES:
            raise WeightsError(f"{name}: is {info.st_size} bytes, more than a weights file's "
                               f"{MAX_BYTES} at most")
        data = os.read(fd, MAX_BYTES + 1)
        if len(data) > MAX_BYTES:
            raise WeightsError(f"{name}: has more than {MAX_BYTES} bytes")
    except OSError as exc:
        raise WeightsError(f"{name}: cannot be read ({exc.strerror or exc})") from None
    finally:
        os.close(fd)
    try:
        doc = json.loads(data.decode("utf-8"))
    except RecursionError:
        raise WeightsError(f"{name}: not a JSON weights file (nested too deeply)") from None
    except ValueError as exc:
        raise WeightsError(f"{name}: not a JSON weights file ({exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise WeightsError(f"weights_file = {str(path)!r}: format is not {FORMAT!r}")
    out = []
    for key, shape in (("W", tuple(shape_W)), ("V", tuple(shape_V))):
        try:
            arr = np.array(doc[key], dtype=float)
        except (KeyError, ValueError, TypeError):
            raise WeightsError(f"weights_file = {str(path)!r}: {key} is missing or not numeric") from None
        if arr.shape != shape:
            raise WeightsError(f"weights_file = {str(path)!r}: {key} has shape {arr.shape}, "
                               f"this controller needs {shape}")
        if not np.all(np.isfinite(arr)):
            raise WeightsError(f"weights_file = {str(path)!r}: {key} has non-finite entries")
        out.append(arr)
    return out[0], out[1]
