"""The kernels' compilation and native entry points (``docs/theory.md``, "Speed").

The kernels are plain numpy/Python functions: that is the one implementation
of their formulas, and it runs wherever numpy does. Two things make them fast:

* **Native entry points** (:func:`native`). Each FMU's ``fmi2DoStep`` and
  outputs are one C function ``int64 f(double t, double h, double **ptrs)``,
  which nnhfc's FMI binary calls without entering Python. ``nnhfc build``
  compiles them ahead of time into ``binaries/linux64/nnhfc_kernels.so``
  (:mod:`nnhfc.kernels_aot`), which the FMU carries: the slave loads it at
  instantiation (:func:`use_library`), and the host needs neither numba nor
  a compiler nor a cache. Where no such library was loaded (a slave imported
  in a test, pythonfmu's binary, another platform), numba compiles the same
  functions as ``cfunc``s on first use where it is installed; else the slave
  runs its Python methods.
* **Compiled kernels** (:func:`compile_kernels`). Where numba (and scipy) can
  be imported, each kernel module's functions are replaced by numba
  dispatchers compiled lazily from the same functions; the slaves' Python
  methods and the monolithic reference call them. Without numba they run as
  Python.

``NNHFC_JIT=0`` keeps the plain functions (and no numba ``cfunc``);
``NNHFC_NATIVE=0`` has nnhfc's FMI binary call the slaves' Python methods
instead of any native entry point. Every path gives the same doubles (tested).

Compiled kernels are cached on disk. numba keys its cache by the source
file's path and time stamp, and an FMU is unpacked into a new folder on every
load, so the source is first copied to a folder named after the content of
the whole core (every ``.py`` file of ``fmu_runtime``, ``plant_models`` and
``fmu_controller``: ``$NNHFC_CACHE_DIR`` or ``~/.cache/nnhfc/kernels/<sha256>/``)
and the functions are re-created with that file as their origin: every load
of the same core then finds the same cache. The name covers the whole core,
not one file, because a compiled kernel contains the kernels it calls from
other files, which numba's cache does not track. Where no such folder can be
written, the kernels are compiled without a cache.
"""

from __future__ import annotations

import ctypes
import hashlib
import importlib.util
import os
import sys
import types
from pathlib import Path

__all__ = ["jit_enabled", "native_enabled", "compile_kernels", "jit", "native", "carray", "cache_root",
           "core_digest", "NativeKernel", "NATIVE_KERNELS", "native_signature", "LIBRARY_NAME",
           "use_library", "symbol_name", "kernel_library", "PLATFORM_FOLDERS"]

#: the kernel library's file name in ``binaries/<platform>/`` of an FMU
LIBRARY_NAME = "nnhfc_kernels.so"


def native_signature():
    """numba's type of every native entry point: ``int64 f(double t, double h, double **ptrs)``."""
    from numba import types as nt
    return nt.int64(nt.float64, nt.float64, nt.CPointer(nt.CPointer(nt.float64)))


def _off(variable):
    return os.environ.get(variable, "1").strip().lower() in ("0", "false", "no", "off")


#: the FMU's folders of Linux x86-64 binaries: FMI 2.0's name, then FMI 3.0's
PLATFORM_FOLDERS = ("linux64", "x86_64-linux")


def kernel_library(resources) -> Path | None:
    """The kernel library an FMU with this ``resources/`` folder carries
    (``binaries/linux64/`` in an FMI 2.0 FMU, ``binaries/x86_64-linux/`` in an FMI 3.0
    one), or None."""
    binaries = Path(resources).parent / "binaries"
    for folder in PLATFORM_FOLDERS:
        if (binaries / folder / LIBRARY_NAME).is_file():
            return binaries / folder / LIBRARY_NAME
    return None


def _beside_a_library() -> bool:
    """True if these modules are an FMU's (``resources/fmu_runtime``) and the FMU carries
    its kernel library for this platform."""
    resources = Path(__file__).resolve().parent.parent
    return resources.name == "resources" and kernel_library(resources) is not None


