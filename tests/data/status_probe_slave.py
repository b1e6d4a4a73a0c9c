"""A pythonfmu slave that fails on request (test of nnhfc's FMI binary).

``mode`` chooses what ``do_step`` does: 0 OK, 1 raise ValueError, 2 raise an
exception carrying ``fmi2_status = 2`` (Discard), 3 return
``Fmi2Status.warning``, 4 return False, 5 log an Error message and return True.
"""
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.enums import Fmi2Status


class Discarded(Exception):
    fmi2_status = 2


class StatusProbe(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.mode = 0
        self.x = 0.0
        self.register_variable(Integer("mode", causality=Fmi2Causality.parameter,
                                       variability=Fmi2Variability.tunable))
        self.register_variable(Real("x", causality=Fmi2Causality.output))

    def do_step(self, t, h):
        m = self.mode
        if m == 1:
            raise ValueError("mode 1: a plain exception")
        if m == 2:
            raise Discarded("mode 2: step refused")
        self.x += h
        if m == 3:
            return Fmi2Status.warning
        if m == 4:
            return False
        if m == 5:
            self.log("mode 5: logged error, step taken", Fmi2Status.error)
        return True
