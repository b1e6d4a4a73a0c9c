"""The self-contained FMUs: one native library per FMU and platform, no Python in the host.

:func:`install_native` turns an FMU that ``nnhfc build`` made with pythonfmu (its
``modelDescription.xml``, value references and start values) into one whose
``binaries/linux64/<model identifier>.so`` is the project's native FMI library:

* ``fmu_runtime/native/fmu_core.c`` (the FMI calls, once) and ``fmi2_native.c`` (the
  FMI 2.0 ABI over it);
* the FMU's variable table, generated from its Python slave
  (:func:`nnhfc.native_model.model_source`);
* the core's kernels compiled by numba ahead of time (:func:`nnhfc.kernels_aot.kernel_objects`:
  configuration and start, outputs, step), with ``fmu_runtime/kernels_rt.c``.

The library needs libc and libm only; the link refuses any other symbol.
pythonfmu's binaries for other platforms (which need a Python) are left out.
"""

from __future__ import annotations

import json
import re
import subprocess
import tempfile
import zipfile
from pathlib import Path

import fmu_runtime
from cosim.ccompiler import NativeBuildError
from plant_models.accel import symbol_name

from .kernels_aot import RUNTIME_SOURCE, entry_source, kernel_objects
from .native import with_content_identity, write_members
from .native_model import layout_header, model_source, vars3_source
from .toolchains import FMI2_FOLDERS, HOW, PLATFORMS, toolchain  # noqa: F401

__all__ = ["NATIVE_DIR", "link_native", "install_native", "native_slave", "to_fmi3_native", "platforms",
           "without_link_time", "warm_toolchains"]

NATIVE_DIR = Path(fmu_runtime.__file__).parent / "native"
#: the FMI ABI file of each FMI version
ABI = {2: "fmi2_native.c", 3: "fmi3_native.c"}


def _fmi_headers(fmi: int) -> Path:
    import fmpy
    path = Path(fmpy.__file__).parent / "c-code"
    name = "fmi2Functions.h" if fmi == 2 else "fmi3Functions.h"
    if not (path / name).exists():
        raise NativeBuildError(f"fmpy's FMI {fmi} headers are missing from {path}")
    return path


