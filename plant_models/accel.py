"""The kernels' compilation and native entry points (``docs/theory.md``, "Speed").

The numerics (:mod:`plant_models`, :mod:`fmu_controller`) compile their own kernels with
this module; it imports nothing of the FMU runtime, the master or the command line.

The kernels are plain numpy/Python functions: that is the one implementation
of their formulas, and it runs wherever numpy does. Two paths run them compiled:

* **Native entry points** (:func:`native`). Each FMU's configuration and start,
  its ``fmi2DoStep`` and its outputs are one C function ``int64 f(double t, double
  h, double **ptrs)``. ``nnhfc build`` compiles them ahead of time for every
  platform (:mod:`nnhfc.kernels_aot`) into the FMUs' native libraries, which call
  them from C (``fmu_runtime/native``). The tests call the same objects
  (:func:`nnhfc.kernels_aot.kernel_library`).
* **Compiled kernels** (:func:`compile_kernels`). Where numba (and scipy) can
  be imported, each kernel module's functions are replaced by numba
  dispatchers compiled lazily from the same functions; the monolithic reference,
  the core's classes and the in-process slaves call them. Without numba they run as
  Python.

``NNHFC_JIT=0`` keeps the plain functions: the kernels then run as Python (mutation
testing, a debugger, coverage). Every path gives the same doubles (tested).

Compiled kernels are cached on disk. numba keys its cache by the source
file's path and time stamp, and an FMU is unpacked into a new folder on every
load, so the source is first copied to a folder named after the content of
the whole core (every ``.py`` file of ``plant_models`` and ``fmu_controller``: ``$NNHFC_CACHE_DIR`` or ``~/.cache/nnhfc/kernels/<sha256>/``)
and the functions are re-created with that file as their origin: every load
of the same core then finds the same cache. The name covers the whole core,
not one file, because a compiled kernel contains the kernels it calls from
other files, which numba's cache does not track. Where no such folder can be
written, the kernels are compiled without a cache.
"""

from __future__ import annotations

import importlib.util
import os
import types
from pathlib import Path

from .digest import core_digest

__all__ = ["jit_enabled", "compile_kernels", "jit", "native", "carray", "matrix", "cache_root",
           "core_digest", "NativeKernel", "NATIVE_KERNELS", "native_signature", "symbol_name", "relative_source",
           "SOURCES_ENV"]


def native_signature():
    """numba's type of every native entry point: ``int64 f(double t, double h, double **ptrs)``."""
    from numba import types as nt
    return nt.int64(nt.float64, nt.float64, nt.CPointer(nt.CPointer(nt.float64)))


def _off(variable):
    return os.environ.get(variable, "1").strip().lower() in ("0", "false", "no", "off")


def jit_enabled() -> bool:
    """True if kernels are to be compiled: numba and scipy importable and ``NNHFC_JIT``
    not ``0``."""
    if _off("NNHFC_JIT"):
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


#: in the environment, "relative": kernels name their source ``package/file.py`` and are
#: not cached (``nnhfc build``'s compilation ahead of time, whose objects carry the name in
#: their error messages: the same bytes wherever the project and the cache are)
SOURCES_ENV = "NNHFC_KERNEL_SOURCES"


def _with_file(fn, filename):
    code = fn.__code__.replace(co_filename=filename)
    f = types.FunctionType(code, fn.__globals__, fn.__name__, fn.__defaults__, fn.__closure__)
    f.__qualname__, f.__module__, f.__doc__ = fn.__qualname__, fn.__module__, fn.__doc__
    return f


def relative_source(fn):
    """``fn`` with ``package/file.py`` as its source file (``plant_models/surfaces.py``)."""
    path = Path(fn.__code__.co_filename)
    return _with_file(fn, f"{path.parent.name}/{path.name}")


def _rehomed(fn):
    """``(fn with the stable copy of its source as its file, whether there is one)``; with
    :data:`SOURCES_ENV` ``relative``, ``(relative_source(fn), False)``."""
    if os.environ.get(SOURCES_ENV) == "relative":
        return relative_source(fn), False
    stable = _stable_copy(fn.__code__.co_filename)
    return (_with_file(fn, stable) if stable else _with_file(fn, fn.__code__.co_filename)), stable is not None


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


# -- native entry points ------------------------------------------------------

