"""experiments.sweep and nnhfc sweep: convergence order, errors, stability limits observed and predicted."""

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from experiments.sweep import find_limit, scenario_from_system, sweep
from ssp.package import SSP_NAME


@pytest.fixture(scope="module")
def ssp(dist):
    return str(dist / SSP_NAME)


@pytest.mark.slow
def test_default_scenario_converges_first_order(ssp):
    res = sweep(ssp, steps=[5e-4, 1e-3, 2e-3, 5e-3], stop=2.0, bisect=False, progress=False)
    rows = {r["h"]: r for r in res["steps"]}
    assert not any(r["diverged"] for r in rows.values())
    # The coupling error is e(h) = C1 h + C2 h^2 + ...: between h and rho h the observed order
    # is p = 1 + (C2/C1) h (rho - 1) / ln(rho) + ... A first-order coupling means the second
    # term is small: |p - 1| <= 0.02 bounds C2 h / C1 by about 1.3 % at the largest steps
    # (2 and 5 ms; measured p - 1 = 0.001-0.006). The old 0.8-1.2 let a 20 % mixture pass.
    for order in res["observed_order_q1"]:
        assert abs(order - 1) <= 0.02, res["observed_order_q1"]
    assert rows[1e-3]["max_err_q1"] < 1e-3
    # Richardson's estimate from the neighbour alone neglects the same C2 h^2 term: its
    # relative error is of the order C2 h / C1, under 1 % by the bound above (measured
    # 0.4-0.5 %; the old 20 % could not fail)
    for h in (5e-4, 1e-3, 2e-3):
        assert rows[h]["richardson_err_q1"] == pytest.approx(rows[h]["max_err_q1"], rel=0.01)


def test_scenario_from_system_reads_bindings_and_sensing(ssp):
    sc, ideal = scenario_from_system(ssp, "IdealSensing")
    assert ideal and sc.plant.sensor_tau == 0.0 and sc.ctrl.Kf == 10.0
    sc, ideal = scenario_from_system(ssp, "CompliantWall", {"plant.k_env": "2e4"})
    assert not ideal and sc.plant.contact == "compliant" and sc.plant.k_env == 2e4
    sc, _ = scenario_from_system(ssp, "ThreeLinkWall")
    assert sc.n == 3 and sc.plant.wall_x == 1.6


@pytest.mark.slow
@pytest.mark.parametrize("variant, settings", [
    (None, {}), ("CompliantWall", {}),
    ("CompliantWall", {"plant.k_env": "1e5", "plant.d_env": repr(100 * math.sqrt(10.0))}),   # docs/sweeps.md
])
def test_predicted_limit_within_15_percent_of_observed(ssp, variant, settings):
    """The prediction is the sampled-data force loop alone (docs/theory.md, "Stability of
    the coupled force loop"): it leaves out the tangential dynamics' coupling into the
    force, which the compliant wall makes larger. Measured 2 % (rigid) and 8 %
    (compliant); the model error is held to 15 % (a factor 1.5 could not fail)."""
    from experiments.stability import force_loop_for, stability_limit
    sc, ideal = scenario_from_system(ssp, variant, settings)
    predicted = stability_limit(force_loop_for(sc, ideal))
    lo, hi = find_limit(ssp, variant, settings, 0.01, 3.0, {})
    observed = math.sqrt(lo * hi)
    assert predicted / observed == pytest.approx(1.0, rel=0.15), (predicted, lo, hi)


@pytest.mark.slow
def test_delay_coupled_ideal_sensing_unstable_for_Kf_above_one_at_every_step(ssp):
    res = sweep(ssp, "IdealSensing", {"ctrl.Kf": "2"}, steps=[1e-4, 1e-3, 1e-2], stop=0.5,
                bisect=False, progress=False, loops="delay")
    assert res["predicted_limit"] == 0.0
    assert all(r["diverged"] for r in res["steps"])
    ok = sweep(ssp, "IdealSensing", {"ctrl.Kf": "0.5"}, steps=[1e-3, 1e-2], stop=0.5,
               bisect=False, progress=False, loops="delay")
    assert ok["predicted_limit"] == math.inf
    assert not any(r["diverged"] for r in ok["steps"])


