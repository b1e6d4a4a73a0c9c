"""Benchmark: the self-contained (native) FMUs against the Python flavour, every variant.

Usage::

    python benchmarks/bench_native.py [--before CHECKOUT] [--repeat 3] [--out benchmarks/results/native.json]

For this checkout (``after``: ``nnhfc build``, native FMUs) and, with ``--before``, for
another checkout of the project (its own default build, run with this venv's Python and
that checkout first on ``PYTHONPATH``), in one run:

* ``nnhfc run`` of every variant of the SSP (``SystemStructure``, ``IdealSensing``,
  ``TwoLinkCircle``, ``CompliantWall``, ``ThreeLinkWall``) and of the default system with
  learning off and with computed torque, 20 s at h = 1 ms: the whole command's wall time,
  its ``wall_time_s`` and real-time factor (loading included), and the stepping RTF
  (loading excluded: 19 s divided by the difference of a 20-s and a 1-s run's
  ``wall_time_s``);
* the C host (``tests/c_host/fmu_host.c``): µs per step of the closed loop (the
  difference of 20,000 and 1,000 steps over 19,000).

Medians over ``--repeat`` runs. With ``--paired ROUNDS``, also each variant's stepping
over the default's, round by round (this checkout only): the goal of issue 28, no
configuration slower than twice the default, read where the machine's drift falls on both. The goal (issue: self-contained FMUs): every variant at
RTF >= 30 with loading, none stepping in Python. Prints a table and writes JSON.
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

ROOT = Path(__file__).resolve().parents[1]
VARIANTS = [("SystemStructure", []), ("IdealSensing", []), ("TwoLinkCircle", []), ("CompliantWall", []),
            ("ThreeLinkWall", []), ("learning off", ["--set", "ctrl.learning=false"]),
            ("computed torque", ["--set", "ctrl.mode=computed_torque"])]


def _env(checkout: Path):
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(checkout)] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    return env


def _nnhfc(checkout, *args, timeout=1800):
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "nnhfc.cli", *map(str, args)], capture_output=True, text=True,
                       env=_env(checkout), cwd=checkout, timeout=timeout)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"bench_native: nnhfc {' '.join(map(str, args))} failed in {checkout}:\n{r.stderr[-3000:]}")
    return wall


def _run(checkout, dist, variant, extra, stop, tmp):
    ssp = f"{dist / 'HybridForceControl.ssp'}" + ("" if variant in ("learning off", "computed torque") else f":{variant}")
    out = Path(tmp) / "r.json"
    wall = _nnhfc(checkout, "run", ssp, *extra, "--stop", stop, "--out", Path(tmp) / "r.csv", "--json", out)
    doc = json.loads(out.read_text())
    return wall, doc["wall_time_s"], doc["real_time_factor"], doc["max_abs_e"]


def _host(tmp):
    import fmpy
    exe = Path(tmp) / "fmu_host"
    headers = Path(fmpy.__file__).parent / "c-code"
    subprocess.run(["cc", "-O2", "-I", str(headers), "-I", str(ROOT / "tests" / "c_host"), "-o", str(exe),
                    str(ROOT / "tests" / "c_host" / "fmu_host.c"), "-ldl", "-lpthread"], check=True)
    return exe


def _host_us(exe, dist, repeat):
    sys.path.insert(0, str(ROOT / "tests"))
    from test_native_fmu import plan2
    walls = {}
    with tempfile.TemporaryDirectory() as tmp:
        for steps in (1000, 20000):
            plan = Path(tmp) / f"plan{steps}.txt"
            plan.write_text(plan2(Path(dist), steps=steps))
            times = []
            for _ in range(repeat):
                t0 = time.perf_counter()
                subprocess.run([str(exe), str(plan)], check=True, capture_output=True)
                times.append(time.perf_counter() - t0)
            walls[steps] = statistics.median(times)
    return 1e6 * (walls[20000] - walls[1000]) / 19000, walls[20000]


def measure(checkout, repeat, exe, paired=0):
    with tempfile.TemporaryDirectory() as tmp:
        dist = Path(tmp) / "dist"
        _nnhfc(checkout, "build", "--out", dist)
        rows = {}
        for variant, extra in VARIANTS:
            long = [_run(checkout, dist, variant, extra, 20, tmp) for _ in range(repeat)]
            short = [_run(checkout, dist, variant, extra, 1, tmp) for _ in range(repeat)]
            w20 = statistics.median(r[1] for r in long)
            w1 = statistics.median(r[1] for r in short)
            rows[variant] = {"command_s": statistics.median(r[0] for r in long), "wall_time_s": w20,
                             "rtf_with_loading": 20.0 / w20, "stepping_rtf": 19.0 / max(w20 - w1, 1e-9),
                             "max_abs_e": long[0][3]}
        us, wall = _host_us(exe, dist, repeat)
        result = {"variants": rows, "c_host_us_per_step": us, "c_host_20000_steps_s": wall}
        if paired:
            result["paired"] = _paired(checkout, dist, paired, tmp)
        return result


def _paired(checkout, dist, rounds, tmp):
    """Each variant's stepping (the difference of a 20-s and a 1-s run's ``wall_time_s``)
    against the default's in the same round, over ``rounds`` rounds of every variant in turn:
    the machine's speed, which moves by a factor of 2 between minutes here, falls on both
    of a pair alike. ``{variant: {"ratios": [...], "median_ratio": ...}}``."""
    def stepping(variant, extra):
        return _run(checkout, dist, variant, extra, 20, tmp)[1] - _run(checkout, dist, variant, extra, 1, tmp)[1]
    ratios = {variant: [] for variant, _ in VARIANTS[1:]}
    for _ in range(rounds):
        for variant, extra in VARIANTS[1:]:
            default = stepping(*VARIANTS[0])
            ratios[variant].append(stepping(variant, extra) / default)
    return {variant: {"ratios": r, "median_ratio": statistics.median(r)} for variant, r in ratios.items()}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--before", type=Path, help="another checkout of the project, measured the same way")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--before-repeat", type=int, default=1,
                    help="runs of the before checkout (its Python-flavour variants take minutes)")
    ap.add_argument("--paired", type=int, default=0, metavar="ROUNDS",
                    help="also each variant's stepping over the default's, paired round by round (after only)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "native.json")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        exe = _host(tmp)
        result = {"machine": platform.platform(), "cpus": os.cpu_count(), "repeat": args.repeat,
                  "before_repeat": args.before_repeat,
                  "after": measure(ROOT, args.repeat, exe, args.paired)}
        if args.before:
            result["before"] = measure(args.before.resolve(), args.before_repeat, exe)
            result["before_commit"] = subprocess.run(["git", "-C", str(args.before), "rev-parse", "--short", "HEAD"],
                                                     capture_output=True, text=True).stdout.strip()
    result["after_commit"] = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                                            capture_output=True, text=True).stdout.strip()
    print(f"{'variant':<18} " + " ".join(f"{k:>26}" for k in ("before RTF (load, step)", "after RTF (load, step)")))
    for variant, _ in VARIANTS:
        cells = []
        for key in ("before", "after"):
            row = result.get(key, {}).get("variants", {}).get(variant)
            cells.append(f"{row['rtf_with_loading']:>12.1f} {row['stepping_rtf']:>13.1f}" if row else f"{'-':>26}")
        print(f"{variant:<18} " + " ".join(cells))
    for variant, pair in result["after"].get("paired", {}).items():
        print(f"{variant:<18} steps {pair['median_ratio']:.3f} times the default's (median of "
              f"{len(pair['ratios'])} paired rounds: {', '.join(f'{r:.2f}' for r in pair['ratios'])})")
    for key in ("before", "after"):
        if key in result:
            print(f"C host, {key}: {result[key]['c_host_us_per_step']:.2f} us per step "
                  f"({result[key]['c_host_20000_steps_s']:.3f} s for 20,000 steps)")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
