"""Building the FMUs: pythonfmu's registration of the slaves, then the native libraries.

``build_fmus(out_dir, n_joints)`` writes ``NNHybridController.fmu`` and
``ConstrainedArm.fmu``: pythonfmu 0.7 writes their ``modelDescription.xml`` from the
Python slaves (variables, value references, start values), and
:func:`nnhfc.native_fmu.install_native` replaces its binaries by the native
libraries, one per platform, so the host needs nothing but its platform. The
FMUs keep the project's Python packages in ``sources/python/`` (the source the
libraries were compiled from; no binary loads them: ``native_fmu.as_sources``).

pythonfmu 0.7 writes ``<Outputs>`` without dependencies and no
``<InitialUnknowns>``: every output then looks as if it depended on every
input, and masters see false algebraic loops. :func:`write_model_structure`
replaces the ModelStructure with the dependencies each slave declares in
``output_dependencies``.
"""

from __future__ import annotations

import json
import shutil
import tempfile
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import fmu_controller
import fmu_runtime
import plant_models
from fmu_runtime.slave import BUILD_CONFIG

from .native import add_members

__all__ = ["build_fmus", "build_all", "write_model_structure", "SLAVES"]

#: model identifier -> (package holding the slave script, script name)
SLAVES = {
    "NNHybridController": (fmu_runtime, "nn_hybrid_controller.py"),
    "ConstrainedArm": (fmu_runtime, "constrained_arm.py"),
}


def _family(name: str) -> str:
    return name.split("[", 1)[0]


def write_model_structure(fmu_path, output_dependencies: dict) -> None:
    """Rewrite ``modelDescription.xml`` of ``fmu_path`` with real dependencies.

    ``output_dependencies`` maps an output family (``"tau"``) to the input
    families it depends on at the same instant (``("q", "dq", ...)``).
    """
    fmu_path = Path(fmu_path)
    with zipfile.ZipFile(fmu_path) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    variables = root.find("ModelVariables").findall("ScalarVariable")
    inputs: dict[str, list[int]] = {}
    outputs: list[tuple[int, str]] = []
    for k, v in enumerate(variables, start=1):
        if v.get("causality") == "input":
            inputs.setdefault(_family(v.get("name")), []).append(k)
        elif v.get("causality") == "output":
            outputs.append((k, _family(v.get("name"))))
    for fam in {f for _, f in outputs}:
        if fam not in output_dependencies:
            raise ValueError(f"{fmu_path.name}: output {fam!r} has no declared dependencies")
    old = root.find("ModelStructure")
    root.remove(old)
    ms = ET.SubElement(root, "ModelStructure")
    for tag in ("Outputs", "InitialUnknowns"):
        node = ET.SubElement(ms, tag)
        for k, fam in outputs:
            deps = sorted(i for f in output_dependencies[fam] for i in inputs.get(f, []))
            ET.SubElement(node, "Unknown", index=str(k), dependencies=" ".join(map(str, deps)))
    ET.indent(root)
    add_members(fmu_path, {"modelDescription.xml": b'<?xml version="1.0" encoding="UTF-8"?>\n'
                                                   + ET.tostring(root, encoding="utf-8")})


def _copy_package(pkg, dest: Path) -> Path:
    src = Path(pkg.__file__).parent
    target = dest / src.name
    # sources of native code are built into binaries/, not carried in resources/
    shutil.copytree(src, target, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "*.c"))
    return target


def build_fmus(out_dir="dist", n_joints: int = 2, n_hidden: int = 10,
               suffix: str = "", tracker=None, fmi: int = 2,
               arrays: bool = True, kernels: bool = True, flavour: str = "") -> dict[str, Path]:
    """Build both FMUs into ``out_dir``; returns ``{model identifier: path}``.

    ``kernels=False``: the kernels are compiled already (by an earlier call of the same
    build), and are not a part of the tracker's count. ``flavour`` heads the FMUs' progress
    lines (``FMI 3.0, ``).

    ``fmi=3``: FMI 3.0 FMUs (:mod:`nnhfc.fmi3` for the model description,
    :func:`nnhfc.native_fmu.to_fmi3_native` for the libraries); ``arrays=False``, every
    scalar its own variable (:func:`nnhfc.fmi3.model_description3`).

    Files are named ``<model identifier><suffix>.fmu``. Run it in a fresh process when
    FMUs are loaded afterwards: pythonfmu imports the slave modules while building.
    """
    from pythonfmu.builder import FmuBuilder

    from .kernels_aot import kernel_objects
    from .native_fmu import install_native, warm_toolchains

    if int(n_joints) < 2:
        raise ValueError(f"--joints {n_joints}: the arm needs at least 2 joints")
    if fmi not in (2, 3):
        raise ValueError(f"--fmi {fmi}: must be 2 or 3")
    if fmi == 3:
        return _build_fmus3(out_dir, n_joints, n_hidden, suffix, tracker, arrays, kernels)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    built = {}
    with tempfile.TemporaryDirectory(prefix="nnhfc_build_") as tmp:
        tmp = Path(tmp)
        step = tracker.start if tracker is not None else (lambda what: None)
        done = tracker.advance if tracker is not None else (lambda what="": None)
        if kernels:
            step("the kernels (numba and zig's C libraries, for every platform; the first time about "
                 "3 minutes on 2 cores)")
            warming = warm_toolchains()          # zig's C libraries, built beside the kernels
            kernel_objects()
            if warming is not None:
                warming.join()
            done()
        pkgs = [_copy_package(pkg, tmp) for pkg in (fmu_runtime, plant_models, fmu_controller)]
        config = tmp / BUILD_CONFIG
        config.write_text(json.dumps({"n_joints": int(n_joints), "n_hidden": int(n_hidden),
                                      "start": scenario_start_values(int(n_joints))}))
        for ident, (pkg, script) in SLAVES.items():
            step(f"{ident}{suffix}.fmu ({flavour}{n_joints} joints)")
            script_path = tmp / Path(pkg.__file__).parent.name / script
            path = FmuBuilder.build_FMU(
                script_path, dest=out / f"{ident}{suffix}.fmu", project_files=pkgs + [config],
                needsExecutionTool=False, canGetAndSetFMUstate=True, canSerializeFMUstate=True)
            cls = _slave_class(ident)
            write_model_structure(path, cls.output_dependencies)
            # pythonfmu puts the slave script beside the packages and leaves it out of its own
            add_members(path, {f"resources/{script_path.parent.name}/{script}": script_path.read_bytes()})
            install_native(path, ident, tmp)
            built[ident] = Path(path)
            done()
    return built