@pytest.mark.slow
def test_sweep_command_writes_figures_and_plots(ssp, tmp_path):
    out = tmp_path / "sw"
    r = subprocess.run([sys.executable, "-m", "nnhfc.cli", "sweep", ssp, "--steps", "1e-3", "2e-3",
                        "--stop", "0.4", "--no-bisect", "--out", str(out)], capture_output=True, text=True,
                       timeout=900)
    assert r.returncode == 0, r.stderr
    doc = json.loads((out / "sweep.json").read_text())
    assert [s["h"] for s in doc["steps"]] == [1e-3, 2e-3]
    assert doc["predicted_limit"] == pytest.approx(0.02 * math.log(3), rel=1e-3)
    assert (out / "sweep.csv").read_text().count("\n") == 3
    for png in ("error_vs_step.png", "time_history.png"):
        data = (out / png).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def test_sweep_rejects_steps_that_do_not_fit(ssp):
    with pytest.raises(ValueError, match="does not divide the stop time"):
        sweep(ssp, steps=[3e-3], stop=1.0, bisect=False, progress=False)


@pytest.mark.slow
def test_results_do_not_depend_on_where_they_ran(ssp):
    distributed = pytest.importorskip("distributed")
    kw = dict(steps=[1e-3, 2e-3], stop=0.2, bisect=False, progress=False)
    local = sweep(ssp, **kw)
    # a port of its own: the scheduler's HTTP server takes 8787 even with no dashboard, where
    # another scheduler (the other xdist worker's study test) may hold it, and Dask warns
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=":0") as cluster, distributed.Client(cluster) as client:
        remote = sweep(ssp, dask=client, **kw)
    assert remote["ran_on"].startswith("dask")
    for a, b in zip(local["steps"], remote["steps"]):
        for key in ("max_err_q1", "rms_err_q1", "max_err_lambda", "rms_err_lambda"):
            assert a[key] == b[key]


def test_sweep_workers_fork_warm_and_without_the_core():
    """Workers fork from a server that has built numba's contexts and loaded the
    master's C loop, and has not imported the project's core (each FMU imports
    its own copy)."""
    import multiprocessing

    from experiments.parallel import process_pool
    from experiments.warm import warmed
    if "forkserver" not in multiprocessing.get_all_start_methods():
        pytest.skip("no forkserver on this platform: workers are spawned cold")
    with process_pool(1) as pool:
        state = pool.submit(warmed).result()
    assert state == {"numba": True, "step_library": True, "inherited": True, "core_imported": []}


@pytest.mark.parametrize("workers", [0, -2, 1.5, True])
def test_a_worker_count_below_one_is_refused(workers):
    from experiments.parallel import worker_count
    with pytest.raises(ValueError, match=r"workers = .*: must be an integer >= 1"):
        worker_count(workers)
    assert worker_count(None) == (os.cpu_count() or 1) and worker_count(3) == 3


def test_a_system_that_cannot_start_is_an_error_not_an_instability(ssp):
    """Kf = -1 is refused at initialization, whatever the step. The bisection used to
    count every such run unstable and report a limit of 0 (unstable from 1.95e-5 s) in
    ``nnhfc sweep --map-kf -1``; the run's SetupError now reaches the caller."""
    from cosim.master import SetupError
    with pytest.raises(SetupError, match=r"ctrl\.Kf = -1\.0: must be >= 0"):
        find_limit(ssp, None, {"ctrl.Kf": "-1"}, 1e-3, 0.05, {})


