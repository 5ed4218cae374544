"""KinematicController FMU: the time-varying law (98)-(102) with the oscillator (100), (109)."""
from __future__ import annotations

import math

from fmukit import ModelSlave, Var
from modelmath import kinematic_law as kl
from modelmath import transform as tr
from modelmath.integrate import rk4, substeps_for
from modelmath.params import KinematicGains

P, I, O = "parameter", "input", "output"
POSE = ("X", "Y", "theta")
REF = ("X_r", "Y_r", "theta_r", "v_r", "omega_r")
ALL_IN = POSE + ("v_x", "omega") + REF + ("v_r_dot", "omega_r_dot")


def _phase_rate(t, x, wf, gains):
    return [kl.phase_rate(t, wf[0], wf[1], gains)]


class KinematicController(ModelSlave):
    """Kinematic level of section 3.4; also the desired transformed velocity for the dynamic level.

    Outputs at the communication point t_k are computed from the inputs set at t_k (direct
    feedthrough, declared in modelDescription.xml). The oscillator is kept in polar form,
    z_d = delta_d(t) [cos psi, sin psi], which is (100) exactly (see kinematic_law.phase_rate);
    psi is integrated by RK4 (substeps <= 1 ms) with w and f held over the step.
    u_d_dot is analytic (kinematic_law.u_d_rate): it needs the measured velocities v_x, omega
    (connect them from the plant at the dynamic and motor levels) and v_r_dot, omega_r_dot.
    """

    DESCRIPTION = "SSMR kinematic controller (98)-(102), (109)"
    DEFAULT_EXPERIMENT = (0.0, 10.0, 0.001)
    VARIABLES = (
        Var("k1", P, 1.0, "1/s", "gain k1 of (99)-(101)"),
        Var("k2", P, 1.0, "1/s", "gain k2 of (98)"),
        Var("alpha1", P, 0.5, "1/s", "decay rate alpha1 of (102)"),
        Var("eps1", P, 0.01, "1", "final oscillator radius eps1 of (102)"),
        Var("delta_d0", P, 2.0, "1", "oscillator radius delta_d(0) of (109)"),
        Var("phi", P, 0.0, "rad", "oscillator phase phi of (109), in (-pi, pi]"),
        Var("x0", P, -0.015, "m", "ICR coordinate of the constraint (60), in (-a, b)"),
        Var("a", P, 0.039, "m", "distance COM to rear axle (bounds x0)"),
        Var("b", P, 0.039, "m", "distance COM to front axle (bounds x0)"),
        Var("X", I, 0.0, "m", "measured X"),
        Var("Y", I, 1.0, "m", "measured Y"),
        Var("theta", I, 0.0, "rad", "measured heading"),
        Var("v_x", I, 0.0, "m/s", "measured longitudinal velocity (for u_d_dot)"),
        Var("omega", I, 0.0, "rad/s", "measured angular velocity (for u_d_dot)"),
        Var("X_r", I, 0.0, "m", "reference X"),
        Var("Y_r", I, 0.0, "m", "reference Y"),
        Var("theta_r", I, 0.0, "rad", "reference heading"),
        Var("v_r", I, 0.0, "m/s", "reference longitudinal velocity"),
        Var("omega_r", I, 0.0, "rad/s", "reference angular velocity"),
        Var("v_r_dot", I, 0.0, "m/s2", "reference longitudinal acceleration"),
        Var("omega_r_dot", I, 0.0, "rad/s2", "reference angular acceleration"),
        Var("v_d", O, 0.0, "m/s", "desired longitudinal velocity, eta_d = T u_d + Pi (96)", depends=POSE + REF),
        Var("omega_d", O, 0.0, "rad/s", "desired angular velocity (96)", depends=POSE + REF),
        Var("u_d1", O, 0.0, "rad/s", "desired transformed velocity u_d1 (113)", depends=POSE + REF),
        Var("u_d2", O, 0.0, "m/s", "desired transformed velocity u_d2 (113)", depends=POSE + REF),
        Var("u_d1_dot", O, 0.0, "rad/s2", "time derivative of u_d1 (analytic)", depends=ALL_IN),
        Var("u_d2_dot", O, 0.0, "m/s2", "time derivative of u_d2 (analytic)", depends=ALL_IN),
        Var("w", O, 0.0, "m", "auxiliary state w (88)", depends=POSE + REF[:3]),
        Var("z1", O, 0.0, "rad", "auxiliary state z1 = theta~ (78)", depends=POSE + REF[:3]),
        Var("z2", O, 0.0, "m", "auxiliary state z2 (79)", depends=POSE + REF[:3]),
        Var("z_d1", O, 0.0, "1", "oscillator state z_d1 (100)"),
        Var("z_d2", O, 0.0, "1", "oscillator state z_d2 (100)"),
        Var("delta_d", O, 0.0, "1", "oscillator envelope delta_d (102)"),
        Var("X_err", O, 0.0, "m", "error X~ = X - X_r (63)", depends=("X", "X_r")),
        Var("Y_err", O, 0.0, "m", "error Y~ = Y - Y_r (63)", depends=("Y", "Y_r")),
        Var("theta_err", O, 0.0, "rad", "error theta~ = theta - theta_r (63), not wrapped", depends=("theta", "theta_r")),
        Var("V1", O, 0.0, "1", "Lyapunov function V1 = w^2/2 + |z_d - z|^2/2 (107)", depends=POSE + REF[:3]),
    )

    def initialize(self):
        self._gains = KinematicGains(self.k1, self.k2, self.alpha1, self.eps1, self.delta_d0,
                                     self.phi, self.x0, self.a, self.b).validate()
        self._psi = [float(self.phi)]
        self._t0 = self._time
        self._wf = (0.0, 0.0)

    def evaluate(self):
        k = self._gains
        t = self._time - self._t0
        qt = tr.errors((self.X, self.Y, self.theta), (self.X_r, self.Y_r, self.theta_r))
        w, z1, z2, l = tr.auxiliary(qt, self.theta, k.x0)
        f = tr.drift_f(z1, z2, self.v_r, self.omega_r, k.x0)
        d = kl.delta_d(t, k)[0]
        zd = (d * math.cos(self._psi[0]), d * math.sin(self._psi[0]))
        terms = kl.law(t, w, (z1, z2), f, zd, k)
        ud = terms.u_d
        self.v_d, self.omega_d = tr.eta_from_u(ud[0], ud[1], z1, l, self.v_r, self.omega_r, k.x0)
        u = tr.u_from_eta(self.v_x, self.omega, z1, l, self.v_r, self.omega_r, k.x0)
        f_dot = kl.drift_rate(z1, z2, u, self.v_r, self.omega_r, self.v_r_dot, self.omega_r_dot, k.x0)
        self.u_d1_dot, self.u_d2_dot = kl.u_d_rate(t, w, (z1, z2), f, zd, u, f_dot, k)
        self.u_d1, self.u_d2 = ud
        self.w, self.z1, self.z2 = w, z1, z2
        self.z_d1, self.z_d2, self.delta_d = zd[0], zd[1], d
        self.X_err, self.Y_err, self.theta_err = qt
        self.V1 = 0.5 * w * w + 0.5 * ((zd[0] - z1) ** 2 + (zd[1] - z2) ** 2)
        self._wf = (w, f)

    def advance(self, t, h):
        t_rel = t - self._t0
        self._psi = rk4(_phase_rate, t_rel, self._psi, self._wf, h, self._gains, substeps_for(h, 1e-3))
