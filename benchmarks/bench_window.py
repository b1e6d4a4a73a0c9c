"""Benchmark: ``nnhfc run``'s window phase by phase, two checkouts alternated on one SSP.

Usage::

    python benchmarks/bench_window.py --before CHECKOUT_A [--after CHECKOUT_B] [--dist DIST]
        [--variant SystemStructure] [--stop 20] [--rounds 10] [--out out/benchmarks/window.json]

Each round runs ``nnhfc run DIST/HybridForceControl.ssp --quiet`` once from each checkout (the
order alternates round by round), each in a fresh process of this Python with the checkout
first on ``sys.path``, on the same SSP (``--dist``: an ``nnhfc build``'s folder, default this
checkout's ``dist/``), writing its CSV to a file that the run before wrote (as a user's
repeated runs do). Inside the process, ``time.perf_counter`` around each phase of the
master's window: opening the SSP, ``Master.setup`` (the FMUs' extraction, model descriptions
and binaries), the initialization, assembling the C program, the C steps, the recorder's and
the divergence check's work between blocks, freeing the FMUs, the sinks' tail (waiting for
the CSV's last rows) and the rest; and the ``wall_time_s`` the run prints. From outside, the
whole process's seconds (interpreter and imports included).

Prints medians and minimums of every phase for both checkouts, the median of the round by
round ratios of ``wall_time_s`` and of the whole process, and whether the two runs' CSVs
are the same bytes; writes every round as JSON. On a shared machine the steps' share moves
by a factor of 2 from one minute to the next: the phases around them, and the paired
ratios, are what compares two checkouts.
"""

from __future__ import annotations

import argparse
import filecmp
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: what each phase times: (module, object, attribute); a checkout that lacks one is not timed there
PHASES = {
    "open_system": ("cosim.system", None, "open_system"),
    "setup": ("cosim.master", "Master", "setup"),
    "initialize": ("cosim.master", "Master", "initialize"),
    "build_program": ("cosim.master", "Master", "_build_program"),
    "c_steps": ("cosim.native_loop", "Program", "run"),
    "recorder_between_blocks": ("cosim.observers", "Recorder", "stepped"),
    "divergence_check": ("cosim.observers", "DivergenceDetector", "stepped"),
    "free": ("cosim.master", "Master", "_free"),
    "sinks_tail": ("cosim.observers", "BackgroundSinks", "close"),
}

#: the program each run executes (argv: the SSP with its variant, stop, CSV path)
PROBE = r"""
import contextlib, importlib, io, json, sys, time
phases = json.loads(sys.argv[4])
from nnhfc import cli
spent = {}
def timed(key, owner, name):
    f = getattr(owner, name)
    def wrapper(*a, **k):
        t = time.perf_counter()
        try:
            return f(*a, **k)
        finally:
            spent[key] = spent.get(key, 0.0) + time.perf_counter() - t
    setattr(owner, name, wrapper)
for key, (module, cls, name) in phases.items():
    owner = importlib.import_module(module)
    owner = getattr(owner, cls, None) if cls else owner
    if owner is not None and hasattr(owner, name):
        timed(key, owner, name)
out = io.StringIO()
with contextlib.redirect_stdout(out):
    code = cli.main(["run", sys.argv[1], "--quiet", "--stop", sys.argv[2], "--out", sys.argv[3]], own_process=True)
wall = float(next(l for l in out.getvalue().splitlines() if l.startswith("wall_time_s")).split()[1])
inner = sum(spent.values())                     # no phase is inside another
print(json.dumps({"code": code, "wall_time_s": wall, "phases_ms": {**{k: 1e3 * v for k, v in spent.items()},
                  "rest": 1e3 * (wall - inner)}}))
"""


def _run(root, ssp, stop, csv):
    env = dict(os.environ, PYTHONPATH=str(root), OPENBLAS_NUM_THREADS="1")
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-c", PROBE, ssp, str(stop), str(csv), json.dumps(PHASES)],
                       cwd=root, env=env, capture_output=True, text=True)
    process_s = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"bench_window: nnhfc run from {root} failed:\n{r.stderr[-2000:]}")
    result = json.loads(r.stdout.strip().splitlines()[-1])
    result["process_s"] = process_s
    return result