def _build_fmus3(out_dir, n_joints, n_hidden, suffix, tracker, arrays, kernels=True) -> dict[str, Path]:
    """:func:`build_fmus` for FMI 3.0: the FMI 2.0 FMUs, then each in FMI 3.0
    (:func:`nnhfc.native_fmu.to_fmi3_native`)."""
    from .fmi3 import structural_parameters
    from .native_fmu import to_fmi3_native

    out = Path(out_dir)
    built = {}
    with tempfile.TemporaryDirectory(prefix="nnhfc_build3_") as tmp:
        tmp = Path(tmp)
        fmus2 = build_fmus(tmp / "fmi2", n_joints, n_hidden, suffix, tracker, kernels=kernels,
                           flavour="FMI 3.0, " if arrays else "FMI 3.0 scalars, ")
        sizes = structural_parameters(int(n_joints), int(n_hidden))
        for ident, path2 in fmus2.items():
            built[ident] = to_fmi3_native(path2, out / path2.name, sizes, _slave_class(ident).output_dependencies,
                                          arrays)
    return built


#: the scenario whose values are the FMUs' start values, by number of joints
SCENARIO_OF_JOINTS = {2: "default", 3: "three_link_wall"}


def scenario_start_values(n_joints: int) -> dict:
    """``{"plant": {name: value}, "ctrl": {...}}``: the parameters in which the scenario
    for ``n_joints`` (:data:`SCENARIO_OF_JOINTS`) differs from the declarations'
    defaults, so that an FMU of that many joints starts from a point it can run from
    (the three-link FMUs' own defaults were off the reachable surface, and q = 0, where
    J2 is singular). Other joint counts have no scenario: the declarations' defaults."""
    from experiments.scenarios import make_scenario
    from fmu_controller.law import ControllerParameters
    from plant_models.plant import PlantParameters
    name = SCENARIO_OF_JOINTS.get(n_joints)
    if name is None:
        return {"plant": {}, "ctrl": {}}
    sc = make_scenario(name)
    out = {}
    for comp, params, defaults in (("plant", sc.plant, PlantParameters(n_joints)),
                                   ("ctrl", sc.ctrl, ControllerParameters(n_joints))):
        base = defaults.as_dict()
        out[comp] = {k: v for k, v in params.as_dict().items() if k in base and v != base[k]}
    return out


def _slave_class(ident):
    if ident == "NNHybridController":
        from fmu_runtime.nn_hybrid_controller import NNHybridController as cls
    else:
        from fmu_runtime.constrained_arm import ConstrainedArm as cls
    return cls


def build_parts(n_joints: int = 2, fmi: int = 2, arrays: bool = True) -> int:
    """The parts :func:`build_all` reports to its tracker: the kernels once, two FMUs per
    set of FMUs it builds (the top ones, the SSP's two-joint ones unless they are the top
    ones, its three-joint ones, FMI 3.0 with arrays the container's scalar ones), the SSP
    and the container."""
    sets = (2 if int(n_joints) == 2 else 3) + (fmi == 3 and arrays)
    return 1 + 2 * sets + 2


