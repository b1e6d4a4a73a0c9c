"""``nnhfc study`` (:mod:`experiments.study`, :mod:`experiments.study_report`): the same table wherever
and however the runs ran, resumable, bad specs refused in one line, the worst runs
replayable to the last bit."""

import csv
import json
import math
import os
import pickle
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from experiments.study import run_study
from experiments.study_report import spearman
from experiments.study_spec import MEASURED, load_spec
from experiments.study_table import read_table
from nnhfc.cli import main

#: a small study of the default (rigid) system: 4 samples x 2 grid points x 2 steps = 16 runs
SPEC = """
stop = 1.0
steps = [1e-3, 2e-3]
samples = 4
seed = 11

[set]
"ctrl.Kf" = 2.0

[vary]
"plant.m[1]" = {{uniform = [0.8, 1.2]}}
"plant.Fv" = {{loguniform = [0.1, 1.0]}}
"ctrl.weight_seed" = {{integers = [0, 50]}}
"plant.sensor_tau" = {{values = [0.01, 0.03]}}
{extra}
"""


def write_spec(folder, ssp, extra="", **replace):
    text = SPEC.format(extra=extra)
    for k, v in replace.items():
        text = "\n".join(f"{k} = {v}" if line.startswith(f"{k} =") else line for line in text.splitlines())
    path = Path(folder) / "study.toml"
    path.write_text(f'system = "{ssp}"\n' + text)
    return path


