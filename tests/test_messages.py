"""Every refusal of the command line is one line that names the value, the path or the file,
before anything runs or is written (issue 29): asserted exactly."""

import subprocess
import sys

import pytest

from tests.conftest import ROOT

SSP_NAME = "HybridForceControl.ssp"


def cli(*args, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "nnhfc.cli", *args], capture_output=True, text=True,
                          cwd=cwd, timeout=600)


def refused(r, line):
    assert (r.returncode, r.stderr) == (1, f"nnhfc: error: {line}\n"), r.stderr
    return r


@pytest.fixture(scope="module")
def ssp(dist):
    return dist / SSP_NAME


@pytest.mark.parametrize("option", ["--out", "--json"])
def test_an_output_on_a_full_device_is_refused_before_the_run(ssp, tmp_path, option):
    """``/dev/full`` takes no byte: an empty write says so before the FMUs load, and the
    other file is not written (the CSV was written whole, then the JSON failed)."""
    other = tmp_path / "other.csv"
    args = ["run", str(ssp), "--stop", "0.1", "--quiet"]
    args += ["--out", "/dev/full"] if option == "--out" else ["--out", str(other), "--json", "/dev/full"]
    r = refused(cli(*args), f"{option} /dev/full: cannot write (No space left on device)")
    assert r.stdout == "" and not other.exists()


def test_build_into_a_folder_that_cannot_be_made(tmp_path):
    refused(cli("build", "--out", "/proc/nope"),
            "--out /proc/nope: cannot make the folder (No such file or directory)")


@pytest.mark.parametrize("command", ["run", "sweep", "compare"])
def test_the_default_system_missing_says_to_build_first(tmp_path, command):
    """A newcomer's first mistake: ``nnhfc run`` in a folder with no ``dist/``."""
    refused(cli(command, cwd=tmp_path),
            "dist/HybridForceControl.ssp: no such file: run `nnhfc build` first (it writes dist/)")
    assert list(tmp_path.iterdir()) == []          # no output folder, no CSV


def test_a_study_of_the_default_system_missing_says_to_build_first(tmp_path):
    (tmp_path / "s.toml").write_text("stop = 1.0\n")
    r = refused(cli("study", "s.toml", cwd=tmp_path),
                "system: dist/HybridForceControl.ssp: no such file: run `nnhfc build` first (it writes dist/)")
    assert r.stdout == "" and sorted(p.name for p in tmp_path.iterdir()) == ["s.toml"]


@pytest.mark.parametrize("command", ["run", "reference"])
def test_an_unknown_set_name_is_worded_alike_with_the_near_name(ssp, tmp_path, command):
    args = [command] + ([str(ssp)] if command == "run" else []) + [
        "--set", "ctrl.Kff=1", "--stop", "0.1", "--out", str(tmp_path / "x.csv")]
    refused(cli(*args), "ctrl has no variable 'Kff' (did you mean 'Kf'?)")
    assert not (tmp_path / "x.csv").exists()


def test_a_refused_parameter_names_the_instance_once(ssp, tmp_path):
    """The FMU's own message starts with its instance name; the master's line does already."""
    refused(cli("run", str(ssp), "--set", "plant.m[1]=-1", "--stop", "0.1", "--out", str(tmp_path / "x.csv")),
            "plant: fmi2ExitInitializationMode at t = 0 failed (ERROR): plant.m[1] = -1.0: must be > 0")


@pytest.mark.parametrize("command", ["sweep", "compare"])
def test_a_bad_setting_leaves_no_folder_and_no_progress_line(ssp, tmp_path, command):
    out = tmp_path / "out"
    refused(cli(command, str(ssp), "--set", "plant.m[1]=-1", "--stop", "0.1", "--out", str(out)),
            "plant.m[1] = -1.0: must be > 0")
    assert not out.exists()


