"""Benchmark: the speed of the FMUs, the master, the reference and the sweeps.

Usage::

    python benchmarks/bench_cosim.py [--dist dist] [--stop 20] [--out out/benchmarks/cosim.json]

(``nnhfc build`` first.) Prints a table and writes JSON with, for the default
scenario at h = 1 ms:

1. co-simulation through both FMUs with the project's master: wall time (with
   loading the FMUs, which is measured apart), microseconds per communication
   step, real-time factor; the same in a lean fmpy loop (one getReal, one
   setReal and one doStep per FMU per step); the master with its steps in
   Python instead of its C loop (``NNHFC_MASTER_NATIVE=0``); the IdealSensing
   variant (the tau-lambda loop solved by Newton at every point) with both
   loops; and with the kernels
   uncompiled (``NNHFC_JIT=0``: the slaves' Python side as plain Python; the steps
   still run in the FMUs' kernel library, as in a host without numba);
2. the same kernels stepped in-process without FMI, same step and sub-steps:
   the slaves' Python methods called directly;
3. the plain FMI call cost through fmpy (getReal, setReal, doStep per FMU),
   and floors: two empty slaves (five inputs, three outputs, a step that does
   nothing) in the same lean loop: pythonfmu slaves with pythonfmu's binary and
   with the project's, and the project's ``ArraySlave`` with native kernels
   (the floor of this design);
4. the monolithic reference of the scenario;
5. sweeps of 14 runs (1 s and the whole 20 s scenario), serial against
   parallel on the available cores.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def master_run(ssp, stop, variant=None):
    """``run_system`` of a variant (default: the default scenario), and its loading
    cost (a one-step run, after one that pays the process's one-time costs: imports,
    loading the C loop)."""
    from experiments.runs import run_system
    run_system(ssp, variant, stop=1e-3)
    t0 = time.perf_counter()
    run_system(ssp, variant, stop=1e-3)
    load = time.perf_counter() - t0
    t0 = time.perf_counter()
    res, m = run_system(ssp, variant, stop=stop)
    wall = time.perf_counter() - t0
    return {"wall_s": wall, "steps": m.n_steps, "us_per_step": wall / m.n_steps * 1e6,
            "real_time_factor": stop / wall, "load_s": load,
            "stepping_us_per_step": (wall - load) / m.n_steps * 1e6,
            "max_abs_e": float(np.max(np.abs(res["ctrl.e[1]"][len(res.time) // 2:]))),
            "newton_iterations": m.newton_iterations}


def master_run_env(ssp, stop, variant=None, **env):
    """:func:`master_run` in a fresh process with ``env`` set (``NNHFC_JIT=0`` ...)."""
    import subprocess
    code = (f"import sys, json; sys.path.insert(0, {str(ROOT / 'benchmarks')!r}); import bench_cosim as b; "
            f"print(json.dumps(b.master_run({ssp!r}, {stop!r}, {variant!r})))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                       env={**os.environ, **env})
    return json.loads(r.stdout.strip().splitlines()[-1])


def _open(path, name="b"):
    """One initialized instance of the FMU at ``path``: ``(fmu, {name: vr}, unzip dir)``."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    md = read_model_description(str(path))
    d = extract(str(path))
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName=name)
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    return fmu, {v.name: v.valueReference for v in md.modelVariables}, d


def _close(opened):
    import shutil
    for fmu, _, d in opened:
        fmu.terminate()
        fmu.freeInstance()
        shutil.rmtree(d, ignore_errors=True)


def _lean_loop(a, b, a_in, a_out, b_in, b_out, stop, h):
    """The lean fmpy loop: per step ``a`` gets ``b``'s outputs, ``b`` the first
    ``len(b_in)`` of ``a``'s, then both step (``a`` first), one getReal, one
    setReal and one doStep each. Returns the timing figures and the rest of
    ``a``'s outputs over the last half."""
    N = int(round(stop / h))
    nb = len(b_in)
    rest = []
    t0 = time.perf_counter()
    for k in range(N):
        t = k * h
        a.setReal(a_in, b.getReal(b_out))
        y = a.getReal(a_out)
        b.setReal(b_in, y[:nb])
        if k >= N // 2:
            rest.append(y[nb:])
        a.doStep(t, h)
        b.doStep(t, h)
    wall = time.perf_counter() - t0
    return {"wall_s": wall, "steps": N, "us_per_step": wall / N * 1e6, "real_time_factor": stop / wall}, rest


