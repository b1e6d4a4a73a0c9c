"""The core's identity: :func:`core_digest`, in a module that imports nothing but the
standard library, so that a program can name the core's compiled artefacts (numba's
cache folder, the kernel library of :mod:`experiments.native_reference`) before it
decides whether to import numba at all."""

from __future__ import annotations

import hashlib
import sys
from pathlib import Path

__all__ = ["core_digest"]

_CORE = ("plant_models", "fmu_controller")
_digest = None


def core_digest() -> str:
    """sha256 of every ``.py`` file of the core packages next to this one (names and
    contents), but the slave modules (``*_fmu.py``): they define no kernels, and an
    FMU carries its slave module beside the packages (pythonfmu puts it there), so
    an FMU's core and the one it was built from have the same digest."""
    global _digest
    if _digest is None:
        h = hashlib.sha256()
        root = Path(__file__).resolve().parent.parent
        for package in _CORE:
            # the package in use, which another copy of the core may have imported first
            module = sys.modules.get(package)
            folder = Path(module.__path__[0]) if module is not None and getattr(module, "__path__", None) \
                else root / package
            for path in sorted(folder.glob("*.py")):
                if path.name.endswith("_fmu.py"):
                    continue
                h.update(f"{package}/{path.name}\0".encode())
                h.update(path.read_bytes())
        _digest = h.hexdigest()[:24]
    return _digest
