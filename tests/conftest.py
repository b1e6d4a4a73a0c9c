"""Shared fixtures: FMUs built once per session, in a fresh process, and tool paths."""

import os
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: the third-party tools beside the project (``NNHFC_TOOLS`` overrides the location)
TOOLS = Path(os.environ.get("NNHFC_TOOLS", ROOT.parent / "shared" / "tools"))


def libpython():
    return os.path.join(sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("LDLIBRARY"))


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