def lean_loop_run(dist, stop, h=1e-3):
    """Both FMUs in the leanest fmpy loop (value-reference lists built once),
    Gauss-Seidel with the controller stepped first, as ``tests/plain_fmpy_loop.py``."""
    opened = [_open(Path(dist) / f"{name}.fmu", name) for name in ("NNHybridController", "ConstrainedArm")]
    (ctrl, cvr, _), (plant, pvr, _) = opened
    meas = ["q[1]", "q[2]", "dq[1]", "dq[2]", "lambda[1]"]
    out, rest = _lean_loop(ctrl, plant, [cvr[k] for k in meas], [cvr["tau[1]"], cvr["tau[2]"], cvr["e[1]"]],
                           [pvr["tau[1]"], pvr["tau[2]"]], [pvr[k] for k in meas], stop, h)
    _close(opened)
    out["max_abs_e"] = float(np.max(np.abs(rest)))
    return out


EMPTY_SLAVE = """
from pythonfmu import Fmi2Causality, Fmi2Slave, Real


class {name}(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        for i in range({n_in}):
            setattr(self, f"u{{i}}", 0.0)
            self.register_variable(Real(f"u{{i}}", causality=Fmi2Causality.input))
        for i in range({n_out}):
            setattr(self, f"y{{i}}", 0.0)
            self.register_variable(Real(f"y{{i}}", causality=Fmi2Causality.output))

    def do_step(self, t, h):
        return True
"""


def empty_floor_run(stop, h=1e-3):
    """Two empty slaves in the lean loop of :func:`lean_loop_run` (5 values one
    way, 2 the other, as the default scenario): pythonfmu slaves with pythonfmu's binary,
    the floor of a Python FMU in the lean loop."""
    import subprocess
    import tempfile
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for kind in ("pythonfmu",):           # the project's own Python binary is gone: native FMUs
            paths = []
            for name, n_in, n_out in (("EmptyA", 5, 3), ("EmptyB", 2, 5)):
                name = f"{name}_{kind}"
                script = tmp / f"{name.lower()}.py"
                script.write_text(EMPTY_SLAVE.format(name=name, n_in=n_in, n_out=n_out))
                extra = []
                code = ("from pythonfmu.builder import FmuBuilder\n"
                        f"p = FmuBuilder.build_FMU({str(script)!r}, dest={str(tmp)!r}, "
                        f"project_files={extra!r}, needsExecutionTool=False)\n"
                        + "print(p)")
                r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                                   cwd=str(ROOT))
                paths.append(r.stdout.strip().splitlines()[-1])
            out[kind] = _lean_pair(paths, stop, h)
    return out


def _lean_pair(paths, stop, h):
    opened = [_open(path, f"empty{i}") for i, path in enumerate(paths)]
    (a, avr, _), (b, bvr, _) = opened

    def vrs(names, family, n):
        return [names[f"{family}{i}"] if f"{family}{i}" in names else names[f"{family}[{i + 1}]"]
                for i in range(n)]
    # EmptyA: inputs u0..u4, outputs y0..y2; EmptyB: u0, u1, y0..y4 (or u[1].., y[1]..)
    out, _ = _lean_loop(a, b, vrs(avr, "u", 5), vrs(avr, "y", 3), vrs(bvr, "u", 2), vrs(bvr, "y", 5), stop, h)
    _close(opened)
    del out["steps"]
    return out