def link_native(model_c: str, dest, fmi: int = 2, cache_dir=None, vars3_c: str | None = None,
                platform: str = "x86_64-linux") -> Path:
    """Compile and link one FMU's native library for ``platform`` into ``dest`` from its
    table's C source (and, for FMI 3.0, the value-reference table's).

    Raises
    ------
    NativeBuildError
        No toolchain for the platform, no kernel objects for it, or the link failed.
    """
    tc = toolchain(platform)
    if tc is None:
        raise NativeBuildError(f"no C toolchain for {platform}: {HOW}")
    for source in (NATIVE_DIR / "fmu_core.c", NATIVE_DIR / ABI[fmi], NATIVE_DIR / "nnhfc_model.h", RUNTIME_SOURCE):
        if not source.is_file():
            raise NativeBuildError(f"{source} is missing: this installation of nnhfc is incomplete "
                                   "(reinstall it: pip install .)")
    objects = kernel_objects(cache_dir)
    manifest = json.loads((objects / "manifest.json").read_text())
    used = _kernels_of(model_c, manifest)
    missing = [e["key"] for e in used if platform not in e.get("objects", {"x86_64-linux": 1})]
    if missing:
        raise NativeBuildError(f"the kernels were not emitted for {platform} (this llvmlite has no such target)")
    dest = Path(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    prefix = "fmi2" if fmi == 2 else "fmi3"
    with tempfile.TemporaryDirectory(prefix="nnhfc_native_") as tmp:
        tmp = Path(tmp)
        (tmp / "model.c").write_text(model_c)
        (tmp / "nnhfc_layout.h").write_text(layout_header())
        extra = []
        if fmi == 3:
            (tmp / "vars3.c").write_text(vars3_c)
            extra = [str(tmp / "vars3.c")]
        # the kernels this FMU's table declares, not the other FMU's: one kernel library
        # holds both FMUs' entry points (the controller's library was 779 kB with all of
        # them, 338 kB with its own)
        (tmp / "entries.c").write_text(entry_source(dict(manifest, entries=used)))
        kernels = [str(objects / e.get("objects", {}).get(platform, e["object"])) for e in used]
        if tc.windows:
            # no debug information (zig's .pdb, which the FMU does not ship, is removed below;
            # its GUID is new at every link), and the link's time stamps zeroed after it
            link = list(WINDOWS_LINK)
        else:
            script = tmp / "exports.map"
            script.write_text(f"{{ global: {prefix}*; local: *; }};\n")
            link = [f"-Wl,--version-script={script}", "-Wl,--no-undefined", "-Wl,-z,noexecstack", "-lm"]
        # each function and datum in a section of its own, and those no FMI function
        # reaches dropped (ELF; lld-link for Windows keeps every section that is not a
        # COMDAT, hence the choice of objects above)
        link.append("-Wl,--gc-sections")
        # the debug information names the sources relative to the project, not this build's
        # temporary folder or where the project is installed: a build gives the same bytes
        prefixes = [f"-ffile-prefix-map={folder}={name}" for folder, name in (
            (tmp, "build"), (NATIVE_DIR, "fmu_runtime/native"), (RUNTIME_SOURCE.parent, "fmu_runtime"),
            (_fmi_headers(fmi), "fmpy/c-code"))]
        args = list(tc.command) + [
            "-shared", "-fPIC", "-O2", "-std=c99", "-Wall", "-Wno-unused-function", "-ffunction-sections",
            "-fdata-sections", *prefixes, f"-I{tmp}", f"-I{NATIVE_DIR}",
            f"-I{_fmi_headers(fmi)}", "-o", str(dest), str(NATIVE_DIR / "fmu_core.c"), str(NATIVE_DIR / ABI[fmi]),
            str(tmp / "model.c"), *extra, str(RUNTIME_SOURCE), str(tmp / "entries.c"), *kernels, *link]
        for _attempt in range(3):
            # zig builds each target's libc into its cache on first use; a second zig doing
            # the same at the same moment has been seen to fail once, silently: try again.
            # It runs in a folder that stays (every path is given whole): that libc records
            # the folder zig ran in, which must not be a temporary one for a build with a
            # fresh zig cache to give the same bytes again
            proc = subprocess.run(args, capture_output=True, text=True, cwd=_link_folder())
            if proc.returncode == 0:
                break
        if proc.returncode != 0:
            raise NativeBuildError(f"linking the native FMU library for {platform} ({tc.name}) failed "
                                   f"(exit {proc.returncode}):\n" + (proc.stderr + proc.stdout).strip()[-3000:])
        for junk in dest.parent.glob(dest.stem + ".*"):       # zig's import library and symbols
            if junk.suffix in (".lib", ".pdb", ".a") and junk != dest:
                junk.unlink()
    if tc.windows:
        dest.write_bytes(without_link_time(dest.read_bytes()))
    return dest


#: the link flags of a Windows library (:func:`link_native`)
WINDOWS_LINK = ("-Wl,--no-undefined", "-lm", "-s")


def without_link_time(dll: bytes) -> bytes:
    """The Windows library ``dll`` with the time stamps its linker writes (the COFF header's,
    the export directory's and the debug directories') set to 0, so that a build gives the
    same bytes each time. No loader reads them: they date the link, and lld sets them to
    the clock. A file that is not a PE image is refused (ValueError)."""
    import struct
    data = bytearray(dll)
    pe = struct.unpack_from("<I", data, 0x3C)[0] if len(data) > 0x40 else 0
    if data[:2] != b"MZ" or data[pe:pe + 4] != b"PE\0\0":
        raise ValueError("not a PE image (no MZ and PE signatures)")
    struct.pack_into("<I", data, pe + 8, 0)
    nsections, optional = struct.unpack_from("<H", data, pe + 6)[0], struct.unpack_from("<H", data, pe + 20)[0]
    opt = pe + 24
    directories = opt + (112 if struct.unpack_from("<H", data, opt)[0] == 0x20B else 96)
    sections = [struct.unpack_from("<IIII", data, opt + optional + 40 * i + 8) for i in range(nsections)]

    def offset(rva):
        for vsize, va, rsize, raw in sections:
            if va <= rva < va + max(vsize, rsize):
                return raw + rva - va
        raise ValueError(f"PE image: RVA {rva:#x} in no section")
    export_rva = struct.unpack_from("<I", data, directories)[0]
    if export_rva:
        struct.pack_into("<I", data, offset(export_rva) + 4, 0)
    debug_rva, debug_size = struct.unpack_from("<II", data, directories + 8 * 6)
    if debug_rva:
        o = offset(debug_rva)
        for k in range(debug_size // 28):
            struct.pack_into("<I", data, o + 28 * k + 4, 0)
    return bytes(data)


def _link_folder() -> Path:
    """The folder the linker runs in: ``link`` in the user's cache (nothing is written there)."""
    from cosim.ccompiler import user_cache
    folder = user_cache() / "link"
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def _kernels_of(model_c: str, manifest) -> list:
    """The entries of ``manifest`` whose C symbol the table ``model_c`` declares."""
    declared = set(re.findall(r"extern long long (nnhfc_\w+)\(", model_c))
    used = [e for e in manifest["entries"] if symbol_name(e["key"]) in declared]
    if not used:
        raise NativeBuildError("the FMU's table declares none of the kernel library's entry points")
    return used


def warm_toolchains():
    """Start zig's build of each target's C library (zig builds it into its cache on the first
    link for that target: 150 s for x86-64 Windows' here, on one core) in a thread of its own,
    so that it runs beside the kernels' first compilation instead of after it; the thread
    (``join()`` it before linking), or None where there is nothing to do.

    A target is built once per zig version: a marker in the user's cache says so (zig's
    own cache removed, the next link builds it again, as it would). A failure is left to
    the link, which reports it."""
    import threading

    from cosim.ccompiler import user_cache
    todo = []
    for platform in PLATFORMS:
        tc = toolchain(platform)
        if tc is None or "ziglang" not in tc.command:
            continue
        marker = user_cache() / "toolchains" / f"{_zig_version()}-{platform}"
        if not marker.exists():
            todo.append((tc, marker))
    if not todo:
        return None

    def run():
        for tc, marker in todo:
            with tempfile.TemporaryDirectory(prefix="nnhfc_warm_") as tmp:
                source = Path(tmp) / "warm.c"
                source.write_text("double nnhfc_warm(double x) { return 2.0 * x; }\n")
                # the flags of link_native that choose which C library zig builds: the
                # optimization mode and, for Windows, stripping (-s: another library)
                args = list(tc.command) + ["-shared", "-fPIC", "-O2", "-std=c99", "-o",
                                           str(Path(tmp) / f"warm{tc.suffix}"), str(source),
                                           *(WINDOWS_LINK if tc.windows else ["-lm"])]
                proc = subprocess.run(args, capture_output=True, text=True, cwd=_link_folder())
            if proc.returncode == 0:
                marker.parent.mkdir(parents=True, exist_ok=True)
                marker.write_text(" ".join(tc.command) + "\n")

    thread = threading.Thread(target=run, name="nnhfc-warm-toolchains", daemon=True)
    thread.start()
    return thread


def _zig_version() -> str:
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version("ziglang")
    except PackageNotFoundError:
        return "unknown"


def platforms() -> tuple[list[str], list[str]]:
    """``(platforms with a toolchain here, those without)``, Linux x86-64 first."""
    have, lack = [], []
    for platform in PLATFORMS:
        (have if toolchain(platform) is not None else lack).append(platform)
    return have, lack


def native_slave(ident: str, resources):
    """An instance of FMU ``ident``'s Python slave made with the build's ``resources``: the
    source of the native table."""
    if ident == "NNHybridController":
        from fmu_runtime.nn_hybrid_controller import NNHybridController as cls
    else:
        from fmu_runtime.constrained_arm import ConstrainedArm as cls
    return cls(instance_name="build", resources=str(resources))


def install_native(fmu_path, ident: str, resources, cache_dir=None) -> None:
    """Put the native library into the FMI 2.0 FMU at ``fmu_path`` (``binaries/linux64``),
    in place of pythonfmu's binaries."""
    fmu_path = Path(fmu_path)
    with zipfile.ZipFile(fmu_path) as z:
        members = {i.filename: z.read(i.filename) for i in z.infolist()}
    # the GUID and the date of the content, not of the clock (nnhfc.native): the same bytes
    # for the same sources, and the library compiled with that GUID
    md = with_content_identity(members["modelDescription.xml"].decode())
    members["modelDescription.xml"] = md.encode()
    guid = re.search(r'guid="([^"]+)"', md).group(1)
    source = model_source(ident, native_slave(ident, resources), guid)
    libs = {}
    with tempfile.TemporaryDirectory(prefix="nnhfc_native_") as tmp:
        for platform in platforms()[0]:
            if platform not in FMI2_FOLDERS:
                continue
            tc = toolchain(platform)
            lib = link_native(source, Path(tmp) / platform / f"{ident}{tc.suffix}", 2, cache_dir, platform=platform)
            libs[f"binaries/{FMI2_FOLDERS[platform]}/{ident}{tc.suffix}"] = lib.read_bytes()
    members = {k: v for k, v in as_sources(members).items() if not k.startswith("binaries/")}
    members.update(libs)
    members[f"sources/{ident}_model.c"] = source.encode()
    write_members(fmu_path, members)


#: what the FMU's ``resources/`` keeps: the build's configuration (which the native binary
#: does not read either, but which says what was built)
RESOURCES_KEPT = ("resources/nnhfc_build.json",)
#: pythonfmu's runtime, which its builder puts into ``resources/`` and no binary of ours loads
PYTHONFMU_RUNTIME = ("resources/pythonfmu/", "resources/slavemodule.txt")


def as_sources(members: dict) -> dict:
    """The FMU's members with the project's Python packages moved from ``resources/``
    (where pythonfmu's builder puts them) to ``sources/python/``, and pythonfmu's own
    runtime dropped: the packages are the source the libraries were compiled from, not a
    resource the FMU reads, and every host extracted (and removed) their 80 files at every
    load (a fifth of ``nnhfc run``'s loading)."""
    out = {}
    for name, data in members.items():
        if name.startswith(PYTHONFMU_RUNTIME):
            continue
        if name.startswith("resources/") and name not in RESOURCES_KEPT and not name.endswith("/"):
            name = "sources/python/" + name[len("resources/"):]
        out[name] = data
    return out


def to_fmi3_native(fmu2, dest, sizes: dict, output_dependencies: dict, arrays: bool = True,
                   cache_dir=None) -> Path:
    """The FMI 3.0 FMU ``dest`` of the native FMI 2.0 FMU ``fmu2``: the model description of
    :func:`nnhfc.fmi3.model_description3` and, in ``binaries/x86_64-linux/``, the native
    library with ``fmi3_native.c`` and the FMI 3.0 value-reference table."""
    from .fmi3 import model_description3
    fmu2, dest = Path(fmu2), Path(dest)
    with zipfile.ZipFile(fmu2) as z:
        md2_xml = z.read("modelDescription.xml")
        members = {i.filename: z.read(i.filename) for i in z.infolist()
                   if i.filename.startswith(("resources/", "sources/"))}
    ident = re.search(rb'modelIdentifier="([^"]+)"', md2_xml).group(1).decode()
    xml, table = model_description3(md2_xml, sizes, output_dependencies, arrays)
    model_c = members[f"sources/{ident}_model.c"].decode()
    vars3_c = vars3_source(table)
    with tempfile.TemporaryDirectory(prefix="nnhfc_native3_") as tmp:
        for platform in platforms()[0]:
            tc = toolchain(platform)
            lib = link_native(model_c, Path(tmp) / platform / f"{ident}{tc.suffix}", 3, cache_dir, vars3_c,
                              platform=platform)
            members[f"binaries/{platform}/{ident}{tc.suffix}"] = lib.read_bytes()
    members["modelDescription.xml"] = xml
    members[f"sources/{ident}_vars3.c"] = vars3_c.encode()
    dest.parent.mkdir(parents=True, exist_ok=True)
    write_members(dest, dict(sorted(members.items(), key=lambda kv: (not kv[0].startswith("model"), kv[0]))))
    return dest