def _commit(root):
    r = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True)
    return r.stdout.strip() or None


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--before", type=Path, required=True, help="a checkout of the project")
    ap.add_argument("--after", type=Path, default=ROOT, help="another one (default: this checkout)")
    ap.add_argument("--dist", type=Path, default=ROOT / "dist", help="the nnhfc build whose SSP both run")
    ap.add_argument("--variant", default="SystemStructure")
    ap.add_argument("--stop", type=float, default=20.0)
    ap.add_argument("--rounds", type=int, default=10)
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "benchmarks" / "window.json")
    args = ap.parse_args(argv)
    ssp = args.dist.resolve() / "HybridForceControl.ssp"
    if not ssp.is_file():
        ap.error(f"--dist {args.dist}: no HybridForceControl.ssp (run nnhfc build)")
    roots = {"before": args.before.resolve(), "after": args.after.resolve()}
    rounds = {key: [] for key in roots}
    with tempfile.TemporaryDirectory() as tmp:
        csv = {key: Path(tmp) / f"{key}.csv" for key in roots}
        for key, root in roots.items():                     # warm-up: bytecode, caches, the CSV there
            _run(root, f"{ssp}:{args.variant}", args.stop, csv[key])
        for i in range(args.rounds):
            order = list(roots) if i % 2 == 0 else list(roots)[::-1]
            for key in order:
                rounds[key].append(_run(roots[key], f"{ssp}:{args.variant}", args.stop, csv[key]))
        same_csv = filecmp.cmp(csv["before"], csv["after"], shallow=False)
    summary = {}
    for key, runs in rounds.items():
        names = sorted({n for r in runs for n in r["phases_ms"]})
        summary[key] = {
            "wall_time_s": {"median": statistics.median(r["wall_time_s"] for r in runs),
                            "min": min(r["wall_time_s"] for r in runs)},
            "process_s": {"median": statistics.median(r["process_s"] for r in runs),
                          "min": min(r["process_s"] for r in runs)},
            "phases_ms": {n: {"median": statistics.median(r["phases_ms"].get(n, 0.0) for r in runs),
                              "min": min(r["phases_ms"].get(n, 0.0) for r in runs)} for n in names}}
    ratio = {what: statistics.median(a[what] / b[what] for a, b in zip(rounds["after"], rounds["before"]))
             for what in ("wall_time_s", "process_s")}
    result = {"benchmark": "window", "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]),
              "ssp": str(ssp), "variant": args.variant, "stop_s": args.stop, "rounds": args.rounds,
              "roots": {k: str(v) for k, v in roots.items()}, "commits": {k: _commit(v) for k, v in roots.items()},
              "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "load_average": os.getloadavg()},
              "date": time.strftime("%Y-%m-%d"), "summary": summary,
              "median_ratio_after_over_before": ratio, "same_csv_bytes": same_csv, "runs": rounds}
    names = sorted(set(summary["before"]["phases_ms"]) | set(summary["after"]["phases_ms"]))
    print(f"{'phase (ms)':26s} {'before median':>14s} {'min':>8s} {'after median':>14s} {'min':>8s}")
    for n in names:
        b, a = summary["before"]["phases_ms"].get(n), summary["after"]["phases_ms"].get(n)
        cells = [f"{x['median']:14.2f} {x['min']:8.2f}" if x else f"{'-':>14s} {'-':>8s}" for x in (b, a)]
        print(f"{n:26s} {cells[0]} {cells[1]}")
    for what in ("wall_time_s", "process_s"):
        print(f"{what}: median {summary['before'][what]['median']:.4f} -> {summary['after'][what]['median']:.4f} s "
              f"(min {summary['before'][what]['min']:.4f} -> {summary['after'][what]['min']:.4f}); "
              f"round by round after/before: median {ratio[what]:.3f}")
    print("the CSVs: " + ("the same bytes" if same_csv else "DIFFERENT"))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
