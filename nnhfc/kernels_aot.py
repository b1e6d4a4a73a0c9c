"""The kernels of the native FMUs, compiled ahead of time for every platform.

``nnhfc build`` links these objects into each FMU's native library
(:mod:`nnhfc.native_fmu`): the entry points of :mod:`plant_models.accel`
(:data:`~plant_models.accel.NATIVE_KERNELS`: each FMU's configuration and start, its
step and its outputs) as C functions ``nnhfc_<module>__<name>(t, h, ptrs)``.

How (``docs/design.md``): numba compiles each entry point from the same Python function,
in a fresh process with an empty cache (so that its LLVM module holds the code of every
kernel it calls) and for the baseline x86-64 CPU (``NUMBA_CPU_NAME``), without its Python
and cfunc wrappers; llvmlite emits the module as object code for the host and, retargeted
(:data:`CROSS_TARGETS`: the same IR with ``NRT_decref`` declared, :func:`_portable_ir`),
for aarch64 Linux and x86-64 Windows. ``entries.c`` (generated) wraps numba's calling
convention and returns 1 on an exception; ``fmu_runtime/kernels_rt.c`` holds the few
functions of numba's runtime the code calls, so the libraries need libc and libm only.

The objects are cached in the user's cache (:func:`cosim.ccompiler.user_cache`), keyed
by the core, the numba and llvmlite versions, the runtime source, this module, the
targets and the compiler command: the first build after a change of the core takes 2 to 8 minutes more on 2 cores.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import fmu_runtime
from cosim.ccompiler import NativeBuildError, compiler, user_cache
from plant_models.accel import SOURCES_ENV, core_digest, symbol_name

__all__ = ["kernel_objects", "kernel_library", "entry_module", "entry_source", "emission_env", "allocation_calls",
           "RUNTIME_SOURCE", "TARGET_CPU", "CROSS_TARGETS",
           "PER_STEP_ENTRIES"]

RUNTIME_SOURCE = Path(fmu_runtime.__file__).parent / "kernels_rt.c"
#: the CPU the library is compiled for: any x86-64 machine runs it
TARGET_CPU = "x86-64"
#: the modules whose import defines every native entry point (the slaves)
ENTRY_MODULES = ("fmu_runtime.nn_hybrid_controller", "fmu_runtime.constrained_arm", "fmu_controller.closed_loop")


def _versions():
    from importlib.metadata import version
    return f"numba {version('numba')}, llvmlite {version('llvmlite')}"


def _key(cmd) -> str:
    key = hashlib.sha256()
    for part in (core_digest(), _versions(), TARGET_CPU, " ".join(cmd), sys.platform, json.dumps(CROSS_TARGETS)):
        key.update(part.encode() + b"\0")
    key.update(RUNTIME_SOURCE.read_bytes())
    key.update(Path(__file__).read_bytes())     # how the objects are emitted (inlining, targets)
    return key.hexdigest()[:16]


def kernel_objects(cache_dir=None) -> Path:
    """The folder of the compiled entry points: ``k<i>.o`` (numba's code of each, for the
    baseline x86-64 CPU), ``entries.c`` (their C wrappers ``nnhfc_<module>__<name>``) and
    ``manifest.json``; cached in ``cache_dir`` (default :func:`cosim.ccompiler.user_cache`)
    by the core, the numba and llvmlite versions and the runtime source.

    Raises
    ------
    NativeBuildError
        numba is not installed, or the compilation failed.
    """
    import importlib.util
    if importlib.util.find_spec("numba") is None:
        raise NativeBuildError("the FMUs' kernel library is compiled by numba at build time: "
                               "pip install numba")
    cmd = compiler()
    cache = Path(cache_dir) if cache_dir else user_cache()
    folder = cache / f"nnhfc_kernels-{_key(cmd)}.objects"
    if not (folder / "entries.c").exists():
        cache.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(dir=cache))
        try:
            manifest = _emit_objects(tmp)
            (tmp / "entries.c").write_text(entry_source(manifest))
            try:
                tmp.replace(folder)
            except OSError:                  # another build made it meanwhile
                pass
        finally:
            if tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)
    return folder


def kernel_library(dest, cache_dir=None) -> Path:
    """The entry points of :func:`kernel_objects` (this host's objects, ``entries.c`` and
    ``fmu_runtime/kernels_rt.c``) linked into the shared library ``dest``, which exports
    them as ``nnhfc_<module>__<name>``: the code the FMUs run, for a caller in this
    process (the tests of the configuration kernels)."""
    folder = kernel_objects(cache_dir)
    manifest = json.loads((folder / "manifest.json").read_text())
    with tempfile.TemporaryDirectory(prefix="nnhfc_kernels_") as tmp:
        link = ["-lm"]
        if sys.platform.startswith("linux"):
            # nnhfc_* exported alone (the runtime's stand-ins for Python's C API bind inside the
            # library, never to the Python that loads it), and nothing left undefined
            script = Path(tmp) / "exports.map"
            script.write_text("{ global: nnhfc_*; local: *; };\n")
            link += [f"-Wl,--version-script={script}", "-Wl,--no-undefined"]
        cmd = compiler() + ["-shared", "-fPIC", "-O2", "-o", str(dest), str(folder / "entries.c"), str(RUNTIME_SOURCE),
                            *[str(folder / e["object"]) for e in manifest["entries"]], *link]
        proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise NativeBuildError("linking the kernel library failed:\n" + proc.stderr.strip()[-3000:])
    return Path(dest)


def _emit_objects(tmp: Path) -> dict:
    """Run :func:`_main` in a fresh process (:func:`emission_env`): the object files and
    ``manifest.json`` in ``tmp``."""
    env = emission_env(tmp / "cache")
    proc = subprocess.run([sys.executable, "-m", "nnhfc.kernels_aot", str(tmp)], env=env,
                          capture_output=True, text=True)
    if proc.returncode != 0:
        raise NativeBuildError("compiling the kernels ahead of time failed:\n" + proc.stderr.strip()[-3000:])
    manifest = json.loads((tmp / "manifest.json").read_text())
    if manifest["digest"] != core_digest():
        raise NativeBuildError(f"the kernels were compiled from core {manifest['digest']}, "
                               f"this is core {core_digest()}")
    return manifest


def emission_env(cache) -> dict:
    """The environment of the process that compiles the kernels ahead of time: numba's cache
    in ``cache`` (a fresh folder: every kernel's code compiled into its entry point's module),
    the baseline CPU, the project first on the path, and nothing that makes two builds differ."""
    env = {k: v for k, v in os.environ.items() if k not in ("NNHFC_JIT", "NUMBA_DISABLE_JIT")}
    # the kernels' source files named package/file.py, uncached: the objects' error messages
    # name them, and so carry no path of this machine or of this temporary folder
    env.update(NNHFC_CACHE_DIR=str(cache), NUMBA_CPU_NAME=TARGET_CPU, NUMBA_CPU_FEATURES="")
    env[SOURCES_ENV] = "relative"
    # numba names its constant byte strings by Python's hash() of them (".bytes.<hash>"),
    # which is randomized per process: a fixed seed, or each cold build's objects differ
    env["PYTHONHASHSEED"] = "0"
    root = str(Path(fmu_runtime.__file__).resolve().parent.parent)
    env["PYTHONPATH"] = os.pathsep.join([root] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    return env


def entry_source(manifest) -> str:
    """``entries.c``: the C wrapper ``nnhfc_<module>__<name>`` of each entry of ``manifest``."""
    lines = ["/* generated by nnhfc/kernels_aot.py: the kernel library's entry points */",
             "#include <stdint.h>", ""]
    for i, entry in enumerate(manifest["entries"]):
        lines += [
            f'extern int32_t k{i}(int64_t *, void **, double, double, double **) __asm__("{entry["symbol"]}");',
            f"/* {entry['key']} */",
            f"long long {symbol_name(entry['key'])}(double t, double h, double **ptrs)",
            "{",
            "    int64_t r = 1;",
            "    void *exc = 0;",
            f"    return k{i}(&r, &exc, t, h, ptrs) == 0 ? r : 1;   /* an exception: the Python path */",
            "}", ""]
    lines.append(f'const char *const nnhfc_kernels_digest = "{manifest["digest"]}";')
    return "\n".join(lines) + "\n"


#: the other platforms the entry points are emitted for: FMI 3.0's platform name ->
#: (LLVM triple, CPU). The x86-64 Linux objects are the host's (``TARGET_CPU``).
CROSS_TARGETS = {
    "aarch64-linux": ("aarch64-unknown-linux-gnu", "generic"),
    "x86_64-windows": ("x86_64-pc-windows-gnu", "x86-64"),
}


def _portable_ir(ir: str) -> str:
    """numba's module with ``NRT_decref`` declared instead of defined: its body (an atomic
    decrement and fences, written for the host) is the one function the module defines
    for the host alone; ``fmu_runtime/kernels_rt.c`` defines it for every platform."""
    start = ir.find("define linkonce_odr void @NRT_decref(")
    if start < 0:
        return ir
    end = ir.index("\n}\n", start) + 3
    header = ir[start:ir.index("{", start)]
    args = header[header.index("(") + 1:header.rindex(")")]
    types = ", ".join(a.split()[0] for a in args.split(",") if a.strip())
    return ir[:start] + f"declare void @NRT_decref({types})\n" + ir[end:]


#: the entry points a co-simulation step calls (fmi2DoStep, the outputs after a set, the
#: plant's diagnosis of a failed step): they must allocate nothing (:func:`allocation_calls`)
PER_STEP_ENTRIES = ("fmu_controller.kernels.native_step", "fmu_controller.kernels.native_outputs",
                    "plant_models.contact.native_step", "plant_models.contact.native_outputs",
                    "plant_models.contact.plant_diagnose")
#: numba's runtime functions that allocate (an array created by ``np.empty``, a copy, a temporary)
_ALLOCATING = re.compile(r"call [^@\n]*@\"?(NRT_MemInfo_alloc\w*|NRT_Allocate\w*|NRT_MemInfo_new\w*)")


def entry_module(kernel):
    """``(numba's compile result, its final LLVM module)`` of the native entry point
    ``kernel`` (:class:`~plant_models.accel.NativeKernel`), compiled as the library's objects
    are: no Python or cfunc wrapper, the code of every kernel it calls in one module."""
    import numba

    from plant_models import accel
    sig = accel.native_signature()
    dispatcher = numba.njit(sig, no_cpython_wrapper=True, no_cfunc_wrapper=True,
                            error_model="numpy")(accel.relative_source(kernel.py_func))
    cres = dispatcher.overloads[sig.args]
    return cres, cres.library._final_module


def allocation_calls(module) -> list:
    """The calls of numba's allocating runtime functions in an LLVM module (its text), as
    ``[(calling function, allocator)]``: empty for code that creates no array."""
    found = []
    for block in re.split(r"\ndefine ", str(module))[1:]:
        name = re.search(r'@"?([^"(]+)', block.split("\n", 1)[0]).group(1)
        found += [(name, m.group(1)) for m in _ALLOCATING.finditer(block.split("\n}\n", 1)[0])]
    return found


#: attribute group of the functions :func:`inlined` marks
_INLINE_GROUP = "#4095"


def inlined(ir: str) -> str:
    """numba's module with every kernel it calls marked ``alwaysinline``, and numba's
    reference counts (not the rest of its runtime). numba compiles each kernel as a function of its own and LLVM,
    given arrays as a dozen scalars each, inlines few of them: a step made dozens of calls
    per RK4 stage, each building array views. Inlining changes no operation on a double
    (LLVM without fast-math flags neither reorders nor fuses them): the same numbers,
    fewer calls."""
    groups = dict(re.findall(r"^attributes (#\d+) = \{([^}\n]*)\}", ir, flags=re.M))
    noinline = {g for g, attrs in groups.items() if re.search(r"\bnoinline\b", attrs)}
    extra = []

    def mark(m):
        line = m.group(0)
        head, tail = line.rsplit(")", 1)
        refs = re.findall(r"#\d+", tail)
        if re.search(r"@NRT_(incref|decref)\(", line):
            # numba keeps its reference counts out of line for its own pruning pass, done by
            # now: here they are a test of a null pointer and an add, called ever so often
            attrs = " ".join(a for g in refs for a in groups[g].split() if a != "noinline")
            group = f"#{4000 + len(extra)}"
            extra.append(f"attributes {group} = {{ {attrs} alwaysinline }}")
            return f"{head}){re.sub(r' ?#[0-9]+', '', tail)[:-1].rstrip()} {group} {{"
        if "@NRT_" in line or noinline & set(refs):
            return line                  # the rest of numba's runtime, and what it keeps out of line
        return line[:-1] + f" {_INLINE_GROUP} {{"
    marked = re.sub(r"^define linkonce_odr [^\n]*\{$", mark, ir, flags=re.M)
    return marked + f"\nattributes {_INLINE_GROUP} = {{ alwaysinline }}\n" + "".join(e + "\n" for e in extra)


def _optimized(ir: str, machine, inline=True):
    """The module of ``ir`` (with ``inline``, :func:`inlined`) for ``machine``, optimized at
    speed level 3."""
    import llvmlite.binding as ll
    mod = ll.parse_assembly(inlined(ir) if inline else ir)
    mod.triple = machine.triple
    mod.data_layout = str(machine.target_data)
    mod.verify()
    builder = ll.create_pass_builder(machine, ll.PipelineTuningOptions(speed_level=3))
    builder.getModulePassManager().run(mod, builder)
    return mod


def _machine(triple, cpu):
    """llvmlite's target machine for ``triple`` (None: the host's) and ``cpu``, as every
    object is emitted for: optimization level 3, position-independent code."""
    import llvmlite.binding as ll
    target = ll.Target.from_default_triple() if triple is None else ll.Target.from_triple(triple)
    return target.create_target_machine(cpu=cpu, features="", opt=3, reloc="pic", codemodel="default")


_EMITTER_READY = False


def _emit(ir, triple, cpu, inline, path):
    """In a worker process: the object of ``ir`` (:func:`_optimized`) for ``triple`` and
    ``cpu``, written to ``path``. The same IR, target machine and passes as in the process
    that compiled it, so the same bytes; LLVM optimizes and emits under one lock per
    process, so the entry points' platforms are emitted in processes of their own."""
    global _EMITTER_READY
    import llvmlite.binding as ll
    if not _EMITTER_READY:
        ll.initialize_all_targets()
        ll.initialize_all_asmprinters()
        _EMITTER_READY = True
    machine = _machine(triple, cpu)
    Path(path).write_bytes(machine.emit_object(_optimized(ir, machine, inline)))


