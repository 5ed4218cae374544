"""Parameters with the paper's Table 1 defaults, and their validation.

All values are SI (m, kg, s, rad, V, A, N.m). A `ParameterError` names the parameter, the
value received and the allowed range, so the FMU wrappers can log it verbatim.

Each record field is declared once, with `param(default, unit, description)`: its Table 1
default, its unit and the one-line description of the FMU parameter it becomes. The FMU
interfaces (modelmath.interfaces) generate their parameter variables from these fields, and
every user builds a record by field name with `from_values` (never positionally). A field
shared by two records (geometry, x0) is declared on the first one and copied with `same_as`.
Integer FMU parameters: `encoding` maps the FMU's Integer code to the value the record holds
(plant `model`, motor `discretization`); `choices` lists the codes an integer field accepts
(`friction_map`, reference `kind`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any, Mapping

__all__ = [
    "ParameterError", "PlantParams", "DriveParams", "KinematicGains", "DynamicGains", "MotorGains",
    "KinematicPlantParams", "ReferenceParams", "G", "FRICTION_MAPS", "PLANT_MODELS",
    "DISCRETIZATIONS", "REFERENCE_KINDS", "param", "same_as", "from_values", "check_x0",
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


def _finite(obj: Any) -> None:
    for f in fields(obj):
        value = getattr(obj, f.name)
        if isinstance(value, float) and not math.isfinite(value):
            raise ParameterError(f.name, value, "a finite number")


def check_x0(name: str, x0: float, a: float, b: float) -> None:
    """Reject an ICR coordinate outside the wheelbase, (61): x0 in (-a, b)."""
    if not (-a < x0 < b):
        raise ParameterError(name, x0, f"the open interval (-a, b) = ({-a:g}, {b:g}) m of (61)")


PLANT_MODELS = {0: "constrained", 1: "free_body"}
"""FMU Integer code of the plant `model` parameter -> PlantParams.model."""

DISCRETIZATIONS = {0: "zoh", 1: "continuous"}
"""FMU Integer code of the motor `discretization` parameter -> MotorGains.discretization."""

REFERENCE_KINDS = {0: "setpoint", 1: "spiral", 2: "curve153"}
"""Reference motions selectable by the integer parameter `kind` (see reference.py)."""


def param(default: Any, unit: str, description: str, *, encoding: Mapping[int, str] | None = None,
          choices: Mapping[int, str] | None = None) -> Any:
    """A record field with its FMU metadata: unit, one-line description, Integer encoding.

    Parameters
    ----------
    default : float, int or str
        The default (Table 1 where the paper gives one). With `encoding` it is the decoded value.
    unit, description : str
        FMU unit and description of the parameter variable.
    encoding : mapping int -> str, optional
        FMU Integer code -> value held by the record (the FMU parameter is an Integer).
    choices : mapping int -> str, optional
        Accepted codes of an integer field (the FMU parameter is an Integer).
    """
    meta: dict[str, Any] = {"unit": unit, "description": description}
    if encoding is not None:
        meta["encoding"] = dict(encoding)
    if choices is not None:
        meta["choices"] = dict(choices)
    return field(default=default, metadata=meta)


def same_as(record: type, name: str, description: str | None = None) -> Any:
    """A field declared like `record`'s field `name` (same default and unit), optionally with
    another description: one Table 1 value, used by several records."""
    src = next(f for f in fields(record) if f.name == name)
    meta = dict(src.metadata)
    if description is not None:
        meta["description"] = description
    return field(default=src.default, metadata=meta)


def _integer(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or value != int(value):
        raise ParameterError(name, value, "an integer")
    return int(value)


def from_values(record: type, values: Mapping[str, Any]):
    """Build `record` from a name -> value mapping, by field name (missing fields keep their
    defaults, names that are not fields are ignored).

    Integer codes of `encoding` fields are decoded (the decoded value is accepted too), integer
    fields are checked against their `choices`, real fields are converted to float. A nested
    record field (metadata ``flatten``) is built from the same mapping, without the names it
    excludes. Not validated: call `.validate()` on the result.

    Raises
    ------
    ParameterError
        If a value is not a number, not an integer where one is needed, or an unknown code.
    """
    kwargs = {}
    for f in fields(record):
        meta = f.metadata
        if "flatten" in meta:
            excluded = set(meta.get("exclude", ()))
            kwargs[f.name] = from_values(type(f.default), {k: v for k, v in values.items()
                                                           if k not in excluded})
            continue
        if f.name not in values:
            continue
        value = values[f.name]
        if "encoding" in meta:
            enc = meta["encoding"]
            if value not in enc.values():
                code = _integer(f.name, value)
                if code not in enc:
                    raise ParameterError(f.name, value, f"one of {enc}")
                value = enc[code]
        elif isinstance(f.default, int) and not isinstance(f.default, bool):
            value = _integer(f.name, value)
            if "choices" in meta and value not in meta["choices"]:
                raise ParameterError(f.name, value, f"one of {meta['choices']}")
        else:
            try:
                value = float(value)
            except (TypeError, ValueError):
                raise ParameterError(f.name, value, "a number") from None
        kwargs[f.name] = value
    return record(**kwargs)


@dataclass(frozen=True)
class PlantParams:
    """Robot body, wheels and ground (Table 1), and the plant-model choice.

    `x_icr0` is the ICR held by the constrained model (60); `model` is "constrained" (46)-(50)
    or "free_body" (42). `k_s` [s/m] is the slope factor of the smooth sign (21), not given by
    the paper: 1000 s/m makes sgn_hat reach 0.94 at 1 cm/s. `mu_l`, `mu_s` are used by the
    constant map; the "waves" map varies them over [0.2, 0.8] and [0.02, 0.18] with period
    `friction_wavelength` [m].
    """

    model: str = param("constrained", "1", "0 constrained (46)-(50) with x_icr0, 1 free body (42)",
                       encoding=PLANT_MODELS)
    a: float = param(0.039, "m", "distance COM to rear axle (Table 1)")
    b: float = param(0.039, "m", "distance COM to front axle (Table 1)")
    c: float = param(0.034, "m", "half track width (Table 1)")
    r: float = param(0.0265, "m", "wheel radius (Table 1)")
    m: float = param(1.0, "kg", "mass (Table 1)")
    I: float = param(0.0036, "kg.m2", "moment of inertia about the COM (Table 1)")
    k_s: float = param(1000.0, "s/m", "slope of the smooth sign (21)")
    x_icr0: float = param(-0.015, "m", "ICR of the constrained model (60), in (-a, b)")
    friction_map: int = param(1, "1", "0 constant mu_l, mu_s; 1 waves over Table 1's ranges",
                              choices=FRICTION_MAPS)
    mu_l: float = param(0.5, "1", "lateral friction coefficient (constant map)")
    mu_s: float = param(0.1, "1", "longitudinal friction coefficient (constant map)")
    friction_wavelength: float = param(2.0, "m", "spatial period of the waves map")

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
        if self.model not in PLANT_MODELS.values():
            raise ParameterError("model", self.model, "'constrained' (0) or 'free_body' (1)")
        return self


@dataclass(frozen=True)
class KinematicPlantParams:
    """Ideal velocity-tracking robot q_dot = S(q) eta (14), (62): the ICR x0 and its bounds."""

    x0: float = same_as(PlantParams, "x_icr0", "ICR coordinate of the constraint (60), in (-a, b)")
    a: float = same_as(PlantParams, "a", "distance COM to rear axle")
    b: float = same_as(PlantParams, "b", "distance COM to front axle")

    def validate(self) -> "KinematicPlantParams":
        """Return self, or raise ParameterError naming the first invalid parameter."""
        _finite(self)
        check_x0("x0", self.x0, self.a, self.b)
        return self


@dataclass(frozen=True)
class DriveParams:
    """DC drive of one side, two motors in series (Table 1, (51)-(59)).

    `i_max` [A] is the current limit and `u_max` [V] the supply limit of Table 1. Reading of
    this project (docs/paper-notes.md): both apply to a side, i.e. to the current i_a shared by the two
    series motors and to the side voltage u_va = u_va1 + u_va2 of (56). With (58) the current
    limit caps the side torque at 2 k_i n i_max = 0.246 N.m.
    """

    L_a: float = param(0.22e-3, "H", "armature inductance per motor (Table 1)")
    R_a: float = param(3.9, "Ohm", "armature resistance per motor (Table 1)")
    k_e: float = param(8.52e-3, "V.s/rad", "back-EMF constant (Table 1)")
    k_i: float = param(8.55e-3, "N.m/A", "torque constant (Table 1)")
    n: float = param(12.0, "1", "gear ratio (Table 1)")
    i_max: float = param(1.2, "A", "current limit per side (Table 1)")
    u_max: float = param(12.0, "V", "voltage limit per side (Table 1)")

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
class ReferenceParams:
    """Reference motion (64): the kind, the set-point of kind 0, the reference model's x0.

    `kind` 0 set-point q_r = (X_r0, Y_r0, theta_r0); 1 spiral (Fig. 14); 2 curve (153)-(154).
    Tracking (kinds 1, 2) needs x0 != 0: (64) with S of (62) divides by x0.
    """

    kind: int = param(1, "1", "0 set-point, 1 spiral (Fig. 14), 2 curve (153)-(154)",
                      choices=REFERENCE_KINDS)
    X_r0: float = param(0.0, "m", "set-point X_r (kind 0)")
    Y_r0: float = param(0.0, "m", "set-point Y_r (kind 0)")
    theta_r0: float = param(0.0, "rad", "set-point theta_r (kind 0)")
    x0: float = same_as(PlantParams, "x_icr0", "ICR coordinate of the reference model (64), in (-a, b), nonzero")
    a: float = same_as(PlantParams, "a", "distance COM to rear axle")
    b: float = same_as(PlantParams, "b", "distance COM to front axle")

    def validate(self) -> "ReferenceParams":
        """Return self, or raise ParameterError naming the first invalid parameter."""
        _finite(self)
        if self.kind not in REFERENCE_KINDS:
            raise ParameterError("kind", self.kind, f"one of {REFERENCE_KINDS}")
        check_x0("x0", self.x0, self.a, self.b)
        if self.kind != 0 and abs(self.x0) < 1e-6:
            raise ParameterError("x0", self.x0, "|x0| >= 1e-6 m for tracking: (64) divides by x0")
        return self


@dataclass(frozen=True)
class KinematicGains:
    """Kinematic controller (98)-(102), (109) with Table 1 defaults.

    `delta_d0` and `phi` set the oscillator start (109); alpha0 = delta_d0 - eps1 by (102).
    """

    k1: float = param(1.0, "1/s", "gain k1 of (99)-(101)")
    k2: float = param(1.0, "1/s", "gain k2 of (98)")
    alpha1: float = param(0.5, "1/s", "decay rate alpha1 of (102)")
    eps1: float = param(0.01, "1", "final oscillator radius eps1 of (102)")
    delta_d0: float = param(2.0, "1", "oscillator radius delta_d(0) of (109)")
    phi: float = param(0.0, "rad", "oscillator phase phi of (109), in (-pi, pi]")
    x0: float = same_as(PlantParams, "x_icr0", "ICR coordinate of the constraint (60), in (-a, b)")
    a: float = same_as(PlantParams, "a", "distance COM to rear axle (bounds x0)")
    b: float = same_as(PlantParams, "b", "distance COM to front axle (bounds x0)")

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

    k3: float = param(5.0, "1/s", "gain k3 of (130)")
    eps2: float = param(0.02, "1", "robustness parameter eps2 of (131)")
    rho: float = param(2.0, "1", "uncertainty bound rho of (119)")
    m0: float = param(1.2, "kg", "nominal mass (118)")
    I0: float = param(0.0054, "kg.m2", "nominal inertia (118)")
    mu_l0: float = param(0.5, "1", "nominal lateral friction coefficient (118)")
    mu_s0: float = param(0.1, "1", "nominal longitudinal friction coefficient (118)")
    tau_max: float = param(0.25, "N.m", "actuator torque limit per side (|tau| <= tau_max)")
    k_s: float = same_as(PlantParams, "k_s", "smooth-sign slope of the friction regressor (21)")
    x0: float = same_as(PlantParams, "x_icr0", "ICR coordinate of the constraint (60), in (-a, b)")
    a: float = same_as(PlantParams, "a", "nominal distance COM to rear axle")
    b: float = same_as(PlantParams, "b", "nominal distance COM to front axle")
    c: float = same_as(PlantParams, "c", "nominal half track width")
    r: float = same_as(PlantParams, "r", "nominal wheel radius")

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
    `drive` is the nominal drive; its fields are parameters of the MotorController FMU too
    (flattened, without i_max, which the law does not use).
    """

    k4: float = param(2.0, "1/s", "gain k4 of (145)")
    tau_f: float = param(0.002, "s", "time constant of the tau_d derivative filter")
    discretization: str = param("zoh", "1", "0 zoh-exact (145), 1 continuous (145)",
                                encoding=DISCRETIZATIONS)
    drive: DriveParams = field(default=DriveParams(),
                               metadata={"flatten": True, "exclude": ("i_max",), "prefix": "nominal "})

    def validate(self) -> "MotorGains":
        """Return self, or raise ParameterError naming the first invalid parameter."""
        _positive(self, "k4", "tau_f")
        if self.discretization not in DISCRETIZATIONS.values():
            raise ParameterError("discretization", self.discretization, "'zoh' (0) or 'continuous' (1)")
        self.drive.validate()
        return self
