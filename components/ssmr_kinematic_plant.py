"""KinematicPlant FMU: ideal velocity tracking q_dot = S(q) eta with S of (62)."""
from __future__ import annotations

import math

from fmukit import ModelSlave, Var
from modelmath.kinematics import pose_rate
from modelmath.params import check_x0

P, I, O = "parameter", "input", "output"


class KinematicPlant(ModelSlave):
    """Robot at the kinematic level: the commanded eta = [v, omega] is the robot's velocity.

    The pose is integrated exactly for eta held over the step (circular arc about the ICR
    at x0), so results do not depend on the communication step beyond the input hold.
    Outputs depend on no input (v_y is the lateral velocity of the last step).
    """

    DESCRIPTION = "SSMR kinematic plant q_dot = S(q) eta, (14) with (62)"
    DEFAULT_EXPERIMENT = (0.0, 10.0, 0.01)
    VARIABLES = (
        Var("X0", P, 0.0, "m", "initial X of the COM"),
        Var("Y0", P, 0.0, "m", "initial Y of the COM"),
        Var("theta0", P, 0.0, "rad", "initial heading"),
        Var("x0", P, -0.015, "m", "ICR coordinate of the constraint (60), in (-a, b)"),
        Var("a", P, 0.039, "m", "distance COM to rear axle"),
        Var("b", P, 0.039, "m", "distance COM to front axle"),
        Var("v", I, 0.2, "m/s", "commanded longitudinal velocity v_x"),
        Var("omega", I, 0.5, "rad/s", "commanded angular velocity"),
        Var("X", O, 0.0, "m", "COM position X"),
        Var("Y", O, 0.0, "m", "COM position Y"),
        Var("theta", O, 0.0, "rad", "heading (not wrapped)"),
        Var("v_y", O, 0.0, "m/s", "lateral velocity -x0 omega of (60) over the last step"),
    )

    def initialize(self):
        check_x0("x0", self.x0, self.a, self.b)
        self._q = [float(self.X0), float(self.Y0), float(self.theta0)]
        self._omega_applied = 0.0

    def evaluate(self):
        self.X, self.Y, self.theta = self._q
        self.v_y = -self.x0 * self._omega_applied

    def advance(self, t, h):
        X, Y, th = self._q
        v, w, x0 = self.v, self.omega, self.x0
        th1 = th + w * h
        if abs(w * h) > 1e-7:   # exact arc
            s0, c0, s1, c1 = math.sin(th), math.cos(th), math.sin(th1), math.cos(th1)
            X += v / w * (s1 - s0) - x0 * (c1 - c0)
            Y += -v / w * (c1 - c0) - x0 * (s1 - s0)
        else:                   # midpoint rule, error O((w h)^2 v h)
            dX, dY, _ = pose_rate(th + 0.5 * w * h, v, w, x0)
            X, Y = X + dX * h, Y + dY * h
        self._q = [X, Y, th1]
        self._omega_applied = w
