"""Imported by the sweep's fork server (:func:`experiments.parallel.process_pool`), so that
every worker forks with the one-time costs of a co-simulation already paid:

- numba's CPU target: its typing and target contexts are built on the first
  compile or cache load in a process (0.27 s here), which would otherwise be
  the first FMU's;
- the master's C step loop (:func:`cosim.native_loop.library`), compiled or
  found in the cache and loaded.

Neither imports the project's core: each FMU imports its own copy of it.
"""

from __future__ import annotations

import importlib.util
import os
import sys

#: what this process has warmed (see :func:`warmed`)
_done = {"numba": False, "step_library": False, "pid": None}


def warm() -> None:
    _done["pid"] = os.getpid()
    if importlib.util.find_spec("numba") is not None:
        from numba.core.registry import cpu_target
        cpu_target.typing_context.refresh()
        cpu_target.target_context.refresh()
        _done["numba"] = True
    from cosim.native_loop import library
    try:
        library()
        _done["step_library"] = True
    except Exception:  # noqa: BLE001 - no C loop here: the master says so when it runs
        pass


def warmed() -> dict:
    """Which of the two this process has done, whether before it forked
    (``inherited``), and which core packages it has imported."""
    done = {k: v for k, v in _done.items() if k != "pid"}
    return {**done, "inherited": _done["pid"] != os.getpid(),
            "core_imported": sorted(m for m in ("fmu_runtime", "plant_models", "fmu_controller") if m in sys.modules)}


warm()
