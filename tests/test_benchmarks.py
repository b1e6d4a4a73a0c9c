"""The benchmarks as a user runs them: short runs of each, and the checkout stays clean.

They wrote their JSON over the recorded runs in ``benchmarks/results/`` (tracked) on
every run; now they write to ``out/benchmarks/`` (ignored) unless told where. The test
tells each where (``--out`` in its own temporary folder), so that it writes nothing into
the checkout, not even the ignored ``out/benchmarks/``: its files and their times are as
they were, and so is ``git status``.
"""

import json
import shutil
import subprocess
import sys

import pytest

from tests.conftest import ROOT


def _git_status():
    r = subprocess.run(["git", "status", "--porcelain", "--untracked-files=all"], cwd=ROOT,
                       capture_output=True, text=True)
    return r.stdout if r.returncode == 0 else None


def _out_files():
    """``{path: modification time}`` of the files under the checkout's ``out/benchmarks/``."""
    folder = ROOT / "out" / "benchmarks"
    return {p: p.stat().st_mtime_ns for p in folder.rglob("*")} if folder.is_dir() else {}


#: each benchmark script with short arguments, the builds it is given, and its JSON's name
RUNS = [("bench_reference.py", ["--stop", "0.5"], (), "reference.json"),
        ("bench_cosim.py", ["--stop", "0.05"], ("--dist",), "cosim.json"),
        ("bench_study.py", ["--runs", "4", "--stop", "0.2"], ("--dist",), "study.json"),
        ("bench_fmi3.py", ["--stop", "0.05", "--repeat", "1"], ("--dist2", "--dist3"), "fmi3.json"),
        ("bench_long_run.py", ["--stops", "0.05", "0.1"], ("--dist",), "long_run.json"),
        ("bench_study_batches.py", ["--runs", "4", "--stop", "0.2"], ("--dist",), "study_batches.json"),
        ("bench_study_plan.py", ["--samples", "1000", "--runs", "2", "--workers", "1"], ("--dist",),
         "study_plan.json"),
        ("bench_window.py", ["--before", str(ROOT), "--rounds", "1", "--stop", "0.05"], ("--dist",),
         "window.json"),
        # this checkout against itself (its build: the dist fixture's, which links its library)
        ("bench_reference_command.py", ["--before", str(ROOT), "--rounds", "1", "--stop", "0.2"], ("dist",),
         "reference_command.json")]


@pytest.mark.slow
@pytest.mark.parametrize("script, args, builds, name", RUNS, ids=[r[0] for r in RUNS])
def test_a_benchmark_run_leaves_git_status_as_it_was(script, args, builds, name, tmp_path, request):
    """One benchmark script, run short as a user would (its builds the run's shared ones):
    it exits 0, says it wrote its JSON where told, the JSON parses, and the checkout's
    ``git status`` and ``out/benchmarks/`` are as they were. (One test a script, so that
    the parallel workers share them out: as one test they took 169 s of one worker.)"""
    if shutil.which("git") is None or _git_status() is None:
        pytest.skip("not a git checkout")
    given = []
    for option in builds:
        path = str(request.getfixturevalue("dist3" if option == "--dist3" else "dist"))
        given += [option, path] if option.startswith("--") else []     # a build needed, not passed
    before, out_before = _git_status(), _out_files()
    written = tmp_path / name
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / script), *args, *given, "--out", str(written)],
                       cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, (script, r.stderr[-2000:])
    assert f"wrote {written}" in r.stdout.splitlines(), r.stdout[-500:]
    assert json.loads(written.read_text())
    assert _git_status() == before
    assert _out_files() == out_before
