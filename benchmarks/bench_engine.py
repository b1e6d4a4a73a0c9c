"""Benchmark: what ``nnhfc run`` costs as a command, its loading and the master's step.

Usage::

    python benchmarks/bench_engine.py [--before CHECKOUT [--before-dist DIST]] [--repeat 7]
                                      [--out out/benchmarks/engine.json]

(``nnhfc build`` first.) For this checkout (``after``) and, with ``--before``, another
checkout of the project (run with this venv's Python, that checkout first on
``PYTHONPATH``, its SSP from ``--before-dist``, default ``CHECKOUT/dist``), rounds
alternate A B A B so that a drift of the machine's speed hits both; per case:

* ``whole_s``: the whole ``nnhfc run`` command, 20 s at h = 1 ms (start-up, imports,
  loading, stepping, the CSV of every step), from outside;
* ``wall_time_s``: the figure ``nnhfc run`` prints (loading the SSP and the FMUs, the
  steps, writing the CSV);
* ``load_s``: ``wall_time_s`` of a one-step run (``--stop 0.001``);
* ``stepping_us_per_step``: ``(wall_time_s - load_s) / 19,999``: the master's step with
  the observers and the CSV, loading excluded.

Cases: the default system, ``IdealSensing`` (the tau-lambda loop solved by Newton at
every point) and the default with ``--output-interval 0.1``. Medians over ``--repeat``
rounds (min and max kept), and the medians of the ratios after/before of each round.
Python compiles the project's modules once before the
rounds (``compileall``), as ``pip install`` does: this machine sets
``PYTHONDONTWRITEBYTECODE``, and an editable checkout without bytecode pays 0.06-0.15 s
of compiling in every command. Prints a table and writes JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CASES = [("default", "", []), ("IdealSensing", ":IdealSensing", []),
         ("default, --output-interval 0.1", "", ["--output-interval", "0.1"])]
PACKAGES = ["cosim", "ssp", "nnhfc", "plant_models", "fmu_controller", "fmu_runtime"]


def _env(checkout: Path):
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(checkout)] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    return env


def _compile(checkout: Path):
    subprocess.run([sys.executable, "-m", "compileall", "-q", *[str(checkout / p) for p in PACKAGES
                                                                 if (checkout / p).is_dir()]],
                   check=True, capture_output=True)


def _run(checkout, ssp, args, tmp):
    """``(whole command seconds, wall_time_s)`` of one ``nnhfc run``."""
    cmd = [sys.executable, "-m", "nnhfc.cli", "run", ssp, "--quiet", "--out", str(tmp / "run.csv"), *args]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, env=_env(checkout), cwd=checkout)
    whole = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"bench_engine: {' '.join(cmd)} failed in {checkout}:\n{r.stderr[-3000:]}")
    wall = float(re.search(r"^wall_time_s\s+(\S+)", r.stdout, re.M).group(1))
    return whole, wall


def _stats(values):
    return {"median": statistics.median(values), "min": min(values), "max": max(values)}


def measure(sides, repeat):
    """Rounds alternating the sides; per side and case the medians."""
    raw = {side: {case: {"whole_s": [], "wall_time_s": [], "load_s": []} for case, _, _ in CASES}
           for side in sides}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for checkout, dist in sides.values():      # a first run of each: caches, the C loop
            _run(checkout, str(dist / "HybridForceControl.ssp"), ["--stop", "0.001"], tmp)
        for _ in range(repeat):
            for side, (checkout, dist) in sides.items():
                for case, variant, args in CASES:
                    ssp = str(dist / "HybridForceControl.ssp") + variant
                    whole, wall = _run(checkout, ssp, args, tmp)
                    _, load = _run(checkout, ssp, ["--stop", "0.001"], tmp)
                    r = raw[side][case]
                    r["whole_s"].append(whole)
                    r["wall_time_s"].append(wall)
                    r["load_s"].append(load)
    out = {}
    for side, cases in raw.items():
        out[side] = {}
        for case, r in cases.items():
            r["stepping_us_per_step"] = [(w - lo) / 19_999 * 1e6 for w, lo in zip(r["wall_time_s"], r["load_s"])]
            out[side][case] = {k: {**_stats(v), "runs": v} for k, v in r.items()}
    if "before" in raw:                  # A/B per round: a drift of the machine hits both
        out["after/before"] = {case: {k: _stats([a / b for a, b in zip(raw["after"][case][k],
                                                                     raw["before"][case][k])])
                                      for k in raw["after"][case]}
                               for case in raw["after"]}
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--before", type=Path, help="another checkout of the project")
    ap.add_argument("--before-dist", type=Path, help="its dist/ (default: CHECKOUT/dist)")
    ap.add_argument("--dist", type=Path, default=ROOT / "dist")
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "benchmarks" / "engine.json")
    args = ap.parse_args(argv)
    sides = {"after": (ROOT, args.dist.resolve())}
    if args.before:
        sides["before"] = (args.before.resolve(), (args.before_dist or args.before / "dist").resolve())
    for checkout, _ in sides.values():
        _compile(checkout)
    results = measure(sides, args.repeat)
    print(f"{'case':<32} {'side':<13} {'whole s':>8} {'wall_time_s':>12} {'load s':>8} {'us/step':>8}")
    for case, _, _ in CASES:
        for side in list(sides) + (["after/before"] if "before" in sides else []):
            r = results[side][case]
            print(f"{case:<32} {side:<13} {r['whole_s']['median']:8.3f} {r['wall_time_s']['median']:12.3f} "
                  f"{r['load_s']['median']:8.3f} {r['stepping_us_per_step']['median']:8.2f}")
    doc = {"machine": {"platform": platform.platform(), "cpus": os.cpu_count(),
                       "python": sys.version.split()[0]},
           "repeat": args.repeat, "sides": {s: {"checkout": str(c), "dist": str(d)} for s, (c, d) in sides.items()},
           "results": results}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
