"""The ``NNHybridController`` pythonfmu slave: FMI variables in, core call, variables out.

A thin adapter over :class:`fmu_controller.law.NNHybridLaw`. Its state is the
NN weights and the force integral, integrated inside ``doStep`` with the
inputs held (RK4, equal sub-steps of at most ``max_substep`` that land on the
communication point). ``tau`` is a direct feedthrough of the inputs.

The outputs and the step are one call each of the law's kernels
(:func:`~fmu_controller.kernels.controller_outputs`,
:func:`~fmu_controller.kernels.controller_advance`, compiled where numba is
installed) in every configuration: any number of joints, mode ``nn`` or
``computed_torque``, learning on or off, the built-in or an external reference.

Built by ``nnhfc build``; the sizes (joints, hidden units) are fixed at build time
(``resources/nnhfc_build.json``).
"""

import math

import numpy as np
from pythonfmu import DefaultExperiment, Fmi2Causality, Fmi2Variability, Integer
from pythonfmu.enums import Fmi2Status

from fmu_controller.kernels import controller_advance, controller_outputs, native_config
from fmu_controller.law import ControllerParameters, NNHybridLaw
from fmu_controller.weights import load_weights, save_weights
from fmu_runtime.slave import ArraySlave, all_finite, build_config, jit_enabled
from plant_models.contact import surface_constants