def jit_enabled() -> bool:
    """True if kernels are to be compiled: numba and scipy importable and ``NNHFC_JIT``
    not ``0``; in an FMU that carries its kernel library, only if ``NNHFC_JIT=1``.

    An FMU's steps then run in its library, its Python side (initialization and
    the other configurations) as plain Python, and it starts at once, with numba
    in the host or not; ``NNHFC_JIT=1`` compiles that Python side too.
    """
    if _off("NNHFC_JIT"):
        return False
    if "NNHFC_JIT" not in os.environ and _IN_FMU:
        return False
    return all(importlib.util.find_spec(m) is not None for m in ("numba", "scipy"))


def native_enabled() -> bool:
    """True unless ``NNHFC_NATIVE=0``: FMUs may hand their steps to native entry points
    (whether one exists is :attr:`NativeKernel.address`)."""
    return not _off("NNHFC_NATIVE")


def cache_root() -> Path:
    """Folder of the stable kernel sources and their numba caches."""
    env = os.environ.get("NNHFC_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "nnhfc" / "kernels"


_CORE = ("fmu_runtime", "plant_models", "fmu_controller")
_digest = None
_IN_FMU = _beside_a_library()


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


# -- native entry points ------------------------------------------------------

def symbol_name(key: str) -> str:
    """The C symbol of the entry point ``key`` (``"module.function"``) in the kernel library."""
    return "nnhfc_" + key.replace(".", "__")


#: every native entry point defined so far: ``"module.function"`` -> :class:`NativeKernel`
NATIVE_KERNELS: dict = {}

#: the kernel library in use, {"handle": its ctypes handle} (see :func:`use_library`)
_library = {"handle": None}


class NativeKernel:
    """A native entry point ``int64 f(double t, double h, double **ptrs)``.

    ``ptrs`` is an array of pointers to float64 arrays; :func:`carray` views
    them. :attr:`address` is the C function's address, found when first asked
    for: in the kernel library an FMU carries (:func:`use_library`), else
    compiled by numba (a ``cfunc``, cached on disk) where :func:`jit_enabled`,
    else None (the slave then steps through its Python methods). The entry
    points return 0 for done and anything else for "take the Python path",
    which names the problem.
    """

    def __init__(self, fn):
        self.py_func = fn
        self.key = f"{fn.__module__}.{fn.__name__}"
        self.source = None          # "library" or "numba" once resolved
        self._address = None
        self._resolved = False
        self._cfunc = None

    @property
    def address(self):
        if not self._resolved:
            self._resolved = True
            self._resolve()
        return self._address

    def _resolve(self):
        handle = _library["handle"]
        if handle is not None:
            try:
                self._address = ctypes.cast(getattr(handle, symbol_name(self.key)), ctypes.c_void_p).value
                self.source = "library"
                return
            except AttributeError:
                pass                # not in this library: compiled below, as without one
        if jit_enabled():
            self._cfunc = _compile_cfunc(self.py_func)
            self._address, self.source = self._cfunc.address, "numba"

    def __repr__(self):
        return f"<NativeKernel {self.key} from {self.source or 'nowhere yet'}>"


def _compile_cfunc(fn):
    import numba
    f, cache = _rehomed(fn)
    return numba.cfunc(native_signature(), cache=cache, error_model="numpy")(f)


def native(fn) -> NativeKernel:
    """Declare ``fn(t, h, ptrs)`` a native entry point (:class:`NativeKernel`)."""
    kernel = NativeKernel(fn)
    NATIVE_KERNELS[kernel.key] = kernel
    return kernel


def use_library(path) -> str | None:
    """Use the kernel library at ``path`` (``nnhfc_kernels.so`` of an FMU) for the
    native entry points, if it was built from this core; returns None, or why not.

    The library records the :func:`core_digest` it was compiled from
    (``nnhfc_kernels_digest``); one of another core is not used, since its
    entry points read the arrays of that core. The first library that fits
    stays in use for the process (two FMUs of one build carry the same one).
    """
    if _library["handle"] is not None:
        return None
    path = Path(path)
    if not path.is_file():
        return f"no kernel library at {path}"
    try:
        handle = ctypes.CDLL(str(path))
        digest = ctypes.c_char_p.in_dll(handle, "nnhfc_kernels_digest").value.decode()
    except (OSError, ValueError) as exc:
        return f"{path}: cannot be loaded ({exc})"
    if digest != core_digest():
        return f"{path} was built from core {digest}, this is core {core_digest()}"
    _library["handle"] = handle
    return None


if jit_enabled():
    from numba import carray  # noqa: F401  (the array at a pointer, in native code)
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
