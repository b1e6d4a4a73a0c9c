"""The native step and outputs entry points of both FMUs, compiled for constant sizes
(``CONSTANT_SIZES``: the SSP's two- and three-joint arms) and for any sizes: each size gives
the doubles of the same kernels compiled by numba in this process, to the bit. They are
called in the objects the FMUs ship (nnhfc.kernels_aot.kernel_library)."""

import numpy as np
import pytest

from fmu_controller import kernels as K
from fmu_controller.law import ControllerParameters, NNHybridLaw, controller_configure, controller_layout
from plant_models import contact as C
from plant_models import plant as PL
from plant_models.accel import jit_enabled
from plant_models.plant import ConstrainedArmPlant, PlantParameters, plant_configure, plant_layout

pytestmark = pytest.mark.skipif(not jit_enabled(), reason="native entry points need numba")


def test_the_constant_sizes_are_the_ssp_arms_with_the_default_network():
    for n in (2, 3):
        law = NNHybridLaw(ControllerParameters(n))
        assert (law.n, law.m, law.N_h) in K.CONSTANT_SIZES
        plant = ConstrainedArmPlant(PlantParameters(n, **({} if n == 2 else THREE)))
        assert (plant.n, plant.nx) in C.CONSTANT_SIZES



@pytest.mark.parametrize("n, N_h", [(2, 10), (3, 7), (4, 1), (2, 25)])
def test_the_state_size_and_the_hidden_units_it_gives_back_are_the_laws(n, N_h):
    law = NNHybridLaw(ControllerParameters(n, N_h=N_h))
    assert K.state_size(law.n, law.p, law.m, N_h) == law.nx
    assert K.hidden_units(law.nx, law.n, law.p, law.m) == N_h


THREE = dict(a=[0.8, 0.8, 0.8], q1_start=[0.3, 0.6], wall_x=1.3)

#: (n, parameters): constant sizes first (the default two and three joints), then sizes
#: compiled as variables (fewer hidden units, four joints)
CONTROLLERS = [(2, {}), (3, dict(a=[0.8, 0.7, 0.9], m=[1.2, 0.4, 0.9], wall_nx=-2.0, wall_ny=0.5)),
               (2, dict(N_h=6, weight_seed=3)), (4, dict(a=[0.5, 0.5, 0.4, 0.4], m=[1.0, 0.8, 0.6, 0.4], Kf=3.5)),
               (2, dict(mode="computed_torque")), (3, dict(use_external_reference=True, learning=False))]


@pytest.mark.parametrize("n, values", CONTROLLERS)
def test_the_controller_step_and_outputs_are_the_compiled_kernels(native_call, n, values):
    P = ControllerParameters(n, **values)
    law = NNHybridLaw(P)
    p = n - 1
    cfg = np.full(K.config_size(n), np.nan)
    xc, ref, lam_d = np.full(law.nx, np.nan), np.full((3, p), np.nan), np.full(1, np.nan)
    assert native_call(controller_configure, [np.concatenate([P.vector(), [2.5e-4]]), controller_layout(P), cfg, xc, ref,
                                       lam_d]) == PL.START_OK
    rng = np.random.default_rng(n + len(values))
    xc += rng.uniform(-0.5, 0.5, xc.size)                     # W != 0: every term of the law
    q = np.array([0.9, 0.6, -0.4, 0.3][:n])
    dq, lam = rng.uniform(-0.3, 0.3, n), np.array([7.5])
    ext = [rng.uniform(-1.0, 1.0, p) for _ in range(3)]
    t, h = 0.25, 1e-3
    outputs = np.full(n + 2 * p + 3, np.nan)
    work = np.full(K.controller_work(law.nx, n, p, law.N_h), np.nan)
    time = np.array([t])
    state = xc.copy()
    arrays = [cfg, time, state, q, dq, lam, lam_d, ref, outputs, *ext, work]
    assert native_call(K.native_outputs, arrays, t, h) == 0
    if cfg[K.CFG_EXTERNAL]:
        ref = np.array(ext)                                   # what the entry points read
    want = np.full(outputs.size, np.nan)
    assert K.controller_outputs(cfg, t, xc, q, dq, lam, lam_d, ref, want)
    assert outputs.tobytes() == want.tobytes()
    assert native_call(K.native_step, arrays, t, h) == 0
    assert state.tobytes() == K.controller_advance(cfg, t, xc, h, q, dq, lam, lam_d, ref).tobytes()
    assert time[0] == t + h