def link_reference_library():
    """The host's kernel library of this core where :mod:`experiments.native_reference`
    looks for it (linked from the kernel objects the FMUs were built from, once per core):
    ``(path, None)``, or ``(None, why)`` where it cannot be linked (the reference then
    runs numba's JIT-compiled kernels)."""
    import os

    from experiments.native_reference import library_path

    from .kernels_aot import kernel_library, kernel_objects
    from .native import NativeBuildError
    path = library_path()
    # the library is named by the core; the objects' key (numba's version, the runtime, the
    # compiler) is kept beside it, and another key links it again
    stamp = path.with_name(path.name + ".objects")
    tmp = path.with_name(f".{path.name}.{os.getpid()}")
    try:
        key = kernel_objects().name
        if path.is_file() and stamp.is_file() and stamp.read_text() == key:
            return path, None
        kernel_library(tmp)
        os.replace(tmp, path)                # atomic: a reader sees a whole library or none
        stamp.write_text(key)
    except (NativeBuildError, OSError) as exc:
        return None, str(exc).splitlines()[0]
    finally:
        tmp.unlink(missing_ok=True)
    return path, None


def compile_master_libraries():
    """The master's C libraries, compiled into the user's cache now rather than by the first
    ``nnhfc run`` (its step loop, ``cosim_step.c``, its CSV formatter, ``csv_format.c``, and
    its figures' exact sums, ``experiments/exact_sum.c``:
    about 0.5 s of that run's ``wall_time_s`` on a machine that never ran it): ``(folder,
    None)``, or ``(None, why)`` where they cannot be (``nnhfc run`` then steps and writes in
    Python, and says so)."""
    from cosim import csv_format
    from cosim.ccompiler import NativeBuildError, step_library, user_cache
    try:
        step_library()
    except (NativeBuildError, OSError) as exc:
        return None, str(exc).splitlines()[0]
    if csv_format.library() is None:
        return None, csv_format.unavailable()
    from experiments import summary
    summary.exact_sum_library()      # where it cannot be compiled, the figures sum in numpy
    return user_cache(), None


def warm_system(ssp) -> tuple[int, int] | None:
    """Open every variant of the SSP ``ssp`` once, so that the first ``nnhfc run`` finds it
    extracted, its documents validated and its FMUs' model descriptions read in the user's
    cache (:mod:`ssp.extracted`, :func:`ssp.validated.parsed_once`: about 20 ms of that run's
    ``wall_time_s``): ``(variants, FMUs)`` opened, or None with the extraction cache switched
    off (nothing would be kept). Raises what opening them raises."""
    import zipfile

    from cosim.master import EXTRACTIONS, read_description
    from ssp.extracted import switched_off
    from ssp.ssd import open_system
    if switched_off():
        return None
    with zipfile.ZipFile(ssp) as z:
        variants = sorted(Path(n).stem for n in z.namelist() if n.endswith(".ssd") and "/" not in n)
    fmus = set()
    for variant in variants:
        with open_system(ssp, variant) as ssd:
            for element in ssd.system.elements.values():
                path = str(element.path)
                if path not in fmus:
                    fmus.add(path)
                    read_description(path)
                    EXTRACTIONS.acquire(path)
                    EXTRACTIONS.release(path)
    return len(variants), len(fmus)


def build_all(out_dir="dist", n_joints: int = 2, tracker=None,
              fmi: int = 2, arrays: bool = True) -> list[Path]:
    """``nnhfc build``: both FMUs for ``n_joints``, ``HybridForceControl.ssp`` and
    the closed loop as one FMU, ``HybridForceControlSystem.fmu`` (two joints).

    The SSP always holds the two-joint FMUs of its default system and the
    three-joint ones of its ``ThreeLinkWall`` variant.

    ``fmi=3``: the FMI 3.0 FMUs and an SSP of the same systems over them (the SSDs and
    SSVs are the same files: the master names an FMI 3.0 array's elements as the FMI 2.0
    FMUs name their scalars), and the container in FMI 3.0, of the scalar-port FMI 3.0
    FMUs (``arrays=False``: fmpy's container connects scalars only).
    """
    from ssp.package import SSP_NAME, write_ssp

    from .container import CONTAINER_NAME, build_container

    out = Path(out_dir)
    top = build_fmus(out, n_joints, tracker=tracker, fmi=fmi, arrays=arrays)
    link_reference_library()        # nnhfc reference's kernels, from the same objects
    with tempfile.TemporaryDirectory(prefix="nnhfc_ssp_fmus_") as tmp:
        more = {"tracker": tracker, "fmi": fmi, "kernels": False}       # the kernels are built
        two = top if int(n_joints) == 2 else build_fmus(tmp, 2, arrays=arrays, **more)
        three = build_fmus(tmp, 3, suffix="_3", arrays=arrays, **more)
        inner = two
        if fmi == 3 and arrays:
            # fmpy's container connects scalars only: its FMI 3.0 one holds the scalar-port FMUs
            inner = build_fmus(Path(tmp) / "scalars", 2, arrays=False, **more)
        fmus = {p.name: p for p in list(two.values()) + list(three.values())}
        if tracker is not None:
            tracker.start(SSP_NAME)
        ssp = write_ssp(out / SSP_NAME, fmus)
        if tracker is not None:
            tracker.advance()
            tracker.start(CONTAINER_NAME)
        container = build_container(inner["NNHybridController"], inner["ConstrainedArm"], out / CONTAINER_NAME,
                                    fmi_version=f"{fmi}.0")
        if tracker is not None:
            tracker.advance()
    return list(top.values()) + [ssp, container]
