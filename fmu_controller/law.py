"""The NN hybrid force/position law and its baselines (``docs/theory.md`` K1-K6).

The controller's state is ``xc = [vec(W), vec(V), z]``: the NN weights
(row-major) and the force-error integral ``z = int (lambda_d - lambda_m) dt``.
At each instant the law is *affine in the measured force*::

    tau = tau0 + T lambda_m,      T = K_f J^T

which :class:`LawTerms` exposes so that a master (or the monolithic
reference) can solve the tau <-> lambda loop exactly.

Modes
-----
``learning = True`` (default)
    ``tau = W^T sigma_hat + K_v L r - J^T (lambda_d + K_f lambda~ + K_I z) - v`` (K3)
    with the weight tuning laws (K5, K6).
``learning = False``
    ``W`` frozen at 0 (and ``V`` frozen): PD plus force feedback.
``mode = "computed_torque"``
    the NN output replaced by the exact ``f(x)`` (K2) from the controller's
    own copy of the arm parameters: the ideal that needs a perfect model.
"""

from __future__ import annotations

import numpy as np

from plant_models.arm import PlanarArm
from plant_models.parameters import Param, ParameterSet, positive_int, seed_check, sizes_for
from plant_models.plant import ARM_DYNAMICS, GEOMETRY
from plant_models.surfaces import ConstrainedKinematics, make_surface

from . import draw, kernels, network

__all__ = ["ControllerParameters", "NNHybridLaw", "LawTerms", "ReferenceTrajectory",
           "reference_trajectory"]


class ControllerParameters(ParameterSet):
    """Parameters of the ``NNHybridController`` FMU (names of ``interface.md``)."""

    component = "ctrl"
    declarations = (
        Param("Lambda", 5.0, check="positive", unit="1/s", description="filtered-error gain Lambda"),
        Param("Kv", 20.0, check="positive", description="velocity gain K_v"),
        Param("Kf", 2.0, check="nonnegative", description="force-error gain K_f"),
        Param("KI", 0.0, check="nonnegative", unit="1/s", description="integral force gain K_I"),
        Param("F_gain", 20.0, check="positive", description="W tuning gain F", active=("mode", ("nn",))),
        Param("G_gain", 20.0, check="positive", description="V tuning gain G", active=("mode", ("nn",))),
        Param("kappa", 0.01, check="positive", description="e-modification gain kappa", active=("mode", ("nn",))),
        Param("Kz", 0.01, check="nonnegative", description="robust-term gain K_z", active=("mode", ("nn",))),
        Param("ZB", 10.0, check="nonnegative", description="bound Z_B on the ideal weights", active=("mode", ("nn",))),
        Param("N_h", 10, kind="integer", check=positive_int, structural=True,
              description="hidden sigmoid units"),
        Param("learning", True, kind="boolean", description="false freezes W = 0 (PD + force feedback)"),
        Param("mode", "nn", kind="string", choices=("nn", "computed_torque"),
              description="'nn' or 'computed_torque' (exact-model baseline)"),
        Param("weight_seed", 0, kind="integer", check=seed_check,
              description="V(0) ~ U[-1, 1] from numpy.random.default_rng(seed)"),
        Param("weights_file", "", kind="string", check=None, description="start from saved weights"),
        Param("weights_out", "", kind="string", check=None, description="save final weights here"),
        Param("use_external_reference", False, kind="boolean",
              description="read q1_ref, dq1_ref, ddq1_ref, lambda_ref inputs"),
        Param("q1_offset", 0.9, "p", unit="rad", description="q1d = offset + amplitude sin(omega t)", active=("use_external_reference", (False,))),
        Param("q1_amplitude", 0.3, "p", unit="rad", description="reference amplitude", active=("use_external_reference", (False,))),
        Param("q1_omega", 1.0, "p", unit="rad/s", description="reference frequency", active=("use_external_reference", (False,))),
        Param("lambda_d", 10.0, "m", unit="N", description="desired contact force", active=("use_external_reference", (False,))),
    ) + GEOMETRY + ARM_DYNAMICS

    def __init__(self, n: int = 2, **values):
        super().__init__(sizes_for(n), **values)


