"""Plant FMU: the SSMR body with per-wheel skid friction, constrained (46)-(50) or free body (42)."""
from __future__ import annotations

from fmukit import ModelSlave
from modelmath import blocks
from modelmath.records import plant_constants
from modelmath.interfaces import PLANT
from modelmath.params import ParameterError


class Plant(ModelSlave):
    """Robot dynamics driven by the side torques tau_L, tau_R (39).

    model 0 "constrained": reduced dynamics (46)-(50) with the ICR held at x_icr0 (60); the
    constraint force absorbs the lateral friction. model 1 "free_body": the 3-DOF body (42),
    whose lateral velocity and ICR come out of the friction forces.
    Integrator (modelmath.blocks.plant_step): ROS2 Rosenbrock-W, 2nd order and L-stable, with
    the analytic Jacobian of the stiff friction (time constants down to ~0.2 ms with k_s = 1000
    s/m); internal steps <= h_max whatever the communication step, so results do not depend on
    the communication step beyond the hold of tau. Outputs depend on no input.
    """

    INTERFACE = PLANT
    EVALUATE_BEFORE_STEP = False   # advance reads its inputs itself

    def initialize(self):
        if not self.h_max > 0:
            raise ParameterError("h_max", self.h_max, "> 0 s")
        self._p = self.params()
        self._x = blocks.plant_initial_state(self.parameter_values(), self._p)
        self._c = plant_constants(self._p)   # the native copy the compiled law reads

    def evaluate(self):
        self.set_outputs(blocks.plant_outputs(self._time, self._x, (), self._c))

    def advance(self, t, h):
        self._x = blocks.plant_step(t, self._x, (self.tau_L, self.tau_R), h, self._c, self.h_max)