def symbol_name(key: str) -> str:
    """The C symbol of the entry point ``key`` (``"module.function"``) in the kernel library."""
    return "nnhfc_" + key.replace(".", "__")


#: every native entry point defined so far: ``"module.function"`` -> :class:`NativeKernel`
NATIVE_KERNELS: dict = {}

class NativeKernel:
    """A native entry point ``int64 f(double t, double h, double **ptrs)``: the plain
    function (:attr:`py_func`) that :mod:`nnhfc.kernels_aot` compiles ahead of time, and
    its :attr:`key` ``"module.function"``.

    ``ptrs`` is an array of pointers to float64 arrays; :func:`carray` views
    them. The entry points return 0 for done and anything else for a failure,
    which the caller names.
    """

    #: where the entry point runs: the FMUs' kernel library (no other path compiles it)
    source = "library"

    def __init__(self, fn, cross=True, inline=True):
        self.py_func = fn
        self.key = f"{fn.__module__}.{fn.__name__}"
        #: emitted for the other platforms too (an FMU's), or for the build's host alone
        self.cross = cross
        #: every kernel it calls inlined (:func:`nnhfc.kernels_aot.inlined`: an FMU's step),
        #: or LLVM's own choice (a whole integration, whose right-hand side it calls from
        #: five places)
        self.inline = inline

    def __repr__(self):
        return f"<NativeKernel {self.key}>"


def native(fn, cross=True, inline=True) -> NativeKernel:
    """Declare ``fn(t, h, ptrs)`` a native entry point (:class:`NativeKernel`)."""
    kernel = NativeKernel(fn, cross, inline)
    NATIVE_KERNELS[kernel.key] = kernel
    return kernel


def matrix(a, rows, cols):
    """The first ``rows * cols`` doubles of the contiguous vector ``a`` as a ``rows x cols``
    matrix (row-major) sharing its memory: ``a[:rows * cols].reshape((rows, cols))``.

    Compiled, it is the view alone: numba's ``reshape`` calls its runtime's general
    ``numba_attempt_nocopy_reshape`` and checks the shape at every call, a dozen times in
    each step of an FMU, and leaves the view's strides unknown to the code that indexes it.
    The kernels lay out their work arrays themselves, so the size is theirs to get right
    (the Python path, ``NNHFC_JIT=0``, checks it).
    """
    return a[:rows * cols].reshape((rows, cols))


def _compile_matrix():
    """:func:`matrix` for numba (an overload, so that Python callers keep the function): an
    intrinsic that builds the 2-D array of ``a``'s data, its meminfo (borrowed, as
    ``reshape``'s is) and the strides of a C-contiguous matrix."""
    from numba import types as nt
    from numba.core import cgutils
    from numba.core.imputils import impl_ret_borrowed
    from numba.extending import intrinsic, overload
    from numba.np.arrayobj import make_array, populate_array

    @intrinsic
    def view(typingctx, a, rows, cols):
        if not (isinstance(a, nt.Array) and a.ndim == 1 and a.layout == "C"
                and isinstance(rows, nt.Integer) and isinstance(cols, nt.Integer)):
            return None
        ret = nt.Array(a.dtype, 2, "C")

        def codegen(context, builder, sig, args):
            src = make_array(sig.args[0])(context, builder, args[0])
            dst = make_array(ret)(context, builder)
            r = context.cast(builder, args[1], sig.args[1], nt.intp)
            c = context.cast(builder, args[2], sig.args[2], nt.intp)
            populate_array(dst, data=src.data, shape=cgutils.pack_array(builder, [r, c]),
                           strides=cgutils.pack_array(builder, [builder.mul(c, src.itemsize), src.itemsize]),
                           itemsize=src.itemsize, meminfo=src.meminfo, parent=src.parent)
            return impl_ret_borrowed(context, builder, ret, dst._getvalue())
        return ret(a, rows, cols), codegen

    @overload(matrix, inline="always")
    def _matrix(a, rows, cols):
        return lambda a, rows, cols: view(a, rows, cols)


if jit_enabled():
    from numba import carray  # noqa: F401  (the array at a pointer, in native code)
    _compile_matrix()
else:
    def carray(ptr, shape):
        """Stands in for numba's ``carray``: native entry points do not run as Python."""
        raise RuntimeError("native entry points do not run as Python")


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
