"""DynamicController FMU: the robust backstepping law (110)-(139) on the reduced dynamics."""
from __future__ import annotations

from fmukit import ModelSlave, Var
from modelmath import dynamic_law as dl
from modelmath import transform as tr
from modelmath.drive import clip
from modelmath.params import DynamicGains

P, I, O = "parameter", "input", "output"
INPUTS = ("X", "Y", "theta", "v_x", "omega", "X_r", "Y_r", "theta_r", "v_r", "omega_r",
          "v_r_dot", "omega_r_dot", "u_d1", "u_d2", "u_d1_dot", "u_d2_dot", "z_d1", "z_d2")
# u~ = u_d - u (94), (120) and the coupling B2^T u~ need neither the accelerations nor z_d
UT_INPUTS = ("X", "Y", "theta", "v_x", "omega", "X_r", "Y_r", "theta_r", "v_r", "omega_r", "u_d1", "u_d2")


class DynamicController(ModelSlave):
    """Dynamic level of section 3.5: tau_d of (130)/(139) with Y_d of (114)-(116), tau_a of (131).

    Inputs are the measured pose and velocities, the reference, and u_d, u_d_dot, z_d from the
    kinematic level. Outputs, computed at the communication point from the inputs set there
    (direct feedthrough): the actuator torque tau = clip(tau_d, tau_max) for the plant, the
    unclipped demand tau_d and the coupling B2^T u~ for the motor level, and u~.
    No state.
    """

    DESCRIPTION = "SSMR robust dynamic controller (110)-(139)"
    DEFAULT_EXPERIMENT = (0.0, 1.0, 0.001)
    VARIABLES = (
        Var("k3", P, 5.0, "1/s", "gain k3 of (130)"),
        Var("eps2", P, 0.02, "1", "robustness parameter eps2 of (131)"),
        Var("rho", P, 2.0, "1", "uncertainty bound rho of (119)"),
        Var("m0", P, 1.2, "kg", "nominal mass (118)"),
        Var("I0", P, 0.0054, "kg.m2", "nominal inertia (118)"),
        Var("mu_l0", P, 0.5, "1", "nominal lateral friction coefficient (118)"),
        Var("mu_s0", P, 0.1, "1", "nominal longitudinal friction coefficient (118)"),
        Var("tau_max", P, 0.25, "N.m", "actuator torque limit per side (|tau| <= tau_max)"),
        Var("k_s", P, 1000.0, "s/m", "smooth-sign slope of the friction regressor (21)"),
        Var("x0", P, -0.015, "m", "ICR coordinate of the constraint (60), in (-a, b)"),
        Var("a", P, 0.039, "m", "nominal distance COM to rear axle"),
        Var("b", P, 0.039, "m", "nominal distance COM to front axle"),
        Var("c", P, 0.034, "m", "nominal half track width"),
        Var("r", P, 0.0265, "m", "nominal wheel radius"),
        Var("X", I, 0.0, "m", "measured X"),
        Var("Y", I, 0.0, "m", "measured Y"),
        Var("theta", I, 0.0, "rad", "measured heading"),
        Var("v_x", I, 0.0, "m/s", "measured longitudinal velocity"),
        Var("omega", I, 0.0, "rad/s", "measured angular velocity"),
        Var("X_r", I, 0.0, "m", "reference X"),
        Var("Y_r", I, 0.0, "m", "reference Y"),
        Var("theta_r", I, 0.0, "rad", "reference heading"),
        Var("v_r", I, 0.0, "m/s", "reference longitudinal velocity"),
        Var("omega_r", I, 0.0, "rad/s", "reference angular velocity"),
        Var("v_r_dot", I, 0.0, "m/s2", "reference longitudinal acceleration"),
        Var("omega_r_dot", I, 0.0, "rad/s2", "reference angular acceleration"),
        Var("u_d1", I, 0.1, "rad/s", "desired transformed velocity u_d1"),
        Var("u_d2", I, 0.0, "m/s", "desired transformed velocity u_d2"),
        Var("u_d1_dot", I, 0.0, "rad/s2", "time derivative of u_d1"),
        Var("u_d2_dot", I, 0.0, "m/s2", "time derivative of u_d2"),
        Var("z_d1", I, 0.0, "1", "oscillator state z_d1"),
        Var("z_d2", I, 0.0, "1", "oscillator state z_d2"),
        Var("tau_L", O, 0.0, "N.m", "left torque command clip(tau_d_L, tau_max)", depends=INPUTS),
        Var("tau_R", O, 0.0, "N.m", "right torque command clip(tau_d_R, tau_max)", depends=INPUTS),
        Var("tau_d_L", O, 0.0, "N.m", "left desired torque tau_d of (139), unclipped", depends=INPUTS),
        Var("tau_d_R", O, 0.0, "N.m", "right desired torque tau_d of (139), unclipped", depends=INPUTS),
        Var("coupling_L", O, 0.0, "N.m/s", "left component of B2^T u~ for (145)", depends=UT_INPUTS),
        Var("coupling_R", O, 0.0, "N.m/s", "right component of B2^T u~ for (145)", depends=UT_INPUTS),
        Var("u_tilde1", O, 0.0, "rad/s", "velocity error u~1 = u_d1 - u1 (120)", depends=UT_INPUTS),
        Var("u_tilde2", O, 0.0, "m/s", "velocity error u~2 = u_d2 - u2 (120)", depends=UT_INPUTS),
    )

    def initialize(self):
        self._g = DynamicGains(self.k3, self.eps2, self.rho, self.m0, self.I0, self.mu_l0,
                               self.mu_s0, self.tau_max, self.k_s, self.x0, self.a, self.b,
                               self.c, self.r).validate()

    def evaluate(self):
        g = self._g
        qt = tr.errors((self.X, self.Y, self.theta), (self.X_r, self.Y_r, self.theta_r))
        w, z1, z2, l = tr.auxiliary(qt, self.theta, g.x0)
        kin = dl.transformed_state(self.v_x, self.omega, z1, z2, l, self.v_r, self.omega_r,
                                   self.v_r_dot, self.omega_r_dot, g.x0)
        u = tr.u_from_eta(self.v_x, self.omega, z1, l, self.v_r, self.omega_r, g.x0)
        ud = (self.u_d1, self.u_d2)
        ut = (ud[0] - u[0], ud[1] - u[1])
        Y = dl.regressor(kin, ud, (self.u_d1_dot, self.u_d2_dot), g.x0, g.a, g.b, g.c, g.k_s)
        zt = (self.z_d1 - z1, self.z_d2 - z2)
        tau_d, coupling = dl.torque_law(w, (z1, z2), zt, Y, g.theta0, ut, l, g.k3, g.rho,
                                        g.eps2, g.r, g.c)
        self.tau_d_L, self.tau_d_R = tau_d
        self.tau_L, self.tau_R = clip(tau_d[0], g.tau_max), clip(tau_d[1], g.tau_max)
        self.coupling_L, self.coupling_R = coupling
        self.u_tilde1, self.u_tilde2 = ut

    def advance(self, t, h):
        pass