class ReferenceTrajectory:
    """Built-in reference ``q1d = offset + amplitude sin(omega t)`` and ``lambda_d`` (K0,
    :func:`fmu_controller.kernels.reference`)."""

    def __init__(self, params):
        #: ``[offset, amplitude, omega]`` (the ``ref`` of the step kernels)
        self.coefficients = np.array([params.q1_offset, params.q1_amplitude, params.q1_omega], dtype=float)
        self.lam_d = np.array(params.lambda_d, dtype=float)
        self._last = (None, None)

    def __call__(self, t):
        """``(q1d, q1d', q1d'', lambda_d)`` at time ``t`` (the last one is remembered:
        two Runge-Kutta stages share each midpoint)."""
        if t == self._last[0]:
            return self._last[1]
        c = self.coefficients
        out = (*kernels.reference(float(t), c[0], c[1], c[2]), self.lam_d)
        self._last = (t, out)
        return out


def reference_trajectory(params, t):
    """``(q1d, q1d', q1d'', lambda_d)`` of the built-in reference at ``t`` (K0)."""
    return ReferenceTrajectory(params)(t)


class LawTerms:
    """The law evaluated at one instant, before the measured force enters.

    ``tau = tau0 + T @ lambda_m``; :meth:`NNHybridLaw.derivative` takes the
    same object and ``lambda_m``.
    """

    __slots__ = ("e", "de", "r", "Lr", "x", "s", "sigma_hat", "z_hidden", "lam_d",
                 "tau0", "T", "W", "V", "W_norm", "V_norm", "J")

    def tau(self, lam_m):
        return self.tau0 + self.T @ lam_m


class _MeasuredConstraint:
    """Constraint terms at the measured ``q`` with ``K_f J^T``, computed once per measurement."""

    __slots__ = ("J", "L", "L_dot", "Kf_JT")

    def __init__(self, ct, Kf):
        self.J, self.L = ct.J, ct.L
        self.L_dot = getattr(ct, "L_dot", None)
        self.Kf_JT = Kf * ct.J.T