@pytest.mark.parametrize("variant, settings, printed_ms", [
    (None, {"ctrl.Kf": "2"}, 22.0),
    (None, {"ctrl.Kf": "10"}, 4.01),
    ("CompliantWall", {}, 27.3),
    ("CompliantWall", {"plant.k_env": "3e3", "plant.d_env": repr(100 * math.sqrt(0.3))}, 40.7),
    ("CompliantWall", {"plant.k_env": "3e4", "plant.d_env": repr(100 * math.sqrt(3.0))}, 19.5),
    ("CompliantWall", {"plant.k_env": "1e5", "plant.d_env": repr(100 * math.sqrt(10.0))}, 20.5),
])
def test_the_predicted_limits_docs_sweeps_prints(ssp, variant, settings, printed_ms):
    """docs/sweeps.md's predicted stability limits (d_e keeping the damping ratio of
    k_e = 1e4, d_e = 100: d_e proportional to sqrt(k_e)), to the digits it prints: the
    prediction is a deterministic computation, so the tolerance is half a unit of the
    last printed digit."""
    from experiments.stability import force_loop_for, stability_limit
    sc, ideal = scenario_from_system(ssp, variant, settings)
    predicted_ms = stability_limit(force_loop_for(sc, ideal)) * 1e3
    digits = len(repr(printed_ms).split(".")[1])
    assert abs(predicted_ms - printed_ms) <= 0.5 * 10 ** -digits, predicted_ms


