"""Benchmark: the speed of the FMUs, the master, the reference and the sweeps.

Usage::

    python benchmarks/bench_cosim.py [--dist dist] [--stop 20] [--out benchmarks/results/cosim.json]

(``nnhfc build`` first.) Prints a table and writes JSON with, for the default
scenario at h = 1 ms:

1. co-simulation through both FMUs with the project's master: wall time,
   microseconds per communication step, real-time factor; and the same in a
   lean fmpy loop (one getReal, one setReal and one doStep per FMU per step);
2. the same slaves stepped in-process without FMI (their Python classes called
   directly, same step and sub-steps): the ratio of (1) to (2) is the cost of FMI;
3. the plain FMI call cost through fmpy (getReal, setReal, doStep per FMU),
   and the floor of this design: two empty pythonfmu slaves (five inputs,
   three outputs, a do_step that does nothing) in the same lean loop, with the
   project's FMI binary and with pythonfmu's;
4. the monolithic reference of the scenario;
5. a sweep of 14 short runs, serial against parallel on the available cores.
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


def master_run(ssp, stop):
    from cosim.system import run_system
    t0 = time.perf_counter()
    res, m = run_system(ssp, stop=stop)
    wall = time.perf_counter() - t0
    return {"wall_s": wall, "steps": m.n_steps, "us_per_step": wall / m.n_steps * 1e6,
            "real_time_factor": stop / wall, "max_abs_e": float(np.max(np.abs(res["ctrl.e[1]"][len(res.time) // 2:])))}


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
    way, 2 the other, as the default scenario), for both FMI binaries."""
    import subprocess
    import tempfile
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for binary in ("nnhfc", "pythonfmu"):
            paths = []
            for name, n_in, n_out in ((f"EmptyA_{binary}", 5, 3), (f"EmptyB_{binary}", 2, 5)):
                script = tmp / f"{name.lower()}.py"
                script.write_text(EMPTY_SLAVE.format(name=name, n_in=n_in, n_out=n_out))
                code = ("from pythonfmu.builder import FmuBuilder\n"
                        "from nnhfc.native import compile_binary, install\n"
                        f"p = FmuBuilder.build_FMU({str(script)!r}, dest={str(tmp)!r}, needsExecutionTool=False)\n"
                        + (f"install(p, compile_binary({str(tmp / 'b.so')!r}))\n" if binary == "nnhfc" else "")
                        + "print(p)")
                r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
                paths.append(r.stdout.strip().splitlines()[-1])
            out[binary] = _lean_pair(paths, stop, h)
    return out


def _lean_pair(paths, stop, h):
    opened = [_open(path, f"empty{i}") for i, path in enumerate(paths)]
    (a, _, _), (b, _, _) = opened
    # EmptyA: inputs u0..u4 (vr 0-4), outputs y0..y2 (5-7); EmptyB: u0, u1 (0, 1), y0..y4 (2-6)
    out, _ = _lean_loop(a, b, [0, 1, 2, 3, 4], [5, 6, 7], [0, 1], [2, 3, 4, 5, 6], stop, h)
    _close(opened)
    del out["steps"]
    return out


def in_process_run(stop, h=1e-3):
    """The pythonfmu slave classes called directly: no FMI, no fmpy, same kernels."""
    from fmu_controller.controller_fmu import NNHybridController
    from plant_models.plant_fmu import ConstrainedArm
    ctrl = NNHybridController(instance_name="ctrl")
    plant = ConstrainedArm(instance_name="plant")
    for s in (ctrl, plant):
        s.setup_experiment(0.0)
        s.exit_initialization_mode()
    n = plant.tau.size
    N = int(round(stop / h))

    def exchange():
        if not plant._flags[0]:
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
        for k in range(steps):
            fmu.doStep(k * 1e-3, 1e-3)
        step = (time.perf_counter() - t0) / steps * 1e6
        out[name] = {"getReal_us": get, "setReal_us": set_, "doStep_us": step}
        _close([opened])
    return out


