"""Reference FMU: set-point, the spiral of Fig. 14 and the curve (153)-(154), theta_r from (64)."""
from __future__ import annotations

import math

from fmukit import ModelSlave, Var
from modelmath import reference as ref
from modelmath.integrate import rk4, substeps_for
from modelmath.params import ParameterError, check_x0

P, O = "parameter", "output"


class Reference(ModelSlave):
    """Reference motion q_r(t), eta_r(t) and eta_r_dot(t) for the controllers.

    kind 0: q_r = (X_r0, Y_r0, theta_r0) constant. kind 1: spiral (Fig. 14). kind 2: (153)-(154).
    For kinds 1, 2 theta_r is integrated from (64) with S of (62) (RK4, substeps <= 1 ms) from
    theta_r(0) = atan2(Y_r_dot(0), X_r_dot(0)) (docs/paper-notes.md); X_r, Y_r and their derivatives are
    analytic. No inputs.
    """

    DESCRIPTION = "SSMR reference motion (64), Fig. 14 and (153)-(154)"
    DEFAULT_EXPERIMENT = (0.0, 40.0, 0.01)
    VARIABLES = (
        Var("kind", P, 1, "1", "0 set-point, 1 spiral (Fig. 14), 2 curve (153)-(154)", kind="Integer"),
        Var("X_r0", P, 0.0, "m", "set-point X_r (kind 0)"),
        Var("Y_r0", P, 0.0, "m", "set-point Y_r (kind 0)"),
        Var("theta_r0", P, 0.0, "rad", "set-point theta_r (kind 0)"),
        Var("x0", P, -0.015, "m", "ICR coordinate of the reference model (64), in (-a, b), nonzero"),
        Var("a", P, 0.039, "m", "distance COM to rear axle"),
        Var("b", P, 0.039, "m", "distance COM to front axle"),
        Var("X_r", O, 0.0, "m", "reference X"),
        Var("Y_r", O, 0.0, "m", "reference Y"),
        Var("theta_r", O, 0.0, "rad", "reference heading from (64)"),
        Var("v_r", O, 0.0, "m/s", "reference longitudinal velocity"),
        Var("omega_r", O, 0.0, "rad/s", "reference angular velocity"),
        Var("v_r_dot", O, 0.0, "m/s2", "time derivative of v_r"),
        Var("omega_r_dot", O, 0.0, "rad/s2", "time derivative of omega_r"),
        Var("X_r_dot", O, 0.0, "m/s", "time derivative of X_r"),
        Var("Y_r_dot", O, 0.0, "m/s", "time derivative of Y_r"),
    )

    def initialize(self):
        if self.kind not in ref.KINDS:
            raise ParameterError("kind", self.kind, f"one of {ref.KINDS}")
        check_x0("x0", self.x0, self.a, self.b)
        if self.kind != 0 and abs(self.x0) < 1e-6:
            raise ParameterError("x0", self.x0, "|x0| >= 1e-6 m for tracking: (64) divides by x0")
        self._theta = [float(self.theta_r0) if self.kind == 0 else ref.initial_heading(self.kind, self._time)]

    def evaluate(self):
        t, th = self._time, self._theta[0]
        X, Y, xd, yd, xdd, ydd = ref.path(self.kind, t, (self.X_r0, self.Y_r0))
        self.X_r, self.Y_r, self.X_r_dot, self.Y_r_dot, self.theta_r = X, Y, xd, yd, th
        if self.kind == 0:
            self.v_r = self.omega_r = self.v_r_dot = self.omega_r_dot = 0.0
            return
        self.v_r, self.omega_r = ref.velocities(th, xd, yd, self.x0)
        self.v_r_dot, self.omega_r_dot = ref.velocity_rates(th, self.omega_r, xd, yd, xdd, ydd, self.x0)

    def advance(self, t, h):
        if self.kind != 0:
            self._theta = rk4(ref.theta_r_rate, t, self._theta, self.kind, h, self.x0,
                              substeps_for(h, 1e-3))