@pytest.mark.parametrize("content, line", [
    (b"\x93\x01binary\x00", "{path}: not TOML (byte 0x93 at offset 0 is not UTF-8 text)"),
    ("stop = 1.0\n".encode("utf-16"), "{path}: not TOML (UTF-16 text; TOML is UTF-8)"),
    ("stop = 1.0\n".encode("utf-16-le"), "{path}: not TOML (UTF-16 text; TOML is UTF-8)"),
    (None, "{path}: is a folder, not a TOML file"),
])
def test_a_spec_that_is_not_toml_text_is_named(tmp_path, content, line):
    path = tmp_path / "spec.toml"
    if content is None:
        path.mkdir()
    else:
        path.write_bytes(content)
    r = refused(cli("study", str(path), "--out", str(tmp_path / "out")), line.format(path=path))
    assert r.stdout == "" and not (tmp_path / "out").exists()


def test_a_study_refused_prints_no_plan(ssp, tmp_path):
    """The plan line comes once the spec and the system are checked: a refused value
    prints nothing on stdout."""
    path = tmp_path / "s.toml"
    path.write_text(f'system = "{ssp}"\n[set]\n"plant.Fv" = -1\n')
    r = refused(cli("study", str(path), "--out", str(tmp_path / "out")), "[set] plant.Fv = -1.0: must be >= 0")
    assert r.stdout == "" and not (tmp_path / "out").exists()


@pytest.mark.parametrize("stop, interval", [("1e9", None), ("1e5", "0.01")])
def test_a_reference_too_long_to_hold_is_refused_before_it_allocates(tmp_path, stop, interval):
    """``nnhfc reference --stop 1e9`` ended in numpy's traceback ("Unable to allocate 7.28
    TiB"), ``--stop 1e6`` in numba's MemoryError: now one line with the samples, the values
    a sample holds (the closed loop's states and its signals) and their size, against the
    bound (:data:`cosim.observers.MAX_TABLE_BYTES`), and no file written."""
    from cosim.observers import MAX_TABLE_BYTES
    from experiments.reference import MonolithicSystem
    from experiments.scenarios import make_scenario

    system = MonolithicSystem(make_scenario("default"))
    columns = len(system.initial_state()) + len(system.signal_names())
    h = float(interval or 1e-3)
    rows = round(float(stop) / h) + 1
    need = rows * columns * 8
    size = f"{need / 2 ** 40:.3g} TiB" if need >= 2 ** 40 else f"{need / 2 ** 30:.3g} GiB"
    out = tmp_path / "ref.csv"
    r = cli("reference", "--stop", stop, *(["--output-interval", interval] if interval else []),
            "--out", str(out))
    refused(r, f"stop = {float(stop):g} s at output interval {h:g} s: the {rows} samples of {columns} "
               f"values would take {size} in memory (at most {MAX_TABLE_BYTES / 2 ** 30:g} GiB: a reference "
               "is kept whole); a longer output interval or a shorter stop")
    assert not out.exists() and r.stdout == ""


def test_a_sweep_whose_reference_cannot_fit_is_refused_before_it_runs(ssp, tmp_path):
    """``nnhfc sweep --stop 1e7`` ran its steps (for days: the reference, refused in its
    worker, came only after them): now one line before any run, naming the grid the steps
    are compared on and the reference's size there, and no output folder."""
    from cosim.observers import MAX_TABLE_BYTES
    from experiments.reference import MonolithicSystem
    from experiments.scenarios import make_scenario
    from experiments.sweep import DEFAULT_STEPS, common_grid

    every = common_grid(sorted(DEFAULT_STEPS), 1e7)
    system = MonolithicSystem(make_scenario("default"))
    columns = len(system.initial_state()) + len(system.signal_names())
    rows = round(1e7 / every) + 1
    out = tmp_path / "sw"
    r = cli("sweep", str(ssp), "--stop", "1e7", "--out", str(out))
    refused(r, f"--stop 1e+07: the reference on the {every:g} s grid the steps are compared on would "
               f"hold {rows} samples of {columns} values, {rows * columns * 8 / 2 ** 30:.3g} GiB (at most "
               f"{MAX_TABLE_BYTES / 2 ** 30:g} GiB); a shorter stop")
    assert not out.exists() and r.stdout == ""
