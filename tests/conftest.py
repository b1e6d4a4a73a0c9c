"""Shared fixtures: FMUs built once per session, in a fresh process, and tool paths."""

import os
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

# The project's core packages, imported before any test loads an FMU in this process: an FMU
# loaded in-process puts its resources/ first on sys.path, so whichever module is imported
# first stays for the process, and an FMU's copy lives in a folder removed when the FMU is
# freed (a later "import plant_models.plant_fmu" then failed: test_fmus.py run alone).
import fmu_controller.controller_fmu  # noqa: E402,F401
import plant_models.plant_fmu  # noqa: E402,F401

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


@pytest.fixture(scope="session")
def dist(tmp_path_factory):
    """``nnhfc build`` into a temporary folder (a subprocess: pythonfmu imports the slaves)."""
    out = tmp_path_factory.mktemp("dist")
    subprocess.run([sys.executable, "-m", "nnhfc.cli", "build", "--out", str(out)], check=True,
                   capture_output=True, text=True)
    return out


@pytest.fixture(scope="session")
def tools():
    if not TOOLS.is_dir():
        pytest.skip(f"third-party tools folder {TOOLS} is absent (only present in this environment)")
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
    """The python of a venv with only fmpy and numpy: no numba, no scipy, no project."""
    return make_venv(tmp_path_factory.mktemp("bare") / "venv")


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
    return make_venv(tmp_path_factory.mktemp("other") / "venv", python=exe)