def table(out):
    """``runs.csv`` without the measured columns (wall time, real-time factor), as text cells
    (the bits)."""
    with open(Path(out) / "runs.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    keep = [i for i, c in enumerate(rows[0]) if c not in MEASURED]
    return [[r[i] for i in keep] for r in rows]


@pytest.fixture(scope="module")
def ssp(dist):
    return str(dist / "HybridForceControl.ssp")


@pytest.fixture(scope="module")
def spec_file(ssp, tmp_path_factory):
    return write_spec(tmp_path_factory.mktemp("spec"), ssp)


@pytest.fixture(scope="module")
def one_worker(spec_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("one") / "study"
    summary = run_study(load_spec(spec_file), out, workers=1, progress=False)
    return out, summary


# -- the spec and its samples ------------------------------------------------------------
def test_each_sample_has_its_own_stream(spec_file, tmp_path):
    """A sample's values do not depend on how many samples there are (one stream per
    sample from the seed), and the grid points of a sample share its draws."""
    small = load_spec(spec_file)
    big = load_spec(write_spec(tmp_path, small.system, samples=9))
    a, b = small.parameter_sets(), big.parameter_sets()
    assert a == b[:len(a)]
    assert len(a) == 4 * 2 and len(b) == 9 * 2
    for s in range(0, len(a), 2):            # the two sensor_tau points of one sample
        pair = a[s], a[s + 1]
        assert [p["plant.sensor_tau"] for p in pair] == [0.01, 0.03]
        assert all(pair[0][k] == pair[1][k] for k in ("plant.m[1]", "plant.Fv", "ctrl.weight_seed"))
    other = load_spec(write_spec(tmp_path, small.system, seed=12)).parameter_sets()
    assert all(x["plant.m[1]"] != y["plant.m[1]"] for x, y in zip(a, other))


def test_distributions_draw_what_they_say(tmp_path, ssp):
    """2000 samples: uniform mean within 4 standard errors of the midpoint (sd of U(a, b)
    is (b - a)/sqrt(12)); log-uniform's log mean likewise; integers inclusive of both ends."""
    path = tmp_path / "s.toml"
    path.write_text(f'system = "{ssp}"\nsamples = 2000\n[vary]\n"plant.m[1]" = {{uniform = [0.8, 1.2]}}\n'
                    '"plant.k_env" = {loguniform = [1e3, 1e5]}\n"ctrl.weight_seed" = {integers = [3, 5]}\n'
                    '"plant.g" = {normal = [9.8, 0.1]}\n')
    sets = load_spec(path).parameter_sets()
    m = np.array([s["plant.m[1]"] for s in sets])
    k = np.log10([s["plant.k_env"] for s in sets])
    g = np.array([s["plant.g"] for s in sets])
    seeds = {s["ctrl.weight_seed"] for s in sets}
    n = len(sets)
    assert m.min() >= 0.8 and m.max() < 1.2
    assert abs(m.mean() - 1.0) < 4 * (0.4 / math.sqrt(12)) / math.sqrt(n)
    assert k.min() >= 3 and k.max() < 5 and abs(k.mean() - 4.0) < 4 * (2 / math.sqrt(12)) / math.sqrt(n)
    assert abs(g.mean() - 9.8) < 4 * 0.1 / math.sqrt(n) and abs(g.std() - 0.1) < 0.01
    assert seeds == {3, 4, 5}
    assert all(isinstance(s["ctrl.weight_seed"], int) for s in sets)


BAD = [
    ("stpo = 1.0\n", "unknown entry 'stpo'"),
    ("stop = 1.0\nsteps = [3e-3]\n", "steps: step 0.003 s does not divide the stop time 1 s"),
    ("stop = 1.0\nsteps = []\n", "steps = []: must be a non-empty list"),
    ("stop = -1.0\n", "stop = -1.0: must be > 0"),
    ("samples = 3\n[vary]\n\"plant.m[1]\" = {uniform = [1.2, 0.8]}\n",
     "[vary] plant.m[1].uniform = [1.2, 0.8]: an empty range (lo must be < hi)"),
    ("[vary]\n\"plant.m[1]\" = {values = []}\n", "[vary] plant.m[1].values = []: an empty grid axis"),
    ("[vary]\n\"plant.m[1]\" = {gauss = [1, 2]}\n", "[vary] plant.m[1]: unknown distribution 'gauss'"),
    ("samples = 3\n[vary]\n\"plant.m[1]\" = {values = [1.0, 2.0]}\n",
     "samples = 3: [vary] has no random entry"),
    ("[vary]\n\"plant.mass\" = {values = [1.0, 2.0]}\n", "[vary] plant.mass: plant has no variable 'mass'"),
    ("[vary]\n\"arm.m[1]\" = {values = [1.0, 2.0]}\n", "[vary] arm.m[1]: names are COMPONENT.NAME"),
    ("[vary]\n\"plant.q[1]\" = {values = [1.0, 2.0]}\n", "[vary] plant.q[1]: not a parameter (output"),
    ("[vary]\n\"plant.m[1]\" = {values = [1.0, -2.0]}\n", "parameter set 1: plant.m[1] = -2.0: must be > 0"),
    # a bad [set] value is named alone (it was "parameter set 0" and all 11 values at 17 digits)
    ("[set]\n\"plant.Fv\" = -1\n\"plant.Fc\" = 0.1\n[vary]\n\"plant.m[1]\" = {uniform = [0.8, 1.2]}\n"
     "\"plant.m[2]\" = {uniform = [0.8, 1.2]}\n", "nnhfc: error: [set] plant.Fv = -1.0: must be >= 0"),
    ("stop = 1e9\n", "nnhfc: error: stop = 1e+09: a run at h = 0.001 s would take 1e+12 steps (at most "
     "1e+07 a run; split the study or make stop shorter)"),
    ("[vary]\n\"ctrl.Kff\" = {values = [1.0, 2.0]}\n",
     "nnhfc: error: [vary] ctrl.Kff: ctrl has no variable 'Kff' (did you mean 'Kf'?)"),
    ("[vary]\n\"plant.max_substep\" = {values = [1e-3, 0.0]}\n",
     "[vary] plant.max_substep (parameter set 1: 0.0): max_substep = 0.0: must be > 0"),
    ("[vary]\n\"plant.a[2]\" = {values = [1.0, 0.5]}\n", "the surface is out of reach of the last link"),
    ("[set]\n\"plant.m[1]\" = 1.0\n[vary]\n\"plant.m[1]\" = {values = [1.0, 2.0]}\n",
     "[set] and [vary] both name plant.m[1]"),
]


@pytest.mark.parametrize("axes, first_bad, message", [
    # a drawn value refused by itself: named once, as the parameter check prints it
    ('"plant.m[1]" = {uniform = [0.8, 1.2]}\n"plant.m[2]" = {uniform = [-3.0, 1.2]}\n', "plant.m[2]",
     "parameter set {s}: plant.m[2] = {v!r}: must be > 0"),
    # a check of several values together: the set's varied values, to 6 digits
    ('"plant.a[2]" = {uniform = [0.45, 0.58]}\n', "plant.a[2]",
     "parameter set {s} (plant.a[2] = {v:.6g}): "),
])
def test_a_bad_drawn_value_is_named_short(ssp, tmp_path, capsys, axes, first_bad, message):
    """The set that fails first is found here from the spec's own draws: the first with a
    mass <= 0; for a[2], every set (the wall at x = 1 is out of reach of the last link for
    every a[2] <= 0.58: "cos = 1.29" at 0.577)."""
    path = tmp_path / "bad.toml"
    path.write_text(f'system = "{ssp}"\nsamples = 20\n[vary]\n' + axes)
    spec = load_spec(path)
    s, values = next((s, v) for s, v in spec.iter_sets()
                     if first_bad != "plant.m[2]" or v[first_bad] <= 0)
    rc = main(["study", str(path), "--out", str(tmp_path / "out"), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1 and len(err) == 1, err
    assert err[0].startswith("nnhfc: error: " + message.format(s=s, v=values[first_bad])), err
    assert len(err[0]) < 200 and not (tmp_path / "out").exists()


@pytest.mark.parametrize("text, message", BAD, ids=[b[1][:40] for b in BAD])
def test_a_bad_spec_is_one_line_before_anything_runs(ssp, tmp_path, capsys, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(f'system = "{ssp}"\n' + text)
    out = tmp_path / "out"
    rc = main(["study", str(path), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1
    assert len(err) == 1 and err[0].startswith("nnhfc: error: ") and message in err[0], err
    assert not out.exists()                   # nothing ran, nothing written


def test_a_study_folder_is_not_overwritten(one_worker, spec_file, capsys):
    out, _ = one_worker
    before = (out / "runs.csv").read_bytes()
    assert main(["study", str(spec_file), "--out", str(out), "--quiet"]) == 1
    assert "holds a study already: --resume finishes it" in capsys.readouterr().err
    assert (out / "runs.csv").read_bytes() == before
    other = write_spec(out.parent, load_spec(spec_file).system, seed=99)
    assert main(["study", str(other), "--out", str(out), "--quiet", "--resume"]) == 1
    assert "is another study (its seed differs); choose another --out" in capsys.readouterr().err
    assert (out / "runs.csv").read_bytes() == before


# -- the same table wherever it ran ---------------------------------------------------------
def test_one_worker_table_and_reuse(one_worker):
    """Every run is there, in order; one worker loaded each FMU once and reset it for
    the other 15 runs."""
    out, summary = one_worker
    rows = read_table(out / "runs.csv")
    assert [r["run"] for r in rows] == list(range(16))
    assert {r["outcome"] for r in rows} == {"ok"}
    assert [r["h"] for r in rows[:2]] == [1e-3, 2e-3] and [r["steps"] for r in rows[:2]] == [1000, 500]
    ex = summary["execution"]
    assert (ex["loaded"], ex["reused"]) == (2, 2 * 15)


def test_two_workers_same_table(one_worker, spec_file, tmp_path):
    out1, _ = one_worker
    run_study(load_spec(spec_file), tmp_path / "two", workers=2, progress=False)
    assert table(tmp_path / "two") == table(out1)


def test_batches_of_runs_give_the_table_and_figures_of_one_run_a_task(one_worker, spec_file, tmp_path,
                                                                     monkeypatch):
    """Tasks that carry batches of parameter sets (sized from the runs' cost; here forced
    large: a target of 100 s a task, so that only the spread over the workers bounds them)
    give the table of one run a task (a target of 0), cell for cell, and the same figures
    of the summary; and the batches were batches (fewer tasks than runs)."""
    import experiments.study as study
    out1, summary1 = one_worker
    sizes = []
    original = study.Batcher.next

    def counted(self):
        batch = original(self)
        if batch is not None:
            sizes.append(len(batch))
        return batch

    monkeypatch.setattr(study.Batcher, "next", counted)
    runs = {}
    for name, target in (("single", 0.0), ("batched", 100.0)):
        monkeypatch.setitem(study.BATCH_S, "local", target)
        sizes.clear()
        runs[name] = run_study(load_spec(spec_file), tmp_path / name, workers=2, progress=False), list(sizes)
    assert runs["single"][1] == [1] * 16
    assert max(runs["batched"][1]) > 1 and sum(runs["batched"][1]) == 16
    assert table(tmp_path / "single") == table(tmp_path / "batched") == table(out1)
    for name in runs:
        assert runs[name][0]["per_step"] == summary1["per_step"]


def test_summary_is_computed_from_the_table(one_worker):
    """Quantiles against numpy on the table's column, rank correlations against scipy's
    spearmanr, shares against counts."""
    from scipy.stats import spearmanr
    out, summary = one_worker
    rows = read_table(out / "runs.csv")
    assert json.loads((out / "summary.json").read_text())["per_step"] == summary["per_step"]
    for e in summary["per_step"]:
        sel = [r for r in rows if r["h"] == e["h"]]
        x = np.array([r["max_abs_e"] for r in sel])
        assert e["quantiles"]["max_abs_e"]["p90"] == np.percentile(x, 90)
        assert e["quantiles"]["max_abs_e"]["max"] == x.max()
        assert e["counts"]["ok"] == len(sel) and e["shares"]["ok"] == 1.0
        for d in e["sensitivity"]["max_abs_e"]:
            ref = spearmanr([r[d["parameter"]] for r in sel], x).statistic
            assert d["rho"] == pytest.approx(ref, abs=1e-12)
        rhos = [abs(d["rho"]) for d in e["sensitivity"]["max_abs_e"]]
        assert rhos == sorted(rhos, reverse=True)
        # the tip mass moves the tracking error most: the network has to learn more of it
        assert e["sensitivity"]["max_abs_e"][0]["parameter"] == "plant.m[1]"
    report = (out / "report.md").read_text()
    first = summary["per_step"][0]["quantiles"]["max_abs_e"]
    assert f"| max_abs_e | {first['p50']:.4g} | {first['p90']:.4g} |" in report


def test_spearman_matches_scipy_with_ties():
    from scipy.stats import spearmanr
    rng = np.random.default_rng(3)
    x = rng.integers(0, 5, 40)
    y = x + rng.normal(0, 2, 40)
    assert spearman(x, y) == pytest.approx(spearmanr(x, y).statistic, abs=1e-12)
    assert math.isnan(spearman([1, 1, 1], [1, 2, 3]))


def test_the_worst_run_replays_to_the_last_bit(one_worker, tmp_path, monkeypatch):
    """The report's command for the worst run, run by ``nnhfc run`` with fresh FMU
    instances, writes the row's figures exactly (the study's instances were reset ones)."""
    out, summary = one_worker
    worst = summary["worst"][0]
    assert worst["why"].startswith("largest max_abs_e")
    row = next(r for r in read_table(out / "runs.csv") if r["run"] == worst["run"])
    monkeypatch.chdir(tmp_path)
    argv = shlex.split(worst["command"])
    assert argv[:2] == ["nnhfc", "run"]
    assert main(argv[1:]) == 0
    figs = json.loads((tmp_path / f"run_{worst['run']}.json").read_text())
    for name in ("max_abs_e", "rms_e", "rms_lambda_err", "rms_lambda_err_measured", "max_abs_tau",
                 "rms_tau", "W_norm_final", "W_norm_max", "V_norm_final", "V_norm_max", "steps"):
        assert figs[name] == row[name], name


# -- interrupted and resumed ---------------------------------------------------------------
def _rows_in(path):
    try:
        return max(0, len(path.read_text().splitlines()) - 1)
    except FileNotFoundError:
        return 0


@pytest.fixture(scope="module")
def slow_study(ssp, tmp_path_factory):
    """The spec with runs of 5 s instead of 1 s (about 0.15 s a run, 2.5 s in all), and its
    uninterrupted table: with 1 s runs a loaded machine finished all 16 between the third row
    and the signal (the run then has nothing to resume)."""
    folder = tmp_path_factory.mktemp("slow")
    spec = write_spec(folder, ssp, stop="5.0")
    out = folder / "study"
    run_study(load_spec(spec), out, workers=1, progress=False)
    return spec, out


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_interrupted_and_resumed_gives_the_same_table(slow_study, tmp_path, sig, code):
    spec_file, out1 = slow_study
    out = tmp_path / "int"
    cmd = [sys.executable, "-m", "nnhfc.cli", "study", str(spec_file), "--out", str(out), "--workers", "1"]
    # Ctrl-C as a terminal delivers it, whatever this process inherited: a shell starts a
    # background job (`pytest ... &`, `nohup`) with SIGINT ignored, its children inherit that,
    # and Python then installs no KeyboardInterrupt handler (the study ran to its end, rc 0)
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 120
    while _rows_in(out / "runs.csv") < 3 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == code, err
    kept = _rows_in(out / "runs.csv")
    assert 3 <= kept < 16, err
    line = [x for x in err.splitlines() if "resume with:" in x]
    assert line and f"runs done, kept in {out / 'runs.csv'}" in line[0]
    resume = shlex.split(line[0].split("resume with: ", 1)[1])
    assert resume[-1] == "--resume"
    assert main(resume[1:] + ["--quiet"]) == 0
    assert table(out) == table(out1)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["execution"]["runs_this_session"] == 16 - kept


def test_a_row_cut_short_is_run_again(one_worker, spec_file, tmp_path):
    """A kill mid-write leaves a partial last line: --resume drops it and runs that run again."""
    out1, _ = one_worker
    out = tmp_path / "cut"
    out.mkdir()
    (out / "study.json").write_text((out1 / "study.json").read_text())
    lines = (out1 / "runs.csv").read_text().splitlines(keepends=True)
    (out / "runs.csv").write_text("".join(lines[:6]) + lines[6][:25])
    summary = run_study(load_spec(spec_file), out, workers=1, resume=True, progress=False)
    assert summary["execution"]["runs_this_session"] == 16 - 5
    assert table(out) == table(out1)


# -- on a Dask cluster of separate processes -------------------------------------------------
@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    pytest.importorskip("distributed")
    folder = tmp_path_factory.mktemp("dask")
    sched_file = folder / "scheduler.json"
    env = dict(os.environ, DASK_DISTRIBUTED__WORKER__DAEMON="False")
    procs = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                               "--port", "0", "--no-dashboard", "--scheduler-file", str(sched_file)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)]
    deadline = time.monotonic() + 60
    while not sched_file.exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    address = json.loads(sched_file.read_text())["address"]

    def worker():
        p = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1",
                              "--no-nanny", "--no-dashboard", "--host", "127.0.0.1"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
        procs.append(p)
        return p

    workers = [worker(), worker()]
    from distributed import Client
    client = Client(address, timeout=60)
    client.wait_for_workers(2, timeout=60)
    yield {"address": address, "client": client, "workers": workers, "add_worker": worker}
    client.close()
    for p in reversed(procs):           # the workers first, each gone before the scheduler goes
        p.terminate()                    # (a worker whose scheduler went first hung in its shutdown)
        try:
            p.wait(20)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def test_on_dask_the_same_table_and_the_ssp_sent_once(cluster, one_worker, spec_file, tmp_path):
    out1, _ = one_worker
    out = tmp_path / "dask"
    assert main(["study", str(spec_file), "--out", str(out), "--dask", cluster["address"], "--quiet"]) == 0
    assert table(out) == table(out1)
    summary = json.loads((out / "summary.json").read_text())
    ex = summary["execution"]
    assert ex["ran_on"] == f"dask {cluster['address']}"
    assert len(ex["workers"]) == 2                       # both worker processes ran runs
    assert ex["loaded"] <= 2 * 2 and ex["reused"] == 2 * 16 - ex["loaded"]
    # the tasks carry the SSP as a reference to the data scattered once per worker, not its bytes
    from experiments.study import _tasks
    spec = load_spec(spec_file)
    task = next(_tasks(spec, {0}))
    assert len(pickle.dumps(task)) < 2000 < os.path.getsize(spec.system)


def test_a_worker_killed_mid_study_costs_only_its_runs(cluster, one_worker, spec_file, tmp_path):
    """SIGKILL to one of the two worker processes while runs are in flight: the scheduler
    runs them again on the other, and the table is the same."""
    import threading
    out1, _ = one_worker
    out = tmp_path / "killed"
    victim = cluster["workers"][0]
    killed = {}

    def kill_when_started():
        deadline = time.monotonic() + 120
        while _rows_in(out / "runs.csv") < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        victim.send_signal(signal.SIGKILL)
        killed["at_rows"] = _rows_in(out / "runs.csv")

    t = threading.Thread(target=kill_when_started)
    t.start()
    try:
        run_study(load_spec(spec_file), out, dask=cluster["client"], progress=False)
    finally:
        t.join()
    assert victim.wait(10) == -signal.SIGKILL
    assert killed["at_rows"] < 16                # it died mid-study
    assert table(out) == table(out1)
    cluster["workers"][0] = cluster["add_worker"]()  # for any later test


def test_reference_errors_are_the_sweeps(ssp, tmp_path):
    """``reference = true``: each run's error against its parameter set's monolithic
    reference, on the steps' common grid, is what ``nnhfc sweep`` computes for the same
    settings (the same reference, grid and difference: to the last bit)."""
    from experiments.sweep import sweep
    path = tmp_path / "ref.toml"
    path.write_text(f'system = "{ssp}"\nstop = 0.5\nsteps = [1e-3, 2e-3]\nreference = true\n'
                    '[vary]\n"ctrl.Kf" = {values = [2.0, 5.0]}\n')
    run_study(load_spec(path), tmp_path / "out", workers=2, progress=False)
    rows = read_table(tmp_path / "out" / "runs.csv")
    assert len(rows) == 4
    for kf in (2.0, 5.0):
        swept = sweep(ssp, settings={"ctrl.Kf": kf}, steps=[1e-3, 2e-3], stop=0.5, bisect=False,
                      progress=False, workers=2)
        for s in swept["steps"]:
            row = next(r for r in rows if r["ctrl.Kf"] == kf and r["h"] == s["h"])
            for key in ("max_err_q1", "rms_err_q1", "max_err_lambda", "rms_err_lambda"):
                assert row[key] == s[key], (kf, s["h"], key)
    # first order in h: the 2 ms error about twice the 1 ms one (the sweep's order test holds
    # it to 0.8-1.2 over longer runs; here 0.5 s)
    r1, r2 = (next(r for r in rows if r["ctrl.Kf"] == 2.0 and r["h"] == h) for h in (1e-3, 2e-3))
    assert 1.5 < r2["max_err_q1"] / r1["max_err_q1"] < 2.5


def test_the_example_spec_is_valid_for_the_built_system(ssp):
    """examples/study.toml (the README's): 16 samples x 3 steps; every one of its parameter
    sets passes the check the FMUs' initialization applies (the wall at x = 1.0 is in
    reach of every arm of its ranges)."""
    from experiments.study_spec import check_spec
    from ssp.ssd import open_system
    from tests.conftest import ROOT
    spec = load_spec(ROOT / "examples" / "study.toml", system=ssp)
    assert (spec.n_sets(), len(spec.steps), spec.n_runs()) == (16, 3, 48)
    assert len(spec.axes) == 10 and all(a.random for a in spec.axes)
    with open_system(spec.system) as ssd:
        check_spec(spec, ssd)


def test_outcomes_unstable_and_failed_and_their_replays(ssp, tmp_path, monkeypatch, capsys):
    """K_f = 30 has a predicted limit of 1.33 ms (experiments.stability): ok at 1 ms, unstable at
    2 ms, with the time and the signal; a weights file that does not exist fails every run
    of its parameter set with the controller FMU's message. The prediction table counts
    them; the unstable run's replay stops with the same message."""
    path = tmp_path / "o.toml"
    path.write_text(f'system = "{ssp}"\nstop = 1.0\nsteps = [1e-3, 2e-3]\n[vary]\n'
                    '"ctrl.Kf" = {values = [2.0, 30.0]}\n'
                    '"ctrl.weights_file" = {values = ["", "/nonexistent/w.npz"]}\n')
    summary = run_study(load_spec(path), tmp_path / "out", workers=2, progress=False)
    rows = read_table(tmp_path / "out" / "runs.csv")
    by = {(r["ctrl.Kf"], r["ctrl.weights_file"] or "", r["h"]): r for r in rows}
    assert {k: r["outcome"] for k, r in by.items()} == {
        (2.0, "", 1e-3): "ok", (2.0, "", 2e-3): "ok", (30.0, "", 1e-3): "ok", (30.0, "", 2e-3): "unstable",
        **{(kf, "/nonexistent/w.npz", h): "failed" for kf in (2.0, 30.0) for h in (1e-3, 2e-3)}}
    bad = by[(30.0, "", 2e-3)]
    assert 0 < bad["unstable_t"] <= 1.0 and bad["unstable_signal"]
    assert f"{bad['unstable_t']:.6g} s" in bad["message"]
    assert by[(30.0, "", 1e-3)]["predicted_limit_s"] == pytest.approx(1.3338e-3, rel=1e-3)
    failed = by[(2.0, "/nonexistent/w.npz", 1e-3)]
    assert "/nonexistent/w.npz" in failed["message"] and failed["max_abs_e"] is None
    step2 = next(e for e in summary["per_step"] if e["h"] == 2e-3)
    assert step2["counts"] == {"ok": 1, "unstable": 1, "failed": 2}
    assert step2["prediction"] == {"predicted_unstable": 2, "unstable_of_predicted_unstable": 1,
                                   "predicted_stable": 2, "unstable_of_predicted_stable": 0}
    worst = next(w for w in summary["worst"] if w["outcome"] == "unstable")
    assert worst["run"] == bad["run"]
    monkeypatch.chdir(tmp_path)
    capsys.readouterr()
    rc = main(shlex.split(worst["command"])[1:])
    if bad["message"].startswith("diverged"):     # the same line, and the rows its CSV kept
        err = capsys.readouterr().err.strip()
        assert rc == 1 and err.startswith(f"nnhfc: error: {bad['message']} (run_{bad['run']}.csv has the "), err
    else:                     # contact lost: nnhfc run finishes, with the row's figures
        assert rc == 0
        figs = json.loads((tmp_path / f"run_{bad['run']}.json").read_text())
        assert figs["max_abs_e"] == bad["max_abs_e"]
    for name in ("distributions", "sensitivity", "outcome_map"):
        assert name not in summary["plots"] or (tmp_path / "out" / summary["plots"][name]).stat().st_size > 1000
    assert (tmp_path / "out" / "outcome_map.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_workers_leave_nothing_in_the_temporary_folder(spec_file, tmp_path):
    """A study on 2 local workers, in a process with a temporary folder of its own: once it
    is over, no extracted SSP (``nnhfc_ssp_*``) or FMU (``nnhfc_fmu_*``) is left there.
    Each worker opens the system and keeps its instances for all its runs; ``atexit``
    never ran in a pool's worker, so each left its folders (two of each a study)."""
    import shutil
    import tempfile

    # a short path: the fork server's socket lives in TMPDIR, and a pytest folder under
    # xdist made it longer than AF_UNIX allows (108 bytes)
    scratch = Path(tempfile.mkdtemp(prefix="nnhfc_t", dir="/tmp"))
    try:
        _study_in(scratch, spec_file, tmp_path)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def _study_in(scratch, spec_file, tmp_path):
    r = subprocess.run([sys.executable, "-m", "nnhfc.cli", "study", str(spec_file), "--workers", "2",
                        "--out", str(tmp_path / "study")], capture_output=True, text=True, timeout=600,
                       env={**os.environ, "TMPDIR": str(scratch)})
    assert r.returncode == 0, r.stderr[-2000:]
    assert (tmp_path / "study" / "runs.csv").is_file()
    left = sorted(p.name for p in scratch.iterdir() if p.name.startswith("nnhfc_"))
    assert left == [], left
