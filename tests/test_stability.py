"""cosim.stability: the sampled-data force loop against closed forms."""

import math

import pytest

from cosim.scenarios import make_scenario
from cosim.stability import ForceLoop, force_loop_for, spectral_radius, stability_limit


@pytest.mark.parametrize("Kf", [1.5, 2.0, 5.0, 10.0, 50.0])
def test_rigid_sensor_limit_is_the_zoh_closed_form(Kf):
    """lambda_{k+1} = a lambda_k - K_f (1 - a) lambda_k + c with a = exp(-h/T_s):
    stable while h < T_s ln((K_f + 1)/(K_f - 1)); for small h/T_s that is the
    spec's T_s > h (1 + K_f)/2."""
    Ts = 0.02
    h_star = Ts * math.log((Kf + 1) / (Kf - 1))
    assert stability_limit(ForceLoop(Kf=Kf, sensor_tau=Ts)) == pytest.approx(h_star, rel=1e-3)
    a = math.exp(-0.5 * h_star / Ts)
    assert spectral_radius(ForceLoop(Kf=Kf, sensor_tau=Ts), 0.5 * h_star) == pytest.approx(abs(a - Kf * (1 - a)), rel=1e-9)


def test_rigid_sensor_stable_at_every_step_for_Kf_below_one():
    assert stability_limit(ForceLoop(Kf=0.9, sensor_tau=0.02)) == math.inf


@pytest.mark.parametrize("Kf", [0.5, 1.5, 2.0, 10.0])
def test_delay_coupled_ideal_sensing_has_spectral_radius_Kf(Kf):
    loop = ForceLoop(Kf=Kf, sensor_tau=0.0, delay=True)
    for h in (1e-4, 1e-3, 1e-2):
        assert spectral_radius(loop, h) == pytest.approx(Kf)
    assert stability_limit(loop) == (0.0 if Kf > 1 else math.inf)
    # solved at each point, the algebraic loop leaves nothing to destabilize
    assert stability_limit(ForceLoop(Kf=Kf, sensor_tau=0.0)) == math.inf


def test_compliant_wall_limit_shrinks_with_stiffness():
    limits = []
    for ke, de in ((1e3, 30.0), (1e4, 100.0), (1e5, 200.0)):
        sc = make_scenario("default", {"plant.contact": "compliant", "plant.k_env": ke, "plant.d_env": de,
                                       "plant.sensor_tau": 0})
        loop = force_loop_for(sc, ideal=True)
        assert 0.3 < loop.m_n < 3.0
        limits.append(stability_limit(loop))
    assert limits[0] > limits[1] > limits[2] > 0
