"""KinematicPlant FMU: ideal velocity tracking q_dot = S(q) eta with S of (62)."""
from __future__ import annotations

from fmukit import ModelSlave
from modelmath import blocks
from modelmath.interfaces import KINEMATIC_PLANT


class KinematicPlant(ModelSlave):
    """Robot at the kinematic level: the commanded eta = [v, omega] is the robot's velocity.

    The pose is integrated exactly for eta held over the step (circular arc about the ICR
    at x0, modelmath.blocks.kinematic_plant_step), so results do not depend on the
    communication step beyond the input hold. Outputs depend on no input (v_y is the lateral
    velocity of the last step).
    """

    INTERFACE = KINEMATIC_PLANT
    EVALUATE_BEFORE_STEP = False   # advance reads its inputs itself

    def initialize(self):
        self._p = self.params()
        self._q = blocks.kinematic_plant_initial_state(self.parameter_values(), self._p)
        self._held = (0.0, 0.0)

    def evaluate(self):
        self.set_outputs(blocks.kinematic_plant_outputs(self._time, self._q, self._held, self._p))

    def advance(self, t, h):
        u = (self.v, self.omega)
        self._q = blocks.kinematic_plant_step(t, self._q, u, h, self._p)
        self._held = u
