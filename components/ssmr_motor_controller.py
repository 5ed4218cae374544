"""MotorController FMU: the voltage law (145) with the factor-2 correction of docs/paper-notes.md."""
from __future__ import annotations

from fmukit import ModelSlave
from modelmath import blocks
from modelmath.interfaces import MOTOR_CONTROLLER
from modelmath.params import ParameterError


class MotorController(ModelSlave):
    """Motor level of section 3.6: u_va from tau_d, tau_d_dot, the coupling B2^T u~, i_a, omega_w.

    tau_d_dot is NOT available analytically (it needs the plant acceleration, which no input
    carries): it is estimated by a first-order filtered derivative of the tau_d input,
    tau_d_dot ~ (tau_d - x_f)/tau_f with x_f_dot = (tau_d - x_f)/tau_f, integrated exactly
    over each step (tau_d held, modelmath.blocks.motor_step); until the first step x_f follows
    tau_d, so tau_d_dot starts at zero whatever inputs an importer sets during initialization.
    The measured torque is tau = 2 k_i n i_a (58) from the drive's currents.
    discretization 0 "zoh" (default): the gain L_a of (145) is replaced by its exact ZOH
    equivalent R_a h / (1 - exp(-h R_a/L_a)) for the step h = step_hint (set it to this
    instance's communication step; then the drive's torque increment over a step equals the
    one (144) prescribes); 1 "continuous": (145) as written, good only for h << L_a/R_a.
    The output voltage is clipped to |u| <= u_max (the demand is an output too).
    """

    INTERFACE = MOTOR_CONTROLLER

    def initialize(self):
        if not self.step_hint > 0:
            raise ParameterError("step_hint", self.step_hint, "> 0 s")
        self._g = self.params()
        self._xf = [0.0, 0.0]
        self._stepped = False
        self._set_step(float(self.step_hint))
        self._u = self.inputs()

    def _set_step(self, h: float) -> None:
        """Cache the gain of (145) and the filter decay for the step h."""
        self._h = h
        self._gain_L = blocks.motor_gain_L(self._g, h)
        self._decay = blocks.motor_decay(h, self._g)

    def evaluate(self):
        u = self._u = self.inputs()      # do_step evaluates before advance: u is the held input
        if not self._stepped:       # until the first step the filter follows its input: tau_d_dot = 0
            self._xf = [u[0], u[1]]
        self.set_outputs(blocks.motor_outputs(self._time, self._xf, u, self._g, self._gain_L))

    def advance(self, t, h):
        self._stepped = True
        if h != self._h:
            self._set_step(h)
        self._xf = blocks.motor_step(self._xf, self._u, self._decay)
