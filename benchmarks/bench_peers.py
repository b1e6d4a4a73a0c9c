"""Benchmark: the project's master against its peers on the same FMU pair, before and after,
in one run (issue 28's table).

Usage::

    python benchmarks/bench_peers.py --before ROOT_A [--after ROOT_B] [--stop 20] [--rounds 3]
        [--out out/benchmarks/peers.json]

``ROOT_A`` and ``ROOT_B`` are checkouts of the project, each with its build in ``dist/``
(``nnhfc build``; ``--after`` defaults to this checkout). Each engine runs the default
system (h = 1 ms, ``--stop`` seconds) in a fresh process of this Python, with the checkout
first on ``sys.path``, and times itself:

* ``nnhfc run``: the whole command (``python -m nnhfc.cli run --quiet``, interpreter start
  and imports included, as a user waits for it), and the ``wall_time_s`` it reports
  (loading the FMUs, initialization, the steps, the CSV);
* the project's master in-process: ``run_system`` after a one-step run that pays the
  process's one-time costs, so that loading (a second one-step run) and stepping per step
  are apart;
* the lean fmpy loop (``benchmarks/fmpy_timing.py loop``: one getReal, setReal and doStep
  per FMU per step), its stepping alone (loading excluded, as in the issue);
* fmpy's ``simulate_fmu`` of the container FMU (``HybridForceControlSystem.fmu``, fmpy's
  defaults: its own output interval), loading included;
* libcosim (``libcosimpy``) on the SSP, loading included;
* OMSimulator's Python API on the SSP (with its result file, as its users run it),
  loading included, where the tools folder has it (``NNHFC_TOOLS``, else ``../shared/tools``).

Every engine runs with ``OPENBLAS_NUM_THREADS=1`` (what ``nnhfc``'s command line sets for
itself; for the Python peers it keeps numpy's idle BLAS threads off the second core).
A warm-up run of each checkout first writes its bytecode (as ``pip install`` does; this
machine sets ``PYTHONDONTWRITEBYTECODE``, which the engines' processes do not inherit).
The rounds alternate which checkout goes first; the medians are reported. The goal: the
project's master (``nnhfc run``'s ``wall_time_s``, loading included) at least 3 times
faster than the lean loop (loading excluded) in the same run; against a ``--before`` of
6b5ba78, the issue's other goals too, as figures and as ratios to that commit in the same run
(:data:`ISSUE_28`). Prints the table and writes JSON.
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
import textwrap
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
TOOLS = Path(os.environ.get("NNHFC_TOOLS", ROOT.parent / "shared" / "tools"))
SSP, CONTAINER = "HybridForceControl.ssp", "HybridForceControlSystem.fmu"

#: issue 28's figures of 6b5ba78 on this machine (its text: ``wall_time_s`` 0.71 s, the whole
#: command 2.2-2.8 s, of which the low end, stepping about 10 us a step) and its goals. The
#: machine runs at speeds up to 2x apart from one minute to the next: against a ``--before``
#: of 6b5ba78 each goal is also judged as the ratio it asks for (goal / figure), after over
#: before in the same run, which the speed of the moment does not move
ISSUE_28 = {"commit": "6b5ba78",
            "figures": {"wall_time_s": 0.71, "whole_command_s": 2.2, "stepping_us": 10.0},
            "goals": {"wall_time_s": 0.15, "whole_command_s": 0.6, "stepping_us": 6.0}}


def issue_goals(table, commits):
    """Each goal of :data:`ISSUE_28`: this run's figure after and before, their ratio, the
    ratio the goal asks for, whether the figure and the ratio meet it, and the figure at the
    issue's speed (after x the issue's figure / before); None unless ``before`` is 6b5ba78."""
    if not (commits.get("before") or "").startswith(ISSUE_28["commit"]):
        return None
    fig = {"wall_time_s": lambda w: table[w]["nnhfc run"]["wall_s"],
           "whole_command_s": lambda w: table[w]["nnhfc run"]["process_s"],
           "stepping_us": lambda w: table[w]["master"]["stepping_us_per_step"]}
    out = {}
    for key, goal in ISSUE_28["goals"].items():
        after, before, figure = fig[key]("after"), fig[key]("before"), ISSUE_28["figures"][key]
        out[key] = {"after": after, "before": before, "ratio": after / before, "goal": goal,
                    "goal_ratio": goal / figure, "met": after <= goal, "ratio_met": after / before <= goal / figure,
                    "at_the_issues_speed": after * figure / before}
    return out


#: each engine's script: prints one line of JSON with its own timings (``wall_s``: loading
#: included; ``steps``); run with the checkout first on sys.path, in a scratch folder
SCRIPTS = {
    "master": """
        import time
        if EXPERIMENTS:
            from experiments.runs import run_system
        else:                                      # a checkout from before the experiments package
            from cosim.system import run_system
        run_system(SSP, stop=1e-3)                 # the process's one-time costs
        t0 = time.perf_counter(); run_system(SSP, stop=1e-3); load = time.perf_counter() - t0
        t0 = time.perf_counter(); res, m = run_system(SSP, stop=STOP); wall = time.perf_counter() - t0
        print(json.dumps({"wall_s": wall, "load_s": load, "steps": m.n_steps,
                          "stepping_us_per_step": (wall - load) / m.n_steps * 1e6}))
    """,
    "container": """
        import time
        t0 = time.perf_counter()
        from fmpy import simulate_fmu
        res = simulate_fmu(CONTAINER, stop_time=STOP)
        wall = time.perf_counter() - t0
        print(json.dumps({"wall_s": wall, "rows": len(res)}))
    """,
    "libcosim": """
        import time
        from libcosimpy.CosimExecution import CosimExecution
        t0 = time.perf_counter()
        ex = CosimExecution.from_ssp_file(SSP, step_size=1_000_000)
        assert ex.simulate_until(int(round(STOP * 1e9)))
        wall = time.perf_counter() - t0
        print(json.dumps({"wall_s": wall, "steps": int(round(STOP * 1e3))}))
    """,
    "omsimulator": """
        import sys, time
        sys.path.insert(0, TOOLS + "/omsimulator/lib/x86_64-linux-gnu")
        t0 = time.perf_counter()
        from OMSimulator import SSP as OmsSSP
        model = OmsSSP(SSP)
        sim = model.instantiate()
        sim.setResultFile("oms.csv"); sim.setStopTime(STOP); sim.setFixedStepSize(1e-3)
        sim.initialize(); sim.simulate(); sim.terminate(); sim.delete()
        wall = time.perf_counter() - t0
        print(json.dumps({"wall_s": wall, "steps": int(round(STOP * 1e3))}))
    """,
}


def run_engine(kind, root, stop, scratch):
    """One engine's run over ``root``'s build: its JSON (timings), with the process's own
    wall time as ``process_s``."""
    dist = Path(root) / "dist"
    # bytecode written and reused, as a `pip install` leaves it (this machine sets
    # PYTHONDONTWRITEBYTECODE: an editable checkout then compiled its modules in every run,
    # some inside the run's own wall_time_s); the first round is a warm-up that writes it
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONDONTWRITEBYTECODE")}
    env.update(PYTHONPATH=str(root), OPENBLAS_NUM_THREADS=env.get("OPENBLAS_NUM_THREADS", "1"))
    if kind == "nnhfc run":
        out = Path(scratch) / "run.json"
        cmd = [sys.executable, "-m", "nnhfc.cli", "run", str(dist / SSP), "--stop", repr(stop), "--quiet",
               "--out", str(Path(scratch) / "run.csv"), "--json", str(out)]
    elif kind == "lean loop":
        cmd = [sys.executable, str(HERE / "fmpy_timing.py"), "loop", str(dist), "--stop", repr(stop)]
    else:
        head = (f"import json\nSSP = {str(dist / SSP)!r}\nCONTAINER = {str(dist / CONTAINER)!r}\n"
                f"STOP = {stop!r}\nTOOLS = {str(TOOLS)!r}\n"
                # (an editable install of another checkout would lend its own experiments/)
                f"EXPERIMENTS = {(Path(root) / 'experiments').is_dir()!r}\n")
        cmd = [sys.executable, "-c", head + textwrap.dedent(SCRIPTS[kind])]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=scratch, timeout=1800)
    process = time.perf_counter() - t0
    if r.returncode != 0:
        raise RuntimeError(f"{kind} over {root} failed:\n{r.stderr[-3000:]}")
    if kind == "nnhfc run":
        figs = json.loads(out.read_text())
        return {"process_s": process, "wall_s": figs["wall_time_s"], "steps": figs["steps"]}
    # the last line of JSON (libcosim and OMSimulator print their own logs too)
    line = json.loads(next(x for x in reversed(r.stdout.splitlines()) if x.startswith('{"')))
    if kind == "lean loop":                  # fmpy_timing: stepping alone
        line = {"stepping_s": line["wall_s"], "steps": line["steps"],
                "stepping_us_per_step": line["us_per_step"]}
    return {"process_s": process, **line}


def engines():
    """The engines this machine can run."""
    kinds = ["nnhfc run", "master", "lean loop", "container"]
    try:
        import libcosimpy  # noqa: F401
        kinds.append("libcosim")
    except ImportError:
        print("libcosimpy is not installed: libcosim left out", file=sys.stderr)
    if (TOOLS / "omsimulator" / "lib" / "x86_64-linux-gnu" / "OMSimulator").is_dir():
        kinds.append("omsimulator")
    else:
        print(f"no OMSimulator in {TOOLS}: left out (NNHFC_TOOLS names the tools folder)", file=sys.stderr)
    return kinds


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", type=Path, required=True, help="a checkout with its build in dist/")
    ap.add_argument("--after", type=Path, default=ROOT, help="a checkout with its build in dist/ (default: this one)")
    ap.add_argument("--stop", type=float, default=20.0)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--out", default="out/benchmarks/peers.json",
                    help="where the JSON goes (default: %(default)s, untracked; the recorded run is "
                         "benchmarks/results/peers.json)")
    a = ap.parse_args(argv)
    roots = {"before": a.before.resolve(), "after": a.after.resolve()}
    for name, root in roots.items():
        if not (root / "dist" / SSP).is_file():
            raise SystemExit(f"--{name} {root}: no dist/{SSP} (run `nnhfc build` there first)")
    kinds = engines()
    runs = {(w, k): [] for w in roots for k in kinds}
    with tempfile.TemporaryDirectory(prefix="nnhfc_peers_") as scratch:
        for which, root in roots.items():           # warm-up: bytecode, the OS's file cache
            print(f"warm-up: {which} ...", flush=True)
            for kind in ("nnhfc run", "master"):
                run_engine(kind, root, min(a.stop, 0.1), scratch)
        for i in range(a.rounds):
            order = list(roots) if i % 2 == 0 else list(reversed(roots))
            for which in order:
                for kind in kinds:
                    print(f"round {i + 1}/{a.rounds}: {which}: {kind} ...", flush=True)
                    runs[(which, kind)].append(run_engine(kind, roots[which], a.stop, scratch))
    table = {}
    for (which, kind), rows in runs.items():
        med = {key: statistics.median(r[key] for r in rows) for key in rows[0] if isinstance(rows[0][key], float)}
        seconds = med.get("wall_s", med.get("stepping_s"))
        table.setdefault(which, {})[kind] = {**med, "real_time_factor": a.stop / seconds, "rounds": rows}
    goal = {w: table[w]["lean loop"]["stepping_s"] / table[w]["nnhfc run"]["wall_s"] for w in roots}
    result = {"benchmark": "peers", "stop_s": a.stop, "step_s": 1e-3, "rounds": a.rounds,
              "command": "python benchmarks/bench_peers.py " + " ".join(argv if argv is not None else sys.argv[1:]),
              "roots": {w: str(r) for w, r in roots.items()},
              "commits": {w: _commit(r) for w, r in roots.items()},
              "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                          "platform": platform.platform(),
                          "load_average": os.getloadavg() if hasattr(os, "getloadavg") else None},
              "date": time.strftime("%Y-%m-%d"), "table": table,
              "master_over_lean_loop": goal,
              "issue_28_goals": issue_goals(table, {w: _commit(r) for w, r in roots.items()}),
              "notes": "wall_s: loading included (nnhfc run: its wall_time_s; process_s adds the "
                       "interpreter and imports); lean loop: stepping alone; medians of the rounds"}
    print()
    print(f"{'engine on the same FMUs':34s} " + " ".join(f"{w + ' s':>10s} {'RTF':>7s}" for w in roots))
    for kind in kinds:
        cells = []
        for w in roots:
            row = table[w][kind]
            s = row.get("wall_s", row.get("stepping_s"))
            cells.append(f"{s:10.3f} {a.stop / s:7.1f}")
        label = {"nnhfc run": "nnhfc run (wall_time_s, loading)", "master": "master in-process (loading)",
                 "lean loop": "lean fmpy loop (loading excluded)", "container": "fmpy simulate_fmu, container",
                 "libcosim": "libcosim (SSP)", "omsimulator": "OMSimulator Python API (SSP)"}[kind]
        print(f"{label:34s} " + " ".join(cells))
    for w in roots:
        print(f"{w}: whole nnhfc run command {table[w]['nnhfc run']['process_s']:.3f} s; master stepping "
              f"{table[w]['master']['stepping_us_per_step']:.2f} us/step; nnhfc run is "
              f"{goal[w]:.2f}x the lean loop (goal: 3x)")
    goals = result["issue_28_goals"]
    if goals:
        print(f"issue 28's goals against {ISSUE_28['commit']} in this run (ratio: after / before; "
              "the goal's: goal / the issue's figure of 6b5ba78):")
        for key, g in goals.items():
            print(f"  {key}: {g['after']:.4g} (before {g['before']:.4g}), goal {g['goal']:g}: "
                  f"{'met' if g['met'] else 'missed'}; ratio {g['ratio']:.3f}, goal's {g['goal_ratio']:.3f}: "
                  f"{'met' if g['ratio_met'] else 'missed'}; at the issue's speed {g['at_the_issues_speed']:.4g}")
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {a.out}")
    return 0


def _commit(root):
    r = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    return r.stdout.strip() or None


if __name__ == "__main__":
    sys.exit(main())
