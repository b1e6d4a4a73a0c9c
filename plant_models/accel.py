"""Optional compilation of the core's array kernels with numba (``docs/theory.md``, "Speed").

The kernels are plain numpy/Python functions: that is the one implementation
of their formulas, and it runs wherever numpy does. Where numba (and scipy,
whose BLAS numba's ``np.dot`` uses) can be imported, :func:`compile_kernels`
replaces a module's kernels with numba dispatchers compiled from the same
functions. ``NNHFC_JIT=0`` in the environment keeps the plain functions.

Compiled code is cached on disk. numba keys its cache by the source file's
path and time stamp, and an FMU is unpacked into a new folder on every load,
so the source is first copied to a folder named after its content
(``$NNHFC_CACHE_DIR`` or ``~/.cache/nnhfc/kernels/<sha256>/``) and the
functions are re-created with that file as their origin: every load of the
same source then finds the same cache. Where no such folder can be written,
the kernels are compiled without a cache.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import shutil
import types
from pathlib import Path

__all__ = ["jit_enabled", "compile_kernels", "jit", "cache_root", "clear_cache"]


def jit_enabled() -> bool:
    """True if kernels are to be compiled: numba and scipy importable, ``NNHFC_JIT`` not ``0``."""
    if os.environ.get("NNHFC_JIT", "1").strip() in ("0", "false", "no", "off"):
        return False
    return all(importlib.util.find_spec(m) is not None for m in ("numba", "scipy"))


def cache_root() -> Path:
    """Folder of the stable kernel sources and their numba caches."""
    env = os.environ.get("NNHFC_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "nnhfc" / "kernels"


def _stable_copy(source: str):
    """Path of a copy of ``source`` in a folder named after its content, or None."""
    try:
        data = Path(source).read_bytes()
        folder = cache_root() / hashlib.sha256(data).hexdigest()[:24]
        target = folder / Path(source).name
        if not target.exists():
            folder.mkdir(parents=True, exist_ok=True)
            tmp = folder / f".{target.name}.{os.getpid()}"
            tmp.write_bytes(data)
            tmp.replace(target)         # atomic: parallel loads see a whole file or none
        return str(target) if os.access(folder, os.W_OK) else None
    except OSError:
        return None


def jit(fn):
    """``fn`` compiled by numba (lazily, on its first call; cached on disk), or ``fn``
    itself where :func:`jit_enabled` is false. Its globals are resolved when it is
    first compiled: the kernels it calls must be compiled by then."""
    if not jit_enabled():
        return fn
    import numba
    stable = _stable_copy(fn.__code__.co_filename)
    code = fn.__code__.replace(co_filename=stable) if stable else fn.__code__
    f = types.FunctionType(code, fn.__globals__, fn.__name__, fn.__defaults__, fn.__closure__)
    f.__qualname__, f.__module__, f.__doc__ = fn.__qualname__, fn.__module__, fn.__doc__
    # error_model="numpy": IEEE results (inf, nan) where Python would raise ZeroDivisionError
    return numba.njit(cache=stable is not None, error_model="numpy")(f)


def compile_kernels(namespace: dict, names) -> bool:
    """Replace the functions ``names`` in a module's ``namespace`` by :func:`jit` of them.

    Call it at the end of the module (``compile_kernels(globals(), [...])``):
    kernels that call one another then see each other's dispatchers. The
    plain function stays reachable as ``dispatcher.py_func``. Returns whether
    the kernels were compiled.
    """
    if not jit_enabled():
        return False
    for name in names:
        namespace[name] = jit(namespace[name])
    return True


def clear_cache() -> None:
    """Remove every cached kernel source and its compiled code."""
    shutil.rmtree(cache_root(), ignore_errors=True)
