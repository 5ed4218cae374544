"""Reference FMU: set-point, the spiral of Fig. 14 and the curve (153)-(154), theta_r from (64)."""
from __future__ import annotations

from fmukit import ModelSlave
from modelmath import blocks
from modelmath.interfaces import REFERENCE


class Reference(ModelSlave):
    """Reference motion q_r(t), eta_r(t) and eta_r_dot(t) for the controllers.

    kind 0: q_r = (X_r0, Y_r0, theta_r0) constant. kind 1: spiral (Fig. 14). kind 2: (153)-(154).
    For kinds 1, 2 theta_r is integrated from (64) with S of (62) (RK4, substeps <= 1 ms,
    modelmath.blocks.reference_step) from theta_r(0) = atan2(Y_r_dot(0), X_r_dot(0)) (docs/paper-notes.md);
    X_r, Y_r and their derivatives are analytic. No inputs.
    """

    INTERFACE = REFERENCE
    EVALUATE_BEFORE_STEP = False   # advance reads its inputs itself

    def initialize(self):
        self._p = self.params()
        self._theta = blocks.reference_initial_state(self._p, self._time)

    def evaluate(self):
        self.set_outputs(blocks.reference_outputs(self._time, self._theta, (), self._p))

    def advance(self, t, h):
        self._theta = blocks.reference_step(t, self._theta, (), h, self._p)
