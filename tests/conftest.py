"""Shared fixtures: FMUs built once per test run, in a fresh process, and tool paths.

The suite runs in parallel (``pytest -n 2``, pytest-xdist): the workers of one run share
one build of the FMUs (:func:`shared_build`, a file lock in the run's temporary folder),
and nothing else; each test writes only into its own temporary folders.
"""

import fcntl
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
from pathlib import Path

import pytest

import fmu_runtime.constrained_arm  # noqa: E402,F401

# The project's core packages, imported before any test loads an FMU in this process: an FMU
# loaded in-process puts its resources/ first on sys.path, so whichever module is imported
# first stays for the process, and an FMU's copy lives in a folder removed when the FMU is
# freed (a later "import fmu_runtime.constrained_arm" then failed: test_fmus.py run alone).
import fmu_runtime.nn_hybrid_controller  # noqa: E402,F401

ROOT = Path(__file__).resolve().parents[1]
#: an arm and a tilted wall unlike the benchmark's (unequal masses and links, its own gravity,
#: friction and smoothing), so that every parameter the core passes on counts: with the
#: benchmark's unit values a1 a2 m2 equals a2^2 m2, and g, F_v, F_c could swap places unseen
UNEQUAL_ARM = dict(m=[1.3, 0.7], a=[1.1, 0.9], g=9.7, Fv=0.4, Fc=0.3, Fc_eps=0.07,
                   wall_x=1.3, wall_y=0.2, wall_nx=-1.0, wall_ny=-0.3)
#: the third-party tools beside the project (``NNHFC_TOOLS`` overrides the location)
TOOLS = Path(os.environ.get("NNHFC_TOOLS", ROOT.parent / "shared" / "tools"))


def libpython():
    return os.path.join(sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("LDLIBRARY"))