class NNHybridLaw:
    """NN hybrid force/position controller (``docs/theory.md`` K1-K6).

    Parameters
    ----------
    params : ControllerParameters
        Validated on construction.
    """

    def __init__(self, params: ControllerParameters):
        params.validate()
        self.params = params
        self.arm = PlanarArm(params.m, params.a, params.g, params.Fv, params.Fc, params.Fc_eps)
        self.kin = ConstrainedKinematics(self.arm, make_surface(params), params.branch)
        self.n, self.m, self.p = self.kin.n, self.kin.m, self.kin.p
        self.N_h = params.N_h
        self.n_in = 5 * self.p + 1
        self.shape_W = (self.N_h + 1, self.n)
        self.shape_V = (self.n_in, self.N_h)
        self.size_W = self.shape_W[0] * self.shape_W[1]
        self.size_V = self.shape_V[0] * self.shape_V[1]
        self.nx = self.size_W + self.size_V + self.m
        self.learning = bool(params.learning) and params.mode == "nn"
        self.computed_torque = params.mode == "computed_torque"
        # scalar gains times identity
        self.Lambda = params.Lambda
        self.Kv = params.Kv
        self.Kf = params.Kf
        self.KI = params.KI
        self.F = params.F_gain
        self.G = params.G_gain
        self.kappa = params.kappa
        self.Kz = params.Kz
        self.ZB = params.ZB
        self.reference = ReferenceTrajectory(params)
        self._ct_key, self._ct = None, None

    # -- state ------------------------------------------------------------
    def initial_weights(self):
        """``W(0) = 0``, ``V(0) ~ U[-1, 1]`` from ``weight_seed`` (benchmark.md): numpy's
        ``default_rng(weight_seed).uniform(-1, 1, shape_V)``, drawn by the kernel
        :func:`fmu_controller.draw.uniform_draw` (the same numbers)."""
        W = np.zeros(self.shape_W)
        V = np.empty(self.shape_V)
        with np.errstate(over="ignore"):       # the generator's 64-bit words wrap on purpose
            draw.uniform_draw(int(self.params.weight_seed), -1.0, 1.0, V.reshape(-1))
        return W, V

    def pack(self, W, V, z):
        return np.concatenate([np.ravel(W), np.ravel(V), np.ravel(z)])

    def unpack(self, xc):
        W = xc[:self.size_W].reshape(self.shape_W)
        V = xc[self.size_W:self.size_W + self.size_V].reshape(self.shape_V)
        return W, V, xc[self.size_W + self.size_V:]

    def initial_state(self, W=None, V=None):
        W0, V0 = self.initial_weights()
        return self.pack(W0 if W is None else W, V0 if V is None else V, np.zeros(self.m))

    # -- the law ------------------------------------------------------------
    def terms(self, ref, q, dq, xc, torque=True):
        """Evaluate the law at measurements ``q, dq`` and reference ``ref``.

        Parameters
        ----------
        ref : tuple
            ``(q1d, q1d', q1d'', lambda_d)``, e.g. from :func:`reference_trajectory`.
        q, dq : ndarray (n,)
            Measured joint positions and velocities.
        xc : ndarray
            Controller state ``[vec W, vec V, z]``.
        torque : bool
            False leaves out what only the torque needs (``tau0``, ``T``, the
            norms): the Runge-Kutta stages of the weights need the errors and
            the hidden layer alone.

        Returns
        -------
        LawTerms
        """
        q1d, dq1d, ddq1d, lam_d = ref
        xc = np.ascontiguousarray(xc)            # the kernels want C-ordered arrays
        W, V, zf = self.unpack(xc)
        ct = self._constraint_terms(q, dq)
        J = ct.J
        e, de, r, Lr = kernels.errors(q1d, dq1d, q[:self.p], dq[:self.p], self.Lambda, ct.L)   # K1
        t = LawTerms()
        t.e, t.de, t.r, t.Lr, t.J, t.lam_d, t.W, t.V = e, de, r, Lr, J, lam_d, W, V
        if not self.computed_torque:
            x = network.nn_input(e, de, q1d, dq1d, ddq1d)
            t.x, (t.z_hidden, t.s, t.sigma_hat) = x, network.hidden(V, x)
        if not torque:
            return t
        t.W_norm = kernels.frobenius(xc[:self.size_W])
        t.V_norm = kernels.frobenius(xc[self.size_W:self.size_W + self.size_V])
        if self.computed_torque:
            f = self.f_exact(q, dq, ct, e, de, dq1d, ddq1d)
            t.tau0 = f + self.Kv * Lr - kernels.force_term(J, lam_d, zf, self.Kf, self.KI)
        else:
            t.tau0 = kernels.torque0(W, t.sigma_hat, Lr, J, lam_d, zf, t.W_norm, t.V_norm,
                                     self.Kv, self.Kf, self.KI, self.Kz, self.ZB)     # K3, K4
        t.T = ct.Kf_JT
        return t

    def _constraint_terms(self, q, dq):
        """``J``, ``L`` (and ``L'`` for computed torque) at the measured point.

        Cached on the measurement: inside a communication step the inputs are
        held, so every Runge-Kutta stage of the weights sees the same ``q``.
        """
        key = q.tobytes() + (dq.tobytes() if self.computed_torque else b"")
        if key != self._ct_key:
            ct = self.kin.terms(q, dq) if self.computed_torque else self.kin.terms(q)
            self._ct = _MeasuredConstraint(ct, self.Kf)
            self._ct_key = key
        return self._ct

    def f_exact(self, q, dq, ct, e, de, dq1d, ddq1d):
        """``f(x) = M L (q1d'' + Lambda e') + V1 (q1d' + Lambda e) + F(q') + G(q)`` (K2,
        :func:`~fmu_controller.kernels.exact_model_term`).

        ``ct`` holds ``L`` and ``L_dot`` at the measured ``(q, q')``; the kernel computes
        them again from ``q`` and ``q'`` (they are the same numbers), so that the FMU and
        this method share one implementation. A singular ``J2`` raises by name.
        """
        f = np.empty(self.n)
        srf = self.kin.surface
        arr = [np.ascontiguousarray(v, dtype=float) for v in (q, dq, e, de, dq1d, ddq1d)]
        if not kernels.exact_model_term(self.arm.k, np.concatenate([[float(srf.kind)], srf.sp, [self.kin.branch]]),
                                        *arr, float(self.Lambda), f, np.empty(kernels.exact_work(self.n, self.p))):
            self.kin.L(self.kin.J(arr[0]), arr[0])
        return f

    def derivative(self, t: LawTerms, lam_m):
        """Controller state derivative ``[vec W', vec V', z']`` (K5, K6, K7,
        :func:`fmu_controller.kernels.weight_rates`): ``z' = lambda_d - lambda_m``."""
        out = np.empty(self.nx)
        sWV = self.size_W + self.size_V
        out[sWV:] = t.lam_d - lam_m
        if not self.learning:
            out[:sWV] = 0.0
            return out
        kernels.weight_rates(t.W, t.V, t.x, t.z_hidden, t.s, t.sigma_hat, t.Lr,
                             float(self.F), float(self.G), float(self.kappa), out)
        return out

    # -- the step kernels' arguments ------------------------------------------
    def constants(self):
        """The constants ``c`` of :func:`~fmu_controller.kernels.law_rates` (``CONSTANTS``)."""
        return np.array([self.Lambda, self.F, self.G, self.kappa, self.Kv, self.Kf, self.KI,
                         self.Kz, self.ZB, self.N_h, float(self.learning),
                         float(bool(self.params.use_external_reference))], dtype=float)


