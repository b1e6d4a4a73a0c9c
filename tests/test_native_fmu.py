"""The self-contained FMUs (``nnhfc build``, ``--binary native``, the default): no Python
in the host, on every platform this machine can run.

A plain C host (``tests/c_host``) runs the closed loop, both FMUs, 20 s at h = 1 ms with a
state rollback halfway, in a process that cannot reach any Python (a private mount
namespace with every interpreter and libpython hidden; skipped with the reason where the
machine cannot make one): Linux x86-64 (FMI 2.0 and 3.0), Linux aarch64 under
``qemu-aarch64`` (FMI 3.0's ``aarch64-linux``: FPy on ARM Linux reads FMI 2.0 from
``linux64``) and Windows x86-64 under ``wine`` (``win64`` and ``x86_64-windows``). The
reference figures are the Python slaves' (the adapters, run in this process: the same
kernels behind another FMI layer), to the bit on Linux x86-64; the other platforms'
math libraries round the last bit of sin, cos, exp and tanh otherwise (glibc on aarch64
fuses multiply-adds, wine's UCRT has its own), so there the figures agree to 1e-9
relative (the issue's bound; measured differences are about 1e-15).

Then the failures that the Python flavour had (PythonFMU#192, #202, #206, #222; FMPy#348)
as cases the native library must pass, and its FMU states that cannot lie.
"""

import ctypes
import os
import shutil
import struct
import subprocess
import sys
import threading
import zipfile
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmu_helpers import InProcess, Instance

HOST_DIR = ROOT / "tests" / "c_host"
CTRL, PLANT = "NNHybridController.fmu", "ConstrainedArm.fmu"
STEPS = 20000
#: the outputs the hosts print: (FMU, name, element)
OUTPUTS = [(1, "q", 0), (1, "q", 1), (1, "lambda_true", 0), (0, "tau", 0), (0, "W_norm", 0), (0, "e", 0)]
#: relative agreement where another math library rounds the last bits (the issue's bound)
OTHER_LIBM_RTOL = 1e-9


def _headers():
    import fmpy
    return Path(fmpy.__file__).parent / "c-code"


