"""nnhfc's C code: its own FMI 2.0 binary for the pythonfmu slaves (Linux) and its
installation into an FMU, and the master's step loop.

pythonfmu 0.7's binary turns every Python exception into fmi2Fatal and
finalizes the interpreter when it is unloaded, which aborts a C host at exit
once numpy has been imported. ``fmi2_python.c`` (in this folder) replaces it;
its header comment gives the status mapping. :func:`compile_binary` builds it
with the system's C compiler against Python's stable ABI; :func:`install`
puts it into an FMU built by pythonfmu, with the loader module
``nnhfc_fmi2_boot.py`` and ``nnhfc_python.json`` (where this Python's
packages are, for hosts without Python).

``cosim_step.c`` is the hot loop of :class:`cosim.master.Master` (plain C,
calling an FMU's exported functions); :func:`step_library` compiles it on first
use into the user's cache.

Windows: the FMU keeps pythonfmu's own ``binaries/win64`` DLL, which has the
two defects above (see the README's "Windows" section).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import zipfile
from pathlib import Path

__all__ = ["SOURCE", "STEP_SOURCE", "BOOT", "NativeBuildError", "compile_binary", "step_library", "install",
           "python_info"]

HERE = Path(__file__).parent
SOURCE = HERE / "fmi2_python.c"
STEP_SOURCE = HERE / "cosim_step.c"
BOOT = HERE / "nnhfc_fmi2_boot.py"
PY_INFO = "nnhfc_python.json"


class NativeBuildError(RuntimeError):
    """The C compiler is missing or failed; the message says which and why."""


def _fmi_headers() -> Path:
    import fmpy
    path = Path(fmpy.__file__).parent / "c-code"
    if not (path / "fmi2Functions.h").exists():
        raise NativeBuildError(f"fmpy's FMI 2 headers are missing from {path}")
    return path


def _compiler() -> list[str]:
    if os.environ.get("CC"):
        cmd = os.environ["CC"].split()
        if not shutil.which(cmd[0]):
            raise NativeBuildError(f"CC = {os.environ['CC']!r}: no such compiler")
        return cmd
    cmd = (sysconfig.get_config_var("CC") or "cc").split()
    if not shutil.which(cmd[0]):
        for alt in ("cc", "gcc", "clang"):
            if shutil.which(alt):
                return [alt]
        raise NativeBuildError(
            f"no C compiler found (tried {cmd[0]!r}, cc, gcc, clang): nnhfc build needs one "
            "to compile its FMI binary (Debian: apt install gcc)")
    return cmd


def _shared_library(source: Path, flags, cache: Path, key_extra=b"", prune=True) -> Path:
    """``source`` compiled into a shared library in ``cache``, named after a hash of the
    source, the compiler command and ``key_extra``; compiled only if not there yet.
    With ``prune``, earlier builds of the same source are removed (not in a cache
    that other checkouts share: one may be loading its build)."""
    cmd = _compiler() + ["-shared", "-fPIC", "-O2", "-std=c99", "-Wall", "-Wextra",
                         "-Wno-unused-parameter", "-fvisibility=default", *flags]
    key = hashlib.sha256()
    key.update(source.read_bytes())
    key.update(" ".join(cmd).encode())
    key.update(key_extra)
    cached = cache / f"{source.stem}-{key.hexdigest()[:16]}.so"
    if not cached.exists():
        cache.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=cache) as tmp:
            out = Path(tmp) / f"{source.stem}.so"
            proc = subprocess.run(cmd + ["-o", str(out), str(source)],
                                  capture_output=True, text=True)
            if proc.returncode != 0:
                raise NativeBuildError(f"compiling {source.name} failed ({' '.join(cmd)}):\n"
                                       + proc.stderr.strip())
            out.replace(cached)             # atomic: a parallel build sees all of it or none
        for old in cache.glob(f"{source.stem}-*.so") if prune else ():   # of earlier sources
            if old != cached:
                old.unlink(missing_ok=True)
    return cached


def compile_binary(dest, cache_dir=None) -> Path:
    """Compile ``fmi2_python.c`` into the shared library ``dest``.

    The result is cached under ``cache_dir`` (default: beside ``dest``'s
    folder, ``.nnhfc-native``) by a hash of the source, the compiler command
    and the Python headers, so repeated builds cost one copy.
    """
    if not sys.platform.startswith("linux"):
        raise NativeBuildError(f"the FMI binary is built on Linux only (this is {sys.platform})")
    dest = Path(dest)
    include = sysconfig.get_paths()["include"]
    if not (Path(include) / "Python.h").exists():
        raise NativeBuildError(
            f"Python's headers are missing ({include}/Python.h): install them "
            "(Debian: apt install python3-dev)")
    cache = Path(cache_dir) if cache_dir else dest.parent / ".nnhfc-native"
    cached = _shared_library(SOURCE, [f"-I{include}", f"-I{_fmi_headers()}"], cache,
                             (Path(include) / "patchlevel.h").read_bytes())
    dest.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(cached, dest)
    return dest


def step_library() -> Path:
    """The master's C hot loop (``cosim_step.c``), compiled once per source and
    compiler into ``$XDG_CACHE_HOME/nnhfc/native`` (default ``~/.cache``), or into
    a temporary folder where that cannot be written.

    Raises
    ------
    NativeBuildError
        No C compiler, or it failed (the message says which).
    """
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    cache = Path(base) / "nnhfc" / "native"
    try:
        cache.mkdir(parents=True, exist_ok=True)
        if not os.access(cache, os.W_OK):
            raise OSError(f"{cache} is not writable")
    except OSError:
        cache = Path(tempfile.gettempdir()) / f"nnhfc-native-{os.getuid()}"
    # no fused multiply-add: the loop's Newton solve must round as Python's does
    return _shared_library(STEP_SOURCE, ["-ffp-contract=off"], cache, prune=False)


def python_info() -> dict:
    """Where this Python finds its packages: written into the FMU as ``nnhfc_python.json``."""
    import numpy
    paths = [str(Path(numpy.__file__).parent.parent)]
    for key in ("purelib", "platlib"):
        p = sysconfig.get_paths()[key]
        if p not in paths:
            paths.append(p)
    return {"version": list(sys.version_info[:2]), "paths": paths,
            "libpython": libpython()}


def libpython() -> str:
    """Path of this Python's shared library (what a C host preloads)."""
    return os.path.join(sysconfig.get_config_var("LIBDIR") or "",
                        sysconfig.get_config_var("LDLIBRARY") or "")


def install(fmu_path, binary) -> None:
    """Put ``binary`` into ``fmu_path`` as ``binaries/linux64/<modelIdentifier>.so``,
    with the loader module and ``nnhfc_python.json`` in ``resources/``."""
    import xml.etree.ElementTree as ET

    fmu_path = Path(fmu_path)
    with zipfile.ZipFile(fmu_path) as z:
        members = {i.filename: z.read(i.filename) for i in z.infolist()}
    md = ET.fromstring(members["modelDescription.xml"])
    ident = md.find("CoSimulation").get("modelIdentifier")
    members[f"binaries/linux64/{ident}.so"] = Path(binary).read_bytes()
    members[f"resources/{BOOT.name}"] = BOOT.read_bytes()
    members[f"resources/{PY_INFO}"] = json.dumps(python_info(), indent=1).encode()
    tmp = fmu_path.with_suffix(".tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in members.items():
            info = zipfile.ZipInfo(name, date_time=(2026, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            if name.endswith(".so"):
                info.external_attr = 0o755 << 16
            z.writestr(info, data)
    tmp.replace(fmu_path)
