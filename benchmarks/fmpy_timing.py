"""Timing of the FMUs from a host that has fmpy and numpy only (no project code imported).

Usage::

    python fmpy_timing.py first DIST FMU          # instantiate .. first doStep of one FMU
    python fmpy_timing.py loop DIST [--stop T]    # the lean fmpy loop over both FMUs

Prints one line of JSON. ``first``: seconds from ``fmi2Instantiate`` to the
return of the first ``fmi2DoStep`` (setupExperiment and initialization
included), and where the FMU's native entry points came from. ``loop``: the
lean loop of ``tests/plain_fmpy_loop.py`` (one getReal, one setReal and one
doStep per FMU per step, h = 1 ms), its stepping time alone (loading and
initialization apart), microseconds per step and the real-time factor.
"""

import argparse
import json
import os
import shutil
import sys
import time

from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave


def load(path, name):
    md = read_model_description(path)
    unzip = extract(path)
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName=name)
    return fmu, {v.name: v.valueReference for v in md.modelVariables}, unzip


def kernels():
    accel = sys.modules.get("fmu_runtime.accel")
    return {k: v.source for k, v in accel.NATIVE_KERNELS.items()} if accel else {}


def first(dist, name):
    fmu, _, unzip = load(os.path.join(dist, name), "x")
    t0 = time.perf_counter()
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    fmu.doStep(0.0, 1e-3)
    seconds = time.perf_counter() - t0
    out = {"first_step_s": seconds, "kernels": kernels()}
    fmu.terminate()
    fmu.freeInstance()
    shutil.rmtree(unzip, ignore_errors=True)
    return out


def loop(dist, stop, h=1e-3):
    ctrl, cvr, cdir = load(os.path.join(dist, "NNHybridController.fmu"), "ctrl")
    plant, pvr, pdir = load(os.path.join(dist, "ConstrainedArm.fmu"), "plant")
    t0 = time.perf_counter()
    for fmu in (ctrl, plant):
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
    load_s = time.perf_counter() - t0
    meas = ["q[1]", "q[2]", "dq[1]", "dq[2]", "lambda[1]"]
    p_out, c_in = [pvr[n] for n in meas], [cvr[n] for n in meas]
    c_out, p_in = [cvr["tau[1]"], cvr["tau[2]"]], [pvr["tau[1]"], pvr["tau[2]"]]
    steps = int(round(stop / h))
    t0 = time.perf_counter()
    for k in range(steps):
        t = k * h
        ctrl.setReal(c_in, plant.getReal(p_out))
        plant.setReal(p_in, ctrl.getReal(c_out))
        ctrl.doStep(t, h)
        plant.doStep(t, h)
    wall = time.perf_counter() - t0
    out = {"load_s": load_s, "wall_s": wall, "steps": steps, "us_per_step": wall / steps * 1e6,
           "real_time_factor": stop / wall, "kernels": kernels()}
    for fmu in (ctrl, plant):
        fmu.terminate()
        fmu.freeInstance()
    shutil.rmtree(cdir, ignore_errors=True)
    shutil.rmtree(pdir, ignore_errors=True)
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("what", choices=["first", "loop"])
    ap.add_argument("dist")
    ap.add_argument("fmu", nargs="?")
    ap.add_argument("--stop", type=float, default=20.0)
    a = ap.parse_args()
    print(json.dumps(first(a.dist, a.fmu) if a.what == "first" else loop(a.dist, a.stop)))


if __name__ == "__main__":
    main()
