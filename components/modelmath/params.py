"""Parameters with the paper's Table 1 defaults, and their validation.

All values are SI (m, kg, s, rad, V, A, N.m). A `ParameterError` names the parameter, the
value received and the allowed range, so the FMU wrappers can log it verbatim.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

__all__ = [
    "ParameterError", "PlantParams", "DriveParams", "KinematicGains", "DynamicGains", "MotorGains",
    "G", "FRICTION_MAPS",
]

G = 9.81
"""Gravity acceleration [m/s^2] used for the normal forces (19)."""

FRICTION_MAPS = {0: "constant", 1: "waves"}
"""Friction surface maps selectable by the integer parameter `friction_map` (see friction.py)."""


class ParameterError(ValueError):
    """A parameter is outside its allowed range; has .name, .value and .allowed."""

    def __init__(self, name: str, value: object, allowed: str):
        super().__init__(f"parameter {name} = {value!r} is invalid: allowed {allowed}")
        self.name, self.value, self.allowed = name, value, allowed


def _positive(obj: object, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if not (math.isfinite(value) and value > 0.0):
            raise ParameterError(name, value, "a finite value > 0")


def _finite(obj: object) -> None:
    for f in fields(obj):
        value = getattr(obj, f.name)
        if isinstance(value, float) and not math.isfinite(value):
            raise ParameterError(f.name, value, "a finite number")


def check_x0(name: str, x0: float, a: float, b: float) -> None:
    """Reject an ICR coordinate outside the wheelbase, (61): x0 in (-a, b)."""
    if not (-a < x0 < b):
        raise ParameterError(name, x0, f"the open interval (-a, b) = ({-a:g}, {b:g}) m of (61)")


@dataclass(frozen=True)
class PlantParams:
    """Robot body, wheels and ground (Table 1), and the plant-model choice.

    `x_icr0` is the ICR held by the constrained model (60); `model` is "constrained" (46)-(50)
    or "free_body" (42). `k_s` [s/m] is the slope factor of the smooth sign (21), not given by
    the paper: 1000 s/m makes sgn_hat reach 0.94 at 1 cm/s. `mu_l`, `mu_s` are used by the
    constant map; the "waves" map varies them over [0.2, 0.8] and [0.02, 0.18] with period
    `friction_wavelength` [m].
    """

    a: float = 0.039
    b: float = 0.039
    c: float = 0.034
    r: float = 0.0265
    m: float = 1.0
    I: float = 0.0036
    k_s: float = 1000.0
    x_icr0: float = -0.015
    mu_l: float = 0.5
    mu_s: float = 0.1
    friction_map: int = 1
    friction_wavelength: float = 2.0
    model: str = "constrained"

    def validate(self) -> "PlantParams":
        """Return self, or raise ParameterError naming the first invalid parameter."""
        _finite(self)
        _positive(self, "a", "b", "c", "r", "m", "I", "k_s", "friction_wavelength")
        check_x0("x_icr0", self.x_icr0, self.a, self.b)
        if not 0.0 <= self.mu_l <= 2.0:
            raise ParameterError("mu_l", self.mu_l, "[0, 2]")
        if not 0.0 <= self.mu_s <= 2.0:
            raise ParameterError("mu_s", self.mu_s, "[0, 2]")
        if self.friction_map not in FRICTION_MAPS:
            raise ParameterError("friction_map", self.friction_map, f"one of {FRICTION_MAPS}")
        if self.model not in ("constrained", "free_body"):
            raise ParameterError("model", self.model, "'constrained' (0) or 'free_body' (1)")
        return self


@dataclass(frozen=True)
class DriveParams:
    """DC drive of one side, two motors in series (Table 1, (51)-(59)).

    `i_max` [A] is the current limit and `u_max` [V] the supply limit of Table 1. Reading of
    this project (docs/paper-notes.md): both apply to a side, i.e. to the current i_a shared by the two
    series motors and to the side voltage u_va = u_va1 + u_va2 of (56). With (58) the current
    limit caps the side torque at 2 k_i n i_max = 0.246 N.m.
    """

    L_a: float = 0.22e-3
    R_a: float = 3.9
    k_e: float = 8.52e-3
    k_i: float = 8.55e-3
    n: float = 12.0
    i_max: float = 1.2
    u_max: float = 12.0

    def validate(self) -> "DriveParams":
        """Return self, or raise ParameterError naming the first invalid parameter."""
        _finite(self)
        _positive(self, "L_a", "R_a", "k_e", "k_i", "n", "i_max", "u_max")
        return self

    @property
    def tau_max(self) -> float:
        """Side torque at the current limit, (58): 2 k_i n i_max [N.m]."""
        return 2.0 * self.k_i * self.n * self.i_max


@dataclass(frozen=True)
class KinematicGains:
    """Kinematic controller (98)-(102), (109) with Table 1 defaults.

    `delta_d0` and `phi` set the oscillator start (109); alpha0 = delta_d0 - eps1 by (102).
    """

    k1: float = 1.0
    k2: float = 1.0
    alpha1: float = 0.5
    eps1: float = 0.01
    delta_d0: float = 2.0
    phi: float = 0.0
    x0: float = -0.015
    a: float = 0.039
    b: float = 0.039

    def validate(self) -> "KinematicGains":
        """Return self, or raise ParameterError naming the first invalid parameter."""
        _finite(self)
        _positive(self, "k1", "k2", "alpha1", "eps1", "a", "b")
        if not self.delta_d0 > self.eps1:
            raise ParameterError("delta_d0", self.delta_d0, f"> eps1 = {self.eps1:g} (alpha0 > 0 in (102))")
        if not -math.pi < self.phi <= math.pi:
            raise ParameterError("phi", self.phi, "(-pi, pi] of (109)")
        check_x0("x0", self.x0, self.a, self.b)
        return self

    @property
    def alpha0(self) -> float:
        """alpha0 of (102): delta_d(0) - eps1."""
        return self.delta_d0 - self.eps1


@dataclass(frozen=True)
class DynamicGains:
    """Robust dynamic controller (113)-(139) with Table 1 defaults.

    theta0 = [m0, I0, mu_s0 m0, mu_l0 m0] of (118). `tau_max` [N.m] is the actuator torque limit
    applied to the output torque (0.25 N.m in the paper's first study). `k_s` is the smooth-sign
    slope the controller's friction regressor uses. Geometry (a, b, c, r) is the nominal one.
    """

    k3: float = 5.0
    eps2: float = 0.02
    rho: float = 2.0
    m0: float = 1.2
    I0: float = 0.0054
    mu_l0: float = 0.5
    mu_s0: float = 0.1
    tau_max: float = 0.25
    k_s: float = 1000.0
    x0: float = -0.015
    a: float = 0.039
    b: float = 0.039
    c: float = 0.034
    r: float = 0.0265

    def validate(self) -> "DynamicGains":
        """Return self, or raise ParameterError naming the first invalid parameter."""
        _finite(self)
        _positive(self, "k3", "eps2", "rho", "m0", "I0", "tau_max", "k_s", "a", "b", "c", "r")
        if self.mu_l0 < 0 or self.mu_s0 < 0:
            raise ParameterError("mu_l0/mu_s0", (self.mu_l0, self.mu_s0), ">= 0")
        check_x0("x0", self.x0, self.a, self.b)
        return self

    @property
    def theta0(self) -> tuple[float, float, float, float]:
        """Best-guess parameter vector (118)."""
        return (self.m0, self.I0, self.mu_s0 * self.m0, self.mu_l0 * self.m0)


@dataclass(frozen=True)
class MotorGains:
    """Motor-level law (145) (corrected, docs/paper-notes.md): gain k4 and the nominal drive.

    `tau_f` [s] is the time constant of the filter that differentiates the torque demand
    (tau_d dot, not available analytically: it needs the plant acceleration).
    `discretization`: "zoh" (default) realises (145) exactly for a zero-order-held voltage,
    "continuous" applies (145) as written; both coincide as the step goes to zero.
    """

    k4: float = 2.0
    tau_f: float = 0.002
    discretization: str = "zoh"
    drive: DriveParams = DriveParams()

    def validate(self) -> "MotorGains":
        """Return self, or raise ParameterError naming the first invalid parameter."""
        _positive(self, "k4", "tau_f")
        if self.discretization not in ("zoh", "continuous"):
            raise ParameterError("discretization", self.discretization, "'zoh' (0) or 'continuous' (1)")
        self.drive.validate()
        return self
