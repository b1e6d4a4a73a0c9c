"""Loaded by nnhfc's FMI binary (``fmi2_python.c``) from the FMU's ``resources/``.

``load(resources, started)`` returns the slave class named by
``slavemodule.txt``: the most derived ``pythonfmu.Fmi2Slave`` subclass
defined in that module (pythonfmu's binary makes the same choice from the
class's ``__mro__``).

``started`` is true when the binary itself started the interpreter (a host
without Python, such as a C or C++ simulation tool). The interpreter then
knows only its own installation, so the site-packages directories of the
Python that built the FMU, recorded in ``nnhfc_python.txt``, are appended to
``sys.path`` when the versions agree: the host needs libpython, not
``PYTHONPATH``. Directories already on the path (from ``PYTHONPATH``) keep
their precedence. Later FMUs of this kind in the same process do the same
(the first one marks the interpreter as embedded).
"""

import importlib
import os
import sys


def _add_build_paths(resources):
    path = os.path.join(resources, "nnhfc_python.txt")
    if not os.path.exists(path):
        return
    with open(path) as fh:
        info = [line.rstrip("\n").partition("=") for line in fh]
    if next((v for k, _, v in info if k == "version"), "") != "%d.%d" % sys.version_info[:2]:
        return
    for key, _, p in info:
        if key == "path" and p not in sys.path and os.path.isdir(p):
            sys.path.append(p)


def load(resources, started):
    # an interpreter one of these FMUs started: every later one in the process adds its paths too
    if started:
        sys._nnhfc_embedded = True
    if getattr(sys, "_nnhfc_embedded", False):
        _add_build_paths(resources)
    with open(os.path.join(resources, "slavemodule.txt")) as fh:
        name = fh.readline().strip()
    module = importlib.import_module(name)
    from pythonfmu import Fmi2Slave
    found = [c for c in vars(module).values()
             if isinstance(c, type) and issubclass(c, Fmi2Slave) and c is not Fmi2Slave
             and c.__module__ == module.__name__]
    if not found:
        raise ImportError(f"{name}.py in {resources} defines no pythonfmu.Fmi2Slave subclass")
    return max(found, key=lambda c: len(c.__mro__))
