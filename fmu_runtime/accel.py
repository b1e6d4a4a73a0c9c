"""Moved to :mod:`plant_models.accel`: the numerics compile their own kernels and import
nothing of the FMU runtime. This name stays only for the callers outside the runtime's
files that still import it (``cosim/reference.py`` and ``tests/test_reference.py``:
``jit_enabled``; ``tests/plain_fmpy_loop.py``: ``NATIVE_KERNELS``); once they import
:mod:`plant_models.accel`, it goes."""

from plant_models.accel import NATIVE_KERNELS, jit_enabled

__all__ = ["jit_enabled", "NATIVE_KERNELS"]
