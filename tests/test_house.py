"""The house's rules, checked as the suite runs (docs/design.md, "The import rule";
docs/development.md): the layers point one way and no two modules of a package import each
other (import-linter's contracts in pyproject.toml), and the lint is clean (ruff). The
contracts are shown to reject what they are there to reject: a back-arrow and a cycle,
planted in a scratch copy of the packages."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent

try:                                       # Python 3.11+
    import tomllib
except ModuleNotFoundError:                # Python 3.10: the project depends on tomli there
    import tomli as tomllib


def _tool(name):
    exe = BIN / name
    if not exe.exists():
        found = shutil.which(name)
        if found is None:
            pytest.fail(f"{name} is not installed: it is part of the test extra (pip install '.[test]')")
        exe = Path(found)
    return str(exe)


def _root_packages():
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]["root_packages"]


def _lint_imports(where: Path):
    """``lint-imports`` on the tree at ``where`` (its pyproject.toml), without a cache."""
    return subprocess.run([_tool("lint-imports"), "--no-cache"], cwd=where, capture_output=True, text=True,
                          env={"PATH": str(BIN), "PYTHONPATH": str(where), "HOME": str(where)})


def _scratch(tmp_path) -> Path:
    """The packages and pyproject.toml, copied: a tree to plant a bad import in."""
    for pkg in _root_packages():
        shutil.copytree(ROOT / pkg, tmp_path / pkg, ignore=shutil.ignore_patterns("__pycache__", "*.so"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    return tmp_path


def test_the_contracts_are_kept():
    run = _lint_imports(ROOT)
    assert run.returncode == 0, run.stdout + run.stderr
    assert run.stdout.rstrip().endswith(" 0 broken."), run.stdout


def test_a_back_arrow_is_rejected(tmp_path):
    """The arm's numerics importing the co-simulation engine: the layers contract names it."""
    tree = _scratch(tmp_path)
    arm = tree / "plant_models" / "arm.py"
    arm.write_text(arm.read_text() + "\nimport cosim.master  # planted\n")
    run = _lint_imports(tree)
    assert run.returncode != 0, run.stdout
    assert "plant_models.arm -> cosim.master" in run.stdout, run.stdout


def test_a_cycle_is_rejected(tmp_path):
    """Two modules of one package importing each other: the acyclic-siblings contract names it."""
    tree = _scratch(tmp_path)
    (tree / "ssp" / "ping.py").write_text("from . import pong  # noqa: F401\n")
    (tree / "ssp" / "pong.py").write_text("from . import ping  # noqa: F401\n")
    run = _lint_imports(tree)
    assert run.returncode != 0, run.stdout
    assert "No cycles are allowed in ssp" in run.stdout, run.stdout


def test_ruff_is_clean():
    run = subprocess.run([_tool("ruff"), "check", "--no-cache", "."], cwd=ROOT, capture_output=True, text=True)
    assert run.returncode == 0, run.stdout + run.stderr


def test_commit_subjects_since_the_rule():
    """Every commit since the rule (e9a3d75): a subject of at most 72 characters and a body
    (.ci/commit-subjects; a checkout without that history has nothing to check)."""
    if not (ROOT / ".git").exists():
        pytest.skip("no git history here (an unpacked archive): no commits to check")
    run = subprocess.run(["bash", str(ROOT / ".ci" / "commit-subjects")], cwd=ROOT, capture_output=True, text=True)
    assert run.returncode == 0, run.stdout + run.stderr
