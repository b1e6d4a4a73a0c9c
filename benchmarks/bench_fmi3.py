"""Benchmark: the FMI 3.0 pair against the FMI 2.0 pair, in one run.

Usage::

    python benchmarks/bench_fmi3.py [--stop 20] [--repeat 5] [--out out/benchmarks/fmi3.json]
        [--dist2 DIR] [--dist3 DIR]

Builds both versions into a temporary folder (``nnhfc build`` and ``nnhfc build --fmi 3``;
``--dist2``/``--dist3`` time builds made already)
and measures, alternating the versions ``--repeat`` times (the median is reported):

* **the project's master** (``cosim.system.run_system`` on each version's
  ``HybridForceControl.ssp``, the default system, h = 1 ms, its C step loop), over
  ``--stop`` and over a fifth of it: the stepping's cost per step, and apart from it the
  fixed cost of a run (loading the FMUs, initialization, the results);
* **the lean fmpy loop** (``benchmarks/fmpy_timing.py``: ``loop`` over the FMI 2.0 FMUs,
  one getReal/setReal/doStep per FMU per step; ``loop3`` over the FMI 3.0 ones, one
  getFloat64/setFloat64 over the arrays and one doStep), in a subprocess each;
* **the same loop with the FMUs' C functions called directly** (``raw``/``raw3``: ctypes,
  arguments built once), which leaves fmpy's wrappers out;
* **each kind of call apart** (``calls``/``calls3``): microseconds per get, set and doStep of
  each FMU in the raw loop, medians over the rounds;
* **fmpy's own cost per call** of each version's doStep/get/set wrappers, on the Reference
  FMUs' Dahlquist (FMI 2.0 and 3.0, compiled C: nothing of this project), if
  ``../shared/tools`` has them: what the lean loop pays in fmpy apart from the FMUs.

The goal: the FMI 3.0 pair no slower than the FMI 2.0 pair. Prints a table (medians, and
the fastest of the rounds) and writes JSON.

Every process runs with ``OPENBLAS_NUM_THREADS=1`` and on one CPU (the last; children
inherit the affinity): the kernels call scipy's BLAS (dot products), whose idle threads spin
on the other core, and unpinned the timings of one and the same loop varied by a factor of
two between rounds on this 2-core machine (15 or 31 us a step).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ["OPENBLAS_NUM_THREADS"] = "1"       # before numpy or scipy is imported (see above)
if hasattr(os, "sched_setaffinity"):
    os.sched_setaffinity(0, {max(os.sched_getaffinity(0))})

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
TIMING = ROOT / "benchmarks" / "fmpy_timing.py"
#: the loops measured: the project's master, the lean fmpy loop, the same with raw calls
KINDS = ("master", "lean", "raw")
TOOLS = Path(os.environ.get("NNHFC_TOOLS", ROOT.parent / "shared" / "tools"))


def master_run(ssp, stop):
    """``run_system`` over ``stop`` and over ``stop / 5``: the stepping's cost per step (the
    difference of the two over the difference of their steps) apart from the fixed cost of
    a run (loading the FMUs, initialization, the results)."""
    from experiments.runs import run_system
    walls, steps = [], []
    for t_end in (stop / 5, stop):
        t0 = time.perf_counter()
        _, master = run_system(ssp, stop=t_end)
        walls.append(time.perf_counter() - t0)
        steps.append(master.n_steps)
    per_step = (walls[1] - walls[0]) / (steps[1] - steps[0])
    return {"wall_s": walls[1], "us_per_step": per_step * 1e6, "steps": steps[1],
            "fixed_s": walls[1] - steps[1] * per_step, "real_time_factor": stop / walls[1]}


def lean_run(mode, dist, stop):
    r = subprocess.run([sys.executable, str(TIMING), mode, str(dist), "--stop", str(stop)],
                       capture_output=True, text=True, timeout=1800)
    if r.returncode != 0:
        raise SystemExit(f"bench_fmi3: fmpy_timing {mode} failed:\n{r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def fmpy_call_cost(n=20000):
    """Microseconds per step of fmpy's wrappers (one get, one set, one doStep) on Dahlquist,
    FMI 2.0 and FMI 3.0 (Reference FMUs), or None without them."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    from fmpy.fmi3 import FMU3Slave
    out = {}
    for version, cls in (("fmi2", FMU2Slave), ("fmi3", FMU3Slave)):
        path = TOOLS / "reference-fmus" / version / "Dahlquist.fmu"
        if not path.exists():
            return None
        md = read_model_description(str(path))
        fmu = cls(guid=md.guid, unzipDirectory=extract(str(path)),
                  modelIdentifier=md.coSimulation.modelIdentifier)
        vr = {v.name: v.valueReference for v in md.modelVariables}
        fmu.instantiate()
        if version == "fmi2":
            fmu.setupExperiment(startTime=0.0)
            fmu.enterInitializationMode()
            get, set_ = fmu.getReal, fmu.setReal
        else:
            fmu.enterInitializationMode(startTime=0.0)
            get, set_ = fmu.getFloat64, fmu.setFloat64
        fmu.exitInitializationMode()
        x, k = [vr["x"]], [vr["k"]]
        t0 = time.perf_counter()
        for i in range(n):
            get(x)
            set_(k, [1.0])
            fmu.doStep(i * 1e-3, 1e-3)
        out[version] = (time.perf_counter() - t0) / n * 1e6
        fmu.terminate()
        fmu.freeInstance()
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--stop", type=float, default=20.0)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--out", default="out/benchmarks/fmi3.json",
                    help="where the JSON goes (default: %(default)s, untracked; the recorded run is "
                         "benchmarks/results/fmi3.json: pass that path to record one)")
    ap.add_argument("--dist2", help="an FMI 2.0 build to time (default: build one into a temporary folder)")
    ap.add_argument("--dist3", help="an FMI 3.0 build to time (default: build one into a temporary folder)")
    a = ap.parse_args()
    from ssp.package import SSP_NAME
    results = {"machine": {"python": platform.python_version(), "cpus": os.cpu_count(),
                           "platform": platform.platform()}, "stop": a.stop, "repeat": a.repeat}
    with tempfile.TemporaryDirectory(prefix="nnhfc_fmi3_") as tmp:
        tmp = Path(tmp)
        for version, given in (("2", a.dist2), ("3", a.dist3)):
            if given:
                (tmp / f"fmi{version}").symlink_to(Path(given).resolve(), target_is_directory=True)
                continue
            print(f"building FMI {version}.0 ...", flush=True)
            subprocess.run([sys.executable, "-m", "nnhfc.cli", "build", "--fmi", version, "--out",
                            str(tmp / f"fmi{version}")], check=True, capture_output=True, cwd=ROOT)
        runs = {f"{kind}_fmi{v}": [] for kind in KINDS for v in (2, 3)}
        calls = {2: [], 3: []}
        for i in range(a.repeat):
            print(f"round {i + 1} of {a.repeat} ...", flush=True)
            for v in (2, 3) if i % 2 == 0 else (3, 2):        # alternating which goes first
                runs[f"master_fmi{v}"].append(master_run(tmp / f"fmi{v}" / SSP_NAME, a.stop))
                runs[f"lean_fmi{v}"].append(lean_run("loop" if v == 2 else "loop3", tmp / f"fmi{v}", a.stop))
                runs[f"raw_fmi{v}"].append(lean_run("raw" if v == 2 else "raw3", tmp / f"fmi{v}", a.stop))
                calls[v].append(lean_run("calls" if v == 2 else "calls3", tmp / f"fmi{v}", a.stop)["us_per_call"])
    for key, rows in runs.items():
        med = statistics.median(r["us_per_step"] for r in rows)
        results[key] = {"us_per_step": med, "real_time_factor": a.stop / (med * 1e-6 * rows[0]["steps"]),
                        **({"fixed_s": statistics.median(r["fixed_s"] for r in rows)} if "fixed_s" in rows[0] else {}),
                        "us_per_step_min": min(r["us_per_step"] for r in rows),
                        "us_per_step_all": [r["us_per_step"] for r in rows]}
    for kind in KINDS:
        results[f"{kind}_ratio_fmi3_to_fmi2"] = (results[f"{kind}_fmi3"]["us_per_step"]
                                                 / results[f"{kind}_fmi2"]["us_per_step"])
    results["cpu"] = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    results["us_per_call"] = {f"fmi{v}": {k: statistics.median(c[k] for c in calls[v]) for k in calls[v][0]}
                              for v in (2, 3)}
    results["fmpy_wrappers_us_per_step"] = fmpy_call_cost()
    print()
    print(f"{'loop':8s} {'FMI 2.0 us/step':>16s} {'FMI 3.0 us/step':>16s} {'3.0 / 2.0':>10s}"
          f" {'fastest: 2.0':>13s} {'3.0':>6s}")
    for kind in KINDS:
        two, three = results[f"{kind}_fmi2"], results[f"{kind}_fmi3"]
        print(f"{kind:8s} {two['us_per_step']:16.1f} {three['us_per_step']:16.1f} "
              f"{results[f'{kind}_ratio_fmi3_to_fmi2']:10.3f} {two['us_per_step_min']:13.1f} "
              f"{three['us_per_step_min']:6.1f}")
    print(f"master, fixed cost of a run (loading, initialization, results): FMI 2.0 "
          f"{results['master_fmi2']['fixed_s'] * 1e3:.1f} ms, FMI 3.0 {results['master_fmi3']['fixed_s'] * 1e3:.1f} ms")
    print(f"{'raw call':14s} {'FMI 2.0 us':>11s} {'FMI 3.0 us':>11s}")
    for k in results["us_per_call"]["fmi2"]:
        print(f"{k:14s} {results['us_per_call']['fmi2'][k]:11.2f} {results['us_per_call']['fmi3'][k]:11.2f}")
    w = results["fmpy_wrappers_us_per_step"]
    if w:
        print(f"fmpy's wrappers alone (Dahlquist, get + set + doStep): FMI 2.0 {w['fmi2']:.1f} us, "
              f"FMI 3.0 {w['fmi3']:.1f} us per step and FMU")
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(results, indent=1) + "\n")
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