# -- the controller FMU's configuration and start as a native entry point -----------------
from plant_models.accel import carray, native  # noqa: E402
from plant_models.arm import arm_constants_into  # noqa: E402
from plant_models.plant import (  # noqa: E402
    C_CFG,
    C_LAMBDA_D,
    C_LAYOUT,
    C_PARAMS,
    C_REF,
    C_STATE,
    LAYOUT_HEAD,
    START_NORMAL,
    START_OK,
)
from plant_models.surfaces import surface_into  # noqa: E402

from .kernels import (  # noqa: E402
    CFG_COMPUTED_TORQUE,
    CFG_EXTERNAL,
    CFG_LEARNING,
    CFG_M,
    CFG_MAX_SUBSTEP,
    CFG_N,
    CFG_N_H,
    CFG_NX,
    CFG_P,
)

_CI = {d.name: i for i, d in enumerate(ControllerParameters.declarations)}
_C_GAINS = np.array([_CI[k] for k in ("Lambda", "F_gain", "G_gain", "kappa", "Kv", "Kf", "KI", "Kz", "ZB")])
_C_LEARNING, _C_MODE, _C_SEED, _C_EXT = _CI["learning"], _CI["mode"], _CI["weight_seed"], _CI["use_external_reference"]
_C_OFFSET, _C_AMPLITUDE, _C_OMEGA, _C_LAMD = _CI["q1_offset"], _CI["q1_amplitude"], _CI["q1_omega"], _CI["lambda_d"]
_C_M, _C_G, _C_FV, _C_FC, _C_EPS, _C_A = _CI["m"], _CI["g"], _CI["Fv"], _CI["Fc"], _CI["Fc_eps"], _CI["a"]
_C_SURFACE, _C_WX, _C_WY, _C_WNX, _C_WNY = _CI["surface"], _CI["wall_x"], _CI["wall_y"], _CI["wall_nx"], _CI["wall_ny"]
_C_CX, _C_CY, _C_CR, _C_BRANCH = _CI["circle_x"], _CI["circle_y"], _CI["circle_R"], _CI["branch"]


