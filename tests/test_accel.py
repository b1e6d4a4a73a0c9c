"""The compiled kernels (plant_models.accel): the same numbers as the plain functions,
a disk cache that survives unpacking the core elsewhere, and FMUs that compute the
same trajectory on every path (native, compiled, plain Python)."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from plant_models.accel import core_digest, jit_enabled

ROOT = Path(__file__).resolve().parents[1]
LOOP = Path(__file__).with_name("plain_fmpy_loop.py")

needs_numba = pytest.mark.skipif(not jit_enabled(), reason="numba (or scipy) is not installed, or NNHFC_JIT=0")


def _law_arguments():
    rng = np.random.default_rng(3)
    xc = rng.uniform(-1.0, 1.0, 22 + 60 + 1)
    q1, dq1 = np.array([1.05]), np.array([0.2])
    L, J = np.array([[1.0], [-0.7]]), np.array([[0.3, 0.43]])
    lam_m, lam_d = np.array([9.1]), np.array([10.0])
    ref = np.array([[0.9], [0.3], [1.0]])
    c = np.array([5.0, 20.0, 20.0, 0.01, 20.0, 2.0, 0.5, 0.01, 10.0, 10.0, 1.0, 0.0])
    return xc, q1, dq1, L, J, lam_m, lam_d, ref, c


@needs_numba
def test_compiled_law_kernels_equal_the_plain_functions():
    from fmu_controller import kernels as K
    xc, q1, dq1, L, J, lam_m, lam_d, ref, c = _law_arguments()
    got = K.law_rates(0.37, xc, q1, dq1, L, lam_m, lam_d, ref, c)
    want = K.law_rates.py_func(0.37, xc, q1, dq1, L, lam_m, lam_d, ref, c)
    # the same operations in the same order; exp and sin may differ by an ulp (libm vs numpy)
    np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-13)
    # [tau (n), e (p), r (p), lambda_err (m), ||W||, ||V||]: every element written (NaN marks one missed)
    size = L.shape[0] + 2 * q1.size + lam_m.size + 2
    out1, out2 = np.full(size, np.nan), np.full(size, np.nan)
    K.law_outputs(0.37, xc, q1, dq1, J, L, lam_m, lam_d, ref, c, out1)
    K.law_outputs.py_func(0.37, xc, q1, dq1, J, L, lam_m, lam_d, ref, c, out2)
    assert np.isfinite(out1).all() and np.isfinite(out2).all()
    np.testing.assert_allclose(out1, out2, rtol=1e-13, atol=1e-13)
    from plant_models.integrators import rk4
    step = K.advance_weights(0.37, xc, 1e-3, 2.5e-4, q1, dq1, L, lam_m, lam_d, ref, c)
    plain = rk4(K.law_rates.py_func, 0.37, xc, 1e-3, 2.5e-4, (q1, dq1, L, lam_m, lam_d, ref, c))
    np.testing.assert_allclose(step, plain, rtol=1e-13, atol=1e-15)
    assert not np.allclose(step, xc)            # it moved


@needs_numba
def test_compiled_contact_kernels_equal_the_plain_functions():
    from plant_models import contact as C
    from plant_models.plant import ConstrainedArmPlant, PlantParameters
    for surface in ("wall", "circle"):
        P = PlantParameters(2, surface=surface, q1_start=[1.1] if surface == "wall" else [1.45])
        plant = ConstrainedArmPlant(P)
        k = plant.contact.k
        x = plant.initial_state() + np.array([0.0, 0.3, 2.0])
        tau, tau_d = np.array([3.0, -2.0]), np.array([0.1, 0.0])
        f1, f2 = np.full(len(C.TWO_JOINT_FIELDS), np.nan), np.full(len(C.TWO_JOINT_FIELDS), np.nan)
        assert C.rigid_two_joint(k, x[:1], x[1], 0.1, 0.0, f1) == C.rigid_two_joint.py_func(k, x[:1], x[1], 0.1, 0.0, f2) == C.OK
        assert np.isfinite(f1).all()           # every field written
        np.testing.assert_allclose(f1, f2, rtol=1e-13, atol=1e-13)
        a = C.advance_two_joint(0.0, x, 1e-3, 2.5e-4, tau, tau_d, k, 0.02)
        b = C.advance_two_joint.py_func(0.0, x, 1e-3, 2.5e-4, tau, tau_d, k, 0.02)
        np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-15)


def _copy_core(dest):
    for package in ("fmu_runtime", "plant_models", "fmu_controller"):
        shutil.copytree(ROOT / package, dest / package, ignore=shutil.ignore_patterns("__pycache__"))
    return dest


def _run(code, cwd, **env):
    r = subprocess.run([sys.executable, "-c", code], cwd=cwd, capture_output=True, text=True,
                       env={**os.environ, "PYTHONPATH": str(cwd), **env})
    assert r.returncode == 0, r.stderr
    return r.stdout.strip().splitlines()[-1]


def test_the_cache_is_named_after_the_whole_core(tmp_path):
    """A change to any file of the core gives a new cache folder: a compiled kernel
    holds the kernels it calls from other files, which numba's cache does not track."""
    a = _copy_core(tmp_path / "a")
    code = "from plant_models.accel import core_digest; print(core_digest())"
    assert _run(code, a, NNHFC_JIT="0") == core_digest()
    with open(a / "fmu_controller" / "network.py", "a") as fh:
        fh.write("\n# changed\n")
    assert _run(code, a, NNHFC_JIT="0") != core_digest()


