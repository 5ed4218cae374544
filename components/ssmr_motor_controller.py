"""MotorController FMU: the voltage law (145) with the factor-2 correction of docs/paper-notes.md."""
from __future__ import annotations

import math

from fmukit import ModelSlave, Var
from modelmath import motor_law as ml
from modelmath.drive import clip
from modelmath.params import DriveParams, MotorGains, ParameterError

P, I, O = "parameter", "input", "output"
INPUTS = ("tau_d_L", "tau_d_R", "coupling_L", "coupling_R", "i_L", "i_R", "omega_L", "omega_R")
DISCRETIZATIONS = {0: "zoh", 1: "continuous"}


class MotorController(ModelSlave):
    """Motor level of section 3.6: u_va from tau_d, tau_d_dot, the coupling B2^T u~, i_a, omega_w.

    tau_d_dot is NOT available analytically (it needs the plant acceleration, which no input
    carries): it is estimated by a first-order filtered derivative of the tau_d input,
    tau_d_dot ~ (tau_d - x_f)/tau_f with x_f_dot = (tau_d - x_f)/tau_f, integrated exactly
    over each step (tau_d held); until the first step x_f follows tau_d, so tau_d_dot starts at zero
    whatever inputs an importer sets during initialization.
    The measured torque is tau = 2 k_i n i_a (58) from the drive's currents.
    discretization 0 "zoh" (default): the gain L_a of (145) is replaced by its exact ZOH
    equivalent R_a h / (1 - exp(-h R_a/L_a)) for the step h = step_hint (set it to this
    instance's communication step; then the drive's torque increment over a step equals the
    one (144) prescribes); 1 "continuous": (145) as written, good only for h << L_a/R_a.
    The output voltage is clipped to |u| <= u_max (the demand is an output too).
    """

    DESCRIPTION = "SSMR motor-level controller (145), corrected"
    DEFAULT_EXPERIMENT = (0.0, 0.1, 1e-4)
    VARIABLES = (
        Var("k4", P, 2.0, "1/s", "gain k4 of (145)"),
        Var("tau_f", P, 0.002, "s", "time constant of the tau_d derivative filter"),
        Var("discretization", P, 0, "1", "0 zoh-exact (145), 1 continuous (145)", kind="Integer"),
        Var("step_hint", P, 1e-4, "s", "communication step of this instance, for the zoh gain"),
        Var("L_a", P, 0.22e-3, "H", "nominal armature inductance"),
        Var("R_a", P, 3.9, "Ohm", "nominal armature resistance"),
        Var("k_e", P, 8.52e-3, "V.s/rad", "nominal back-EMF constant"),
        Var("k_i", P, 8.55e-3, "N.m/A", "nominal torque constant"),
        Var("n", P, 12.0, "1", "gear ratio"),
        Var("u_max", P, 12.0, "V", "voltage limit per side (Table 1)"),
        Var("tau_d_L", I, 0.1, "N.m", "left desired torque tau_d"),
        Var("tau_d_R", I, 0.1, "N.m", "right desired torque tau_d"),
        Var("coupling_L", I, 0.0, "N.m/s", "left component of B2^T u~"),
        Var("coupling_R", I, 0.0, "N.m/s", "right component of B2^T u~"),
        Var("i_L", I, 0.0, "A", "measured left current"),
        Var("i_R", I, 0.0, "A", "measured right current"),
        Var("omega_L", I, 0.0, "rad/s", "measured left wheel speed"),
        Var("omega_R", I, 0.0, "rad/s", "measured right wheel speed"),
        Var("u_L", O, 0.0, "V", "left voltage command, clipped to u_max", depends=INPUTS),
        Var("u_R", O, 0.0, "V", "right voltage command, clipped to u_max", depends=INPUTS),
        Var("u_L_demand", O, 0.0, "V", "left voltage demand of (145), unclipped", depends=INPUTS),
        Var("u_R_demand", O, 0.0, "V", "right voltage demand of (145), unclipped", depends=INPUTS),
        Var("tau_d_dot_L", O, 0.0, "N.m/s", "filtered derivative of tau_d_L", depends=("tau_d_L",)),
        Var("tau_d_dot_R", O, 0.0, "N.m/s", "filtered derivative of tau_d_R", depends=("tau_d_R",)),
    )

    def initialize(self):
        if self.discretization not in DISCRETIZATIONS:
            raise ParameterError("discretization", self.discretization, f"one of {DISCRETIZATIONS}")
        if not self.step_hint > 0:
            raise ParameterError("step_hint", self.step_hint, "> 0 s")
        drv = DriveParams(self.L_a, self.R_a, self.k_e, self.k_i, self.n, 1.0, self.u_max)
        self._g = MotorGains(self.k4, self.tau_f, DISCRETIZATIONS[self.discretization], drv).validate()
        self._xf = [0.0, 0.0]
        self._stepped = False
        self._set_step(float(self.step_hint))
        self._kin2 = 2 * drv.k_i * drv.n

    def _set_step(self, h: float) -> None:
        """Cache the gain of (145) and the filter factor for the step h."""
        self._h = h
        p = self._g.drive
        self._gain_L = ml.zoh_gain(h, p) if self._g.discretization == "zoh" else p.L_a
        self._decay = math.exp(-h / self._g.tau_f)

    def evaluate(self):
        g, p = self._g, self._g.drive
        tau_d = (self.tau_d_L, self.tau_d_R)
        if not self._stepped:       # until the first step the filter follows its input: tau_d_dot = 0
            self._xf = list(tau_d)
        tdd = ((tau_d[0] - self._xf[0]) / g.tau_f, (tau_d[1] - self._xf[1]) / g.tau_f)
        i_a = (self.i_L, self.i_R)
        kin2 = self._kin2
        ut = ml.voltage_law(tdd, (tau_d[0] - kin2 * i_a[0], tau_d[1] - kin2 * i_a[1]),
                            (self.coupling_L, self.coupling_R), i_a, (self.omega_L, self.omega_R),
                            p, g.k4, self._gain_L)
        self.u_L_demand, self.u_R_demand = ut
        self.u_L, self.u_R = clip(ut[0], p.u_max), clip(ut[1], p.u_max)
        self.tau_d_dot_L, self.tau_d_dot_R = tdd

    def advance(self, t, h):
        self._stepped = True
        if h != self._h:
            self._set_step(h)
        e = self._decay
        self._xf = [self.tau_d_L + (self._xf[0] - self.tau_d_L) * e,
                    self.tau_d_R + (self._xf[1] - self.tau_d_R) * e]
