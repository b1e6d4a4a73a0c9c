"""The engine's runs of a system (:mod:`cosim.system`) with what the benchmark's figures
need recorded beside the FMUs' outputs: the controller's force set point λ_d, a parameter
(docs/benchmark.md, "The figures": ``rms_lambda_err`` is the rms of λ_d − λ_true).

Every experiment, and ``nnhfc run``, runs through these; the engine itself records only
what it is asked to.
"""

from __future__ import annotations

from cosim import system

__all__ = ["RECORDED", "run_system", "stream_system", "stream_ssd"]

#: component -> names recorded as well as the outputs, where the component has them
RECORDED = {"ctrl": ["lambda_d[1]"]}


def run_system(path, variant=None, settings=None, step=None, stop=None, **options):
    """:func:`cosim.system.run_system` with :data:`RECORDED` as its ``extra``."""
    options.setdefault("extra", RECORDED)
    return system.run_system(path, variant, settings, step, stop, **options)


def stream_system(path, variant=None, settings=None, step=None, stop=None, **options):
    """:func:`cosim.system.stream_system` with :data:`RECORDED` as its ``extra``."""
    options.setdefault("extra", RECORDED)
    return system.stream_system(path, variant, settings, step, stop, **options)


def stream_ssd(ssd, settings=None, step=None, stop=None, **options):
    """:func:`cosim.system.stream_ssd` with :data:`RECORDED` as its ``extra``."""
    options.setdefault("extra", RECORDED)
    return system.stream_ssd(ssd, settings, step, stop, **options)
