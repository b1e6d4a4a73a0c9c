"""Benchmark: wall time of the monolithic reference, scipy's integrator against the compiled one.

Usage::

    python benchmarks/bench_reference.py [--out out/benchmarks/reference.json] [--stop S] [--repeat N]

For each case, sampled every 1 ms as ``nnhfc reference``: "before" is the
integrator ``auto`` chose before the compiled one existed (scipy's LSODA in
rigid contact through the Python right-hand side, DOP853 compliant), "after"
is ``auto`` now (the compiled DOP853 where the closed loop has a kernel). Both
run in this process, after a first short run of each that loads numba's cache
(its time is recorded apart as ``first_call_s``); the wall and CPU times are
the median of ``--repeat`` runs of the whole :func:`simulate_reference`. The
JSON also holds the cost of one evaluation of the right-hand side: the Python
one (``MonolithicSystem.rhs``) and, for the compiled integrator, its wall time
per evaluation (the integrator's work included).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np

from experiments.reference import MonolithicSystem, simulate_reference
from experiments.scenarios import make_scenario
from experiments.summary import summary

CASES = {
    "default (sensor 20 ms)": ("default", {}),
    "ideal sensing": ("default", {"plant.sensor_tau": 0}),
    "circle (sensor 20 ms)": ("two_link_circle", {}),
    "compliant wall": ("default", {"plant.contact": "compliant", "plant.sensor_tau": 0}),
}


def rhs_cost_us(name, settings, repeat=2000):
    sys_ = MonolithicSystem(make_scenario(name, settings))
    x = sys_.initial_state()
    t0 = time.perf_counter()
    for _ in range(repeat):
        sys_.rhs(0.1, x)
    return (time.perf_counter() - t0) / repeat * 1e6


def timed(sc, method, repeat):
    """``(result, median wall s, median CPU s)`` of ``repeat`` runs of simulate_reference."""
    walls, cpus = [], []
    for _ in range(repeat):
        w, c = time.perf_counter(), time.process_time()
        res = simulate_reference(sc, output_interval=1e-3, method=method)
        walls.append(time.perf_counter() - w)
        cpus.append(time.process_time() - c)
    return res, statistics.median(walls), statistics.median(cpus)


def before_method(sc):
    """``auto`` before the compiled integrator: LSODA rigid, DOP853 compliant."""
    return "LSODA" if sc.plant.contact == "rigid" else "DOP853"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/benchmarks/reference.json",
                    help="where the JSON goes (default: %(default)s, untracked; the recorded runs are "
                         "benchmarks/results/*.json: pass that path to record one)")
    ap.add_argument("--stop", type=float, default=None, help="seconds simulated (default: the scenario's 20)")
    ap.add_argument("--repeat", type=int, default=3, help="runs of the compiled integrator, median (default 3)")
    args = ap.parse_args(argv)
    load_before = os.getloadavg()[0]
    rows = []
    for case, (name, settings) in CASES.items():
        sc = make_scenario(name, settings)
        if args.stop is not None:
            sc.stop_time = args.stop
        short = make_scenario(name, settings)
        short.stop_time = 0.01
        row = {"case": case, "scenario": name, "settings": settings, "stop_time": sc.stop_time,
               "samples": None, "rhs_python_us": rhs_cost_us(name, settings)}
        for label, method, repeat in (("before", before_method(sc), 1), ("after", "auto", args.repeat)):
            w = time.perf_counter()
            simulate_reference(short, output_interval=1e-3, method=method)
            first = time.perf_counter() - w
            res, wall, cpu = timed(sc, method, repeat)
            figs = summary(res)
            row["samples"] = len(res.time)
            row[label] = {"method": method, "solver": res.meta["solver"], "nfev": res.meta["nfev"],
                          "wall_s": wall, "cpu_s": cpu, "repeat": repeat, "first_call_s": first,
                          "us_per_evaluation": wall / res.meta["nfev"] * 1e6,
                          "max_abs_e": figs["max_abs_e"], "rms_lambda_err": figs["rms_lambda_err"]}
        row["speedup"] = row["before"]["wall_s"] / row["after"]["wall_s"]
        rows.append(row)
    print(f"{'case':<24} {'before':<16} {'nfev':>6} {'wall s':>7}   {'after':<16} {'nfev':>6} {'wall s':>7} "
          f"{'cpu s':>6} {'×':>5}")
    for r in rows:
        b, a = r["before"], r["after"]
        print(f"{r['case']:<24} {b['solver']:<16} {b['nfev']:>6} {b['wall_s']:>7.2f}   {a['solver']:<16} "
              f"{a['nfev']:>6} {a['wall_s']:>7.3f} {a['cpu_s']:>6.3f} {r['speedup']:>5.1f}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"machine": platform.platform(), "python": platform.python_version(),
                               "load_average_1min": [load_before, os.getloadavg()[0]], "cores": os.cpu_count(),
                               "numpy": np.__version__, "results": rows}, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
