"""From an SSP (or SSD) to a configured :class:`~cosim.master.Master`, and back to figures.

``run_system`` is what ``nnhfc run`` does: open the system, apply every
ParameterBinding and the ``--set`` overrides, take the step and stop time
from the system unless given, co-simulate with observers, and return the
results with the component prefixes dropped (``ctrl.e[1]`` -> ``e[1]``) so that
:func:`experiments.summary.summary` computes the figures of ``benchmark.md``.
"""

from __future__ import annotations

from dataclasses import dataclass

from ssp.ssd import open_system

from .master import ComponentSpec, DivergenceError, Master, MasterError, SetupError
from .observers import BackgroundSinks, DivergenceDetector, Progress, Recorder
from .results import WriteError

__all__ = ["build_master", "run_system", "stream_system", "stream_ssd", "RunWatch", "WINDOW"]

#: the points a streamed run holds at a time (:class:`~cosim.observers.Recorder`'s window)
WINDOW = 2048


def build_master(ssd, settings=None, step=None, stop=None, observers=(), **options) -> Master:
    """A :class:`Master` for ``ssd`` with ``settings`` (``{"ctrl.Kf": "10"}``) applied last."""
    sys_ = ssd.system
    components = [ComponentSpec(c.name, c.path, c.kinds) for c in sys_.elements.values()]
    connections = [(c.startElement, c.startConnector, c.endElement, c.endConnector)
                   for c in sys_.connections]
    parameters = [(comp, var, p.value) for comp, var, p in ssd.parameter_values()]
    for key, value in (settings or {}).items():
        comp, dot, var = key.partition(".")
        if not dot or comp not in sys_.elements:
            raise SetupError(f"--set {key}: names are COMPONENT.NAME with a component of "
                              f"{', '.join(sys_.elements)}")
        parameters.append((comp, var, value))
    h = step if step is not None else (sys_.stepSize or 1e-3)
    start = ssd.defaultExperiment.startTime
    T = stop if stop is not None else ssd.defaultExperiment.stopTime
    if T is None:
        raise SetupError("no stop time: give --stop or a DefaultExperiment stopTime")
    return Master(components, connections, h, start, T, parameters, observers=observers, **options)


def run_system(path, variant=None, settings=None, step=None, stop=None, progress=False,
               divergence_limit=1e6, record=None, extra=None, observers=(), **options):
    """Co-simulate an SSP variant; returns ``(results, master)``.

    The master gets a :class:`Recorder`, a :class:`DivergenceDetector`, a
    :class:`Progress` line if ``progress``, then ``observers``; ``options``
    go to :class:`Master` (``algorithm``, ``loops``, ``native``, …). The recorder keeps
    every real scalar output, or ``record`` (``component -> names``), and ``extra``
    (``component -> names``, where they exist) as well.

    Raises
    ------
    MasterError
        With the reason (a failed FMU call, an unsolved loop, a divergence),
        after freeing every FMU. ``exc.partial`` holds the results so far.
    """
    watch = RunWatch(progress, divergence_limit, record, extra, tuple(observers))
    with open_system(path, variant) as ssd:
        return _run(ssd, settings, step, stop, watch, options)


def stream_system(path, variant=None, settings=None, step=None, stop=None, sinks=(), progress=False,
                  divergence_limit=1e6, record=None, extra=None, observers=(), background=False, **options):
    """Co-simulate an SSP variant, its rows given to ``sinks`` as they come (a
    :class:`~cosim.results.CsvWriter`, an :class:`~experiments.summary.OnlineSummary`, ...)
    instead of kept: memory does not grow with ``stop``. Returns ``(meta, master)``
    (``meta`` as :func:`run_system`'s results carry it).

    On any exit before the end (a failed call, a divergence, Ctrl-C, SIGTERM) the rows
    of every point finished so far are given to the sinks first, then the exception goes
    on (a divergence found in them wins over a failed call, as in :func:`run_system`).

    With ``background`` the sinks run in a thread of their own
    (:class:`~cosim.observers.BackgroundSinks`) while the steps go on; every row has been
    given to them when this returns or raises, and a sink's error (a
    :class:`~cosim.results.WriteError`) is raised as it would be without.
    """
    with open_system(path, variant) as ssd:
        return stream_ssd(ssd, settings, step, stop, sinks=sinks, progress=progress,
                          divergence_limit=divergence_limit, record=record, extra=extra,
                          observers=observers, background=background, **options)


@dataclass(frozen=True)
class RunWatch:
    """What a run of a system records and watches, beside the master's own options: the
    progress line, the divergence limit, the recorded names (``record``: instead of every
    real scalar output; ``extra``: as well, where they exist) and further observers."""

    progress: bool = False
    divergence_limit: float = 1e6
    record: dict | None = None
    extra: dict | None = None
    observers: tuple = ()


def _observed(ssd, settings, step, stop, watch: RunWatch, options, **window):
    """The :class:`Recorder` (``window``, ``sinks``: :class:`Recorder`'s) and the master
    with it, a divergence detector, the progress line if asked, then the watch's observers."""
    rec = Recorder(watch.record, extra=watch.extra, **window)
    observers = [rec, DivergenceDetector(rec, watch.divergence_limit)]
    if watch.progress:
        observers.append(Progress())
    observers += list(watch.observers)
    return rec, build_master(ssd, settings, step, stop, observers=observers, **options)


def stream_ssd(ssd, settings=None, step=None, stop=None, sinks=(), progress=False, divergence_limit=1e6,
               record=None, extra=None, observers=(), background=False, **options):
    """:func:`stream_system` of a system already open (:func:`ssp.ssd.open_system`'s)."""
    watch = RunWatch(progress, divergence_limit, record, extra, tuple(observers))
    pipe = BackgroundSinks(sinks) if background else None
    rec, master = _observed(ssd, settings, step, stop, watch, options, window=WINDOW,
                            sinks=[pipe] if pipe is not None else list(sinks))
    try:
        master.run()
    except BaseException as exc:
        found = None
        if hasattr(rec, "data") and not isinstance(exc, WriteError):
            try:
                rec.flush(master)            # the points finished: their rows are kept
            except MasterError as better:    # a divergence in them: the better reason
                found = better
            except Exception:  # noqa: BLE001 - the run's own error is the one to report
                pass
        if pipe is not None:
            try:
                pipe.close()                 # every row given is written before the exception goes on
            except Exception:  # noqa: BLE001 - pipe.error, looked at below
                pass
            if pipe.error is not None and pipe.error is not exc:
                raise pipe.error from None   # a sink failed first: as the run without the thread
        if found is not None and isinstance(exc, MasterError) and not isinstance(exc, DivergenceError):
            raise found from None
        raise
    if pipe is not None:
        pipe.close()
    return _meta(ssd, master), master


def _meta(ssd, master):
    return {"system": ssd.system.name, "step": master.h, "stop": master.stop,
            "algorithm": master.algorithm, "loops": master.loop_mode,
            "algebraic_loops": [lp.name for lp in master.loops],
            "newton_iterations": master.newton_iterations,
            "stepping": "C" if master.native_reason is None
                        else f"Python ({master.native_reason})"}


def _run(ssd, settings, step, stop, watch: RunWatch, options):
    rec, master = _observed(ssd, settings, step, stop, watch, options)
    try:
        master.run()
    except MasterError as exc:
        exc.partial = rec.result(master.k) if hasattr(rec, "data") else None
        raise
    res = rec.result()
    res.meta.update(_meta(ssd, master))
    return res, master
