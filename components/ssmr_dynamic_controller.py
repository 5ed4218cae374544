"""DynamicController FMU: the robust backstepping law (110)-(139) on the reduced dynamics."""
from __future__ import annotations

from fmukit import ModelSlave
from modelmath import blocks
from modelmath.records import dynamic_constants
from modelmath.interfaces import DYNAMIC_CONTROLLER


class DynamicController(ModelSlave):
    """Dynamic level of section 3.5: tau_d of (130)/(139) with Y_d of (114)-(116), tau_a of (131).

    Inputs are the measured pose and velocities, the reference, and u_d, u_d_dot, z_d from the
    kinematic level. Outputs (modelmath.blocks.dynamic_outputs), computed at the communication
    point from the inputs set there (direct feedthrough): the actuator torque
    tau = clip(tau_d, tau_max) for the plant, the unclipped demand tau_d and the coupling
    B2^T u~ for the motor level, and u~. No state.
    """

    INTERFACE = DYNAMIC_CONTROLLER
    EVALUATE_BEFORE_STEP = False   # advance reads its inputs itself

    def initialize(self):
        self._g = dynamic_constants(self.params())   # the native copy the compiled law reads

    def evaluate(self):
        self.set_outputs(blocks.dynamic_outputs(self._time, (), self.inputs(), self._g))

    def advance(self, t, h):
        pass
