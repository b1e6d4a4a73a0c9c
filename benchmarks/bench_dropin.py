"""Benchmark: the FMUs outside the project's environment (drop-in anywhere).

Usage::

    python benchmarks/bench_dropin.py [--stop 20] [--out out/benchmarks/dropin.json]

Builds both FMUs into a temporary folder, makes a second venv holding only fmpy
and numpy, and measures in that venv and in this one (the project's, with
numba), each FMU:

* **with its kernel library** (``binaries/linux64/nnhfc_kernels.so``, what
  ``nnhfc build`` ships now), and
* **without it** (the same FMU with the library removed: what every host got
  before, the kernels compiled by numba in the host where it is installed, as
  Python loops where it is not),

the lean fmpy loop over both FMUs (one getReal, setReal and doStep per FMU
per step, h = 1 ms; real-time factor of the stepping), and the first
instantiate-to-first-step of each FMU in a fresh process with empty ``HOME``,
``XDG_CACHE_HOME`` and ``NNHFC_CACHE_DIR``. The goal: RTF >= 30 and <= 1 s in
both venvs. Each loop runs ``--repeat`` times (the median is reported), each
first step with the library in as many fresh processes (the slowest is
reported). Prints a table and writes JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TIMING = ROOT / "benchmarks" / "fmpy_timing.py"
FMUS = ("NNHybridController.fmu", "ConstrainedArm.fmu")
LIBRARY = "binaries/linux64/nnhfc_kernels.so"


def without_library(src: Path, dest: Path):
    """The FMUs of ``src`` with their kernel library removed, in ``dest``."""
    dest.mkdir(parents=True)
    for name in FMUS:
        with zipfile.ZipFile(src / name) as zin, zipfile.ZipFile(dest / name, "w", zipfile.ZIP_DEFLATED) as zout:
            for info in zin.infolist():
                if info.filename != LIBRARY:
                    zout.writestr(info, zin.read(info.filename))


def run(python, *args, env=None):
    r = subprocess.run([str(python), str(TIMING), *map(str, args)], capture_output=True, text=True,
                       env=env, timeout=1800)
    if r.returncode != 0:
        raise SystemExit(f"bench_dropin: {' '.join(map(str, args))} failed:\n{r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def empty_caches(tmp: Path, tag: str) -> dict:
    home = tmp / f"home-{tag}"
    home.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.update(HOME=str(home), XDG_CACHE_HOME=str(home / ".cache"), NNHFC_CACHE_DIR=str(home / "kernels"))
    return env


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--stop", type=float, default=20.0)
    ap.add_argument("--repeat", type=int, default=3, help="loops per case (the median is reported), and "
                    "fresh processes per FMU with its library (the slowest is reported)")
    ap.add_argument("--out", default="out/benchmarks/dropin.json",
                    help="where the JSON goes (default: %(default)s, untracked; the recorded runs are "
                         "benchmarks/results/*.json: pass that path to record one)")
    a = ap.parse_args()
    results = {"machine": {"python": platform.python_version(), "cpus": os.cpu_count(),
                           "platform": platform.platform()}, "stop": a.stop, "runs": []}
    with tempfile.TemporaryDirectory(prefix="nnhfc_dropin_") as tmp:
        tmp = Path(tmp)
        print("building the FMUs ...", flush=True)
        subprocess.run([sys.executable, "-m", "nnhfc.cli", "build", "--out", str(tmp / "with")], check=True,
                       capture_output=True, cwd=ROOT)
        without_library(tmp / "with", tmp / "without")
        print("making a venv with only fmpy and numpy ...", flush=True)
        subprocess.run([sys.executable, "-m", "venv", str(tmp / "venv")], check=True)
        bare = tmp / "venv" / "bin" / "python"
        subprocess.run([str(bare), "-m", "pip", "install", "--quiet", "fmpy", "numpy"], check=True,
                       capture_output=True)
        hosts = {"project venv (numba)": Path(sys.executable), "venv with fmpy and numpy only": bare}
        k = 0
        for host, python in hosts.items():
            for kind in ("with", "without"):
                dist = tmp / kind
                print(f"{host}, FMUs {kind} their kernel library ...", flush=True)
                row = {"host": host, "fmus": f"{kind} kernel library"}
                loops = sorted((run(python, "loop", dist, "--stop", a.stop) for _ in range(a.repeat)),
                               key=lambda r: r["us_per_step"])
                row["loop"] = {**loops[len(loops) // 2], "us_per_step_all": [r["us_per_step"] for r in loops]}
                # a fresh process each: without the library the first step compiles (15 s): once
                for fmu in FMUS:
                    firsts = []
                    for _ in range(a.repeat if kind == "with" else 1):
                        k += 1
                        firsts.append(run(python, "first", dist, fmu, env=empty_caches(tmp, str(k))))
                    worst = max(firsts, key=lambda r: r["first_step_s"])
                    row[f"first_{fmu[:-4]}"] = {**worst, "first_step_s_all": [r["first_step_s"] for r in firsts]}
                results["runs"].append(row)
    print()
    print(f"{'host':32s} {'FMUs':24s} {'loop us/step':>13s} {'RTF':>7s}  first step (slowest): controller, plant")
    for row in results["runs"]:
        loop = row["loop"]
        firsts = ", ".join(f"{row[f'first_{f[:-4]}']['first_step_s']:.3g} s" for f in FMUS)
        print(f"{row['host']:32s} {row['fmus']:24s} {loop['us_per_step']:13.1f} {loop['real_time_factor']:7.1f}  {firsts}")
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(results, indent=1) + "\n")
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