def in_process_run(stop, h=1e-3):
    """The pythonfmu slave classes called directly: no FMI, no fmpy, same kernels."""
    from fmu_runtime.constrained_arm import ConstrainedArm
    from fmu_runtime.nn_hybrid_controller import NNHybridController
    ctrl = NNHybridController(instance_name="ctrl")
    plant = ConstrainedArm(instance_name="plant")
    for s in (ctrl, plant):
        s.setup_experiment(0.0)
        s.exit_initialization_mode()
    n = plant.tau.size
    N = int(round(stop / h))

    def exchange():
        if not plant._outputs_valid:
            plant._nnhfc_refresh()
        out = plant.outputs
        for arr, val in ((ctrl.q, out["q"]), (ctrl.dq, out["dq"]), (ctrl.lam, out["lambda"])):
            for i in range(arr.size):
                ctrl._set_input(arr, i, val[i], "x")
        ctrl._nnhfc_refresh()
        tau = ctrl.outputs["tau"]
        for i in range(n):
            plant._set_input(plant.tau, i, tau[i], "tau")

    t0 = time.perf_counter()
    exchange()
    for k in range(N):
        t = k * h
        plant.do_step(t, h)
        ctrl.do_step(t, h)
        exchange()
    wall = time.perf_counter() - t0
    return {"wall_s": wall, "us_per_step": wall / N * 1e6, "real_time_factor": stop / wall}


def fmi_call_cost(dist, repeat=20000):
    from fmpy import read_model_description
    out = {}
    for name in ("NNHybridController", "ConstrainedArm"):
        path = str(Path(dist) / f"{name}.fmu")
        md = read_model_description(path)
        opened = _open(path)
        fmu = opened[0]
        inp = [v.valueReference for v in md.modelVariables if v.causality == "input"][:1]
        outp = [v.valueReference for v in md.modelVariables if v.causality == "output"][:1]
        vals = fmu.getReal(inp)
        fmu.doStep(0.0, 1e-3)          # the first step loads the compiled kernels: not timed
        t0 = time.perf_counter()
        for _ in range(repeat):
            fmu.getReal(inp)
        get = (time.perf_counter() - t0) / repeat * 1e6
        t0 = time.perf_counter()
        for _ in range(repeat):
            fmu.setReal(inp, vals)
        set_ = (time.perf_counter() - t0) / repeat * 1e6
        fmu.getReal(outp)
        t0 = time.perf_counter()
        steps = 500            # the plant alone, with zero torque, leaves the wall at 0.89 s
        for k in range(1, steps + 1):
            fmu.doStep(k * 1e-3, 1e-3)
        step = (time.perf_counter() - t0) / steps * 1e6
        out[name] = {"getReal_us": get, "setReal_us": set_, "doStep_us": step}
        _close([opened])
    return out


def reference_run(stop):
    from experiments.reference import simulate_reference
    from experiments.scenarios import make_scenario
    sc = make_scenario("default")
    sc.stop_time = stop
    t0 = time.perf_counter()
    res = simulate_reference(sc, output_interval=1e-3)
    return {"wall_s": time.perf_counter() - t0, "nfev": res.meta["nfev"]}


