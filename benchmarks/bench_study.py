"""Benchmark: a robustness study on 1 and 2 local workers and on a two-worker Dask cluster.

Usage::

    python benchmarks/bench_study.py [--runs 200] [--stop 5] [--dist dist] [--out out/benchmarks/study.json]

One study of ``--runs`` runs (that many Monte Carlo samples of the tip masses, friction,
sensor time constant and weight seed of the default rigid-wall system, at h = 1 ms, each
``--stop`` seconds), run three times into fresh folders: on 1 local worker, on 2 local
workers, and on a Dask cluster of a scheduler and two single-thread worker processes
started here on 127.0.0.1 (without the workers' sampling profiler, as ``docs/studies.md``
advises). For each:

* runs per second (runs / the study's wall time, spec check and report excluded);
* parallel efficiency against 1 worker: ``rate / (workers * rate_1)`` (goal >= 85 % on 2 cores);
* the per-run overhead beyond stepping: a run's wall time minus the time its master spent
  between the first and the last step (opening the FMUs or resetting them, initializing,
  the figures), the mean over the runs;
* how much slower the stepping itself ran with both cores busy (``stepping_slowdown``:
  the machine's share of any loss of efficiency, which no scheduling recovers), and the
  efficiency with that taken out (``efficiency_beyond_machine``: the distribution's share);
* the driver's peak resident memory (``ru_maxrss`` of this process, which is the driver:
  the workers are other processes).

It also checks that the three tables are the same (every cell but the wall time). Prints a
table and writes JSON.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SPEC = """
system = "{ssp}"
stop = {stop}
steps = [1e-3]
samples = {runs}
seed = 1

[vary]
"plant.m[1]" = {{uniform = [0.8, 1.2]}}
"plant.m[2]" = {{uniform = [0.8, 1.2]}}
"plant.Fv" = {{uniform = [0.0, 1.0]}}
"plant.Fc" = {{uniform = [0.0, 1.0]}}
"plant.sensor_tau" = {{uniform = [0.01, 0.03]}}
"ctrl.weight_seed" = {{integers = [0, 999]}}
"""


def study_spec(args, name):
    """A fresh folder and the benchmark's study (:data:`SPEC`) of ``args.runs`` runs of
    ``args.stop`` s on ``args.dist``'s SSP in it: ``(folder, spec)``."""
    from experiments.study_spec import load_spec

    ssp = Path(args.dist) / "HybridForceControl.ssp"
    if not ssp.exists():
        sys.exit(f"{name}: no {ssp}: run nnhfc build first (or --dist DIR)")
    tmp = Path(tempfile.mkdtemp(prefix=f"nnhfc_{name}_"))
    spec_path = tmp / "study.toml"
    spec_path.write_text(SPEC.format(ssp=ssp, stop=args.stop, runs=args.runs))
    return tmp, load_spec(spec_path)


def _table(folder):
    from experiments.study_spec import MEASURED
    with open(Path(folder) / "runs.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    keep = [i for i, c in enumerate(rows[0]) if c not in MEASURED]
    return [[r[i] for i in keep] for r in rows]


def start_cluster(folder):
    sched_file = Path(folder) / "scheduler.json"
    procs = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                               "--port", "0", "--no-dashboard", "--scheduler-file", str(sched_file)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    deadline = time.monotonic() + 60
    while not sched_file.exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    address = json.loads(sched_file.read_text())["address"]
    # the workers as docs/studies.md advises: one thread, the sampling profiler off (it takes
    # the GIL every 10 ms; the stepping ran about 25 % slower with it)
    env = dict(os.environ, DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED="False")
    for _ in range(2):
        procs.append(subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address,
                                       "--nthreads", "1", "--no-nanny", "--no-dashboard", "--host", "127.0.0.1"],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env))
    return address, procs


