"""Drive FMU: left and right DC motor pairs (58)-(59) with the current and voltage limits."""
from __future__ import annotations

from fmukit import ModelSlave
from modelmath import blocks
from modelmath.interfaces import DRIVE


class Drive(ModelSlave):
    """Two sides, each two series motors: tau = 2 k_i n i_a (58), (59) for i_a.

    The current is integrated exactly for the voltage and wheel speed held over the step
    (modelmath.blocks.drive_step), so the 56 us electrical time constant needs no small step.
    Limits (Table 1, read per side, see modelmath.params.DriveParams): the supply clips the
    input voltage to |u| <= u_max (logged as a warning the first time it acts; the applied
    voltage is an output), and a current-limited amplifier keeps |i_a| <= i_max.
    Outputs depend on no input.
    """

    INTERFACE = DRIVE
    EVALUATE_BEFORE_STEP = False   # advance reads its inputs itself

    def initialize(self):
        self._p = self.params()
        self._i = blocks.drive_initial_state(self.parameter_values(), self._p)
        self._held = (0.0, 0.0, 0.0, 0.0)
        self._warned = False

    def evaluate(self):
        self.set_outputs(blocks.drive_outputs(self._time, self._i, self._held, self._p))

    def advance(self, t, h):
        p = self._p
        u = self.inputs()
        if not self._warned and (abs(u[0]) > p.u_max or abs(u[1]) > p.u_max):
            from pythonfmu.enums import Fmi2Status
            self.log(f"{self.instance_name}: input voltage ({u[0]:.4g}, {u[1]:.4g}) V beyond "
                     f"u_max = {p.u_max:g} V at t = {t:.6g} s is clipped by the supply "
                     f"(see u_*_applied; logged once)", Fmi2Status.warning)
            self._warned = True
        self._i = blocks.drive_step(t, self._i, u, h, p)
        self._held = u
