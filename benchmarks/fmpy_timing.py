"""Timing of the FMUs from a host that has fmpy and numpy only (no project code imported).

Usage::

    python fmpy_timing.py first DIST FMU          # instantiate .. first doStep of one FMU
    python fmpy_timing.py loop DIST [--stop T]    # the lean fmpy loop over both FMUs
    python fmpy_timing.py loop3 DIST [--stop T]   # the same over FMI 3.0 FMUs (arrays)
    python fmpy_timing.py raw DIST | raw3 DIST    # both with the FMUs' C functions called directly
    python fmpy_timing.py calls DIST | calls3 DIST  # raw, each kind of call timed apart

Prints one line of JSON. ``first``: seconds from ``fmi2Instantiate`` to the
return of the first ``fmi2DoStep`` (setupExperiment and initialization
included), and where the FMU's native entry points came from. ``loop``: the
lean loop of ``tests/plain_fmpy_loop.py`` (one getReal, one setReal and one
doStep per FMU per step, h = 1 ms), its stepping time alone (loading and
initialization apart), microseconds per step and the real-time factor. ``loop3``:
that loop over the FMI 3.0 FMUs (``nnhfc build --fmi 3``), one fmi3GetFloat64 and one
fmi3SetFloat64 per FMU per step over the arrays ``q``, ``dq``, ``lambda`` and ``tau``
(one value reference each). ``raw`` and ``raw3``: the same calls, to the FMUs' own C
functions through ctypes with arguments built once (what fmpy's wrappers add, left out).
``calls``/``calls3``: the raw loop with each of its six calls timed on its own
(microseconds per call: the plant's get, the controller's set, the controller's get, the
plant's set, the controller's and the plant's doStep).
"""

import argparse
import json
import os
import shutil
import sys
import time

from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave


def load(path, name, fmi3=False):
    """An FMU of ``path`` loaded by fmpy (FMI 2.0, or 3.0 with ``fmi3``): the slave, its value
    references by name, the folder it was extracted to."""
    from fmpy.fmi3 import FMU3Slave
    md = read_model_description(path)
    unzip = extract(path)
    fmu = (FMU3Slave if fmi3 else FMU2Slave)(guid=md.guid, unzipDirectory=unzip,
                                             modelIdentifier=md.coSimulation.modelIdentifier,
                                             instanceName=name)
    return fmu, {v.name: v.valueReference for v in md.modelVariables}, unzip


def initialize(fmu, fmi3=False):
    """Instantiate and initialize at t = 0 (FMI 3.0 takes the time at initialization)."""
    fmu.instantiate()
    if fmi3:
        fmu.enterInitializationMode(startTime=0.0)
    else:
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
    fmu.exitInitializationMode()


def pair(dist, fmi3=False):
    """Both FMUs of ``dist`` loaded and initialized: ``(ctrl, its value references), (plant,
    its), [folders], seconds the initialization took``."""
    (ctrl, cvr, cdir), (plant, pvr, pdir) = (load(os.path.join(dist, f), n, fmi3) for f, n in (
        ("NNHybridController.fmu", "ctrl"), ("ConstrainedArm.fmu", "plant")))
    t0 = time.perf_counter()
    for fmu in (ctrl, plant):
        initialize(fmu, fmi3)
    return (ctrl, cvr), (plant, pvr), [cdir, pdir], time.perf_counter() - t0


def close(fmus, dirs):
    for fmu in fmus:
        fmu.terminate()
        fmu.freeInstance()
    for d in dirs:
        shutil.rmtree(d, ignore_errors=True)


def figures(stop, wall, steps):
    return {"wall_s": wall, "steps": steps, "us_per_step": wall / steps * 1e6,
            "real_time_factor": stop / wall, "kernels": kernels()}


def kernels():
    accel = sys.modules.get("plant_models.accel")
    return {k: v.source for k, v in accel.NATIVE_KERNELS.items()} if accel else {}


def first(dist, name):
    fmu, _, unzip = load(os.path.join(dist, name), "x")
    t0 = time.perf_counter()
    initialize(fmu)
    fmu.doStep(0.0, 1e-3)
    seconds = time.perf_counter() - t0
    out = {"first_step_s": seconds, "kernels": kernels()}
    close([fmu], [unzip])
    return out


def loop(dist, stop, h=1e-3):
    (ctrl, cvr), (plant, pvr), dirs, load_s = pair(dist)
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
    close([ctrl, plant], dirs)
    return {"load_s": load_s, **figures(stop, wall, steps)}


