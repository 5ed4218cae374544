"""Plant FMU: the SSMR body with per-wheel skid friction, constrained (46)-(50) or free body (42)."""
from __future__ import annotations

from fmukit import ModelSlave, Var
from modelmath import dynamics as dyn
from modelmath.friction import friction_coefficients
from modelmath.integrate import ros2, substeps_for
from modelmath.kinematics import icr_x, side_wheel_speeds
from modelmath.params import ParameterError, PlantParams

P, I, O = "parameter", "input", "output"
MODELS = {0: "constrained", 1: "free_body"}


class Plant(ModelSlave):
    """Robot dynamics driven by the side torques tau_L, tau_R (39).

    model 0 "constrained": reduced dynamics (46)-(50) with the ICR held at x_icr0 (60); the
    constraint force absorbs the lateral friction. model 1 "free_body": the 3-DOF body (42),
    whose lateral velocity and ICR come out of the friction forces.
    Integrator: ROS2 Rosenbrock-W (modelmath.integrate), 2nd order and L-stable, with the
    analytic Jacobian of the stiff friction (time constants down to ~0.2 ms with k_s = 1000
    s/m); internal steps <= h_max whatever the communication step, so results do not depend on
    the communication step beyond the hold of tau. Outputs depend on no input.
    """

    DESCRIPTION = "SSMR plant: reduced dynamics (46)-(50) or free body (42), friction (19)-(24)"
    DEFAULT_EXPERIMENT = (0.0, 5.0, 0.001)
    VARIABLES = (
        Var("model", P, 0, "1", "0 constrained (46)-(50) with x_icr0, 1 free body (42)", kind="Integer"),
        Var("X0", P, 0.0, "m", "initial X of the COM"),
        Var("Y0", P, 0.0, "m", "initial Y of the COM"),
        Var("theta0", P, 0.0, "rad", "initial heading"),
        Var("v_x0", P, 0.0, "m/s", "initial longitudinal velocity"),
        Var("omega0", P, 0.0, "rad/s", "initial angular velocity"),
        Var("a", P, 0.039, "m", "distance COM to rear axle (Table 1)"),
        Var("b", P, 0.039, "m", "distance COM to front axle (Table 1)"),
        Var("c", P, 0.034, "m", "half track width (Table 1)"),
        Var("r", P, 0.0265, "m", "wheel radius (Table 1)"),
        Var("m", P, 1.0, "kg", "mass (Table 1)"),
        Var("I", P, 0.0036, "kg.m2", "moment of inertia about the COM (Table 1)"),
        Var("k_s", P, 1000.0, "s/m", "slope of the smooth sign (21)"),
        Var("x_icr0", P, -0.015, "m", "ICR of the constrained model (60), in (-a, b)"),
        Var("friction_map", P, 1, "1", "0 constant mu_l, mu_s; 1 waves over Table 1's ranges", kind="Integer"),
        Var("mu_l", P, 0.5, "1", "lateral friction coefficient (constant map)"),
        Var("mu_s", P, 0.1, "1", "longitudinal friction coefficient (constant map)"),
        Var("friction_wavelength", P, 2.0, "m", "spatial period of the waves map"),
        Var("h_max", P, 5e-4, "s", "largest internal integration step"),
        Var("tau_L", I, 0.05, "N.m", "left side torque tau_1 + tau_2 (39)"),
        Var("tau_R", I, 0.08, "N.m", "right side torque tau_3 + tau_4 (39)"),
        Var("X", O, 0.0, "m", "COM position X"),
        Var("Y", O, 0.0, "m", "COM position Y"),
        Var("theta", O, 0.0, "rad", "heading (not wrapped)"),
        Var("v_x", O, 0.0, "m/s", "longitudinal velocity (local frame)"),
        Var("v_y", O, 0.0, "m/s", "lateral velocity (local frame)"),
        Var("omega", O, 0.0, "rad/s", "angular velocity"),
        Var("omega_L", O, 0.0, "rad/s", "left wheel speed (10)"),
        Var("omega_R", O, 0.0, "rad/s", "right wheel speed (10)"),
        Var("x_icr", O, 0.0, "m", "ICR x coordinate -v_y/omega (6), regularised at omega = 0"),
        Var("mu_l_now", O, 0.0, "1", "lateral friction coefficient at the COM"),
        Var("mu_s_now", O, 0.0, "1", "longitudinal friction coefficient at the COM"),
    )

    def initialize(self):
        if self.model not in MODELS:
            raise ParameterError("model", self.model, f"one of {MODELS}")
        if not self.h_max > 0:
            raise ParameterError("h_max", self.h_max, "> 0 s")
        self._p = PlantParams(self.a, self.b, self.c, self.r, self.m, self.I, self.k_s,
                              self.x_icr0, self.mu_l, self.mu_s, self.friction_map,
                              self.friction_wavelength, MODELS[self.model]).validate()
        q = [float(self.X0), float(self.Y0), float(self.theta0)]
        if self.model == 0:
            self._x = q + [float(self.v_x0), float(self.omega0)]
            self._f, self._jac, self._block = dyn.constrained_rhs, dyn.constrained_velocity_jacobian, (3, 4)
        else:
            self._x = q + [float(self.v_x0), -self.x_icr0 * float(self.omega0), float(self.omega0)]
            self._f, self._jac, self._block = dyn.free_body_rhs, dyn.free_body_velocity_jacobian, (3, 4, 5)

    def evaluate(self):
        x, p = self._x, self._p
        self.X, self.Y, self.theta, self.v_x = x[0], x[1], x[2], x[3]
        if self.model == 0:
            self.omega = x[4]
            self.v_y = -p.x_icr0 * x[4]
            self.x_icr = p.x_icr0
        else:
            self.v_y, self.omega = x[4], x[5]
            self.x_icr = icr_x(self.v_y, self.omega)
        self.omega_L, self.omega_R = side_wheel_speeds(self.v_x, self.omega, p.c, p.r)
        self.mu_l_now, self.mu_s_now = friction_coefficients(x[0], x[1], p.friction_map, p.mu_l,
                                                             p.mu_s, p.friction_wavelength)

    def advance(self, t, h):
        self._x = ros2(self._f, self._jac, self._block, t, self._x, (self.tau_L, self.tau_R), h,
                       self._p, substeps_for(h, self.h_max))
