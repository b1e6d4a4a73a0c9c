"""Loading an FMU with fmpy and talking to it by variable name (test helper)."""

import shutil

from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave


class Instance:
    """One FMU instance: ``inst["tau[1]"]``, ``inst.set(**{"q[1]": 1.0})``."""

    def __init__(self, path, name="inst", unzip=None):
        self.md = read_model_description(str(path))
        self.unzip = unzip or extract(str(path))
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzip,
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.fmu.instantiate(loggingOn=True)

    def vr(self, name):
        return self.vars[name].valueReference

    def setup(self, **params):
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        self.set(**params)
        self.fmu.exitInitializationMode()
        return self

    def set(self, **values):
        for name, value in values.items():
            t = self.vars[name].type
            if t == "Real":
                self.fmu.setReal([self.vr(name)], [float(value)])
            elif t == "Integer":
                self.fmu.setInteger([self.vr(name)], [int(value)])
            elif t == "Boolean":
                self.fmu.setBoolean([self.vr(name)], [bool(value)])
            else:
                self.fmu.setString([self.vr(name)], [str(value)])

    def __getitem__(self, name):
        return self.fmu.getReal([self.vr(name)])[0]

    def get(self, names):
        return self.fmu.getReal([self.vr(n) for n in names])

    def family(self, base):
        return [n for n in self.vars if n.startswith(base + "[")]

    def close(self, remove=True):
        try:
            self.fmu.terminate()
        finally:
            self.fmu.freeInstance()
            if remove:
                shutil.rmtree(self.unzip, ignore_errors=True)