def loop3(dist, stop, h=1e-3):
    (ctrl, cvr), (plant, pvr), dirs, load_s = pair(dist, fmi3=True)
    meas = ["q", "dq", "lambda"]                       # 2 + 2 + 1 values
    p_out, c_in = [pvr[n] for n in meas], [cvr[n] for n in meas]
    c_out, p_in = [cvr["tau"]], [pvr["tau"]]
    steps = int(round(stop / h))
    t0 = time.perf_counter()
    for k in range(steps):
        t = k * h
        ctrl.setFloat64(c_in, plant.getFloat64(p_out, nValues=5))
        plant.setFloat64(p_in, ctrl.getFloat64(c_out, nValues=2))
        ctrl.doStep(t, h)
        plant.doStep(t, h)
    wall = time.perf_counter() - t0
    close([ctrl, plant], dirs)
    return {"load_s": load_s, **figures(stop, wall, steps)}


#: the C functions the raw loop calls: get, set, doStep
RAW_FUNCTIONS = {False: ("fmi2GetReal", "fmi2SetReal", "fmi2DoStep"),
                 True: ("fmi3GetFloat64", "fmi3SetFloat64", "fmi3DoStep")}


def raw_loop(dist, stop, fmi3, h=1e-3, per_call=False):
    """``loop``/``loop3`` with each FMU's C functions called directly (status checked)."""
    import ctypes
    (ctrl, cvr), (plant, pvr), dirs, _ = pair(dist, fmi3)
    meas = ["q", "dq", "lambda"] if fmi3 else ["q[1]", "q[2]", "dq[1]", "dq[2]", "lambda[1]"]
    taus = ["tau"] if fmi3 else ["tau[1]", "tau[2]"]

    def refs(names, table):
        return (ctypes.c_uint * len(names))(*[table[n] for n in names]), len(names)

    p_out, n_po = refs(meas, pvr)
    c_in, n_ci = refs(meas, cvr)
    c_out, n_co = refs(taus, cvr)
    p_in, n_pi = refs(taus, pvr)
    buf5, buf2 = (ctypes.c_double * 5)(), (ctypes.c_double * 2)()
    cc, pc = ctrl.component, plant.component
    get, set_, step = (getattr(plant.dll, n) for n in RAW_FUNCTIONS[fmi3])
    cget, cset, cstep = (getattr(ctrl.dll, n) for n in RAW_FUNCTIONS[fmi3])
    if fmi3:
        flags = [ctypes.c_bool() for _ in range(3)]
        last = ctypes.c_double()
        extra = [ctypes.byref(f) for f in flags] + [ctypes.byref(last)]
        calls = [lambda: get(pc, p_out, n_po, buf5, 5), lambda: cset(cc, c_in, n_ci, buf5, 5),
                 lambda: cget(cc, c_out, n_co, buf2, 2), lambda: set_(pc, p_in, n_pi, buf2, 2)]
        steps_ = [lambda t: cstep(cc, ctypes.c_double(t), ctypes.c_double(h), True, *extra),
                  lambda t: step(pc, ctypes.c_double(t), ctypes.c_double(h), True, *extra)]
    else:
        calls = [lambda: get(pc, p_out, n_po, buf5), lambda: cset(cc, c_in, n_ci, buf5),
                 lambda: cget(cc, c_out, n_co, buf2), lambda: set_(pc, p_in, n_pi, buf2)]
        steps_ = [lambda t: cstep(cc, ctypes.c_double(t), ctypes.c_double(h), 1),
                  lambda t: step(pc, ctypes.c_double(t), ctypes.c_double(h), 1)]
    for f in (get, set_, step, cget, cset, cstep):
        f.restype = ctypes.c_int
    n = int(round(stop / h))
    each = [0.0] * 6
    clock = time.perf_counter
    t0 = time.perf_counter()
    for k in range(n):
        for i, c in enumerate(calls):
            if per_call:
                a = clock()
            if c() > 1:
                raise SystemExit("a call failed")
            if per_call:
                each[i] += clock() - a
        for i, s_ in enumerate(steps_):
            if per_call:
                a = clock()
            if s_(k * h) > 1:
                raise SystemExit("a step failed")
            if per_call:
                each[4 + i] += clock() - a
    wall = time.perf_counter() - t0
    close([ctrl, plant], dirs)
    out = figures(stop, wall, n)
    if per_call:
        names = ("plant_get", "ctrl_set", "ctrl_get", "plant_set", "ctrl_doStep", "plant_doStep")
        out["us_per_call"] = {k: e / n * 1e6 for k, e in zip(names, each)}
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("what", choices=["first", "loop", "loop3", "raw", "raw3", "calls", "calls3"])
    ap.add_argument("dist")
    ap.add_argument("fmu", nargs="?")
    ap.add_argument("--stop", type=float, default=20.0)
    a = ap.parse_args()
    if a.what == "first":
        print(json.dumps(first(a.dist, a.fmu)))
    elif a.what in ("raw", "raw3", "calls", "calls3"):
        print(json.dumps(raw_loop(a.dist, a.stop, fmi3=a.what.endswith("3"), per_call=a.what.startswith("calls"))))
    else:
        print(json.dumps((loop3 if a.what == "loop3" else loop)(a.dist, a.stop)))


if __name__ == "__main__":
    main()