def controller_configure(t, h, ptrs):
    """The controller FMU's configuration and start (``ptrs``: the parameter vector
    (:meth:`~plant_models.parameters.ParameterSet.vector`, then ``max_substep``), its layout
    ``[n, number of declarations, offsets, offset of max_substep, N_h]``, then the outputs
    ``cfg`` (:func:`~fmu_controller.kernels.native_config`), ``xc0`` (``W = 0``, ``V`` drawn
    from ``weight_seed`` by :func:`~fmu_controller.draw.uniform_draw`, ``z = 0``), the
    built-in reference's ``[offset, amplitude, omega]`` (3 x p) and ``lambda_d`` (m)): what
    :class:`NNHybridLaw` and the FMU adapter compute from the same parameters, as the native
    FMU's one call at initialization. Returns ``START_OK`` or ``START_NORMAL`` (the wall's
    normal); the parameters are checked before it is called."""
    head = carray(ptrs[C_LAYOUT], LAYOUT_HEAD)
    n, nd = int(head[0]), int(head[1])
    lay = carray(ptrs[C_LAYOUT], LAYOUT_HEAD + nd + 2)
    P = carray(ptrs[C_PARAMS], int(lay[LAYOUT_HEAD + nd]) + 1)
    off = lay[LAYOUT_HEAD:]
    N_h = int(lay[LAYOUT_HEAD + nd + 1])
    p, m = n - 1, 1
    sW, sWV = kernels.state_offsets(n, p, N_h)
    nx = kernels.state_size(n, p, m, N_h)
    cfg = carray(ptrs[C_CFG], kernels.config_size(n))
    xc = carray(ptrs[C_STATE], nx)
    ref, lam_d = carray(ptrs[C_REF], (3, p)), carray(ptrs[C_LAMBDA_D], m)
    for i in range(9):
        cfg[i] = P[int(off[_C_GAINS[i]])]
    ct = P[int(off[_C_MODE])] == 1.0
    cfg[CFG_N_H] = N_h
    cfg[CFG_LEARNING] = 1.0 if P[int(off[_C_LEARNING])] != 0.0 and not ct else 0.0
    cfg[CFG_EXTERNAL] = 1.0 if P[int(off[_C_EXT])] != 0.0 else 0.0
    cfg[CFG_NX], cfg[CFG_N], cfg[CFG_P], cfg[CFG_M] = nx, n, p, m
    cfg[CFG_MAX_SUBSTEP], cfg[CFG_COMPUTED_TORQUE] = P[int(lay[LAYOUT_HEAD + nd])], 1.0 if ct else 0.0
    srf, arm = kernels.config_parts(cfg)
    if not surface_into(P[int(off[_C_SURFACE])], P[int(off[_C_WX])], P[int(off[_C_WY])], P[int(off[_C_WNX])],
                        P[int(off[_C_WNY])], P[int(off[_C_CX])], P[int(off[_C_CY])], P[int(off[_C_CR])],
                        P[int(off[_C_BRANCH])], srf):
        return START_NORMAL
    o = int(off[_C_A])
    om = int(off[_C_M])
    arm_constants_into(P[o:o + n], P[om:om + n], P[int(off[_C_G])], P[int(off[_C_FV])], P[int(off[_C_FC])],
                       P[int(off[_C_EPS])], arm)
    xc[:] = 0.0
    draw.uniform_draw(int(P[int(off[_C_SEED])]), -1.0, 1.0, xc[sW:sWV])
    for i in range(p):
        ref[0, i] = P[int(off[_C_OFFSET]) + i]
        ref[1, i] = P[int(off[_C_AMPLITUDE]) + i]
        ref[2, i] = P[int(off[_C_OMEGA]) + i]
    for i in range(m):
        lam_d[i] = P[int(off[_C_LAMD]) + i]
    return START_OK


def controller_layout(params):
    """The layout :func:`controller_configure` reads ``params.vector()`` (then ``max_substep``) with."""
    lay = params.layout()
    return np.concatenate([[params.sizes["n"], lay.size], lay, [params.vector().size, params.N_h]])


controller_configure = native(controller_configure)
