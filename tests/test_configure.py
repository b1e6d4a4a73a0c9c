"""The native FMUs' configuration kernels (controller_configure, plant_configure): from the
parameter vector alone, the same doubles as the Python adapters and the core's classes
compute from the same parameters, to the bit (the native FMU has no Python to ask). They
are called in the objects the FMUs ship (nnhfc.kernels_aot.kernel_library)."""

import numpy as np
import pytest

from fmu_controller import kernels as K
from fmu_controller.law import ControllerParameters, NNHybridLaw, controller_configure, controller_layout
from plant_models import contact as C
from plant_models import plant as PL
from plant_models.accel import jit_enabled
from plant_models.plant import ConstrainedArmPlant, PlantParameters, plant_configure, plant_layout

pytestmark = pytest.mark.skipif(not jit_enabled(), reason="native entry points need numba")


CONTROLLERS = [(2, {}), (2, dict(mode="computed_torque", weight_seed=7, surface="circle", branch=1.0)),
               (3, dict(a=[0.8, 0.7, 0.9], m=[1.2, 0.4, 0.9], wall_nx=-2.0, wall_ny=0.5, Kf=3.5, N_h=6)),
               (2, dict(learning=False, use_external_reference=True, weight_seed=123456, q1_omega=2.5))]


@pytest.mark.parametrize("n, values", CONTROLLERS)
def test_controller_configure_is_the_adapters(native_call, n, values):
    P = ControllerParameters(n, **values)
    law = NNHybridLaw(P)
    vec = np.concatenate([P.vector(), [2.5e-4]])
    cfg = np.full(K.config_size(n), np.nan)
    xc, ref, lamd = np.full(law.nx, np.nan), np.full((3, n - 1), np.nan), np.full(1, np.nan)
    assert native_call(controller_configure, [vec, controller_layout(P), cfg, xc, ref, lamd]) == PL.START_OK
    kin = law.kin
    want = K.native_config(law.constants(), law.nx, law.n, law.p, law.m, 2.5e-4, law.computed_torque,
                           C.surface_constants(kin.surface.kind, kin.surface.sp, kin.branch), law.arm.k)
    assert cfg.tobytes() == want.tobytes()
    assert xc.tobytes() == law.initial_state().tobytes()            # V(0) from weight_seed, W = 0, z = 0
    assert ref.tobytes() == law.reference.coefficients.tobytes()
    assert lamd.tobytes() == law.reference.lam_d.tobytes()


PLANTS = [(2, {}), (2, dict(contact="compliant", surface="circle", q1_start=1.45, dq1_start=0.3)),
          (3, dict(a=[0.8, 0.8, 0.8], q1_start=[0.3, 0.6], wall_x=1.3, lambda_start=2.0)),
          (3, dict(a=[0.8, 0.8, 0.8], q1_start=[0.3, 0.6], wall_x=1.3, contact="compliant", dq1_start=[0.1, -0.2]))]


def _plant_call(native_call, P):
    n = P.sizes["n"]
    vec = np.concatenate([P.vector(), [1e-3]])
    cfg = np.full(C.config_size(n), np.nan)
    x0, info = np.full(2 * n + 1, np.nan), np.full(n + 1, np.nan)
    return native_call(plant_configure, [vec, plant_layout(P), cfg, x0, info]), cfg, x0, info


@pytest.mark.parametrize("n, values", PLANTS)
def test_plant_configure_is_the_adapters(native_call, n, values):
    P = PlantParameters(n, **values)
    status, cfg, x0, info = _plant_call(native_call, P)
    assert status == PL.START_OK
    plant = ConstrainedArmPlant(P)
    contact = plant.contact
    k = contact.k if plant.rigid and contact.two_joint else None
    want = C.native_config(not plant.rigid, plant.n, plant.nx, 1e-3, P.k_env, P.d_env, plant.sensor.T_s, k,
                           contact.srf, plant.arm.k)
    assert cfg.tobytes() == want.tobytes()
    assert x0[:plant.nx].tobytes() == plant.initial_state().tobytes()


def test_plant_configure_refuses_the_starts_the_core_refuses(native_call):
    """Out of reach (with the closed form's c, which the core's message prints), a singular
    J2 at the start (with q), a wall without a normal."""
    from plant_models.surfaces import SingularContactError, UnreachableError
    P = PlantParameters(2, q1_start=1.5)
    status, _, _, info = _plant_call(native_call, P)
    assert status == PL.START_OUT_OF_REACH
    with pytest.raises(UnreachableError, match=rf"\(cos = {info[0]:.6g} outside"):
        ConstrainedArmPlant(P).initial_state()
    P = PlantParameters(2, q1_start=float(np.arccos(0.2)))
    status, _, _, info = _plant_call(native_call, P)
    assert status == PL.START_SINGULAR
    with pytest.raises(SingularContactError):
        ConstrainedArmPlant(P).initial_state()
    np.testing.assert_allclose(info[0], np.arccos(0.2))
    assert _plant_call(native_call, PlantParameters(2, wall_nx=0.0, wall_ny=0.0))[0] == PL.START_NORMAL
