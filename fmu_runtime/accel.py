"""Optional compilation of the core's array kernels with numba (``docs/theory.md``, "Speed").

The kernels are plain numpy/Python functions: that is the one implementation
of their formulas, and it runs wherever numpy does. Where numba (and scipy,
whose BLAS numba's ``np.dot`` uses) can be imported, :func:`compile_kernels`
replaces a module's kernels with numba dispatchers compiled from the same
functions. ``NNHFC_JIT=0`` in the environment keeps the plain functions;
``NNHFC_NATIVE=0`` keeps the compiled kernels but has nnhfc's FMI binary call
the slaves' Python methods instead of their native entry points.

Compiled code is cached on disk. numba keys its cache by the source file's
path and time stamp, and an FMU is unpacked into a new folder on every load,
so the source is first copied to a folder named after the content of the
whole core (every ``.py`` file of ``fmu_runtime``, ``plant_models`` and ``fmu_controller``:
``$NNHFC_CACHE_DIR`` or ``~/.cache/nnhfc/kernels/<sha256>/``) and the
functions are re-created with that file as their origin: every load of the
same core then finds the same cache. The name covers the whole core, not one
file, because a compiled kernel contains the kernels it calls from other
files, which numba's cache does not track. Where no such folder can be
written, the kernels are compiled without a cache.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import types
from pathlib import Path

__all__ = ["jit_enabled", "native_enabled", "compile_kernels", "jit", "native", "carray", "cache_root",
           "core_digest"]


def _off(variable):
    return os.environ.get(variable, "1").strip().lower() in ("0", "false", "no", "off")


def jit_enabled() -> bool:
    """True if kernels are to be compiled: numba and scipy importable, ``NNHFC_JIT`` not ``0``."""
    if _off("NNHFC_JIT"):
        return False
    return all(importlib.util.find_spec(m) is not None for m in ("numba", "scipy"))


def native_enabled() -> bool:
    """True if FMUs may hand their steps to native kernels (:func:`native`): kernels
    compiled and ``NNHFC_NATIVE`` not ``0``."""
    return jit_enabled() and not _off("NNHFC_NATIVE")


def cache_root() -> Path:
    """Folder of the stable kernel sources and their numba caches."""
    env = os.environ.get("NNHFC_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "nnhfc" / "kernels"


_CORE = ("fmu_runtime", "plant_models", "fmu_controller")
_digest = None


def core_digest() -> str:
    """sha256 of every ``.py`` file of the core packages next to this one (names and contents)."""
    global _digest
    if _digest is None:
        h = hashlib.sha256()
        root = Path(__file__).resolve().parent.parent
        for package in _CORE:
            for path in sorted((root / package).glob("*.py")):
                h.update(f"{package}/{path.name}\0".encode())
                h.update(path.read_bytes())
        _digest = h.hexdigest()[:24]
    return _digest


def _stable_copy(source: str):
    """Path of a copy of ``source`` in the folder of this core (:func:`core_digest`), or None."""
    try:
        data = Path(source).read_bytes()
        folder = cache_root() / core_digest()
        target = folder / f"{Path(source).parent.name}.{Path(source).name}"
        if not target.exists():
            folder.mkdir(parents=True, exist_ok=True)
            tmp = folder / f".{target.name}.{os.getpid()}"
            tmp.write_bytes(data)
            tmp.replace(target)         # atomic: parallel loads see a whole file or none
        return str(target) if os.access(folder, os.W_OK) else None
    except OSError:
        return None


def _rehomed(fn):
    """``(fn with the stable copy of its source as its file, whether there is one)``."""
    stable = _stable_copy(fn.__code__.co_filename)
    code = fn.__code__.replace(co_filename=stable) if stable else fn.__code__
    f = types.FunctionType(code, fn.__globals__, fn.__name__, fn.__defaults__, fn.__closure__)
    f.__qualname__, f.__module__, f.__doc__ = fn.__qualname__, fn.__module__, fn.__doc__
    return f, stable is not None


def jit(fn):
    """``fn`` compiled by numba (lazily, on its first call; cached on disk), or ``fn``
    itself where :func:`jit_enabled` is false. Its globals are resolved when it is
    first compiled: the kernels it calls must be compiled by then."""
    if not jit_enabled():
        return fn
    import numba
    f, cache = _rehomed(fn)
    # error_model="numpy": IEEE results (inf, nan) where Python would raise ZeroDivisionError
    return numba.njit(cache=cache, error_model="numpy")(f)


def native(fn):
    """``fn(t, h, ptrs)`` compiled as a C function ``int64 (double, double, double **)``
    (a numba ``cfunc``, compiled now and cached on disk), or None where
    :func:`jit_enabled` is false. ``ptrs`` is an array of pointers to float64
    arrays; :func:`carray` views them. nnhfc's FMI binary calls such functions
    for ``fmi2DoStep`` and the outputs without entering Python
    (:meth:`fmu_runtime.slave.ArraySlave.native_kernels`)."""
    if not jit_enabled():
        return None
    import numba
    from numba import types as nt
    f, cache = _rehomed(fn)
    sig = nt.int64(nt.float64, nt.float64, nt.CPointer(nt.CPointer(nt.float64)))
    return numba.cfunc(sig, cache=cache, error_model="numpy")(f)


if jit_enabled():
    from numba import carray  # noqa: F401  (the array at a pointer, in native code)
else:
    def carray(ptr, shape):
        """Stands in for numba's ``carray``: native code runs only where numba does."""
        raise RuntimeError("native kernels need numba")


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
