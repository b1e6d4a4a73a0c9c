"""Benchmark: one co-simulation step of the default system in the plain C host, two builds alternated.

Usage::

    python benchmarks/bench_step.py --before DIST_A --after DIST_B [--rounds 9] [--out benchmarks/results/step.json]

Each ``DIST`` is the output folder of an ``nnhfc build`` (of this checkout or another). The
C host (``tests/c_host/fmu_host.c``: dlopen, the closed loop of both FMUs with a state
rollback halfway, nothing of Python) runs 1,000 and 20,000 steps of the default system at
h = 1 ms; a round runs both builds, before then after, so that the machine's drift falls
on both alike. The figure is microseconds per step, ``(t(20,000) - t(1,000)) / 19,000``:
the FMUs' stepping without their loading. With ``--instructions`` (valgrind installed),
also the instructions per step, counted by callgrind over 1,000 and 5,000 steps: a figure
that a loaded machine does not move. Prints the medians and writes every round as JSON.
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


def _host(tmp):
    import fmpy
    exe = Path(tmp) / "fmu_host"
    subprocess.run(["cc", "-O2", "-I", str(Path(fmpy.__file__).parent / "c-code"), "-I", str(ROOT / "tests" / "c_host"),
                    "-o", str(exe), str(ROOT / "tests" / "c_host" / "fmu_host.c"), "-ldl", "-lpthread"], check=True)
    return exe


def _wall(exe, plan):
    t0 = time.perf_counter()
    subprocess.run([str(exe), str(plan)], check=True, capture_output=True)
    return time.perf_counter() - t0


def _instructions(exe, plan):
    r = subprocess.run(["valgrind", "--tool=callgrind", "--callgrind-out-file=/dev/null", str(exe), str(plan)],
                       capture_output=True, text=True, check=True)
    return int(re.search(r"Collected : (\d+)", r.stderr).group(1))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--before", type=Path, required=True, help="an nnhfc build's output folder")
    ap.add_argument("--after", type=Path, required=True, help="another one")
    ap.add_argument("--rounds", type=int, default=9)
    ap.add_argument("--instructions", action="store_true", help="count instructions per step with valgrind")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "step.json")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT / "tests"))
    from test_native_fmu import plan2
    rounds = {"before": [], "after": []}
    with tempfile.TemporaryDirectory() as tmp:
        exe = _host(tmp)
        plans = {}
        for key in rounds:
            for steps in (1000, 5000, 20000):
                plans[key, steps] = Path(tmp) / f"{key}{steps}.txt"
                plans[key, steps].write_text(plan2(getattr(args, key).resolve(), steps=steps))
        for _ in range(args.rounds):
            for key in rounds:
                short, long = _wall(exe, plans[key, 1000]), _wall(exe, plans[key, 20000])
                rounds[key].append(1e6 * (long - short) / 19000)
        instructions = {key: (_instructions(exe, plans[key, 5000]) - _instructions(exe, plans[key, 1000])) / 4000
                        for key in rounds} if args.instructions else None
    result = {"machine": platform.platform(), "cpus": os.cpu_count(), "load_average": os.getloadavg(),
              "before": str(args.before), "after": str(args.after), "us_per_step": rounds,
              "median_us_per_step": {k: statistics.median(v) for k, v in rounds.items()},
              "median_ratio_after_over_before": statistics.median(a / b for a, b in zip(rounds["after"],
                                                                                       rounds["before"])),
              "instructions_per_step": instructions}
    for key in rounds:
        print(f"{key:>6}: {result['median_us_per_step'][key]:.2f} us per step (median of {args.rounds}; "
              f"{min(rounds[key]):.2f} to {max(rounds[key]):.2f})")
    print(f"after / before, round by round: median {result['median_ratio_after_over_before']:.3f}")
    if instructions:
        print("instructions per step: " + ", ".join(f"{k} {v:.0f}" for k, v in instructions.items()))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
