"""KinematicController FMU: the time-varying law (98)-(102) with the oscillator (100), (109)."""
from __future__ import annotations

from fmukit import ModelSlave
from modelmath import blocks
from modelmath.records import kinematic_constants
from modelmath.interfaces import KINEMATIC_CONTROLLER


class KinematicController(ModelSlave):
    """Kinematic level of section 3.4; also the desired transformed velocity for the dynamic level.

    Outputs at the communication point t_k are computed from the inputs set at t_k (direct
    feedthrough, declared in modelDescription.xml). The oscillator is kept in polar form,
    z_d = delta_d(t) [cos psi, sin psi], which is (100) exactly (see kinematic_law.phase_rate);
    psi is integrated by RK4 (substeps <= 1 ms) with w and f held over the step
    (modelmath.blocks.kinematic_step). u_d_dot is analytic (kinematic_law.u_d_rate): it needs
    the measured velocities v_x, omega (connect them from the plant at the dynamic and motor
    levels) and v_r_dot, omega_r_dot. Time is counted from the experiment's start.
    """

    INTERFACE = KINEMATIC_CONTROLLER

    def initialize(self):
        self._gains = kinematic_constants(self.params())   # the native copy the compiled law reads
        self._psi = blocks.kinematic_initial_state(self._gains)
        self._t0 = self._time
        self._held = (0.0, 0.0)

    def evaluate(self):
        y = blocks.kinematic_outputs(self._time - self._t0, self._psi, self.inputs(), self._gains)
        self.set_outputs(y)
        self._held = blocks.kinematic_held(y)

    def advance(self, t, h):
        self._psi = blocks.kinematic_step(t - self._t0, self._psi, self._held, h, self._gains)