def _emitters():
    """The worker processes that optimize and emit the objects (:func:`_emit`): one per
    core this process may use, started fresh (``spawn``: no copy of this process's LLVM)."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return ProcessPoolExecutor(max_workers=max(1, cores), mp_context=multiprocessing.get_context("spawn"))


def _main(folder):
    """In the fresh process: compile every entry point with numba, one after the other,
    while worker processes (:func:`_emitters`) optimize and emit one object file each for
    the host and for each of :data:`CROSS_TARGETS` (an inlined step entry takes LLVM a minute
    a platform: in parallel, the cold build is about twice as fast on 2 cores)."""
    import importlib

    import llvmlite.binding as ll

    from plant_models import accel

    for name in ENTRY_MODULES:
        importlib.import_module(name)
    folder = Path(folder)
    ll.initialize_all_targets()
    ll.initialize_all_asmprinters()
    cross = {}
    for platform, (triple, cpu) in CROSS_TARGETS.items():
        try:
            _machine(triple, cpu)
            cross[platform] = (triple, cpu)
        except RuntimeError:              # this llvmlite has no such target: host objects only
            pass
    entries, jobs = [], []
    with _emitters() as pool:
        for i, (key, kernel) in enumerate(sorted(accel.NATIVE_KERNELS.items())):
            cres, module = entry_module(kernel)
            if key in PER_STEP_ENTRIES and allocation_calls(module):
                raise SystemExit(f"{key} allocates per step: {allocation_calls(module)[:5]}")
            obj = f"k{i}.o"
            ir = str(module)
            jobs.append(pool.submit(_emit, ir, None, TARGET_CPU, kernel.inline, str(folder / obj)))
            objects = {"x86_64-linux": obj}
            portable = _portable_ir(ir)
            for platform, (triple, cpu) in (cross.items() if kernel.cross else ()):
                name = f"k{i}.{platform}.o"
                jobs.append(pool.submit(_emit, portable, triple, cpu, kernel.inline, str(folder / name)))
                objects[platform] = name
            entries.append({"key": key, "symbol": cres.fndesc.llvm_func_name, "object": obj, "objects": objects})
        for job in jobs:
            job.result()                  # an emission's error, raised here
    (folder / "manifest.json").write_text(json.dumps({"digest": accel.core_digest(), "entries": entries}))


if __name__ == "__main__":
    _main(sys.argv[1])
