"""What the engine and ``nnhfc run`` load: the engine (master, loops, observers, its C
loop, results, system) knows FMI and SSP, not this arm, and ``nnhfc run`` imports no
numba, scipy, control or matplotlib (issues 28 and 31)."""

import json
import subprocess
import sys

from tests.conftest import ROOT

HEAVY = ("numba", "scipy", "control", "matplotlib")
NUMERICS = ("plant_models", "fmu_controller", "fmu_runtime")


def loaded(code, whole=False):
    """The top-level packages in ``sys.modules`` after ``code``, in a fresh interpreter (with
    ``whole``, the modules' whole names)."""
    name = "m" if whole else "m.split('.')[0]"
    r = subprocess.run([sys.executable, "-c", code + "\nimport sys, json\n"
                        f"print(json.dumps(sorted({{{name} for m in sys.modules}})))"],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-2000:]
    return set(json.loads(r.stdout.splitlines()[-1]))


def test_the_engine_imports_no_numerics_and_no_heavy_package():
    mods = loaded("import cosim.master, cosim.loops, cosim.observers, cosim.native_loop, "
                  "cosim.results, cosim.system, cosim.csv_format, ssp.ssd, ssp.package")
    assert not mods & set(NUMERICS + HEAVY), mods & set(NUMERICS + HEAVY)
    assert {"fmpy", "numpy", "cosim", "ssp"} <= mods


def test_nnhfc_run_imports_no_heavy_package(dist, tmp_path):
    """A whole ``nnhfc run`` (one step), in process: numba, scipy, control and matplotlib
    stay unloaded."""
    out = tmp_path / "run.csv"
    mods = loaded(f"from nnhfc.cli import main\n"
                  f"assert main(['run', {str(dist / 'HybridForceControl.ssp')!r}, '--stop', '0.001', "
                  f"'--quiet', '--out', {str(out)!r}]) == 0")
    assert out.is_file()
    assert not mods & set(HEAVY), mods & set(HEAVY)


def test_a_second_nnhfc_run_reads_its_documents_without_lxml(dist, tmp_path):
    """The SSD, its .ssv files and the FMUs' model descriptions are parsed and validated
    once per content (ssp.validated.parsed_once); the next process reads what they said
    from the user's cache, and imports no lxml.etree (9 ms) to do it, or at all."""
    runs = [loaded(f"from nnhfc.cli import main\n"
                   f"assert main(['run', {str(dist / 'HybridForceControl.ssp')!r}, '--stop', '0.001', "
                   f"'--quiet', '--out', {str(tmp_path / 'run.csv')!r}]) == 0", whole=True) for _ in range(2)]
    assert "lxml" in runs[1] and "lxml.etree" not in runs[1], sorted(m for m in runs[1] if m.startswith("lxml"))