def sweep_runs(ssp, runs=14, stop=1.0):
    """14 runs (K_f from 1 to 4.25) in a pool of 1 worker, then of one per core. The
    pools' fork server is started before the clock (both pools use it)."""
    from experiments.parallel import pool_map, process_pool
    from experiments.sweep import run_step
    with process_pool(1) as pool:
        pool.submit(int, 0).result()
    jobs = [(ssp, None, {"ctrl.Kf": str(1.0 + 0.25 * i)}, 1e-3, stop, None, {}) for i in range(runs)]
    out = {"run_s": stop}
    for workers in (1, os.cpu_count() or 1):
        t0 = time.perf_counter()
        pool_map(run_step, jobs, workers, progress=False)
        out[f"workers_{workers}_s"] = time.perf_counter() - t0
    cores = os.cpu_count() or 1
    out["parallel_efficiency"] = out["workers_1_s"] / (cores * out[f"workers_{cores}_s"])
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dist", default="dist")
    ap.add_argument("--stop", type=float, default=20.0)
    ap.add_argument("--out", default="out/benchmarks/cosim.json",
                    help="where the JSON goes (default: %(default)s, untracked; the recorded runs are "
                         "benchmarks/results/*.json: pass that path to record one)")
    args = ap.parse_args(argv)
    ssp = str(Path(args.dist) / "HybridForceControl.ssp")
    # the slave classes of the in-process run, imported before any FMU is loaded (a loaded
    # FMU puts its resources/ first on sys.path, where these packages lack the slave scripts)
    import fmu_runtime.constrained_arm  # noqa: F401
    import fmu_runtime.nn_hybrid_controller  # noqa: F401
    results = {"machine": platform.platform(), "python": platform.python_version(),
               "cores": os.cpu_count(), "stop": args.stop}
    from experiments.progress import Tracker
    tracker = Tracker(15, "bench_cosim")
    tracker.start("master")
    results["master"] = master_run(ssp, args.stop)
    tracker.start("master python loop")
    results["master_python_loop"] = master_run_env(ssp, args.stop, NNHFC_MASTER_NATIVE="0")
    tracker.start("master ideal sensing")
    results["master_ideal_sensing"] = master_run_env(ssp, args.stop, "IdealSensing")
    tracker.start("master ideal sensing python loop")
    results["master_ideal_sensing_python_loop"] = master_run_env(ssp, args.stop, "IdealSensing",
                                                                 NNHFC_MASTER_NATIVE="0")
    tracker.start("master uncompiled")
    results["master_uncompiled"] = master_run_env(ssp, min(args.stop, 2.0), NNHFC_JIT="0")
    tracker.start("lean fmpy loop")
    results["lean_fmpy_loop"] = lean_loop_run(args.dist, args.stop)
    tracker.start("in process")
    results["in_process"] = in_process_run(args.stop)
    tracker.start("fmi calls")
    results["fmi_calls"] = fmi_call_cost(args.dist)
    tracker.start("empty floor")
    results["empty_floor"] = empty_floor_run(args.stop)
    tracker.start("reference")
    results["reference"] = reference_run(args.stop)
    tracker.start("sweep 14")
    results["sweep_14"] = sweep_runs(ssp)
    tracker.start("sweep 14 full")
    results["sweep_14_full"] = sweep_runs(ssp, stop=args.stop)
    tracker.close()
    m, p = results["master"], results["in_process"]
    print(f"1 master, both FMUs      {m['wall_s']:8.2f} s  {m['us_per_step']:8.1f} us/step  RTF {m['real_time_factor']:.3f}"
          f"  (loading {m['load_s']:.3f} s; stepping {m['stepping_us_per_step']:.1f} us/step,"
          f" RTF {1e3 / m['stepping_us_per_step']:.1f})")
    for key, label in (("master_python_loop", "Python loop"), ("master_ideal_sensing", "ideal sensing"),
                       ("master_ideal_sensing_python_loop", "ideal, Py loop"),
                       ("master_uncompiled", "NNHFC_JIT=0")):
        u = results[key]
        print(f"1 master, {label:<14} {u['wall_s']:8.2f} s  {u['us_per_step']:8.1f} us/step  RTF {u['real_time_factor']:.3f}"
              f"  ({u['steps']} steps)")
    lean = results["lean_fmpy_loop"]
    print(f"1 lean fmpy loop         {lean['wall_s']:8.2f} s  {lean['us_per_step']:8.1f} us/step  RTF {lean['real_time_factor']:.3f}")
    print(f"2 in-process, methods    {p['wall_s']:8.2f} s  {p['us_per_step']:8.1f} us/step  RTF {p['real_time_factor']:.3f}")
    for name, c in results["fmi_calls"].items():
        print(f"3 {name:<22} getReal {c['getReal_us']:6.1f} us  setReal {c['setReal_us']:6.1f} us  doStep {c['doStep_us']:7.1f} us")
    for kind, f in results["empty_floor"].items():
        print(f"3 two empty slaves, lean loop, {kind:<18} {f['us_per_step']:6.1f} us/step  RTF {f['real_time_factor']:.1f}")
    print(f"4 reference {args.stop:g} s         {results['reference']['wall_s']:8.2f} s  ({results['reference']['nfev']} evaluations)")
    cores = os.cpu_count()
    for key in ("sweep_14", "sweep_14_full"):
        s = results[key]
        print(f"5 sweep of 14 runs of {s['run_s']:g} s: serial {s['workers_1_s']:.1f} s, {cores} workers "
              f"{s[f'workers_{cores}_s']:.1f} s, efficiency {100 * s['parallel_efficiency']:.0f} %")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