class NNHybridController(ArraySlave):
    """NN hybrid force/position controller (docs/theory.md K0-K7)."""

    author = "nnhfc"
    description = "Neural-network hybrid force/position controller (Lewis et al.) for an arm on a surface"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=20.0, step_size=1e-3)

    output_dependencies = {
        "tau": ("q", "dq", "lambda", "q1_ref", "dq1_ref", "ddq1_ref", "lambda_ref"),
        "e": ("q", "q1_ref"),
        "r": ("q", "dq", "q1_ref", "dq1_ref"),
        "lambda_err": ("lambda", "lambda_ref"),
        "W_norm": (),
        "V_norm": (),
    }

    def __init__(self, **kwargs):
        cfg = build_config(kwargs.get("resources"))
        n_joints, n_hidden = int(cfg["n_joints"]), int(cfg["n_hidden"])
        params = ControllerParameters(n_joints, N_h=n_hidden)
        for name, value in cfg["start"].get("ctrl", {}).items():     # the scenario's start values
            params.set(name, value)
        super().__init__(params, **kwargs)
        sz = self.params.sizes
        n, m, p = sz["n"], sz["m"], sz["p"]
        q0 = self._default_configuration(n, cfg["start"].get("plant", {}))
        self.q = self.add_inputs("q", n, description="measured joint positions (rad)")
        self.q[:] = q0
        self.dq = self.add_inputs("dq", n, description="measured joint velocities (rad/s)")
        self.lam = self.add_inputs("lambda", m, description="measured normal contact force (N)")
        external = " (external reference: used when use_external_reference = true)"
        self.q1_ref = self.add_inputs("q1_ref", p, description="free-joint reference q1d (rad)" + external)
        self.dq1_ref = self.add_inputs("dq1_ref", p, description="reference velocity q1d' (rad/s)" + external)
        self.ddq1_ref = self.add_inputs("ddq1_ref", p,
                                        description="reference acceleration q1d'' (rad/s2)" + external)
        self.lambda_ref = self.add_inputs("lambda_ref", m, description="desired contact force lambda_d (N)" + external)
        self.add_outputs("tau", n, "joint torques (N.m)")
        self.add_outputs("e", p, "tracking error q1d - q1 (rad)")
        self.add_outputs("r", p, "filtered error (rad/s)")
        self.add_outputs("lambda_err", m, "force error lambda_d - lambda (N)")
        self.add_outputs("W_norm", None, "Frobenius norm of W")
        self.add_outputs("V_norm", None, "Frobenius norm of V")
        self.register_variable(Integer("N_h", causality=Fmi2Causality.local,
                                       variability=Fmi2Variability.constant, start=n_hidden,
                                       getter=lambda: n_hidden))
        self.shape_W = (n_hidden + 1, n)
        self.shape_V = (5 * p + 1, n_hidden)
        self.add_locals("W", self.shape_W, "output-layer weights")
        self.add_locals("V", self.shape_V, "hidden-layer weights")
        self.law = None
        self.xc = None
        self._ext_ref = np.empty((3, p))
        self._native_cfg = None      # the kernels' configuration (kernels.native_config)
        self._builtin_ref = None     # (ref, lambda_d) of the built-in reference, None: external

    def has_core(self):
        return self.law is not None

    def discard_core(self):
        self.law = None

    @staticmethod
    def _default_configuration(n, plant_values=None):
        """Start values of ``q``: the initial point on the surface of the plant the FMU
        was built with (``plant_values``: the build's start values, over the defaults).

        So that the FMU runs on its own (``fmpy simulate``) without a singular
        ``J2`` at ``q = 0``; a master overwrites them before the first step.
        """
        from plant_models.plant import PlantParameters, make_kinematics
        P = PlantParameters(n)
        for name, value in (plant_values or {}).items():
            P.set(name, value)
        try:
            kin = make_kinematics(P)
            return np.concatenate([P.q1_start, kin.Omega(P.q1_start)])
        except ValueError:
            return np.zeros(n)

    # -- core ---------------------------------------------------------------
    def _build_law(self):
        self.law = law = NNHybridLaw(self.params)
        ref = law.reference
        self._builtin_ref = (None if self.params.use_external_reference
                             else (ref.coefficients, ref.lam_d))
        kin = law.kin
        self._native_cfg = native_config(law.constants(), law.nx, law.n, law.p, law.m, self.max_substep,
                                         law.computed_torque,
                                         surface_constants(kin.surface.kind, kin.surface.sp, kin.branch),
                                         law.arm.k)
        self.compiled = jit_enabled()

    def singular_J2(self):
        """The message of a singular ``J2`` (or a non-finite ``q``) at the measured ``q`` (R3)."""
        msg = self.check_finite(q=self.q)
        if msg:
            return msg
        try:
            self.law.kin.L(self.law.kin.J(self.q), self.q)
        except ValueError as exc:
            return str(exc)
        return f"J2 = dphi/dq2 is singular at q = {np.array2string(self.q, precision=6)}"

    def initialize(self):
        self._build_law()
        W = V = None
        if self.params.weights_file:
            W, V = load_weights(self.params.weights_file, self.shape_W, self.shape_V)
            if not self.law.learning and self.params.mode == "nn":
                W = np.zeros(self.shape_W)
        self.xc = self.law.initial_state(W, V)

    def kernel_reference(self):
        """``(ref, lambda_d)`` of the step kernels: the built-in reference's coefficients,
        or the external reference's inputs (``ref`` then a buffer the kernels fill)."""
        if self._builtin_ref is not None:
            return self._builtin_ref
        r = self._ext_ref
        r[0], r[1], r[2] = self.q1_ref, self.dq1_ref, self.ddq1_ref
        return r, self.lambda_ref

    def compute_outputs(self):
        ref, lam_d = self.kernel_reference()
        if not controller_outputs(self._native_cfg, self.time, self.xc, self.q, self.dq, self.lam, lam_d, ref,
                                  self.output_buffer):
            raise ValueError(self.singular_J2())
        return None

    def local(self, family, i, j):
        """``W[i,j]`` or ``V[i,j]``. Before fmi2ExitInitializationMode with a
        ``weights_file`` set, NaN and a warning: the start weights come from that file,
        read at fmi2ExitInitializationMode, not by a get."""
        if not self.has_core() and self.params.weights_file:
            self.log(f"{family}[{i + 1},{j + 1}]: the start weights come from weights_file = "
                     f"{self.params.weights_file!r}, read at fmi2ExitInitializationMode", Fmi2Status.warning)
            return math.nan
        try:
            self.ensure_core()
            W, V, _ = self.law.unpack(self.xc)
            return float((W if family == "W" else V)[i, j])
        except Exception as exc:  # noqa: BLE001
            self.fail(f"cannot read {family}[{i + 1},{j + 1}]: {exc}", recoverable=True)
            return math.nan

    def advance(self, t, h):
        ref, lam_d = self.kernel_reference()
        xc = controller_advance(self._native_cfg, t, self.xc, h, self.q, self.dq, self.lam, lam_d, ref)
        if xc is None:
            return f"step at t = {t!r} failed: {self.singular_J2()}"
        if not all_finite(xc):
            return f"the weights became non-finite in the step from t = {t!r}"
        self.xc[:] = xc                          # in place: native kernels hold its address
        return None

    def terminate(self):
        """fmi2Terminate: saves the weights to ``weights_out``; fmi2Error if they cannot be
        (the weights would be lost: no host reads a log), the old file left whole."""
        super().terminate()
        if not (self.params.weights_out and self.law is not None):
            return None
        try:
            W, V, _ = self.law.unpack(self.xc)
            save_weights(self.params.weights_out, W, V, self.params.as_dict(), self.time)
        except Exception as exc:  # noqa: BLE001
            self.log(f"fmi2Terminate: the weights are not saved: {exc}", Fmi2Status.error)
            return Fmi2Status.error
        return None

    def state_arrays(self):
        return {"xc": self.xc if self.xc is not None else np.zeros(0)}

    def restore_state(self, arrays):
        if arrays["xc"].size:
            if self.law is None:
                self._build_law()
            if arrays["xc"].size != self.law.nx:
                raise ValueError(f"xc has {arrays['xc'].size} values, this FMU {self.law.nx}")
            self.xc = arrays["xc"]
