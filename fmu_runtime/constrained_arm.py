"""The ``ConstrainedArm`` pythonfmu slave: FMI variables in, core call, variables out.

A thin adapter over :class:`plant_models.plant.ConstrainedArmPlant`: the arm
on its surface (rigid reduced model or compliant wall) with a first-order force
sensor. Integrated inside ``doStep`` with ``tau`` held (RK4, equal sub-steps
of at most ``max_substep`` that land on the communication point).
``lambda_true`` depends on ``tau`` at the same instant in rigid contact;
``q``, ``dq`` and the sensor output ``lambda`` are states.

Every plant (two or more joints, rigid or compliant contact) computes its
outputs and its step with one call each of the contact kernels
(:func:`~plant_models.contact.plant_outputs`,
:func:`~plant_models.contact.plant_advance`, compiled where numba is
installed); :class:`ConstrainedArmPlant`'s methods name what went wrong where
a kernel fails (out of reach, singular ``J2``).

Built by ``nnhfc build``; the number of joints is fixed at build time
(``resources/nnhfc_build.json``).
"""

import numpy as np
from pythonfmu import DefaultExperiment

from fmu_runtime.slave import ArraySlave, all_finite, build_config, jit_enabled
from plant_models.contact import OK, native_config, plant_advance, plant_outputs
from plant_models.integrators import rk4
from plant_models.plant import ConstrainedArmPlant, PlantParameters


class ConstrainedArm(ArraySlave):
    """Planar arm constrained to a surface (docs/theory.md P1, R5-R7, C1, C2)."""

    author = "nnhfc"
    description = "Planar arm on a wall or circle: rigid reduced-order or compliant contact, force sensor"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=20.0, step_size=1e-3)

    output_dependencies = {
        "q": (), "dq": (), "lambda": (),
        "lambda_true": ("tau", "tau_d"),
        "phi": (), "x_tip": (), "y_tip": (),
    }

    def __init__(self, **kwargs):
        cfg = build_config(kwargs.get("resources"))
        n_joints = int(cfg["n_joints"])
        params = PlantParameters(n_joints)
        for name, value in cfg["start"].get("plant", {}).items():    # the scenario's start values
            params.set(name, value)
        super().__init__(params, **kwargs)
        sz = self.params.sizes
        n, m = sz["n"], sz["m"]
        self.tau = self.add_inputs("tau", n, description="joint torques (N.m)")
        self.tau_d = self.add_inputs("tau_d", n, description="disturbance torques (N.m)")
        self.add_outputs("q", n, "joint positions (rad)")
        self.add_outputs("dq", n, "joint velocities (rad/s)")
        self.add_outputs("lambda", m, "measured normal contact force: force-sensor output (N)")
        self.add_outputs("lambda_true", m, "instantaneous normal contact force (N)")
        self.add_outputs("phi", None, "signed distance to the surface, > 0 free (m)")
        self.add_outputs("x_tip", None, "tip x (m)")
        self.add_outputs("y_tip", None, "tip y (m)")
        self.plant = None
        self.x = None
        self._terms = None           # model terms at (x, tau_d): independent of tau
        self._native_cfg = None      # the kernels' configuration (contact.native_config)

    def has_core(self):
        return self.plant is not None

    def discard_core(self):
        self.plant = None
        self._terms = None

    def input_changed(self, family):
        if family == "tau_d":
            self._terms = None

    def state_changed(self):
        self._terms = None

    def terms(self):
        if self._terms is None:
            self._terms = self.plant.terms(self.x, self.tau_d)
        return self._terms

    def initialize(self):
        if not self.params.sensor_tau > 0:
            raise ValueError(f"sensor_tau = {self.params.sensor_tau!r}: must be > 0 in the FMU"
                             " (for ideal sensing connect lambda_true)")
        self._build_plant()
        self.x = self.plant.initial_state()

    def _build_plant(self):
        self.plant = plant = ConstrainedArmPlant(self.params)
        contact, P = plant.contact, self.params
        k = contact.k if plant.rigid and contact.two_joint else None
        self._native_cfg = native_config(not plant.rigid, plant.n, plant.nx, self.max_substep, P.k_env, P.d_env,
                                         plant.sensor.T_s, k, contact.srf, plant.arm.k)
        self.compiled = jit_enabled()

    def compute_outputs(self):
        if plant_outputs(self._native_cfg, self.x, self.tau, self.tau_d, self.output_buffer) == OK:
            return None
        plant = self.plant                       # the general path names the reason
        t = self.terms()
        x_tip, y_tip, phi = t.tip_and_phi()
        return {"q": t.q, "dq": t.dq, "lambda": plant.split(self.x)[2],
                "lambda_true": t.lambda_true(self.tau), "phi": phi, "x_tip": x_tip, "y_tip": y_tip}

    def advance(self, t, h):
        plant, tau, tau_d = self.plant, self.tau, self.tau_d
        x = plant_advance(self._native_cfg, t, self.x, h, tau, tau_d)
        if not all_finite(x):
            # the general path: it also names what went wrong (out of reach, singular J2)
            def f(ti, x):
                return plant.derivative(x, plant.terms(x, tau_d), tau)

            x = rk4(f, t, self.x, h, self.max_substep)
            if not all_finite(x):
                return f"the plant state became non-finite in the step from t = {t!r}"
        self.x[:] = x                            # in place: native kernels hold its address
        return None

    def state_arrays(self):
        return {"x": self.x if self.x is not None else np.zeros(0)}

    def restore_state(self, arrays):
        if arrays["x"].size:
            if self.plant is None:
                self._build_plant()
            if arrays["x"].size != self.plant.nx:
                raise ValueError(f"x has {arrays['x'].size} values, this FMU {self.plant.nx}")
            self.x = arrays["x"]
