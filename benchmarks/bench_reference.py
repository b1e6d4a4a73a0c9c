"""Benchmark: wall time of the monolithic reference (issue: under 15 s for 20 s).

Usage::

    python benchmarks/bench_reference.py [--out out/benchmarks/reference.json]

Prints a table and writes JSON with the wall time, the number of right-hand
side evaluations and the cost per evaluation for the default scenario (sensor
T_s = 20 ms) and for ideal sensing, sampled every 1 ms as ``nnhfc reference``.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

from cosim.reference import MonolithicSystem, simulate_reference
from cosim.scenarios import make_scenario

CASES = {
    "default (sensor 20 ms)": {},
    "ideal sensing": {"plant.sensor_tau": 0},
    "compliant wall": {"plant.contact": "compliant", "plant.sensor_tau": 0},
}


def rhs_cost_us(settings, repeat=2000):
    sys_ = MonolithicSystem(make_scenario("default", settings))
    x = sys_.initial_state()
    t0 = time.perf_counter()
    for _ in range(repeat):
        sys_.rhs(0.1, x)
    return (time.perf_counter() - t0) / repeat * 1e6


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/benchmarks/reference.json",
                    help="where the JSON goes (default: %(default)s, untracked; the recorded runs are "
                         "benchmarks/results/*.json: pass that path to record one)")
    ap.add_argument("--stop", type=float, default=None, help="seconds simulated (default: the scenario's 20)")
    args = ap.parse_args(argv)
    rows = []
    for name, settings in CASES.items():
        sc = make_scenario("default", settings)
        if args.stop is not None:
            sc.stop_time = args.stop
        t0 = time.perf_counter()
        res = simulate_reference(sc, output_interval=1e-3)
        wall = time.perf_counter() - t0
        rows.append({"case": name, "settings": settings, "stop_time": sc.stop_time,
                     "solver": res.meta["solver"], "nfev": res.meta["nfev"], "wall_s": wall,
                     "rhs_us": rhs_cost_us(settings), "samples": len(res.time),
                     "max_abs_e": float(np.max(np.abs(res["e[1]"][res.time >= sc.stop_time / 2])))})
    print(f"{'case':<24} {'solver':<7} {'nfev':>7} {'rhs µs':>7} {'wall s':>7}")
    for r in rows:
        print(f"{r['case']:<24} {r['solver']:<7} {r['nfev']:>7} {r['rhs_us']:>7.0f} {r['wall_s']:>7.2f}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"machine": platform.platform(), "python": platform.python_version(),
                               "results": rows}, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
