"""Drive FMU: left and right DC motor pairs (58)-(59) with the current and voltage limits."""
from __future__ import annotations

import math

from fmukit import ModelSlave, Var
from modelmath import drive
from modelmath.params import DriveParams

P, I, O = "parameter", "input", "output"


class Drive(ModelSlave):
    """Two sides, each two series motors: tau = 2 k_i n i_a (58), (59) for i_a.

    The current is integrated exactly for the voltage and wheel speed held over the step
    (modelmath.drive.current_step), so the 56 us electrical time constant needs no small step.
    Limits (Table 1, read per side, see modelmath.params.DriveParams): the supply clips the
    input voltage to |u| <= u_max (logged as a warning the first time it acts; the applied
    voltage is an output), and a current-limited amplifier keeps |i_a| <= i_max.
    Outputs depend on no input.
    """

    DESCRIPTION = "SSMR drive: DC motor pairs (58)-(59), |i_a| <= i_max, |u_va| <= u_max"
    DEFAULT_EXPERIMENT = (0.0, 0.01, 1e-5)
    VARIABLES = (
        Var("L_a", P, 0.22e-3, "H", "armature inductance per motor (Table 1)"),
        Var("R_a", P, 3.9, "Ohm", "armature resistance per motor (Table 1)"),
        Var("k_e", P, 8.52e-3, "V.s/rad", "back-EMF constant (Table 1)"),
        Var("k_i", P, 8.55e-3, "N.m/A", "torque constant (Table 1)"),
        Var("n", P, 12.0, "1", "gear ratio (Table 1)"),
        Var("i_max", P, 1.2, "A", "current limit per side (Table 1)"),
        Var("u_max", P, 12.0, "V", "voltage limit per side (Table 1)"),
        Var("i_L0", P, 0.0, "A", "initial left current"),
        Var("i_R0", P, 0.0, "A", "initial right current"),
        Var("u_L", I, 6.0, "V", "left side voltage u_vaL (55)"),
        Var("u_R", I, 6.0, "V", "right side voltage u_vaR (55)"),
        Var("omega_L", I, 0.0, "rad/s", "left wheel speed"),
        Var("omega_R", I, 0.0, "rad/s", "right wheel speed"),
        Var("tau_L", O, 0.0, "N.m", "left side torque (58)"),
        Var("tau_R", O, 0.0, "N.m", "right side torque (58)"),
        Var("i_L", O, 0.0, "A", "left armature current"),
        Var("i_R", O, 0.0, "A", "right armature current"),
        Var("u_L_applied", O, 0.0, "V", "left voltage applied over the last step (after the supply limit)"),
        Var("u_R_applied", O, 0.0, "V", "right voltage applied over the last step (after the supply limit)"),
    )

    def initialize(self):
        self._p = DriveParams(self.L_a, self.R_a, self.k_e, self.k_i, self.n, self.i_max,
                              self.u_max).validate()
        self._i = [drive.clip(float(self.i_L0), self.i_max), drive.clip(float(self.i_R0), self.i_max)]
        self._u = [0.0, 0.0]
        self._warned = False

    def evaluate(self):
        p = self._p
        self.i_L, self.i_R = self._i
        self.tau_L, self.tau_R = drive.torque(self._i[0], p), drive.torque(self._i[1], p)
        self.u_L_applied, self.u_R_applied = self._u

    def advance(self, t, h):
        p = self._p
        u = (drive.clip(self.u_L, p.u_max), drive.clip(self.u_R, p.u_max))
        if not self._warned and (u[0] != self.u_L or u[1] != self.u_R):
            from pythonfmu.enums import Fmi2Status
            self.log(f"{self.instance_name}: input voltage ({self.u_L:.4g}, {self.u_R:.4g}) V beyond "
                     f"u_max = {p.u_max:g} V at t = {t:.6g} s is clipped by the supply "
                     f"(see u_*_applied; logged once)", Fmi2Status.warning)
            self._warned = True
        self._u = list(u)
        self._i = [drive.current_step(self._i[0], u[0], self.omega_L, h, p),
                   drive.current_step(self._i[1], u[1], self.omega_R, h, p)]