def _build(out, *args):
    r = subprocess.run([sys.executable, "-m", "nnhfc.cli", "build", "--out", str(out), *args],
                       capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, r.stderr[-3000:]
    return out


@pytest.fixture(scope="module")
def native2(dist):
    """The FMI 2.0 build (the run's shared ``dist``: every build is native now)."""
    return dist


@pytest.fixture(scope="module")
def native3(dist3):
    """The FMI 3.0 build (the run's shared ``dist3``)."""
    return dist3


def _compile(cc, src, out, *extra):
    if shutil.which(cc[0]) is None and cc[0] != sys.executable:
        pytest.skip(f"no {cc[0]} to build the test host (apt install gcc-aarch64-linux-gnu "
                    "gcc-mingw-w64-x86-64, or pip install ziglang)")
    r = subprocess.run([*cc, "-O1", "-Wall", "-I", str(_headers()), "-I", str(HOST_DIR), "-o", str(out),
                        str(HOST_DIR / src), *extra], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return out


# -- plans: fmu_host.c (FMI 2.0 scalars) and fmu_host3.c (FMI 3.0 arrays by element) --------

def plan2(dist, steps=STEPS, prefix=""):
    unz = {n: extract(str(dist / n)) for n in (CTRL, PLANT)}
    mds = {n: read_model_description(str(dist / n)) for n in (CTRL, PLANT)}
    vr = {n: {v.name: v.valueReference for v in mds[n].modelVariables} for n in (CTRL, PLANT)}
    lines = [f"fmu {prefix}{unz[n]} {mds[n].coSimulation.modelIdentifier} {mds[n].guid} {name}"
             for n, name in ((CTRL, "ctrl"), (PLANT, "plant"))]
    lines += [f"steps {steps}", "h 0.001"]
    for name in ("q[1]", "q[2]", "dq[1]", "dq[2]", "lambda[1]"):
        lines.append(f"connect 1 {vr[PLANT][name]} 0 {vr[CTRL][name]}")
    for name in ("tau[1]", "tau[2]"):
        lines.append(f"connect 0 {vr[CTRL][name]} 1 {vr[PLANT][name]}")
    for fmu, name, e in OUTPUTS:
        scalar = name in ("W_norm",)
        lines.append(f"output {fmu} {vr[(CTRL, PLANT)[fmu]][name if scalar else f'{name}[{e + 1}]']}")
    return "\n".join(lines) + "\n"


def _size(md, v):
    if not v.dimensions:
        return 1
    byvr = {x.valueReference: x for x in md.modelVariables}
    n = 1
    for d in v.dimensions:
        n *= int(d.start) if d.start is not None else int(byvr[d.valueReference].start)
    return n


def plan3(dist, steps=STEPS, prefix=""):
    unz = {n: extract(str(dist / n)) for n in (CTRL, PLANT)}
    mds = {n: read_model_description(str(dist / n)) for n in (CTRL, PLANT)}
    vr = {n: {v.name: v.valueReference for v in mds[n].modelVariables} for n in (CTRL, PLANT)}
    lines = []
    for i, n in enumerate((CTRL, PLANT)):
        md = mds[n]
        lines.append(f"fmu {prefix}{unz[n]} {md.coSimulation.modelIdentifier} {md.instantiationToken} "
                     f"{('ctrl', 'plant')[i]}")
        lines += [f"size {i} {v.valueReference} {_size(md, v)}" for v in md.modelVariables
                  if v.type == "Float64" and v.causality in ("input", "output")]
    lines += [f"steps {steps}", "h 0.001"]
    for name, e in (("q", 0), ("q", 1), ("dq", 0), ("dq", 1), ("lambda", 0)):
        lines.append(f"connect 1 {vr[PLANT][name]} {e} 0 {vr[CTRL][name]} {e}")
    for e in (0, 1):
        lines.append(f"connect 0 {vr[CTRL]['tau']} {e} 1 {vr[PLANT]['tau']} {e}")
    for fmu, name, e in OUTPUTS:
        lines.append(f"output {fmu} {vr[(CTRL, PLANT)[fmu]][name]} {e}")
    return "\n".join(lines) + "\n"


def figures(stdout):
    """The six printed figures, in OUTPUTS' order."""
    return [float(line.split()[-1]) for line in stdout.strip().splitlines()]


# -- no Python reachable --------------------------------------------------------------

def _python_paths():
    """Everything a process could start or load a Python from: interpreters on PATH and in
    the usual folders, libpython, pyenv, this venv and its base."""
    import glob
    import sysconfig
    files, folders = set(), set()
    for d in os.environ.get("PATH", "").split(os.pathsep) + ["/usr/bin", "/usr/local/bin", "/bin"]:
        files.update(p for p in glob.glob(os.path.join(d, "python*")) if os.path.isfile(p))
    for d in ("/usr/lib", "/usr/lib64", "/lib", "/usr/local/lib", "/usr/lib/x86_64-linux-gnu",
              "/lib/x86_64-linux-gnu", sysconfig.get_config_var("LIBDIR") or "/nonexistent"):
        files.update(p for p in glob.glob(os.path.join(d, "libpython*")) if os.path.isfile(p))
        folders.update(p for p in glob.glob(os.path.join(d, "python3*")) if os.path.isdir(p))
    for d in (sys.prefix, sys.base_prefix, os.path.expanduser("~/.pyenv"), "/opt/conda"):
        if os.path.isdir(d) and d not in ("/usr", "/", "/usr/local"):
            folders.add(os.path.realpath(d))
    # a folder inside another is hidden with it, and so is a file
    top = [d for d in sorted(folders) if not any(d != o and d.startswith(o + os.sep) for o in folders)]
    kept = [f for f in sorted(files) if not any(os.path.realpath(f).startswith(o + os.sep) or f.startswith(o + os.sep)
                                                for o in top)]
    return kept, top


def no_python(cmd):
    """``cmd`` run in a mount namespace where every Python is hidden (files bound over by
    /dev/null, folders by an empty tmpfs), after checking that none answers there."""
    files, folders = _python_paths()
    script = ["set -e"]
    script += [f"mount -t tmpfs none {shlex_quote(d)}" for d in folders]
    script += [f"mount --bind /dev/null {shlex_quote(f)}" for f in files]
    script += ["for p in python3 python python3.11 python3.12 python3.10 python3.13; do "
               "if command -v $p >/dev/null 2>&1 && $p -c pass >/dev/null 2>&1; then "
               "echo \"no_python: $p still runs\" >&2; exit 97; fi; done",
               'exec "$@"']
    return ["unshare", "--mount", "--map-root-user", "sh", "-c", "\n".join(script), "sh", *map(str, cmd)]


def shlex_quote(s):
    import shlex
    return shlex.quote(s)


@pytest.fixture(scope="module")
def hidden():
    """Skip unless this machine can make a mount namespace that hides Python."""
    if shutil.which("unshare") is None:
        pytest.skip("no unshare (util-linux) to hide Python from the host")
    r = subprocess.run(no_python(["true"]), capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"this machine cannot make a mount namespace hiding Python: {r.stderr.strip()[:200]}")
    return no_python


def python_reference(steps=STEPS):
    """The host's sequence with the Python slaves in this process (the adapters: the same
    kernels behind the Python FMI layer), with the same rollback halfway."""
    from fmu_runtime.constrained_arm import ConstrainedArm
    from fmu_runtime.nn_hybrid_controller import NNHybridController
    ctrl, plant = InProcess(NNHybridController, name="ctrl"), InProcess(ConstrainedArm, name="plant")
    ctrl.setup()
    plant.setup()
    meas = ["q[1]", "q[2]", "dq[1]", "dq[2]", "lambda[1]"]
    for n in range(steps):
        values = [plant.slave.get_real([plant.vr[k]])[0] for k in meas]
        ctrl.slave.set_real([ctrl.vr[k] for k in meas], values)
        tau = ctrl.slave.get_real([ctrl.vr["tau[1]"], ctrl.vr["tau[2]"]])
        plant.slave.set_real([plant.vr["tau[1]"], plant.vr["tau[2]"]], tau)
        assert ctrl.slave.do_step(n * 1e-3, 1e-3) is True and plant.slave.do_step(n * 1e-3, 1e-3) is True
    names = {(1, "q", 0): "q[1]", (1, "q", 1): "q[2]", (1, "lambda_true", 0): "lambda_true[1]",
             (0, "tau", 0): "tau[1]", (0, "W_norm", 0): "W_norm", (0, "e", 0): "e[1]"}
    return [(plant, ctrl)[1 - f].slave.get_real([(plant, ctrl)[1 - f].vr[names[(f, n, e)]]])[0]
            for f, n, e in OUTPUTS]


@pytest.fixture(scope="module")
def reference():
    return python_reference()


def test_the_libraries_need_the_c_library_only(native2, native3):
    """Every binary of both FMI versions: no Python, no numba, no BLAS; on Linux x86-64
    glibc 2.17 or older symbols only (manylinux2014) where zig links it."""
    for dist, folder in ((native2, "linux64"), (native3, "x86_64-linux")):
        for fmu in (CTRL, PLANT):
            with zipfile.ZipFile(dist / fmu) as z:
                names = z.namelist()
                lib = z.read(f"binaries/{folder}/{fmu[:-4]}.so")
            assert not any(n.endswith((".py", "nnhfc_python.txt")) for n in names if n.startswith("binaries"))
            path = Path(str(dist / fmu) + ".so")
            path.write_bytes(lib)
            needed = subprocess.run(["objdump", "-p", str(path)], capture_output=True, text=True).stdout
            libs = sorted(line.split()[1] for line in needed.splitlines() if line.strip().startswith("NEEDED"))
            assert set(libs) <= {"libc.so.6", "libm.so.6", "ld-linux-x86-64.so.2"}, libs
            symbols = subprocess.run(["objdump", "-T", str(path)], capture_output=True, text=True).stdout
            versions = {tuple(map(int, v.split(".")[1:])) for v in
                        __import__("re").findall(r"GLIBC_(2\.[0-9.]+)", symbols)}
            import importlib.util
            if importlib.util.find_spec("ziglang") is not None:
                assert max(versions) <= (17,), sorted(versions)


def test_each_library_links_its_own_fmus_kernels_only(native2, native3):
    """One kernel library holds both FMUs' entry points; each FMU's binary keeps only the
    kernels its FMI functions reach (``--gc-sections``): the controller's library has no
    plant kernel and the plant's none of the controller's (their wrappers
    ``nnhfc_<module>__<name>`` name them in the symbol table)."""
    import re
    owner = {CTRL: "fmu_controller", PLANT: "plant_models"}
    for dist, folder in ((native2, "linux64"), (native3, "x86_64-linux"), (native3, "aarch64-linux")):
        for fmu in (CTRL, PLANT):
            with zipfile.ZipFile(dist / fmu) as z:
                member = f"binaries/{folder}/{fmu[:-4]}.so"
                if member not in z.namelist():
                    assert folder == "aarch64-linux", member      # built only where zig is
                    continue
                path = Path(f"{dist / fmu}.{folder}.so")
                path.write_bytes(z.read(member))
            table = subprocess.run(["objdump", "-t", str(path)], capture_output=True, text=True).stdout
            kernels = set(re.findall(r"nnhfc_(fmu_controller|plant_models)__\w+", table))
            assert kernels == {owner[fmu]}, (fmu, folder, sorted(kernels))


def test_linux_fmi2_closed_loop_without_python(native2, hidden, reference, tmp_path):
    host = _compile(["cc"], "fmu_host.c", tmp_path / "fmu_host", "-ldl", "-lpthread")
    plan = tmp_path / "plan.txt"
    plan.write_text(plan2(native2))
    r = subprocess.run(hidden([host, plan]), capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, (r.returncode, r.stderr[-2000:])
    assert figures(r.stdout) == reference                     # to the bit: the same kernels
    assert abs(reference[5]) < 1e-2 and 0 < reference[2] < 40  # the controlled arm: e small, lambda > 0


def test_linux_fmi3_closed_loop_without_python(native3, hidden, reference, tmp_path):
    host = _compile(["cc"], "fmu_host3.c", tmp_path / "fmu_host3", "-ldl", "-lpthread")
    plan = tmp_path / "plan.txt"
    plan.write_text(plan3(native3))
    r = subprocess.run(hidden([host, plan]), capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, (r.returncode, r.stderr[-2000:])
    assert figures(r.stdout) == reference


def _qemu():
    exe = shutil.which("qemu-aarch64") or shutil.which("qemu-aarch64-static")
    sysroot = Path("/usr/aarch64-linux-gnu")
    if exe is None or not sysroot.is_dir() or shutil.which("aarch64-linux-gnu-gcc") is None:
        pytest.skip("no qemu-aarch64 with an aarch64 glibc (apt install qemu-user gcc-aarch64-linux-gnu)")
    return exe, sysroot


def test_aarch64_fmi3_closed_loop_under_qemu(native3, reference, tmp_path):
    exe, sysroot = _qemu()
    with zipfile.ZipFile(native3 / CTRL) as z:
        if f"binaries/aarch64-linux/{CTRL[:-4]}.so" not in z.namelist():
            pytest.skip("the build had no aarch64 toolchain (pip install ziglang)")
    host = _compile(["aarch64-linux-gnu-gcc"], "fmu_host3.c", tmp_path / "fmu_host3",
                    '-DPLATFORM3_DIR="aarch64-linux"', "-ldl", "-lpthread")
    plan = tmp_path / "plan.txt"
    plan.write_text(plan3(native3))
    r = subprocess.run([exe, "-L", str(sysroot), str(host), str(plan)], capture_output=True, text=True, timeout=1200)
    assert r.returncode == 0, (r.returncode, r.stderr[-2000:])
    np.testing.assert_allclose(figures(r.stdout), reference, rtol=OTHER_LIBM_RTOL, atol=0)


def _wine():
    exe = shutil.which("wine") or shutil.which("wine64")
    if exe is None or shutil.which("x86_64-w64-mingw32-gcc") is None:
        pytest.skip("no wine with a mingw-w64 compiler (apt install wine64 gcc-mingw-w64-x86-64)")
    return exe


@pytest.mark.parametrize("version", [2, 3])
def test_windows_closed_loop_under_wine(native2, native3, reference, tmp_path, version):
    wine = _wine()
    dist, folder, src = (native2, "win64", "fmu_host.c") if version == 2 else (native3, "x86_64-windows", "fmu_host3.c")
    with zipfile.ZipFile(dist / CTRL) as z:
        if f"binaries/{folder}/{CTRL[:-4]}.dll" not in z.namelist():
            pytest.skip("the build had no Windows toolchain (pip install ziglang)")
    host = _compile(["x86_64-w64-mingw32-gcc"], src, tmp_path / "host.exe")
    plan = tmp_path / "plan.txt"
    plan.write_text((plan2 if version == 2 else plan3)(dist, prefix="Z:"))
    env = dict(os.environ, WINEDEBUG="-all", WINEPREFIX=str(tmp_path / "wineprefix"))
    r = subprocess.run([wine, str(host), "Z:" + str(plan)], capture_output=True, text=True, timeout=1200, env=env)
    assert r.returncode == 0, (r.returncode, r.stderr[-2000:])
    np.testing.assert_allclose(figures(r.stdout), reference, rtol=OTHER_LIBM_RTOL, atol=0)


# -- the Python flavour's failures, which the native library must not have -------------------

def _lib(dist, fmu):
    d = extract(str(dist / fmu))
    return ctypes.CDLL(str(Path(d) / "binaries" / "linux64" / f"{fmu[:-4]}.so")), d


def test_instantiating_both_fmus_on_two_threads_at_once(native2):
    """Two different FMU binaries instantiated at the same moment, 200 times: nothing
    crashes, every instance is made (the Python flavour's guard was per library copy)."""
    md = {f: read_model_description(str(native2 / f)) for f in (CTRL, PLANT)}
    libs = {f: _lib(native2, f)[0] for f in (CTRL, PLANT)}
    made = []
    barrier = threading.Barrier(2)

    def work(fmu):
        lib = libs[fmu]
        lib.fmi2Instantiate.restype = ctypes.c_void_p
        lib.fmi2Instantiate.argtypes = [ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p,
                                        ctypes.c_void_p, ctypes.c_int, ctypes.c_int]
        lib.fmi2FreeInstance.argtypes = [ctypes.c_void_p]
        for _ in range(200):
            barrier.wait()
            c = lib.fmi2Instantiate(b"x", 1, md[fmu].guid.encode(), b"", None, 0, 0)
            made.append(bool(c))
            lib.fmi2FreeInstance(c)

    threads = [threading.Thread(target=work, args=(f,)) for f in (CTRL, PLANT)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert made.count(True) == 400


def test_a_bad_pythonhome_and_a_stuck_python_change_nothing(native2, reference, tmp_path):
    """PYTHONHOME pointing at nothing, and a python3 first on PATH that never answers: the
    C host runs as before (the native library starts no interpreter)."""
    host = _compile(["cc"], "fmu_host.c", tmp_path / "fmu_host", "-ldl", "-lpthread")
    stuck = tmp_path / "bin"
    stuck.mkdir()
    for name in ("python3", "python"):
        (stuck / name).write_text("#!/bin/sh\nsleep 3600\n")
        (stuck / name).chmod(0o755)
    plan = tmp_path / "plan.txt"
    plan.write_text(plan2(native2, steps=2000))
    env = dict(os.environ, PYTHONHOME="/nonexistent", PATH=f"{stuck}{os.pathsep}{os.environ['PATH']}")
    r = subprocess.run([str(host), str(plan)], capture_output=True, text=True, timeout=120, env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    plain = subprocess.run([str(host), str(plan)], capture_output=True, text=True, timeout=120)
    assert r.stdout == plain.stdout and len(figures(r.stdout)) == 6


def test_two_builds_in_one_process_each_compute_their_own(tmp_path, native2):
    """The two-joint and the three-joint controller (two builds, their own start values
    and sizes) loaded side by side: each gives what it gives alone."""
    three = _build(tmp_path / "three", "--joints", "3")

    def outputs(dist, names):
        inst = Instance(dist / CTRL, "c").setup()
        values = inst.get(names)
        inst.close()
        return values
    names2, names3 = ["tau[1]", "tau[2]", "W_norm"], ["tau[1]", "tau[2]", "tau[3]", "W_norm"]
    alone2, alone3 = outputs(native2, names2), outputs(three, names3)
    a, b = Instance(native2 / CTRL, "a").setup(), Instance(three / CTRL, "b").setup()
    assert a.get(names2) == alone2 and b.get(names3) == alone3
    assert alone2[2] != alone3[3] or alone2[:2] != alone3[:2]
    a.close()
    b.close()


# -- FMU states that cannot lie -------------------------------------------------------

def _fnv1a(data: bytes) -> bytes:
    h = 1469598103934665603
    for byte in data:
        h = ((h ^ byte) * 1099511628211) & (2**64 - 1)
    return struct.pack("<Q", h)


def test_a_changed_state_is_refused_and_changes_nothing(native2, capfd):
    """200 single-bit flips of a real serialized state, at random places: each refused by
    fmi2DeSerializeFMUstate (its checksum); a state resealed with time NaN, -inf or with a
    NaN weight is refused by name; the instance steps on unchanged."""
    inst = Instance(native2 / CTRL, "c").setup()
    inst.set(**{"q[1]": 0.8, "q[2]": -1.7})
    for k in range(5):
        inst.fmu.doStep(k * 1e-3, 1e-3)
    state = inst.fmu.getFMUstate()
    blob = bytes(inst.fmu.serializeFMUstate(state))
    rng = np.random.default_rng(4)
    refused = 0
    for pos in rng.integers(0, len(blob) * 8, 200):
        bad = bytearray(blob)
        bad[pos // 8] ^= 1 << (pos % 8)
        try:
            inst.fmu.deSerializeFMUstate(bytes(bad))
        except FMICallException:
            refused += 1
    assert refused == 200
    assert "checksum does not match" in capfd.readouterr().out
    body = blob[:-8]
    t_at = body.index(struct.pack("<d", 5e-3))            # the time, after the header
    for value, word in ((float("nan"), "nan"), (float("-inf"), "-inf")):
        forged = body[:t_at] + struct.pack("<d", value) + body[t_at + 8:]
        with pytest.raises(FMICallException):
            inst.fmu.deSerializeFMUstate(forged + _fnv1a(forged))
        assert f"the state's time {word} is not finite" in capfd.readouterr().out
    inst.fmu.setFMUstate(state)             # the real state still restores, and steps on
    inst.fmu.doStep(5e-3, 1e-3)
    assert np.isfinite(inst.get(["tau[1]"])[0])
    inst.close()


def test_a_state_with_a_non_finite_weight_is_refused_by_name(native2, capfd):
    inst = Instance(native2 / CTRL, "c").setup()
    inst.fmu.doStep(0.0, 1e-3)
    state = inst.fmu.getFMUstate()
    blob = bytes(inst.fmu.serializeFMUstate(state))
    v11 = inst.get(["V[1,1]"])[0]
    body = blob[:-8]
    at = body.index(struct.pack("<d", v11))
    forged = body[:at] + struct.pack("<d", float("nan")) + body[at + 8:]
    back = inst.fmu.deSerializeFMUstate(forged + _fnv1a(forged))
    with pytest.raises(FMICallException):
        inst.fmu.setFMUstate(back)
    assert "its state has a non-finite value" in capfd.readouterr().out
    inst.fmu.setFMUstate(state)              # from Error, its own state goes on
    inst.fmu.doStep(1e-3, 1e-3)
    inst.close()


def test_a_start_just_out_of_reach_says_so_without_contradiction(native2, capfd):
    """The wall 1e-9 m beyond the arm's reach: cos = 1.000000001, which six digits would
    print as 1 ("cos = 1 outside [-1, 1]"); every digit is printed instead, in the FMU
    and in the core's message alike."""
    from plant_models.plant import ConstrainedArmPlant, PlantParameters
    from plant_models.surfaces import UnreachableError
    values = {"q1_start[1]": 0.0, "wall_x": 2.000000001}
    inst = Instance(native2 / PLANT, "plant")
    inst.fmu.setupExperiment(startTime=0.0)
    inst.fmu.enterInitializationMode()
    inst.set(**values)
    capfd.readouterr()
    with pytest.raises(FMICallException):
        inst.fmu.exitInitializationMode()
    out = capfd.readouterr().out
    with pytest.raises(UnreachableError) as core:
        ConstrainedArmPlant(PlantParameters(2, q1_start=0.0, wall_x=2.000000001)).initial_state()
    assert "(cos = 1.000000001 outside [-1, 1])" in str(core.value)
    assert f"plant: {core.value}" in out
    inst.fmu.freeInstance()


def test_outside_importers_run_the_fmus_where_no_python_can_be_found(native2, native3, hidden, tools, tmp_path):
    """The FMU Compliance Checker (FMI 2.0, each FMU), fmusim (FMI 3.0, the controller) and
    OMSimulator's command line (the FMI 2.0 SSP's default system), each in a process that
    cannot reach a Python: no errors, no warnings of the checker, fmusim's status 0, and
    OMSimulator's result file to t = 0.5 s."""
    checker = tools / "fmuCheck.linux64"
    for fmu, stop in ((CTRL, "1"), (PLANT, "0.5")):
        log = tmp_path / f"{fmu}.log"
        r = subprocess.run(hidden([checker, "-h", "0.001", "-s", stop, "-o", tmp_path / f"{fmu}.csv", "-e", log,
                                   native2 / fmu]), capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, (fmu, r.returncode, r.stderr[-1000:])
        text = log.read_text()
        summary = text[text.index("Checker reported:"):]
        assert "0 Warning(s)" in summary and "0 Error(s)" in summary, text[-2000:]
    fmusim = tools / "fmusim"
    if fmusim.exists():
        out = tmp_path / "ctrl3.csv"
        r = subprocess.run(hidden([fmusim, "--interface-type", "cs", "--stop-time", "0.5", "--output-interval",
                                   "0.001", "--output-file", out, native3 / CTRL]),
                           capture_output=True, text=True, timeout=600, cwd=tmp_path)
        assert r.returncode == 0, r.stderr[-1000:]
        assert len(out.read_text().splitlines()) == 502
    oms = tools / "omsimulator" / "bin" / "OMSimulator"
    if oms.exists():
        result = tmp_path / "oms.csv"
        r = subprocess.run(hidden([oms, "--stopTime=0.5", f"--resultFile={result}",
                                   native2 / "HybridForceControl.ssp"]),
                           capture_output=True, text=True, timeout=600, cwd=tmp_path)
        assert r.returncode == 0 and result.exists(), (r.stdout[-1500:], r.stderr[-1500:])


def test_absurd_sizes_are_refused_before_any_array_is_read(native2, native3, capfd):
    """nvr = 2**20 and 1e9 on a one-element buffer (FMI 2.0, every type) and nValues = 1e9
    (FMI 3.0): fmi2Error / fmi3Error with one line naming the count and the bound
    (NNHFC_MAX_NVR = 65536, fmu_core.h), nothing read or written; the instance goes on
    after a reset. Before, 12 of 13 such calls crashed the host."""
    inst = Instance(native2 / CTRL, "c").setup()
    fmu = inst.fmu
    one_vr = (ctypes.c_uint * 1)(inst.vr("Kf"))
    for fn, buf in (("fmi2GetReal", (ctypes.c_double * 1)()), ("fmi2SetReal", (ctypes.c_double * 1)()),
                    ("fmi2GetInteger", (ctypes.c_int * 1)()), ("fmi2SetBoolean", (ctypes.c_int * 1)()),
                    ("fmi2GetString", (ctypes.c_char_p * 1)())):
        for nvr in (2**20, 10**9):
            capfd.readouterr()
            status = getattr(fmu.dll, fn)(fmu.component, one_vr, ctypes.c_size_t(nvr), buf)
            assert status == 3, (fn, nvr, status)
            out = capfd.readouterr().out
            assert f"{fn}: nvr = {nvr}: more value references than one call can mean" in out, out
            assert "at most 65536 per call" in out
            fmu.reset()
            inst.setup()
    inst.close()
    from fmpy.fmi3 import FMU3Slave
    md = read_model_description(str(native3 / CTRL))
    unzip = extract(str(native3 / CTRL))
    f3 = FMU3Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                   instanceName="c3")
    f3.instantiate()
    vr3 = (ctypes.c_uint * 1)(next(v.valueReference for v in md.modelVariables if v.name == "Kf"))
    capfd.readouterr()
    status = f3.dll.fmi3GetFloat64(f3.component, vr3, ctypes.c_size_t(1), (ctypes.c_double * 1)(),
                                   ctypes.c_size_t(10**9))
    assert status == 3
    assert "fmi3GetFloat64: nvr = 1, nValues = 1000000000: more than one call can mean" in capfd.readouterr().out
    f3.freeInstance()


def test_a_long_string_is_refused_and_no_logged_message_is_longer_than_the_bound(native2, capfd):
    """A weights_file of 10 MB is refused by fmi2SetString in one short line (its length
    named, not its text); one of 4000 bytes is accepted and its message at initialization
    quotes the first 200 bytes and marks the cut: no message reaches 2048 characters."""
    inst = Instance(native2 / CTRL, "c")
    inst.fmu.setupExperiment(startTime=0.0)
    inst.fmu.enterInitializationMode()
    vr = [inst.vr("weights_file")]
    capfd.readouterr()
    with pytest.raises(FMICallException):
        inst.fmu.setString(vr, ["x" * 10_000_000])
    out = capfd.readouterr().out
    assert "weights_file: a string of 10000000 bytes; at most 4096" in out and len(out) < 300
    inst.fmu.reset()
    inst.fmu.setupExperiment(startTime=0.0)
    inst.fmu.enterInitializationMode()
    inst.fmu.setString(vr, ["/nonexistent/" + "y" * 3980])
    capfd.readouterr()
    with pytest.raises(FMICallException):
        inst.fmu.exitInitializationMode()
    lines = [line for line in capfd.readouterr().out.splitlines() if line.strip()]
    assert any("...': no such file" in line for line in lines), lines
    assert all(len(line) < 2048 for line in lines)
    inst.fmu.freeInstance()


@pytest.mark.parametrize("version", [2, 3])
def test_a_logged_message_over_the_bound_is_cut_and_marked(native2, native3, version):
    """A message longer than NNHFC_MAX_MESSAGE (2048 bytes, fmu_core.h) reaches the host's
    logger cut to 2048 bytes, its end marked " [... cut]": a GUID (instantiation token)
    of 100 000 bytes, which FMI 2.0's refusal quotes, gives one such message, and no instance
    (FMI 3.0's refusal quotes its first 200 bytes and marks the cut with "..."). The
    loggers are the test's own: fmpy's FMI 2.0 logger proxy formats into a buffer of its
    own and cuts one byte earlier."""
    from fmpy.fmi2 import FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
    from fmpy.fmi3 import FMU3Slave

    dist = native2 if version == 2 else native3
    md = read_model_description(str(dist / CTRL))
    token = "{" + "7" * 100_000 + "}"
    cls = FMU2Slave if version == 2 else FMU3Slave
    fmu = cls(guid=token, unzipDirectory=extract(str(dist / CTRL)),
              modelIdentifier=md.coSimulation.modelIdentifier, instanceName="long")
    messages = []
    if version == 2:
        libc = ctypes.CDLL(None)
        libc.calloc.restype, libc.calloc.argtypes = ctypes.c_void_p, [ctypes.c_size_t, ctypes.c_size_t]
        libc.free.argtypes = [ctypes.c_void_p]
        callbacks = fmi2CallbackFunctions()
        callbacks.logger = fmi2CallbackLoggerTYPE(lambda env, name, status, category, msg: messages.append(msg))
        callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(libc.calloc)
        callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(libc.free)
        start = lambda: fmu.instantiate(callbacks=callbacks, loggingOn=True)  # noqa: E731
    else:
        start = lambda: fmu.instantiate(loggingOn=True,  # noqa: E731
                                        logMessage=lambda env, status, category, msg: messages.append(msg))
    with pytest.raises(Exception, match="[Ff]ailed to instantiate"):
        start()
    assert len(messages) == 1, [m[:80] for m in messages]
    message = messages[0]
    if version == 2:              # the core's refusal quotes the token whole: cut by core_log
        assert len(message) == 2048 and message.endswith(b"7 [... cut]"), message[-80:]
        assert message.startswith(b"fmi2Instantiate: the GUID {777"), message[:80]
    else:                         # FMI 3.0's own check shortens the token itself
        assert message == (b"fmi3InstantiateCoSimulation: instantiationToken {" + b"7" * 199
                           + f"... is not this FMU's ({md.instantiationToken})".encode()), message[-80:]


def test_the_c_layer_names_every_slot_it_shares_with_the_kernels():
    """Issue 31, data by name: fmu_core.c fills the kernels' pointer arrays and reads their
    configuration and statuses by the names of nnhfc_layout.h, which nnhfc/native_model.py
    writes from the kernels' own constants; no slot number is written in C."""
    import re

    from fmu_controller import kernels as K
    from nnhfc.native_model import layout_header
    from plant_models import contact as C
    from plant_models import plant as PL
    core = (ROOT / "fmu_runtime" / "native" / "fmu_core.c").read_text()
    assert not re.search(r"\bp(trs)?\[\d+\]\s*=|cfg\[\d|case \d+:|why == \d", core)
    header = layout_header()
    for prefix, module in (("CTRL_PTR_", K), ("PLANT_PTR_", C)):
        assert list(module.PTRS) == [n for n in module.PTRS if f"{prefix}{n} = {getattr(module, 'P_' + n)}" in header]
        assert [getattr(module, "P_" + n) for n in module.PTRS] == list(range(len(module.PTRS)))
        assert f"{prefix}COUNT = {len(module.PTRS)}" in header
    assert f"CTRL_CFG_MAX_SUBSTEP = {K.CFG_MAX_SUBSTEP}," in header and K.CONSTANTS[K.CFG_N_H] == "N_h"
    assert f"PLANT_CFG_MAX_SUBSTEP = {C.CFG_MAX_SUBSTEP} " in header
    for name, value in PL.STARTS.items():
        assert f"{name} = {value}" in header and getattr(PL, name) == value
    used = set(re.findall(r"\b((?:CTRL|PLANT)_PTR_\w+|CONF_PTR_\w+|START_\w+|DIAG_\w+)\b", core))
    assert used <= set(re.findall(r"\b(\w+) = ", header))       # every name the C layer uses is declared


# -- zig's C libraries built beside the kernels (nnhfc.native_fmu.warm_toolchains) --------------

def _only(monkeypatch, tmp_path, platform, command=None):
    """warm_toolchains of one platform, its markers in ``tmp_path``; ``command``: another
    compiler command for it (one that fails)."""
    from nnhfc import native_fmu
    from nnhfc.toolchains import PLATFORMS, Toolchain
    monkeypatch.setattr(native_fmu, "PLATFORMS", {platform: PLATFORMS[platform]})
    monkeypatch.setattr("cosim.ccompiler.user_cache", lambda: tmp_path)
    if command is not None:
        monkeypatch.setattr(native_fmu, "toolchain", lambda p: Toolchain(p, tuple(command), "test"))
    return native_fmu


def test_warming_a_zig_target_leaves_a_marker_and_is_done_once(monkeypatch, tmp_path):
    """A zig target is compiled for once in the background (a library of one function, the
    link's optimization flags), a marker written after it succeeded, and not again while
    the marker is there. (x86-64 Linux: its C library builds in seconds; Windows' takes
    zig 150 s on a fresh cache, which the thread spends beside the kernels' compilation.)"""
    from nnhfc.toolchains import toolchain
    tc = toolchain("x86_64-linux")
    if "ziglang" not in tc.command:
        pytest.skip("no ziglang here: the Linux library is linked by " + tc.name)
    native_fmu = _only(monkeypatch, tmp_path, "x86_64-linux")
    thread = native_fmu.warm_toolchains()
    assert thread is not None
    thread.join(timeout=600)
    markers = list((tmp_path / "toolchains").iterdir())
    assert [m.name.rsplit("-", 2)[-2:] for m in markers] == [["x86_64", "linux"]]
    assert markers[0].read_text().split() == list(tc.command)
    assert native_fmu.warm_toolchains() is None          # marked: nothing to do


def test_a_failed_warm_up_leaves_no_marker(monkeypatch, tmp_path):
    """A compiler that fails leaves no marker (the link, which comes next, reports it)."""
    native_fmu = _only(monkeypatch, tmp_path, "x86_64-windows",
                       command=[sys.executable, "-m", "ziglang", "cc", "-target", "no-such-target"])
    thread = native_fmu.warm_toolchains()
    if thread is None:
        pytest.skip("no ziglang here")
    thread.join(timeout=600)
    assert not (tmp_path / "toolchains").exists() or list((tmp_path / "toolchains").iterdir()) == []