@pytest.mark.slow
def test_sweep_maps_from_the_command_line(ssp, tmp_path, capsys):
    """The README's ``sweep --map-kf`` and ``--map-ke``: one row per value in each map's CSV,
    its prediction that of experiments.stability for that value (to the bit), its observed
    bracket narrowed by the bisection to 3 %, the prediction within the model's 15 % of it
    (k_e with d_e = 100 sqrt(k_e / 1e4), the damping ratio of the benchmark's wall)
    (test_predicted_limit_within_15_percent_of_observed), and the printed line from the CSV."""
    import csv

    from experiments.stability import force_loop_for, stability_limit
    from nnhfc.cli import main
    out = tmp_path / "maps"
    assert main(["sweep", f"{ssp}:CompliantWall", "--steps", "1e-3", "2e-3", "--stop", "0.5", "--no-bisect",
                 "--map-kf", "5", "--map-ke", "3e4", "--stability-stop", "1", "--workers", "2",
                 "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    for name, value, fname in (("ctrl.Kf", 5.0, "stability_map_ctrl_Kf.csv"),
                               ("plant.k_env", 3e4, "stability_map_plant_k_env.csv")):
        rows = list(csv.DictReader(open(out / fname)))
        assert len(rows) == 1 and float(rows[0][name]) == value
        lo, hi, pred = (float(rows[0][k]) for k in ("observed_stable_s", "observed_unstable_s", "predicted_s"))
        point = {name: repr(value)}
        if name == "plant.k_env":        # the map keeps the wall's damping ratio (docs/sweeps.md)
            point["plant.d_env"] = repr(100.0 * math.sqrt(value / 1e4))
        sc, ideal = scenario_from_system(ssp, "CompliantWall", point)
        assert pred == stability_limit(force_loop_for(sc, ideal))
        assert 1 < hi / lo <= 1.03
        assert pred / math.sqrt(lo * hi) == pytest.approx(1.0, rel=0.15)
        assert (f"  {name} = {value:g}: stable up to {lo * 1e3:.4g} ms (observed), "
                f"{pred * 1e3:.4g} ms (predicted)") in printed.splitlines()


# -- the analysis of finished runs, on tables made here ---------------------------------------
def _table(t, **columns):
    from cosim.results import Results
    names = ["time"] + list(columns)
    return Results(names, np.column_stack([t] + [np.broadcast_to(v, t.shape) for v in columns.values()]))


def test_contact_loss_looks_at_the_last_half_only():
    """(0, 4 lambda_d) in the last half: a first-half excursion is the transient, not a loss;
    the first sample outside the band in the last half is the one reported."""
    from experiments.sweep import contact_loss, contact_lost
    t = np.linspace(0.0, 2.0, 201)                                      # last half: t >= 1
    lam = np.full_like(t, 10.0)
    lam[50] = -1.0                                                      # t = 0.5: ignored
    res = _table(t, **{"plant.lambda_true[1]": lam, "ctrl.lambda_d[1]": 10.0})
    assert contact_loss(res) is None and contact_lost(res) == ""
    lam[150], lam[170] = 40.0, 0.0                                      # 40 = 4 lambda_d: outside
    res = _table(t, **{"plant.lambda_true[1]": lam, "ctrl.lambda_d[1]": 10.0})
    loss = contact_loss(res)
    assert loss == {"time": 1.5, "signal": "plant.lambda_true[1]", "value": 40.0,
                    "message": "unstable: contact force 40 N at t = 1.5 s outside (0, 4 lambda_d) in the last half"}
    assert contact_lost(res) == loss["message"]
    lam[150] = 39.999                                                   # just inside: the zero is next
    res = _table(t, **{"plant.lambda_true[1]": lam, "ctrl.lambda_d[1]": 10.0})
    assert (contact_loss(res)["time"], contact_loss(res)["value"]) == (1.7, 0.0)
    assert contact_loss(res, factor=2.0)["time"] == 1.5               # the band follows the factor
    assert "outside (0, 2 lambda_d)" in contact_lost(res, factor=2.0)


def test_contact_loss_at_the_first_sample_of_the_last_half_and_without_a_force():
    from experiments.sweep import contact_loss
    t = np.linspace(0.0, 2.0, 201)
    lam = np.full_like(t, 10.0)
    lam[100] = 0.0                                                      # t = 1.0 = half the run
    res = _table(t, **{"plant.lambda_true[1]": lam, "ctrl.lambda_d[1]": 10.0})
    assert contact_loss(res)["time"] == 1.0
    lam[100] = 10.0
    lam[99] = 0.0                                                       # just before the half
    assert contact_loss(_table(t, **{"plant.lambda_true[1]": lam, "ctrl.lambda_d[1]": 10.0})) is None
    # no force to judge (a free arm's system, no lambda_d): never a loss
    assert contact_loss(_table(t, **{"plant.q[1]": 0.0, "ctrl.lambda_d[1]": 10.0})) is None
    assert contact_loss(_table(t, **{"plant.lambda_true[1]": -5.0})) is None


def test_on_grid_and_grid_errors_against_direct_sums():
    from experiments.sweep import grid_errors, on_grid
    h = 1e-3
    t = np.arange(0, 1001) * h
    rng = np.random.default_rng(3)
    cols = {"plant.q[1]": rng.standard_normal(t.size), "plant.q[2]": rng.standard_normal(t.size),
            "plant.lambda_true[1]": rng.standard_normal(t.size), "ctrl.x": rng.standard_normal(t.size)}
    g = on_grid(_table(t, **cols), h, 0.01)
    np.testing.assert_array_equal(g["time"], t[::10])
    np.testing.assert_array_equal(g["q1"], np.column_stack([cols["plant.q[1]"], cols["plant.q[2]"]])[::10])
    np.testing.assert_array_equal(g["lambda"], cols["plant.lambda_true[1]"][::10, None])
    # a reference of one free coordinate and fewer samples: errors of q[1] over the common samples
    ref = {"time": g["time"][:80], "q1": rng.standard_normal((80, 1)), "lambda": rng.standard_normal((80, 1))}
    e = grid_errors(g, ref)
    dq = g["q1"][:80, 0] - ref["q1"][:, 0]
    dl = g["lambda"][:80, 0] - ref["lambda"][:, 0]
    assert e == {"max_err_q1": np.abs(dq).max(), "rms_err_q1": math.sqrt(np.mean(dq ** 2)),
                 "max_err_lambda": np.abs(dl).max(), "rms_err_lambda": math.sqrt(np.mean(dl ** 2))}
    assert grid_errors(ref, g)["max_err_q1"] == e["max_err_q1"]          # the shorter one sets the grid


def test_common_grid_is_the_least_common_multiple():
    from experiments.sweep import common_grid
    assert common_grid([1e-3, 2e-3, 5e-3], 1.0) == 0.01
    assert common_grid([0.004, 0.006], 0.024) == 0.012
    assert common_grid([0.004, 0.006], 0.012) == 0.012                  # the multiple may equal T
    with pytest.raises(ValueError, match=r"^--steps \[1.5e-10\]: steps must be whole nanoseconds$"):
        common_grid([1.5e-10], 1.0)
    with pytest.raises(ValueError, match=r"^--steps: step 0.003 s does not divide the stop time 1 s$"):
        common_grid([0.003], 1.0)
    # steps that divide T but are whole nanoseconds only to the 0.1 % allowed: 2000.4 and
    # 3000.6 ns round to 2000 and 3001, whose multiple (6.002 ms) is beyond T = 6.0012 us
    with pytest.raises(ValueError, match=r"^--x: the steps' common multiple 0.006002 s exceeds the stop time 6.0012e-06 s$"):
        common_grid([2.0004e-6, 3.0006e-6], 6.0012e-6, what="--x")
    assert common_grid([0.1 * 3], 0.9) == pytest.approx(0.3, rel=1e-15)  # 0.30000000000000004: whole ns


def test_bisect_narrows_to_the_ratio_in_log_h():
    """A predicate unstable above 0.0221 s: the bracket after bisection in log h holds it and
    is within rel; every point asked for is the geometric mean of the bracket then."""
    from experiments.sweep import _bisect
    asked = []

    def unstable(h):
        asked.append(h)
        return h > 0.0221

    lo, hi = _bisect(unstable, 0.01, 0.04, 0.03, 5)
    assert lo <= 0.0221 < hi and hi / lo <= 1.03
    brackets = [(0.01, 0.04)]
    for h in asked:
        a, b = brackets[-1]
        assert h == math.sqrt(a * b)
        brackets.append((a, h) if h > 0.0221 else (h, b))
    assert brackets[-1] == (lo, hi) and brackets[-2][1] / brackets[-2][0] > 1.03
    # no unstable step known: doubling from the stable one, then bisection
    asked.clear()
    lo, hi = _bisect(unstable, 0.003, None, 0.03, 5)
    assert asked[:3] == [0.006, 0.012, 0.024] and lo <= 0.0221 < hi and hi / lo <= 1.03
    asked.clear()
    assert _bisect(unstable, 0.003, math.inf, 0.5, 5)[1] < math.inf
    # none up to 2^max_doublings times the start: (the last stable, inf)
    asked.clear()
    assert _bisect(unstable, 1e-4, None, 0.03, 3) == (8e-4, math.inf)
    assert asked == [2e-4, 4e-4, 8e-4]
    asked.clear()
    lo, hi = _bisect(unstable, 1e-4, None, 0.03, 8)                     # found at the eighth doubling
    assert asked[7] == 1e-4 * 2 ** 8 and lo <= 0.0221 < hi and hi / lo <= 1.03


def test_a_worker_count_is_an_int_of_at_least_one():
    from experiments.parallel import worker_count
    assert worker_count(1) == 1
    with pytest.raises(ValueError, match=r"^workers = 0: must be an integer >= 1$"):
        worker_count(0)
    with pytest.raises(ValueError, match=r"^workers = '2': must be an integer >= 1$"):
        worker_count("2")


def test_contact_loss_band_edges_and_the_half_of_an_uneven_grid():
    """The band is (0, 4 lambda_d) open at 0: 0.5 N is contact, 0 N is not. The last half is
    t >= t_end / 2 of the run's own time, on an uneven grid too (samples at 0.9 and 0.96 s of a
    2 s run are the first half)."""
    from experiments.sweep import contact_loss
    t = np.array([0.0, 0.9, 0.96, 1.5, 2.0])
    ok = {"plant.lambda_true[1]": np.array([10.0, 0.0, -3.0, 0.5, 10.0]), "ctrl.lambda_d[1]": 10.0}
    assert contact_loss(_table(t, **ok)) is None
    ok["plant.lambda_true[1]"][3] = 0.0
    assert contact_loss(_table(t, **ok))["time"] == 1.5
    ok["plant.lambda_true[1]"][3:] = [0.5, 0.0]                # 0.5 N still in contact, then lost
    assert contact_loss(_table(t, **ok))["time"] == 2.0


def test_common_grid_of_whole_seconds_and_bisection_at_exactly_the_ratio():
    from experiments.sweep import _bisect, common_grid
    assert common_grid([0.5, 1.0], 2.0) == 1.0          # 1e9 ns exactly
    asked = []
    assert _bisect(lambda h: asked.append(h) or True, 1.0, 1.5, 0.5, 5) == (1.0, 1.5)
    assert asked == []                                  # 1.5 / 1.0 = 1 + rel: narrow enough


def signalled(cmd, ready, sig, timeout=300):
    """Run the command line ``cmd`` (``nnhfc`` arguments), send it ``sig`` once a line of
    its stderr satisfies ``ready``; returns ``(returncode, stderr lines, seconds from the
    signal to the exit)``. SIGINT as a terminal gives it, whatever this process inherited
    (a background job starts with SIGINT ignored)."""
    import signal
    import threading
    import time

    proc = subprocess.Popen([sys.executable, "-m", "nnhfc.cli", *cmd], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    lines, seen = [], threading.Event()

    def read():
        for line in proc.stderr:
            lines.append(line.rstrip("\n"))
            if ready(lines[-1]):
                seen.set()

    reader = threading.Thread(target=read)
    reader.start()
    assert seen.wait(timeout), lines
    t = time.monotonic()
    proc.send_signal(sig)
    code = proc.wait(timeout=60)
    waited = time.monotonic() - t
    reader.join()
    return code, lines, waited


@pytest.mark.slow
def test_ctrl_c_keeps_the_rows_of_the_steps_run(ssp, tmp_path):
    """Ctrl-C once a step of a 200 s sweep has run: exit 130, one line (the last on stderr,
    the only one of nnhfc's) that says how many steps are kept, sweep.csv with exactly those
    rows, each a real error: q1 within the coupling error of one step, 0 < max|q1 - q1_ref|
    < 2 h max|dq[1]| (max|dq[1]| = 0.5 rad/s, the reference's tangential speed), and
    nothing else written."""
    import re
    import signal

    out = tmp_path / "sw"
    steps = [1e-3, 2e-3, 5e-3, 1e-2]
    code, lines, _ = signalled(["sweep", ssp, "--stop", "200", "--steps", *map(str, steps),
                                     "--workers", "2", "--no-bisect", "--out", str(out)],
                                    lambda line: line.startswith("  runs: 1/4 done"), signal.SIGINT)
    assert code == 130, lines
    ours = [x for x in lines if x.startswith("nnhfc:")]
    m = re.fullmatch(rf"nnhfc: interrupted: ([1-4]) of 4 steps run, kept in {re.escape(str(out / 'sweep.csv'))}"
                     r"( \(no errors: the reference had not finished\))?", lines[-1])
    assert m and ours == [lines[-1]], lines
    rows = (out / "sweep.csv").read_text().splitlines()
    assert rows[0].startswith("h,diverged,max_err_q1,")
    assert len(rows) - 1 == int(m.group(1))
    for row in rows[1:]:
        h, diverged, err = row.split(",")[:3]
        assert float(h) in steps and diverged == "False"
        if m.group(2):              # the reference (200 s) still running: the rows say so, blank
            assert err == "", row
        else:
            assert 0 < float(err) < 2 * float(h) * 0.5, row
    assert sorted(p.name for p in out.iterdir()) == ["sweep.csv"]


def test_the_history_run_is_whole_when_short_and_thinned_when_long(ssp):
    """The time-history plot's run: 2 s at 1 ms (2001 points, under
    ``2 x PLOT_ROWS``) is every row of the whole run, bit for bit (:func:`run_system` and
    :func:`robot_view`, as it was made before it streamed); 30 s at 1 ms (30 001 points) is
    thinned by stride 2 to at most ``2 x PLOT_ROWS + 1`` rows, those rows the whole run's
    rows of even index, and the last point kept."""
    from experiments.runs import run_system
    from experiments.summary import robot_view
    from experiments.sweep import history_run
    from experiments.thinned import PLOT_ROWS

    names, data, meta = history_run(ssp, None, {}, 1e-3, 2.0, {})
    whole = robot_view(run_system(ssp, None, {}, step=1e-3, stop=2.0)[0])
    assert names == whole.names and meta["stride"] == 1
    assert np.array_equal(data, whole.data)
    names, data, meta = history_run(ssp, None, {}, 1e-3, 30.0, {})
    assert meta["stride"] == 2 and len(data) <= 2 * PLOT_ROWS + 1
    assert data[-1, 0] == pytest.approx(30.0, abs=1e-9)
    assert np.allclose(np.diff(data[:, 0]), 2e-3, atol=1e-9)
    assert np.array_equal(data[:1001], whole.data[:2001:2])
