"""nnhfc.cli: the command line lists every command and fails in one line."""

import json
import subprocess
import sys

import pytest

from cosim.results import Results
from nnhfc.cli import main


def run(*args):
    return subprocess.run([sys.executable, "-m", "nnhfc.cli", *args], capture_output=True, text=True)


def test_help_lists_every_command_of_the_interface():
    """The commands argparse offers are exactly the README's tour table's, and each
    command's --help offers every option that row of the table names (the old test looked
    for words the help text contains anyway)."""
    import re

    from tests.conftest import ROOT
    out = run("--help")
    assert out.returncode == 0
    # the command list: one indented word per line under "COMMAND"
    listing = out.stdout.split("COMMAND\n", 1)[1].split("\noptions:", 1)[0]
    offered = set(re.findall(r"^    (\w+)", listing, re.M))
    readme = (ROOT / "README.md").read_text()
    rows = re.findall(r"^\| `nnhfc (\w+)([^`]*)` \|", readme, re.M)
    assert offered == {cmd for cmd, _ in rows} == {"build", "run", "reference", "sweep", "compare", "study"}
    for cmd, usage in rows:
        helptext = run(cmd, "--help").stdout
        for option in re.findall(r"--[a-z][a-z-]*", usage):
            assert option in helptext, (cmd, option)


@pytest.mark.parametrize("args, message", [
    (["reference", "--set", "ctrl.Kf=-1"], "ctrl.Kf = -1.0: must be >= 0"),
    (["reference", "--set", "ctrl.Kx=1"], "ctrl has no variable 'Kx'"),
    (["reference", "--set", "ctrl.weight_seed=-1"], "ctrl.weight_seed = -1: must be >= 0"),
    (["reference", "--rtol", "-1"], "--rtol -1.0: must be > 0"),
    (["reference", "--stop", "0.1", "--method", "FOO"],
     "method = 'FOO': must be one of auto, LSODA, DOP853, RK45, RK23, Radau, BDF"),
    (["sweep", "--workers", "0"], "--workers 0: must be > 0"),
    (["reference", "--stop", "1", "--out", "/nonexistent-folder/ref.csv"], "--out /nonexistent-folder/ref.csv: no folder"),
    (["reference", "--set", "plant.q1_start=1.5"], "out of reach"),
    (["reference", "--stop", "-2"], "--stop -2.0: must be > 0"),
    (["reference", "--scenario", "moon"], "scenario 'moon' is unknown"),
])
def test_bad_input_exits_nonzero_with_one_line(args, message):
    out = run(*args)
    assert out.returncode != 0
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], out.stderr


def test_reference_command_writes_csv_and_json(tmp_path, capsys):
    csv, js = tmp_path / "ref.csv", tmp_path / "ref.json"
    rc = main(["reference", "--stop", "0.5", "--output-interval", "0.01", "--out", str(csv),
               "--json", str(js), "--set", "plant.sensor_tau=0"])
    assert rc == 0
    res = Results.from_csv(csv)
    assert res.time[-1] == pytest.approx(0.5)
    assert len(res.time) == 51
    figs = json.loads(js.read_text())
    assert figs["max_abs_e"] == pytest.approx(max(abs(res["e[1]"][res.time >= 0.25 - 1e-9])), rel=1e-12)
    assert "max_abs_e" in capsys.readouterr().out


@pytest.mark.parametrize("sets, warned", [
    (["plant.k_env=1e4", "plant.d_env=100"],
     ["plant.k_env has no effect: it acts only when plant.contact = 'compliant' (it is 'rigid')",
      "plant.d_env has no effect: it acts only when plant.contact = 'compliant' (it is 'rigid')"]),
    (["plant.contact=compliant", "plant.k_env=1e4"], []),
    (["ctrl.mode=computed_torque", "ctrl.F_gain=5"],
     ["ctrl.F_gain has no effect: it acts only when ctrl.mode = 'nn' (it is 'computed_torque')"]),
    (["plant.circle_R=0.5"], ["plant.circle_R has no effect: it acts only when plant.surface = 'circle' (it is 'wall')"]),
])
def test_a_setting_that_changes_nothing_is_warned_about(tmp_path, capsys, sets, warned):
    """The compliant-wall figures need plant.contact=compliant; k_env and d_env alone
    changed nothing, silently."""
    args = ["reference", "--stop", "0.01", "--out", str(tmp_path / "r.csv")]
    for item in sets:
        args += ["--set", item]
    assert main(args) == 0
    err = capsys.readouterr().err
    got = [line for line in err.splitlines() if line.startswith("nnhfc: warning: ")]
    assert got == [f"nnhfc: warning: {w}" for w in warned], err


@pytest.mark.slow
def test_build_fmi3_counts_its_parts_right_and_says_fmi3(dist3):
    """``nnhfc build --fmi 3``'s progress (plain lines off a terminal; that of the run's
    shared FMI 3.0 build): parts 1..N in order, N the parts there are (it ended at "12/11
    done"), the kernels once (they were announced three times), and every FMU's line saying
    FMI 3.0."""
    import re

    from tests.conftest import build_log

    lines = build_log(dist3).read_text().splitlines()
    parts = [re.fullmatch(r"  build \(FMI 3\.0\) \[(\d+)/(\d+)\]: (.*)", line) for line in lines]
    assert all(parts), lines
    assert [int(m.group(1)) for m in parts] == list(range(1, len(parts) + 1))
    assert {int(m.group(2)) for m in parts} == {len(parts)}
    what = [m.group(3) for m in parts]
    assert sum("kernels" in w for w in what) == 1
    fmus = [w for w in what if ".fmu (" in w and "System" not in w]
    # the top pair, the SSP's three-joint pair, the container's scalar pair
    assert len(fmus) == 6 and all("FMI 3.0" in w for w in fmus), what


def test_run_freezes_the_collector_only_in_a_process_of_its_own(dist, tmp_path, capsys):
    """``nnhfc run`` as the process's command (the console script) hands its objects to
    ``gc.freeze`` before the interpreter's shutdown, whose collections took 24 ms of the
    command; run through :func:`main` with arguments (a test, a notebook) it leaves the
    caller's collector alone. Either way the CSV has every row and ``--json`` every figure."""
    import gc

    ssp = str(dist / "HybridForceControl.ssp")
    frozen = gc.get_freeze_count()
    assert main(["run", ssp, "--stop", "0.05", "--quiet", "--out", str(tmp_path / "a.csv")]) == 0
    assert gc.get_freeze_count() == frozen
    capsys.readouterr()
    probe = ("import gc, sys; from nnhfc.cli import main; rc = main(); "
             "print('frozen', gc.get_freeze_count() > 0, file=sys.stderr); sys.exit(rc)")
    out = subprocess.run([sys.executable, "-c", probe, "run", ssp, "--stop", "0.05", "--quiet",
                          "--out", str(tmp_path / "b.csv"), "--json", str(tmp_path / "b.json")],
                         capture_output=True, text=True)
    assert out.returncode == 0 and "frozen True" in out.stderr, out.stderr
    assert (tmp_path / "b.csv").read_bytes() == (tmp_path / "a.csv").read_bytes()
    assert len((tmp_path / "b.csv").read_text().splitlines()) == 1 + 51
    assert json.loads((tmp_path / "b.json").read_text())["steps"] == 50
