"""cosim.sweep and nnhfc sweep: convergence order, errors, stability limits observed and predicted."""

import json
import math
import os
import subprocess
import sys

import pytest

from cosim.sweep import find_limit, scenario_from_system, sweep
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
    from cosim.stability import force_loop_for, stability_limit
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
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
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

    from cosim.sweep import process_pool
    from cosim.warm import warmed
    if "forkserver" not in multiprocessing.get_all_start_methods():
        pytest.skip("no forkserver on this platform: workers are spawned cold")
    with process_pool(1) as pool:
        state = pool.submit(warmed).result()
    assert state == {"numba": True, "step_library": True, "inherited": True, "core_imported": []}


@pytest.mark.parametrize("workers", [0, -2, 1.5, True])
def test_a_worker_count_below_one_is_refused(workers):
    from cosim.sweep import worker_count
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
    from cosim.stability import force_loop_for, stability_limit
    sc, ideal = scenario_from_system(ssp, variant, settings)
    predicted_ms = stability_limit(force_loop_for(sc, ideal)) * 1e3
    digits = len(repr(printed_ms).split(".")[1])
    assert abs(predicted_ms - printed_ms) <= 0.5 * 10 ** -digits, predicted_ms


@pytest.mark.slow
def test_sweep_maps_from_the_command_line(ssp, tmp_path, capsys):
    """The README's ``sweep --map-kf`` and ``--map-ke``: one row per value in each map's CSV,
    its prediction that of cosim.stability for that value (to the bit), its observed
    bracket narrowed by the bisection to 3 %, the prediction within the model's 15 % of it
    (k_e with d_e = 100 sqrt(k_e / 1e4), the damping ratio of the benchmark's wall)
    (test_predicted_limit_within_15_percent_of_observed), and the printed line from the CSV."""
    import csv

    from cosim.stability import force_loop_for, stability_limit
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