def bare_env(**extra):
    """This environment without ``LD_PRELOAD`` and ``PYTHONPATH``, as a C host's user has
    it: the FMUs' binary must find a Python itself."""
    env = {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", "PYTHONPATH")}
    env.update(extra)
    return env


def run_folder(tmp_path_factory) -> Path:
    """The temporary folder of this test run, the same for every xdist worker of the run
    (a worker's base folder is ``pytest-N/popen-gwK``; without xdist it is ``pytest-N``)."""
    base = tmp_path_factory.getbasetemp()
    return base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base


def shared(tmp_path_factory, name, make) -> Path:
    """``name`` in the run's folder, made by ``make(path)`` once per run: the first worker to
    take the lock makes it, the others wait for it and reuse it (tests only read it). If
    ``make`` fails, no ``.done`` mark is left: the next worker tries again, and fails with
    its own error."""
    root = run_folder(tmp_path_factory)
    path, done = root / name, root / f"{name}.done"
    with open(root / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)            # released when the file is closed
        if not done.exists():
            if path.exists():
                shutil.rmtree(path)
            make(path)
            done.write_text("")
    return path


def shared_build(tmp_path_factory, name, *args) -> Path:
    """``nnhfc build *args`` into ``name`` in the run's folder, once per run (:func:`shared`;
    a subprocess: pythonfmu imports the slaves). What the build printed on stderr (its
    progress) is kept beside it, in :func:`build_log`."""
    def build(out):
        r = subprocess.run([sys.executable, "-m", "nnhfc.cli", "build", *args, "--out", str(out)],
                           capture_output=True, text=True)
        assert r.returncode == 0, f"nnhfc build {' '.join(args)} failed:\n{r.stderr[-3000:]}"
        build_log(out).write_text(r.stderr)
    return shared(tmp_path_factory, name, build)


def build_log(out: Path) -> Path:
    """Where :func:`shared_build` keeps the stderr of the build into ``out``."""
    return out.parent / f"{out.name}.stderr"


@pytest.fixture(scope="session", autouse=True)
def private_tmpdir(tmp_path_factory):
    """This process's own ``TMPDIR`` (inherited by its subprocesses), inside its pytest base
    folder: tests that look at what is left in the temporary folder (``nnhfc_fmu_*``
    extractions, fmusim's ``fmusim.XXXXXX``) see only their own process's files, not those of
    the other xdist worker or of another checkout's tests running beside them."""
    folder = tmp_path_factory.getbasetemp() / "tmp"
    folder.mkdir(exist_ok=True)
    old = os.environ.get("TMPDIR")
    os.environ["TMPDIR"] = str(folder)
    tempfile.tempdir = None                      # gettempdir() reads TMPDIR again
    yield folder
    if old is None:
        os.environ.pop("TMPDIR", None)
    else:
        os.environ["TMPDIR"] = old
    tempfile.tempdir = None


@pytest.fixture(scope="session")
def dist(tmp_path_factory):
    """``nnhfc build`` (FMI 2.0) into the run's temporary folder, shared by the workers."""
    return shared_build(tmp_path_factory, "dist")


@pytest.fixture(scope="session")
def dist3(tmp_path_factory):
    """``nnhfc build --fmi 3`` into the run's temporary folder, shared by the workers."""
    return shared_build(tmp_path_factory, "dist3", "--fmi", "3")


@pytest.fixture(scope="session")
def kernel_library(tmp_path_factory):
    """The kernel library as the FMUs link it (:func:`nnhfc.kernels_aot.kernel_library`),
    loaded into this process: the native entry points' own objects."""
    import ctypes

    from nnhfc.kernels_aot import kernel_library as link
    return ctypes.CDLL(str(link(tmp_path_factory.mktemp("kernels") / "nnhfc_kernels.so")))


@pytest.fixture
def native_call(kernel_library):
    """``native_call(kernel, arrays, t=0.0, h=0.0)``: the native entry point ``kernel``
    (a :class:`plant_models.accel.NativeKernel`) of :func:`kernel_library` called with
    ``ptrs`` pointing at ``arrays``; its status."""
    import ctypes

    from plant_models.accel import symbol_name

    def call(kernel, arrays, t=0.0, h=0.0):
        ptrs = (ctypes.c_void_p * len(arrays))(*[a.ctypes.data for a in arrays])
        f = getattr(kernel_library, symbol_name(kernel.key))
        f.restype, f.argtypes = ctypes.c_longlong, [ctypes.c_double, ctypes.c_double, ctypes.c_void_p]
        return f(t, h, ctypes.cast(ptrs, ctypes.c_void_p))
    return call


@pytest.fixture(scope="session")
def tools():
    if not TOOLS.is_dir():
        pytest.skip(f"third-party tools folder {TOOLS} is absent: set NNHFC_TOOLS to a folder "
                    "laid out as docs/tools.md says (where each tool comes from) to run this test")
    return TOOLS


def make_venv(path, python=sys.executable, packages=("fmpy", "numpy")):
    """A virtual environment of ``python`` at ``path`` with only ``packages``; its python."""
    subprocess.run([str(python), "-m", "venv", str(path)], check=True, capture_output=True)
    py = Path(path) / "bin" / "python"
    if packages:
        subprocess.run([str(py), "-m", "pip", "install", "--quiet", *packages], check=True,
                       capture_output=True, timeout=900)
    return py


@pytest.fixture(scope="session")
def bare_venv(tmp_path_factory):
    """The python of a venv with only fmpy and numpy: no numba, no scipy, no project (one
    per run, shared by the workers: :func:`shared`)."""
    return shared(tmp_path_factory, "bare-venv", make_venv) / "bin" / "python"


def other_python():
    """A CPython 3.10-3.13 of another minor version than this one (pyenv's or on PATH), or None."""
    import glob
    import shutil
    mine = f"{sys.version_info[0]}.{sys.version_info[1]}"
    found = []
    for minor in ("3.12", "3.13", "3.10", "3.11"):
        if minor == mine:
            continue
        found += sorted(glob.glob(os.path.expanduser(f"~/.pyenv/versions/{minor}.*/bin/python{minor}")))
        if shutil.which(f"python{minor}"):
            found.append(shutil.which(f"python{minor}"))
    for exe in found:
        r = subprocess.run([exe, "-c", "import sys, venv; print('%d.%d' % sys.version_info[:2])"],
                           capture_output=True, text=True)
        if r.returncode == 0 and r.stdout.strip() != mine:
            return exe
    return None


@pytest.fixture(scope="session")
def other_venv(tmp_path_factory):
    """The python of a venv with fmpy and numpy under another CPython minor version."""
    exe = other_python()
    if exe is None:
        pytest.skip("no CPython 3.10-3.13 of another minor version on this machine")
    return shared(tmp_path_factory, "other-venv", lambda path: make_venv(path, python=exe)) / "bin" / "python"