def stop_cluster(procs):
    """SIGTERM to the workers, then the scheduler; SIGKILL to what has not exited in 30 s."""
    for p in procs[::-1]:
        p.terminate()
        try:
            p.wait(30)
        except subprocess.TimeoutExpired:
            print(f"bench_study: pid {p.pid} did not exit on SIGTERM in 30 s: killed", file=sys.stderr)
            p.kill()
            p.wait()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--stop", type=float, default=5.0)
    ap.add_argument("--dist", default=str(ROOT / "dist"))
    ap.add_argument("--out", default=str(ROOT / "out" / "benchmarks" / "study.json"))
    args = ap.parse_args(argv)

    from experiments.study import run_study

    tmp, spec = study_spec(args, "bench_study")
    results = {}
    tables = {}

    def measure(name, workers, **kw):
        summary = run_study(spec, tmp / name, workers=workers, progress=False, **kw)
        ex = summary["execution"]
        results[name] = {
            "workers": workers, "ran_on": ex["ran_on"], "runs": ex["runs_this_session"],
            "wall_s": ex["wall_s"], "runs_per_s": ex["runs_per_s"],
            "mean_run_wall_s": ex["mean_run_wall_s"], "mean_step_s": ex["mean_step_s"],
            "mean_overhead_s": ex["mean_overhead_s"], "instances_loaded": ex["loaded"],
            "instances_reused": ex["reused"],
            "ok": summary["per_step"][0]["counts"]["ok"]}
        tables[name] = _table(tmp / name)

    measure("local_1", 1)
    measure("local_2", 2)
    address, procs = start_cluster(tmp)
    try:
        from distributed import Client
        with Client(address, timeout=60) as client:
            client.wait_for_workers(2, timeout=60)
            measure("dask_2", 2, dask=client)
    finally:
        stop_cluster(procs)
    rate1 = results["local_1"]["runs_per_s"]
    step1 = results["local_1"]["mean_step_s"]
    for r in results.values():
        r["parallel_efficiency"] = r["runs_per_s"] / (r["workers"] * rate1)
        # how much slower the same stepping ran with every core busy (the machine's part),
        # and the efficiency with that part taken out (the distribution's part)
        r["stepping_slowdown"] = r["mean_step_s"] / step1
        r["efficiency_beyond_machine"] = r["parallel_efficiency"] * r["stepping_slowdown"]
    same = tables["local_1"] == tables["local_2"] == tables["dask_2"]
    out = {"benchmark": "study", "runs": args.runs, "stop_s": args.stop, "step_s": 1e-3,
           "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                       "platform": platform.platform()},
           "date": time.strftime("%Y-%m-%d"), "same_table_everywhere": same,
           "driver_peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
           "results": results}
    print(f"{'where':<10} {'runs/s':>8} {'efficiency':>10} {'run ms':>8} {'stepping ms':>12} "
          f"{'overhead ms':>12} {'slowdown':>9} {'beyond':>7} {'loaded':>7} {'reused':>7}")
    for name, r in results.items():
        print(f"{name:<10} {r['runs_per_s']:8.3g} {r['parallel_efficiency']:10.0%} "
              f"{r['mean_run_wall_s'] * 1e3:8.1f} {r['mean_step_s'] * 1e3:12.1f} "
              f"{r['mean_overhead_s'] * 1e3:12.1f} {r['stepping_slowdown']:9.2f} "
              f"{r['efficiency_beyond_machine']:7.0%} {r['instances_loaded']:7d} {r['instances_reused']:7d}")
    print("slowdown: a run's stepping time against one worker's (the machine's share of the loss); "
          "beyond: the efficiency with it taken out (the distribution's share)")
    print(f"driver peak memory {out['driver_peak_rss_mb']:.0f} MB; the same table everywhere: {same}")
    dest = Path(args.out)
    dest.parent.mkdir(parents=True, exist_ok=True)
    dest.write_text(json.dumps(out, indent=2))
    try:
        shown = dest.resolve().relative_to(ROOT)
    except ValueError:
        shown = dest
    print(f"wrote {shown}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
