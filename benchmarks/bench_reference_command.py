"""Benchmark: ``nnhfc reference --stop 20`` as a user runs it, before and after, in one run.

Usage::

    python benchmarks/bench_reference_command.py --before ROOT_A [--after ROOT_B] [--rounds 7]
        [--out out/benchmarks/reference_command.json]

``ROOT_A`` and ``ROOT_B`` are checkouts of the project (``--after`` defaults to this one),
each built once (``nnhfc build``: numba's cache of its core, and since issue 28 its kernel
library, are in the user's cache). Each round runs ``python -m nnhfc.cli reference`` in a
fresh process of this Python with the checkout first on ``sys.path``, alternating which
checkout goes first, and records the whole command's wall time (interpreter start and
imports included, as a user waits for it), the ``wall_time_s`` it prints (the reference
itself: loading its kernels, integrating, sampling) and its figures. Medians are
reported; the figures of both must be the same to every digit, or it says so. A warm-up
run of each checkout first writes its bytecode (``PYTHONDONTWRITEBYTECODE`` is not
inherited).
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

HERE = Path(__file__).resolve().parent.parent


def run(root: Path, out: Path, stop: float, write_bytecode=False) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("NNHFC_JIT", "NNHFC_KERNEL_LIBRARY")}
    env["PYTHONPATH"] = str(root)
    if not write_bytecode:
        env["PYTHONDONTWRITEBYTECODE"] = "1"
    else:
        env.pop("PYTHONDONTWRITEBYTECODE", None)
    js = out.with_suffix(".json")
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "nnhfc.cli", "reference", "--stop", str(stop), "--out", str(out),
                        "--json", str(js)], env=env, cwd=root, capture_output=True, text=True)
    whole = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"{root}: nnhfc reference failed:\n{r.stderr[-2000:]}")
    figures = json.loads(js.read_text())
    return {"command_s": whole, "wall_time_s": figures.pop("wall_time_s"), "figures": figures,
            "solver": r.stdout.splitlines()[0]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--before", type=Path, required=True)
    ap.add_argument("--after", type=Path, default=HERE)
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--stop", type=float, default=20.0)
    ap.add_argument("--out", type=Path, default=Path("out/benchmarks/reference_command.json"))
    args = ap.parse_args(argv)
    sides = {"before": args.before.resolve(), "after": args.after.resolve()}
    results = {k: [] for k in sides}
    with tempfile.TemporaryDirectory() as tmp:
        for name, root in sides.items():
            run(root, Path(tmp) / f"warm-{name}.csv", 0.1, write_bytecode=True)
        for i in range(args.rounds):
            order = list(sides) if i % 2 == 0 else list(reversed(sides))
            for name in order:
                results[name].append(run(sides[name], Path(tmp) / f"{name}.csv", args.stop))
    report = {"machine": platform.platform(), "python": platform.python_version(), "cpus": os.cpu_count(),
              "stop": args.stop, "rounds": args.rounds, "command": " ".join(["python"] + sys.argv)}
    for name, runs in results.items():
        report[name] = {
            "root": str(sides[name]), "solver": runs[0]["solver"],
            "command_s_median": statistics.median(r["command_s"] for r in runs),
            "wall_time_s_median": statistics.median(r["wall_time_s"] for r in runs),
            "command_s": [round(r["command_s"], 4) for r in runs],
            "wall_time_s": [round(r["wall_time_s"], 4) for r in runs],
            "figures": runs[0]["figures"]}
    same = report["before"]["figures"] == report["after"]["figures"]
    report["same_figures"] = same
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + "\n")
    for name in sides:
        r = report[name]
        print(f"{name:6s} whole command {r['command_s_median']:.3f} s, wall_time_s {r['wall_time_s_median']:.3f} s"
              f"  ({r['solver']})")
    print("figures: the same to every digit" if same else "figures DIFFER: see the JSON")
    print(f"wrote {args.out}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