@needs_numba
def test_a_core_unpacked_elsewhere_finds_the_cache(tmp_path):
    """An FMU is unpacked into a new folder at every load: the second copy of the
    same core loads the kernel compiled by the first instead of compiling it."""
    cache = tmp_path / "cache"
    code = ("import numpy as np; from plant_models import surfaces as s; "
            "s.surface_phi(0, np.zeros(5), 1.0, 2.0); "
            "print(sum(s.surface_phi.stats.cache_hits.values()), sum(s.surface_phi.stats.cache_misses.values()))")
    first = _run(code, _copy_core(tmp_path / "one"), NNHFC_CACHE_DIR=str(cache))
    second = _run(code, _copy_core(tmp_path / "two"), NNHFC_CACHE_DIR=str(cache))
    assert first == "0 1" and second == "1 0", (first, second)




@needs_numba
def test_no_step_entry_point_allocates():
    """Issue 28: a co-simulation step creates no array. Each per-step entry point, compiled
    as the FMUs' library is (``nnhfc.kernels_aot.entry_module``: the code of every kernel it
    calls in one LLVM module), calls none of numba's allocating runtime functions; the
    configuration kernels, which run once and create arrays, show that the check sees an
    allocation where there is one."""
    from fmu_controller.kernels import native_outputs, native_step
    from fmu_controller.law import controller_configure
    from nnhfc.kernels_aot import PER_STEP_ENTRIES, allocation_calls, entry_module
    from plant_models.accel import NATIVE_KERNELS
    assert {native_step.key, native_outputs.key, controller_configure.key} <= set(NATIVE_KERNELS)
    for key in PER_STEP_ENTRIES:
        assert allocation_calls(entry_module(NATIVE_KERNELS[key])[1]) == [], key
    from plant_models.plant import plant_configure
    calls = allocation_calls(entry_module(plant_configure)[1])
    assert any("_start_full_state" in name for name, _ in calls)      # np.empty in the start


_MODULE_DIGEST = """
import hashlib, importlib
importlib.import_module("plant_models.plant")
from nnhfc.kernels_aot import entry_module
from plant_models.accel import NATIVE_KERNELS
print(hashlib.sha256(str(entry_module(NATIVE_KERNELS["plant_models.plant.plant_configure"])[1]).encode()).hexdigest())
"""


@needs_numba
def test_the_ahead_of_time_modules_are_the_same_in_every_process(tmp_path, monkeypatch):
    """The plant's start (``plant_configure``, linked into the plant FMU) compiled in two fresh
    processes of ``nnhfc build``'s environment (:func:`nnhfc.kernels_aot.emission_env`), whose
    parents had other hash seeds, gives the same LLVM module to the byte: numba names its
    constant byte strings after Python's ``hash()``, randomized per process, and two cold
    builds gave two plant FMUs. A third process with another seed shows the names move."""
    from nnhfc.kernels_aot import emission_env

    def start(name, parent_seed, seed=None):
        monkeypatch.setenv("PYTHONHASHSEED", parent_seed)
        env = emission_env(tmp_path / name)
        if seed is not None:
            env["PYTHONHASHSEED"] = seed
        return subprocess.Popen([sys.executable, "-c", _MODULE_DIGEST], env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, cwd=tmp_path)

    # the three at once (each compiles for about 20 s)
    procs = [start("a", "1"), start("b", "2"), start("c", "2", seed="3")]
    digests = []
    for proc in procs:
        out, err = proc.communicate(timeout=600)
        assert proc.returncode == 0, err[-2000:]
        digests.append(out.strip())
    assert digests[0] == digests[1] and len(digests[0]) == 64
    assert digests[2] != digests[0]
