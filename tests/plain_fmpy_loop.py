"""A plain fmpy co-simulation loop of the two FMUs (no project code imported).

Usage: python plain_fmpy_loop.py DIST_DIR [--set plant|ctrl.NAME=VALUE ...] [--stop T] [--step H] [--save E.npy]
Prints JSON: max |e[1]| over the last half, the final time, and where each native
entry point came from (``kernels``: "library", "numba" or null, read from the FMUs'
own ``plant_models.accel`` in this process).
It stands for a user with only fmpy and numpy: every input set from the outputs at t, then
the controller and the plant step, which is the project master's Jacobi (``nnhfc run
--algorithm jacobi`` gives the same e[1] to the last bit: tests/test_fmus.py).
"""
import argparse
import json
import os
import shutil
import sys

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave


def load(path, name):
    md = read_model_description(path)
    unzip = extract(path)
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName=name)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    types = {v.name: v.type for v in md.modelVariables}
    return fmu, vr, types, unzip


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("dist")
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--stop", type=float, default=20.0)
    ap.add_argument("--step", type=float, default=1e-3)
    ap.add_argument("--save", help="write e[1] at every point to this .npy file")
    a = ap.parse_args()
    ctrl, cvr, ctypes, cdir = load(os.path.join(a.dist, "NNHybridController.fmu"), "ctrl")
    plant, pvr, ptypes, pdir = load(os.path.join(a.dist, "ConstrainedArm.fmu"), "plant")
    for fmu in (ctrl, plant):
        fmu.instantiate(loggingOn=bool(os.environ.get("FMU_LOG")))
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
    for item in a.set:
        name, value = item.split("=", 1)
        comp, var = name.split(".", 1)
        fmu, vr, types = (ctrl, cvr, ctypes) if comp == "ctrl" else (plant, pvr, ptypes)
        if types[var] == "Boolean":
            fmu.setBoolean([vr[var]], [value.lower() in ("1", "true")])
        else:
            fmu.setReal([vr[var]], [float(value)])
    for fmu in (ctrl, plant):
        fmu.exitInitializationMode()
    n = sum(1 for k in pvr if k.startswith("tau["))
    m = sum(1 for k in pvr if k.startswith("lambda["))
    p_out = [pvr[f"q[{i}]"] for i in range(1, n + 1)] + [pvr[f"dq[{i}]"] for i in range(1, n + 1)] + \
            [pvr[f"lambda[{j}]"] for j in range(1, m + 1)]
    c_in = [cvr[f"q[{i}]"] for i in range(1, n + 1)] + [cvr[f"dq[{i}]"] for i in range(1, n + 1)] + \
           [cvr[f"lambda[{j}]"] for j in range(1, m + 1)]
    c_out = [cvr[f"tau[{i}]"] for i in range(1, n + 1)] + [cvr["e[1]"]]
    p_in = [pvr[f"tau[{i}]"] for i in range(1, n + 1)]
    steps = int(round(a.stop / a.step))
    e = np.empty(steps + 1)
    for k in range(steps + 1):
        t = k * a.step
        ctrl.setReal(c_in, plant.getReal(p_out))
        y = ctrl.getReal(c_out)
        e[k] = y[-1]
        plant.setReal(p_in, y[:n])
        if k == steps:
            break
        ctrl.doStep(t, a.step)       # fmpy raises on a non-OK status
        plant.doStep(t, a.step)
    for fmu in (ctrl, plant):
        fmu.terminate()
        fmu.freeInstance()
    shutil.rmtree(cdir, ignore_errors=True)
    shutil.rmtree(pdir, ignore_errors=True)
    if a.save:
        np.save(a.save, e)
    half = e[len(e) // 2:]
    accel = sys.modules.get("plant_models.accel")
    kernels = {k: v.source for k, v in accel.NATIVE_KERNELS.items()} if accel else {}
    print(json.dumps({"max_abs_e": float(np.max(np.abs(half))), "t_end": steps * a.step, "kernels": kernels}))


if __name__ == "__main__":
    main()