def reference_run(stop):
    from cosim.reference import simulate_reference
    from cosim.scenarios import make_scenario
    sc = make_scenario("default")
    sc.stop_time = stop
    t0 = time.perf_counter()
    res = simulate_reference(sc, output_interval=1e-3)
    return {"wall_s": time.perf_counter() - t0, "nfev": res.meta["nfev"]}


def sweep_runs(ssp, runs=14, stop=1.0):
    from cosim.sweep import _pool_map, run_step
    jobs = [(ssp, None, {"ctrl.Kf": str(1.0 + 0.25 * i)}, 1e-3, stop, None, {}) for i in range(runs)]
    out = {}
    for workers in (1, os.cpu_count() or 1):
        t0 = time.perf_counter()
        _pool_map(run_step, jobs, workers, progress=False)
        out[f"workers_{workers}_s"] = time.perf_counter() - t0
    cores = os.cpu_count() or 1
    out["parallel_efficiency"] = out["workers_1_s"] / (cores * out[f"workers_{cores}_s"])
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dist", default="dist")
    ap.add_argument("--stop", type=float, default=20.0)
    ap.add_argument("--out", default="benchmarks/results/cosim.json")
    args = ap.parse_args(argv)
    ssp = str(Path(args.dist) / "HybridForceControl.ssp")
    # the slave classes of the in-process run, imported before any FMU is loaded (a loaded
    # FMU puts its resources/ first on sys.path, where these packages lack the slave scripts)
    import fmu_controller.controller_fmu  # noqa: F401
    import plant_models.plant_fmu  # noqa: F401
    results = {"machine": platform.platform(), "python": platform.python_version(),
               "cores": os.cpu_count(), "stop": args.stop}
    results["master"] = master_run(ssp, args.stop)
    results["lean_fmpy_loop"] = lean_loop_run(args.dist, args.stop)
    results["in_process"] = in_process_run(args.stop)
    results["fmi_cost_ratio"] = results["master"]["wall_s"] / results["in_process"]["wall_s"]
    results["fmi_calls"] = fmi_call_cost(args.dist)
    results["empty_floor"] = empty_floor_run(args.stop)
    results["reference"] = reference_run(args.stop)
    results["sweep_14"] = sweep_runs(ssp)
    m, p = results["master"], results["in_process"]
    print(f"1 master, both FMUs      {m['wall_s']:8.2f} s  {m['us_per_step']:8.0f} us/step  RTF {m['real_time_factor']:.3f}")
    lean = results["lean_fmpy_loop"]
    print(f"1 lean fmpy loop         {lean['wall_s']:8.2f} s  {lean['us_per_step']:8.0f} us/step  RTF {lean['real_time_factor']:.3f}")
    print(f"2 in-process, no FMI     {p['wall_s']:8.2f} s  {p['us_per_step']:8.0f} us/step  RTF {p['real_time_factor']:.3f}")
    print(f"  cost of FMI (1)/(2)    {results['fmi_cost_ratio']:8.3f}")
    for name, c in results["fmi_calls"].items():
        print(f"3 {name:<22} getReal {c['getReal_us']:6.1f} us  setReal {c['setReal_us']:6.1f} us  doStep {c['doStep_us']:7.0f} us")
    for binary, f in results["empty_floor"].items():
        print(f"3 two empty slaves, lean loop, {binary + ' binary':<16} {f['us_per_step']:6.1f} us/step  RTF {f['real_time_factor']:.1f}")
    print(f"4 reference {args.stop:g} s         {results['reference']['wall_s']:8.2f} s  ({results['reference']['nfev']} evaluations)")
    s = results["sweep_14"]
    cores = os.cpu_count()
    print(f"5 sweep of 14 runs       serial {s['workers_1_s']:.1f} s, {cores} workers {s[f'workers_{cores}_s']:.1f} s, "
          f"efficiency {100 * s['parallel_efficiency']:.0f} %")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
