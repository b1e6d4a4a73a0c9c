"""Drop-in anywhere: the FMUs carry their native kernels and find a Python themselves.

* The kernel library (``binaries/linux64/nnhfc_kernels.so``) needs libc and libm
  only and exports only its entry points; the FMI binary leaves no Python
  symbol for the host's linker (which is what needed ``LD_PRELOAD``).
* The same run, to the last bit: in this environment (numba installed), through
  the slaves' Python methods (``NNHFC_NATIVE=0``), in a venv with only fmpy and
  numpy, from FMUs whose build venv was removed, and under another CPython
  minor version; in each the steps ran in the FMU's library.
* A fresh process with empty caches writes nothing to them.
"""

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import ROOT

CTRL, PLANT = "NNHybridController.fmu", "ConstrainedArm.fmu"
LOOP = ROOT / "tests" / "plain_fmpy_loop.py"
#: where every native entry point must come from in an FMU that carries its library
FROM_LIBRARY = {"fmu_controller.kernels.native_step": "library",
                "fmu_controller.kernels.native_outputs": "library",
                "plant_models.contact.native_step": "library",
                "plant_models.contact.native_outputs": "library"}


def loop(python, dist, tmp_path, tag, stop=2.0, **env):
    """``plain_fmpy_loop.py`` over ``dist`` in ``python``: (its JSON, e[1] at every point)."""
    save = tmp_path / f"e_{tag}.npy"
    r = subprocess.run([str(python), str(LOOP), str(dist), "--stop", str(stop), "--save", str(save)],
                       capture_output=True, text=True, cwd=tmp_path, timeout=900,
                       env={**{k: v for k, v in os.environ.items() if k != "PYTHONPATH"}, **env})
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1]), np.load(save)


def _symbols(path, *flags):
    nm = shutil.which("nm")
    if nm is None:
        pytest.skip("nm (binutils) is not installed")
    out = subprocess.run([nm, "-D", *flags, str(path)], capture_output=True, text=True, check=True).stdout
    return [line.split()[-1].split("@")[0] for line in out.splitlines() if line.strip()]


def _member(dist, fmu, name, dest):
    with zipfile.ZipFile(dist / fmu) as z:
        path = dest / f"{fmu}.{name.rsplit('/', 1)[-1]}"
        path.write_bytes(z.read(name))
    return path


def test_the_kernel_library_needs_libc_and_libm_only(dist, tmp_path):
    lib = _member(dist, CTRL, "binaries/linux64/nnhfc_kernels.so", tmp_path)
    needed = set(_symbols(lib, "--undefined-only"))
    foreign = {s for s in needed if s.startswith(("Py", "_Py", "NRT", "numba", "cblas", "dgemm"))}
    assert not foreign, foreign
    assert {"malloc", "free", "sin", "exp"} <= needed
    exported = set(_symbols(lib, "--defined-only"))
    assert exported == {"nnhfc_kernels_digest", *("nnhfc_" + k.replace(".", "__") for k in FROM_LIBRARY)}
    # both FMUs carry the same library
    other = _member(dist, PLANT, "binaries/linux64/nnhfc_kernels.so", tmp_path)
    assert other.read_bytes() == lib.read_bytes()


def test_the_fmi_binary_leaves_no_python_symbol_to_the_host(dist, tmp_path):
    for fmu in (CTRL, PLANT):
        binary = _member(dist, fmu, f"binaries/linux64/{fmu[:-4]}.so", tmp_path)
        needed = _symbols(binary, "--undefined-only")
        assert not [s for s in needed if s.startswith(("Py", "_Py"))], needed
        assert "dlopen" in needed and "fmi2DoStep" in _symbols(binary, "--defined-only")


def test_the_same_run_bit_for_bit_with_and_without_numba(dist, tmp_path, bare_venv):
    here, e_here = loop(sys.executable, dist, tmp_path, "here")
    python_path, e_python = loop(sys.executable, dist, tmp_path, "python", NNHFC_NATIVE="0")
    bare, e_bare = loop(bare_venv, dist, tmp_path, "bare")
    assert here["kernels"] == bare["kernels"] == FROM_LIBRARY
    assert set(python_path["kernels"].values()) <= {None, "library"}     # never numba in an FMU
    np.testing.assert_array_equal(e_here, e_python)       # the slaves' plain Python methods
    np.testing.assert_array_equal(e_here, e_bare)
    # and it is the controlled arm: over 1-2 s |e| falls below its start value 0.2 rad
    assert here["max_abs_e"] < 0.05 and np.abs(e_here[0]) == pytest.approx(0.2, rel=1e-12)


def test_fmus_built_in_a_venv_run_the_same_after_it_is_removed(dist, tmp_path, bare_venv):
    """A build venv that sees this environment's packages (a ``.pth``), removed after
    the build: the FMUs recorded it only as a hint, and run from the bare venv with
    their library, the same doubles as the session's FMUs here."""
    build = tmp_path / "build-venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(build)], check=True)
    site = next((build / "lib").glob("python*/site-packages"))
    # this environment's package folders, not the resources/ of FMUs that earlier tests loaded
    # in-process (their folder is on sys.path, and their fmu_runtime has no C sources: the
    # build failed there when such a test ran first)
    def extracted_fmu(p):
        return Path(p).name == "resources" and (Path(p).parent / "modelDescription.xml").exists()
    paths = [p for p in sys.path if p and os.path.isdir(p) and not extracted_fmu(p)]
    (site / "this_env.pth").write_text("\n".join(paths) + "\n")
    out = tmp_path / "dist"
    r = subprocess.run([str(build / "bin" / "python"), "-m", "nnhfc.cli", "build", "--out", str(out)],
                       cwd=tmp_path, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    with zipfile.ZipFile(out / CTRL) as z:
        assert f"executable={build}/bin/python" in z.read("resources/nnhfc_python.txt").decode()
    shutil.rmtree(build)
    ref, e_ref = loop(sys.executable, dist, tmp_path, "ref")
    after, e_after = loop(bare_venv, out, tmp_path, "after")
    assert after["kernels"] == FROM_LIBRARY
    np.testing.assert_array_equal(e_ref, e_after)


def test_the_same_run_bit_for_bit_under_another_cpython_minor_version(dist, tmp_path, other_venv):
    ref, e_ref = loop(sys.executable, dist, tmp_path, "ref")
    other, e_other = loop(other_venv, dist, tmp_path, "other")
    version = subprocess.run([str(other_venv), "-c", "import sys; print(sys.version_info[:2])"],
                             capture_output=True, text=True).stdout.strip()
    assert version != str(sys.version_info[:2])
    assert other["kernels"] == FROM_LIBRARY
    np.testing.assert_array_equal(e_ref, e_other)


def test_a_fresh_process_with_empty_caches_writes_nothing_to_them(dist, tmp_path, bare_venv):
    """What the numba path needed (a kernel cache under HOME or NNHFC_CACHE_DIR) is gone:
    both FMUs run from empty HOME, XDG_CACHE_HOME and NNHFC_CACHE_DIR, in this
    environment (numba installed) and in the bare one, and leave them empty."""
    for python in (sys.executable, bare_venv):
        home = tmp_path / f"home-{len(list(tmp_path.iterdir()))}"
        home.mkdir()
        caches = dict(HOME=str(home), XDG_CACHE_HOME=str(home / ".cache"), NNHFC_CACHE_DIR=str(home / "kernels"))
        result, _ = loop(python, dist, tmp_path, home.name, stop=0.1, **caches)
        assert result["kernels"] == FROM_LIBRARY
        assert list(home.iterdir()) == []
