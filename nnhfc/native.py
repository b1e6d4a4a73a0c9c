"""Building the FMUs' native part: nnhfc's FMI 2.0 and 3.0 binaries for the pythonfmu
slaves (Linux) and its installation into an FMU.

pythonfmu 0.7's binary turns every Python exception into fmi2Fatal and
finalizes the interpreter when it is unloaded, which aborts a C host at exit
once numpy has been imported. ``fmu_runtime/fmi2_python.c`` replaces it;
its header comment gives the status mapping. :func:`compile_binary` builds it
with the system's C compiler against Python's stable ABI; :func:`install`
puts it into an FMU built by pythonfmu, with the loader module
``nnhfc_fmi2_boot.py`` and ``nnhfc_python.txt`` (which Python built it and
where its packages are, for hosts without Python).

The C compiler is found and called by :mod:`cosim.ccompiler`, which also
compiles the master's step loop.

Windows: the FMU keeps pythonfmu's own ``binaries/win64`` DLL, which has the
two defects above (see the README's "Windows" section).
"""

from __future__ import annotations

import os
import shutil
import sys
import sysconfig
import zipfile
from pathlib import Path

import fmu_runtime
from fmu_runtime.accel import LIBRARY_NAME
from cosim.ccompiler import NativeBuildError, shared_library

__all__ = ["SOURCE", "SOURCE3", "BOOT", "NativeBuildError", "compile_binary", "add_members", "install", "python_info"]

HERE = Path(fmu_runtime.__file__).parent
SOURCE = HERE / "fmi2_python.c"
#: the FMI 3.0 binary: FMI 3.0's functions over SOURCE's calls (it includes SOURCE)
SOURCE3 = HERE / "fmi3_python.c"
BOOT = HERE / "nnhfc_fmi2_boot.py"
#: the Python that built the FMU (:func:`python_info`)
PY_INFO = "nnhfc_python.txt"


def _fmi_headers() -> Path:
    import fmpy
    path = Path(fmpy.__file__).parent / "c-code"
    if not (path / "fmi2Functions.h").exists():
        raise NativeBuildError(f"fmpy's FMI 2 headers are missing from {path}")
    return path


def compile_binary(dest, cache_dir=None, fmi: int = 2) -> Path:
    """Compile ``fmi2_python.c`` (``fmi=3``: ``fmi3_python.c``, which includes it) into the
    shared library ``dest``.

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
    source = SOURCE3 if fmi == 3 else SOURCE
    # the FMI 3.0 source includes the FMI 2.0 one: both are in its cache key
    cached = shared_library(source, [f"-I{include}", f"-I{_fmi_headers()}", "-pthread"], cache,
                            (Path(include) / "patchlevel.h").read_bytes() + SOURCE.read_bytes(),
                            libs=["-ldl"])
    dest.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(cached, dest)
    return dest


def python_info() -> str:
    """The Python that built the FMU, as ``key=value`` lines (``resources/nnhfc_python.txt``):
    ``version``, ``executable`` and ``libpython`` (the FMI binary's search in a host without
    Python, a hint only), and a ``path`` line per package folder (added by the boot module
    to an interpreter the binary started, when the versions agree)."""
    import numpy
    paths = [str(Path(numpy.__file__).parent.parent)]
    for key in ("purelib", "platlib"):
        p = sysconfig.get_paths()[key]
        if p not in paths:
            paths.append(p)
    lines = [f"version={sys.version_info[0]}.{sys.version_info[1]}", f"executable={sys.executable}",
             f"libpython={libpython()}"] + [f"path={p}" for p in paths]
    return "\n".join(lines) + "\n"


def libpython() -> str:
    """Path of this Python's shared library (what a C host preloads)."""
    return os.path.join(sysconfig.get_config_var("LIBDIR") or "",
                        sysconfig.get_config_var("LDLIBRARY") or "")


def add_members(fmu_path, members: dict) -> None:
    """Write ``{archive name: bytes}`` into the FMU at ``fmu_path``, replacing members of
    the same names. Every member is written with one fixed time stamp (``.so`` files
    executable), so that a build gives the same bytes each time."""
    fmu_path = Path(fmu_path)
    with zipfile.ZipFile(fmu_path) as z:
        out = {i.filename: z.read(i.filename) for i in z.infolist()}
    out.update(members)
    tmp = fmu_path.with_suffix(".tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in out.items():
            info = zipfile.ZipInfo(name, date_time=(2026, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            if name.endswith(".so"):
                info.external_attr = 0o755 << 16
            z.writestr(info, data)
    tmp.replace(fmu_path)


def install(fmu_path, binary, kernels=None) -> None:
    """Put ``binary`` into ``fmu_path`` as ``binaries/linux64/<modelIdentifier>.so``,
    with the loader module and ``nnhfc_python.txt`` in ``resources/``, and the
    kernel library ``kernels`` (:mod:`nnhfc.kernels_aot`) beside the binary."""
    import xml.etree.ElementTree as ET

    with zipfile.ZipFile(fmu_path) as z:
        md = ET.fromstring(z.read("modelDescription.xml"))
    ident = md.find("CoSimulation").get("modelIdentifier")
    members = {f"binaries/linux64/{ident}.so": Path(binary).read_bytes(),
               f"resources/{BOOT.name}": BOOT.read_bytes(),
               f"resources/{PY_INFO}": python_info().encode()}
    if kernels is not None:
        members[f"binaries/linux64/{LIBRARY_NAME}"] = Path(kernels).read_bytes()
    add_members(fmu_path, members)
