"""Benchmark: a study of many short runs, one run a task (before) against batches sized from
the runs' measured cost (after), on 1 and 2 local workers and on a two-worker Dask cluster.

Usage::

    python benchmarks/bench_study_batches.py [--runs 10000] [--stop 1] [--dist dist]
        [--out out/benchmarks/study_batches.json]

The study is ``bench_study.py``'s (Monte Carlo samples of the default rigid-wall system at
h = 1 ms), of ``--runs`` runs of ``--stop`` seconds: short runs, where a task's fixed cost
(a local pool's submit and pickling, Dask's scheduling) weighs most. Each of the six
configurations runs it into a fresh folder, in one process, alternating before and after:
"before" is ``experiments.study.BATCH_S`` set to 0 (every batch one parameter set, which is the
scheduling there was before batches), "after" the default. For each: runs per second (the
study's wall time, spec check and report excluded), the parallel efficiency against the
same flavour on 1 local worker, and the mean batch. The six tables must be the same (every
cell but the wall time and the real-time factor). Prints a table and writes JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_study import _table, start_cluster, stop_cluster, study_spec  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=10_000)
    ap.add_argument("--stop", type=float, default=1.0)
    ap.add_argument("--dist", default=str(ROOT / "dist"))
    ap.add_argument("--out", default="out/benchmarks/study_batches.json")
    args = ap.parse_args(argv)

    import experiments.study as study
    from experiments.study import run_study

    tmp, spec = study_spec(args, "bench_study_batches")
    after = dict(study.BATCH_S)
    sizes = []
    original = study.Batcher.next

    def counted(self):                       # the batches' sizes, for the table
        batch = original(self)
        if batch is not None:
            sizes.append(len(batch))
        return batch

    study.Batcher.next = counted
    results, tables = {}, {}

    def measure(name, workers, batch_s, **kw):
        study.BATCH_S.update(batch_s)
        sizes.clear()
        summary = run_study(spec, tmp / name, workers=workers, progress=False, **kw)
        ex = summary["execution"]
        results[name] = {"workers": workers, "ran_on": ex["ran_on"], "runs": ex["runs_this_session"],
                         "wall_s": ex["wall_s"], "runs_per_s": ex["runs_per_s"],
                         "mean_run_wall_s": ex["mean_run_wall_s"], "tasks": len(sizes),
                         "mean_batch": sum(sizes) / len(sizes), "largest_batch": max(sizes),
                         "batch_target_s": dict(batch_s)}
        tables[name] = _table(tmp / name)
        print(f"  {name}: {ex['runs_per_s']:.4g} runs/s, {len(sizes)} tasks", file=sys.stderr, flush=True)

    before = {k: 0.0 for k in after}
    measure("before_local_1", 1, before)
    measure("after_local_1", 1, after)
    measure("before_local_2", 2, before)
    measure("after_local_2", 2, after)
    address, procs = start_cluster(tmp)
    try:
        from distributed import Client
        with Client(address, timeout=60) as client:
            client.wait_for_workers(2, timeout=60)
            measure("before_dask_2", 2, before, dask=client)
            measure("after_dask_2", 2, after, dask=client)
    finally:
        stop_cluster(procs)
    study.Batcher.next = original
    for name, r in results.items():
        one = results[name.split("_", 1)[0] + "_local_1"]
        r["parallel_efficiency"] = r["runs_per_s"] / (r["workers"] * one["runs_per_s"])
    same = all(t == tables["before_local_1"] for t in tables.values())
    out = {"benchmark": "study_batches", "runs": args.runs, "stop_s": args.stop, "step_s": 1e-3,
           "command": "python " + " ".join([f"benchmarks/{Path(__file__).name}", *(argv or sys.argv[1:])]),
           "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                       "platform": platform.platform(), "load_average": os.getloadavg()},
           "date": time.strftime("%Y-%m-%d"), "same_table_everywhere": same, "results": results}
    print(f"{'where':<15} {'runs/s':>8} {'efficiency':>10} {'tasks':>7} {'mean batch':>10}")
    for name, r in results.items():
        print(f"{name:<15} {r['runs_per_s']:8.4g} {r['parallel_efficiency']:10.0%} {r['tasks']:7d} "
              f"{r['mean_batch']:10.1f}")
    print("efficiency: runs/s against workers x the same flavour's 1 local worker; "
          f"the same table everywhere: {same}")
    dest = Path(args.out)
    dest.parent.mkdir(parents=True, exist_ok=True)
    dest.write_text(json.dumps(out, indent=2))
    print(f"wrote {dest}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