#: (n, parameters): the constant sizes (rigid, two and three joints), then compliant contact
PLANTS = [(2, {}), (3, THREE), (2, dict(contact="compliant", surface="circle", q1_start=1.45, dq1_start=0.3)),
          (3, dict(THREE, contact="compliant", dq1_start=[0.1, -0.2])),
          (4, dict(a=[0.5, 0.5, 0.4, 0.4], m=[1.0, 0.8, 0.6, 0.4], q1_start=[0.3, 0.5, -0.2], wall_x=1.2))]


def configured_plant(native_call, n, values):
    """``(cfg, x0, info)`` of the plant of ``n`` joints and ``values`` from its compiled
    configuration kernel; ``x0`` of the state's size."""
    P = PlantParameters(n, **values)
    cfg = np.full(C.config_size(n), np.nan)
    x0, info = np.full(2 * n + 1, np.nan), np.full(n + 3, np.nan)
    assert native_call(plant_configure, [np.concatenate([P.vector(), [1e-3]]), plant_layout(P), cfg, x0, info]) == PL.START_OK
    return cfg, x0[:int(cfg[C.CFG_NX])].copy(), info


@pytest.mark.parametrize("n, values", PLANTS)
def test_the_plant_step_and_outputs_are_the_compiled_kernels(native_call, n, values):
    cfg, x, info = configured_plant(native_call, n, values)
    tau, tau_d = np.linspace(2.0, -1.0, n), np.linspace(0.1, 0.3, n)
    t, h = 0.5, 1e-3
    outputs = np.full(2 * n + 5, np.nan)
    work = np.full(C.plant_work(n), np.nan)
    time = np.array([t])
    state = x.copy()
    arrays = [cfg, time, state, tau, tau_d, outputs, info, work]
    want = np.full(outputs.size, np.nan)
    assert native_call(C.native_outputs, arrays, t, h) == C.plant_outputs(cfg, x, tau, tau_d, want)
    assert outputs.tobytes() == want.tobytes()
    assert native_call(C.native_step, arrays, t, h) == 0
    assert state.tobytes() == C.plant_advance(cfg, t, x, h, tau, tau_d).tobytes()
    assert time[0] == t + h and not np.array_equal(state, x)


@pytest.mark.parametrize("n, values", PLANTS)
def test_the_plant_outputs_reuse_their_terms_only_at_the_same_state(native_call, n, values):
    """``native_outputs`` keeps its terms between two calls at the same state and ``tau_d``
    (contact.outputs_reusing): a new ``tau`` (what a master sets between its two reads of a
    step) gives the outputs computed afresh to the bit, and so do a new ``tau_d``, a new
    state, a zero of the other sign and a step between (which clears the key)."""
    cfg, state, info = configured_plant(native_call, n, values)
    tau, tau_d = np.linspace(2.0, -1.0, n), np.zeros(n)
    outputs, work = np.full(2 * n + 5, np.nan), np.zeros(C.plant_work(n))   # zeroed, as the C layer gives it
    time = np.array([0.5])
    arrays = [cfg, time, state, tau, tau_d, outputs, info, work]
    key = work[C.step_work(n):]
    rigid = cfg[C.CFG_COMPLIANT] == 0.0

    def check():
        assert native_call(C.native_outputs, arrays, 0.5, 1e-3) == 0
        want = np.full(outputs.size, np.nan)
        assert C.plant_outputs(cfg, state, tau, tau_d, want) == 0
        assert outputs.tobytes() == want.tobytes()
        return outputs.copy()

    first = check()
    assert key[0] == (1.0 if rigid else 0.0)
    tau[:] = np.linspace(-3.0, 1.5, n)
    moved = check()
    assert (moved[2 * n + 1] != first[2 * n + 1]) == rigid  # lambda_true follows tau in rigid contact
    assert moved[:2 * n + 1].tobytes() == first[:2 * n + 1].tobytes()
    tau_d[0] = -0.0                                         # the other zero: computed afresh, not taken
    check()
    tau_d[:] = np.linspace(0.1, 0.3, n)
    check()
    state[-2] += 1e-3                                       # a velocity: the terms of another state
    check()
    assert native_call(C.native_step, arrays, 0.5, 1e-3) == 0
    assert key[0] == 0.0
    check()
