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


class InProcess:
    """A project slave instantiated in this process, driven by variable name as a master
    drives it (``fmi2Set*`` before initialization, inputs, steps, outputs), so that its
    adapter runs as the source (the copy an FMU carries is out of a mutation tool's sight).

    ``cls`` is the slave class; ``resources`` a folder with ``nnhfc_build.json``, or None
    for the defaults (two joints)."""

    def __init__(self, cls, resources="/nonexistent", name="slave"):
        self.slave = cls(instance_name=name, resources=str(resources))
        self.vr = {v.name: vr for vr, v in self.slave.vars.items()}

    def setup(self, t0=0.0, **params):
        s = self.slave
        s.setup_experiment(t0)
        s.enter_initialization_mode()
        self.set(**params)
        status = s.exit_initialization_mode()
        assert s.error is None, s.error
        return status

    def set(self, **values):
        from pythonfmu.variables import Boolean, Integer, Real
        for name, value in values.items():
            if name not in self.vr:                  # an unindexed array name: every element
                self.set(**{e: value for e in self.vr if e.startswith(name + "[")})
                continue
            var = self.slave.vars[self.vr[name]]
            if isinstance(var, Real):
                self.slave.set_real([self.vr[name]], [float(value)])
            elif isinstance(var, Integer):
                self.slave.set_integer([self.vr[name]], [int(value)])
            elif isinstance(var, Boolean):
                self.slave.set_boolean([self.vr[name]], [bool(value)])
            else:
                self.slave.set_string([self.vr[name]], [str(value)])

    def set_array(self, family, values):
        self.set(**{f"{family}[{i + 1}]": v for i, v in enumerate(values)})

    def get(self, *names):
        return self.slave.get_real([self.vr[n] for n in names])

    def array(self, family, n):
        import numpy as np
        return np.array(self.get(*[f"{family}[{i + 1}]" for i in range(n)]))

    def messages(self):
        """``(status, text)`` of everything the slave logged."""
        return [(int(m.status), m.msg) for m in self.slave.log_queue]

    def restores_to_the_bit(self, t, h, state_name, read):
        """Save the state at ``t``, step by ``h``, restore, step again: the state array
        ``state_name`` and ``read()`` to the bit. Then a saved state of one value less
        is refused whole (fmi2Error, one line), changing nothing."""
        import json

        import numpy as np
        from pythonfmu.enums import Fmi2Status
        s = self.slave
        state = s._get_fmu_state()
        assert s.do_step(t, h)
        after = (getattr(s, state_name).copy(), read())
        assert s._set_fmu_state(state) is None and s.time == t
        assert s.do_step(t, h)
        np.testing.assert_array_equal(getattr(s, state_name), after[0])
        np.testing.assert_array_equal(read(), after[1])
        bad = json.loads(json.dumps(state))
        bad["state"][state_name] = bad["state"][state_name][:-1]
        kept = getattr(s, state_name).copy()
        assert s._set_fmu_state(bad) == Fmi2Status.error
        n = kept.size
        assert self.messages()[-1] == (int(Fmi2Status.error), f"fmi2SetFMUstate: it does not fit this instance "
                                       f"({state_name} has {n - 1} values, this FMU {n})")
        np.testing.assert_array_equal(getattr(s, state_name), kept)
        assert s.time == t + h


def described_with_units(inst, units):
    """Every element of each port family of ``units`` (an :class:`InProcess`) has a
    description that ends with its unit in parentheses, or with it followed by a remark in
    parentheses (``... (rad) (external reference: ...)``)."""
    for _vr, var in inst.slave.vars.items():
        family = var.name.split("[")[0]
        if family in units:
            text = var.description or ""
            unit = f"({units[family]})"
            assert text.endswith(unit) or f"{unit} (" in text, (var.name, text)
            assert text[0].islower(), (var.name, text)            # a phrase, as the others
