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
from pathlib import Path

import numpy as np

__all__ = ["FORMAT", "WeightsError", "save_weights", "load_weights"]

FORMAT = "nnhfc-weights/1"


class WeightsError(ValueError):
    """A weights file is missing, malformed or of the wrong shape."""


def save_weights(path, W, V, parameters: dict | None = None, time: float | None = None) -> None:
    W, V = np.asarray(W, float), np.asarray(V, float)
    n, Nh = W.shape[1], V.shape[1]
    doc = {"format": FORMAT, "n": n, "p": (V.shape[0] - 1) // 5, "N_h": Nh,
           "shape_W": list(W.shape), "shape_V": list(V.shape),
           "W": W.tolist(), "V": V.tolist(), "time": time,
           "parameters": {k: (v if isinstance(v, (bool, int, str)) else float(v))
                          for k, v in (parameters or {}).items()}}
    Path(path).write_text(json.dumps(doc, indent=1))


def load_weights(path, shape_W, shape_V):
    """``(W, V)`` from ``path``; :class:`WeightsError` names what does not fit."""
    try:
        doc = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise WeightsError(f"weights_file = {str(path)!r}: no such file") from None
    except (OSError, ValueError) as exc:
        raise WeightsError(f"weights_file = {str(path)!r}: not a JSON weights file ({exc})") from None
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
