"""The FMU interfaces of the seven SSMR models, as data.

Each `Interface` lists every FMI variable of one model (name, causality, kind, start, unit,
description, min/max, and each output's direct dependencies on inputs) in registration order.
The FMU wrappers register these variables, the build step writes units, dependencies and
<ModelStructure> from them, and the analysis (orchestration/analysis/systems.py) takes its
input, output and parameter names, start values and feedthrough from them.

Parameters are declared once, on the records of modelmath.params (`param` fields carry the
unit and description): `parameter_vars` turns a record's fields into parameter variables, so
Table 1 defaults live only in params.py. The few parameters that exist only in an FMU
(initial states, h_max, step_hint, i_L0/i_R0) are declared here, once.
No pythonfmu import: this is plain data.
"""
from __future__ import annotations

from dataclasses import dataclass, fields
from functools import cached_property
from typing import Any, Mapping

from .params import (DriveParams, DynamicGains, KinematicGains, KinematicPlantParams, MotorGains,
                     PlantParams, ReferenceParams, from_values)

__all__ = ["Var", "Interface", "parameter_vars", "PLANT", "KINEMATIC_PLANT", "DRIVE", "REFERENCE",
           "KINEMATIC_CONTROLLER", "DYNAMIC_CONTROLLER", "MOTOR_CONTROLLER", "INTERFACES"]

P, I, O = "parameter", "input", "output"


@dataclass(frozen=True)
class Var:
    """One FMI variable: name, causality ("parameter" | "input" | "output"), start, unit,
    description; `kind` "Real" or "Integer"; `depends` lists the inputs an output depends on
    directly (empty = none, i.e. no direct feedthrough)."""

    name: str
    causality: str
    start: float
    unit: str
    description: str
    kind: str = "Real"
    depends: tuple[str, ...] = ()
    min: float | None = None
    max: float | None = None


def parameter_vars(record: type, exclude: tuple[str, ...] = (), prefix: str = "") -> tuple[Var, ...]:
    """Parameter variables of a params record, one per field, in field order.

    Unit and description come from the field metadata (`modelmath.params.param`); an `encoding`
    field becomes an Integer whose start is the code of the default, an integer field an
    Integer; both with min/max = the smallest and largest code of their encoding or choices. A nested record (metadata ``flatten``) contributes its own fields, without those
    it excludes, with its description prefix.
    """
    out: list[Var] = []
    for f in fields(record):
        meta = f.metadata
        if "flatten" in meta:
            out += parameter_vars(type(f.default), tuple(meta.get("exclude", ())), meta.get("prefix", ""))
            continue
        if f.name in exclude:
            continue
        if "unit" not in meta:
            raise ValueError(f"{record.__name__}.{f.name} has no unit: declare it with params.param(...)")
        codes = meta.get("encoding") or meta.get("choices")
        if "encoding" in meta:
            start = next(code for code, value in meta["encoding"].items() if value == f.default)
            kind = "Integer"
        elif isinstance(f.default, int) and not isinstance(f.default, bool):
            start, kind = f.default, "Integer"
        else:
            start, kind = f.default, "Real"
        out.append(Var(f.name, P, start, meta["unit"], prefix + meta["description"], kind=kind,
                       min=min(codes) if codes else None, max=max(codes) if codes else None))
    return tuple(out)


@dataclass(frozen=True)
class Interface:
    """FMU interface of one model: its variables (registration order) and its params record.

    `model` is the FMU model identifier (= class name = FMU file name); `description` and
    `default_experiment` (start, stop, step) go into modelDescription.xml.
    """

    model: str
    description: str
    default_experiment: tuple[float, float, float]
    variables: tuple[Var, ...]
    record: type | None = None

    def __post_init__(self) -> None:
        names = [v.name for v in self.variables]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise ValueError(f"{self.model}: variables declared twice: {', '.join(twice)}")
        inputs = {v.name for v in self.variables if v.causality == I}
        for v in self.variables:
            if v.causality not in (P, I, O):
                raise ValueError(f"{self.model}.{v.name}: causality {v.causality!r}, expected parameter, input or output")
            bad = [d for d in v.depends if d not in inputs]
            if bad or (v.depends and v.causality != O):
                raise ValueError(f"{self.model}.{v.name}: depends on {bad or v.depends}, which must be inputs of an output")

    def of(self, causality: str) -> tuple[Var, ...]:
        """The variables of one causality, in registration order."""
        return tuple(v for v in self.variables if v.causality == causality)

    @cached_property
    def input_names(self) -> tuple[str, ...]:
        return tuple(v.name for v in self.of(I))

    @cached_property
    def output_names(self) -> tuple[str, ...]:
        return tuple(v.name for v in self.of(O))

    @cached_property
    def parameter_names(self) -> tuple[str, ...]:
        return tuple(v.name for v in self.of(P))

    @cached_property
    def input_starts(self) -> dict[str, float]:
        """Input name -> start value."""
        return {v.name: v.start for v in self.of(I)}

    @cached_property
    def parameter_starts(self) -> dict[str, float]:
        """Parameter name -> start value (the FMU's default; Integer codes for enum parameters)."""
        return {v.name: v.start for v in self.of(P)}

    @cached_property
    def depends(self) -> dict[str, tuple[str, ...]]:
        """Output -> the inputs it depends on directly, for outputs with direct feedthrough."""
        return {v.name: v.depends for v in self.of(O) if v.depends}

    def params(self, values: Mapping[str, Any]):
        """The params record from parameter values by name (missing ones: defaults), validated.

        Raises
        ------
        modelmath.params.ParameterError
            If a value is invalid (named, with the allowed range).
        """
        if self.record is None:
            raise ValueError(f"{self.model} has no params record")
        return from_values(self.record, values).validate()


# ---------------------------------------------------------------------------------------------
# parameters that exist only in an FMU (declared once, here)

def _start_pose() -> tuple[Var, ...]:
    return (Var("X0", P, 0.0, "m", "initial X of the COM"),
            Var("Y0", P, 0.0, "m", "initial Y of the COM"),
            Var("theta0", P, 0.0, "rad", "initial heading"))


PLANT = Interface(
    "Plant", "SSMR plant: reduced dynamics (46)-(50) or free body (42), friction (19)-(24)",
    (0.0, 5.0, 0.001),
    (
        *parameter_vars(PlantParams),
        *_start_pose(),
        Var("v_x0", P, 0.0, "m/s", "initial longitudinal velocity"),
        Var("omega0", P, 0.0, "rad/s", "initial angular velocity"),
        Var("h_max", P, 5e-4, "s", "largest internal integration step"),
        Var("tau_L", I, 0.05, "N.m", "left side torque tau_1 + tau_2 (39)"),
        Var("tau_R", I, 0.08, "N.m", "right side torque tau_3 + tau_4 (39)"),
        Var("X", O, 0.0, "m", "COM position X"),
        Var("Y", O, 0.0, "m", "COM position Y"),
        Var("theta", O, 0.0, "rad", "heading (not wrapped)"),
        Var("v_x", O, 0.0, "m/s", "longitudinal velocity (local frame)"),
        Var("v_y", O, 0.0, "m/s", "lateral velocity (local frame)"),
        Var("omega", O, 0.0, "rad/s", "angular velocity"),
        Var("omega_L", O, 0.0, "rad/s", "left wheel speed (10)"),
        Var("omega_R", O, 0.0, "rad/s", "right wheel speed (10)"),
        Var("x_icr", O, 0.0, "m", "ICR x coordinate -v_y/omega (6), regularised at omega = 0"),
        Var("mu_l_now", O, 0.0, "1", "lateral friction coefficient at the COM"),
        Var("mu_s_now", O, 0.0, "1", "longitudinal friction coefficient at the COM"),
    ),
    PlantParams,
)

KINEMATIC_PLANT = Interface(
    "KinematicPlant", "SSMR kinematic plant q_dot = S(q) eta, (14) with (62)", (0.0, 10.0, 0.01),
    (
        *_start_pose(),
        *parameter_vars(KinematicPlantParams),
        Var("v", I, 0.2, "m/s", "commanded longitudinal velocity v_x"),
        Var("omega", I, 0.5, "rad/s", "commanded angular velocity"),
        Var("X", O, 0.0, "m", "COM position X"),
        Var("Y", O, 0.0, "m", "COM position Y"),
        Var("theta", O, 0.0, "rad", "heading (not wrapped)"),
        Var("v_y", O, 0.0, "m/s", "lateral velocity -x0 omega of (60) over the last step"),
    ),
    KinematicPlantParams,
)

DRIVE = Interface(
    "Drive", "SSMR drive: DC motor pairs (58)-(59), |i_a| <= i_max, |u_va| <= u_max", (0.0, 0.01, 1e-5),
    (
        *parameter_vars(DriveParams),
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
    ),
    DriveParams,
)

REFERENCE = Interface(
    "Reference", "SSMR reference motion (64), Fig. 14 and (153)-(154)", (0.0, 40.0, 0.01),
    (
        *parameter_vars(ReferenceParams),
        Var("X_r", O, 0.0, "m", "reference X"),
        Var("Y_r", O, 0.0, "m", "reference Y"),
        Var("theta_r", O, 0.0, "rad", "reference heading from (64)"),
        Var("v_r", O, 0.0, "m/s", "reference longitudinal velocity"),
        Var("omega_r", O, 0.0, "rad/s", "reference angular velocity"),
        Var("v_r_dot", O, 0.0, "m/s2", "time derivative of v_r"),
        Var("omega_r_dot", O, 0.0, "rad/s2", "time derivative of omega_r"),
        Var("X_r_dot", O, 0.0, "m/s", "time derivative of X_r"),
        Var("Y_r_dot", O, 0.0, "m/s", "time derivative of Y_r"),
    ),
    ReferenceParams,
)

def _tracking_inputs(Y_start: float = 0.0, velocity_note: str = "") -> tuple[Var, ...]:
    """The controllers' first 12 inputs: measured pose and velocities, reference and its rates."""
    return (Var("X", I, 0.0, "m", "measured X"),
            Var("Y", I, Y_start, "m", "measured Y"),
            Var("theta", I, 0.0, "rad", "measured heading"),
            Var("v_x", I, 0.0, "m/s", "measured longitudinal velocity" + velocity_note),
            Var("omega", I, 0.0, "rad/s", "measured angular velocity" + velocity_note),
            Var("X_r", I, 0.0, "m", "reference X"),
            Var("Y_r", I, 0.0, "m", "reference Y"),
            Var("theta_r", I, 0.0, "rad", "reference heading"),
            Var("v_r", I, 0.0, "m/s", "reference longitudinal velocity"),
            Var("omega_r", I, 0.0, "rad/s", "reference angular velocity"),
            Var("v_r_dot", I, 0.0, "m/s2", "reference longitudinal acceleration"),
            Var("omega_r_dot", I, 0.0, "rad/s2", "reference angular acceleration"))


_POSE = ("X", "Y", "theta")
_REF = ("X_r", "Y_r", "theta_r", "v_r", "omega_r")
_KIN_ALL = _POSE + ("v_x", "omega") + _REF + ("v_r_dot", "omega_r_dot")

KINEMATIC_CONTROLLER = Interface(
    "KinematicController", "SSMR kinematic controller (98)-(102), (109)", (0.0, 10.0, 0.001),
    (
        *parameter_vars(KinematicGains),
        *_tracking_inputs(Y_start=1.0, velocity_note=" (for u_d_dot)"),
        Var("v_d", O, 0.0, "m/s", "desired longitudinal velocity, eta_d = T u_d + Pi (96)", depends=_POSE + _REF),
        Var("omega_d", O, 0.0, "rad/s", "desired angular velocity (96)", depends=_POSE + _REF),
        Var("u_d1", O, 0.0, "rad/s", "desired transformed velocity u_d1 (113)", depends=_POSE + _REF),
        Var("u_d2", O, 0.0, "m/s", "desired transformed velocity u_d2 (113)", depends=_POSE + _REF),
        Var("u_d1_dot", O, 0.0, "rad/s2", "time derivative of u_d1 (analytic)", depends=_KIN_ALL),
        Var("u_d2_dot", O, 0.0, "m/s2", "time derivative of u_d2 (analytic)", depends=_KIN_ALL),
        Var("w", O, 0.0, "m", "auxiliary state w (88)", depends=_POSE + _REF[:3]),
        Var("z1", O, 0.0, "rad", "auxiliary state z1 = theta~ (78)", depends=_POSE + _REF[:3]),
        Var("z2", O, 0.0, "m", "auxiliary state z2 (79)", depends=_POSE + _REF[:3]),
        Var("z_d1", O, 0.0, "1", "oscillator state z_d1 (100)"),
        Var("z_d2", O, 0.0, "1", "oscillator state z_d2 (100)"),
        Var("delta_d", O, 0.0, "1", "oscillator envelope delta_d (102)"),
        Var("X_err", O, 0.0, "m", "error X~ = X - X_r (63)", depends=("X", "X_r")),
        Var("Y_err", O, 0.0, "m", "error Y~ = Y - Y_r (63)", depends=("Y", "Y_r")),
        Var("theta_err", O, 0.0, "rad", "error theta~ = theta - theta_r (63), not wrapped",
            depends=("theta", "theta_r")),
        Var("V1", O, 0.0, "1", "Lyapunov function V1 = w^2/2 + |z_d - z|^2/2 (107)", depends=_POSE + _REF[:3]),
    ),
    KinematicGains,
)

_DYN_IN = ("X", "Y", "theta", "v_x", "omega", "X_r", "Y_r", "theta_r", "v_r", "omega_r",
           "v_r_dot", "omega_r_dot", "u_d1", "u_d2", "u_d1_dot", "u_d2_dot", "z_d1", "z_d2")
# u~ = u_d - u (94), (120) and the coupling B2^T u~ need neither the accelerations nor z_d
_DYN_UT = ("X", "Y", "theta", "v_x", "omega", "X_r", "Y_r", "theta_r", "v_r", "omega_r", "u_d1", "u_d2")

DYNAMIC_CONTROLLER = Interface(
    "DynamicController", "SSMR robust dynamic controller (110)-(139)", (0.0, 1.0, 0.001),
    (
        *parameter_vars(DynamicGains),
        *_tracking_inputs(),
        Var("u_d1", I, 0.1, "rad/s", "desired transformed velocity u_d1"),
        Var("u_d2", I, 0.0, "m/s", "desired transformed velocity u_d2"),
        Var("u_d1_dot", I, 0.0, "rad/s2", "time derivative of u_d1"),
        Var("u_d2_dot", I, 0.0, "m/s2", "time derivative of u_d2"),
        Var("z_d1", I, 0.0, "1", "oscillator state z_d1"),
        Var("z_d2", I, 0.0, "1", "oscillator state z_d2"),
        Var("tau_L", O, 0.0, "N.m", "left torque command clip(tau_d_L, tau_max)", depends=_DYN_IN),
        Var("tau_R", O, 0.0, "N.m", "right torque command clip(tau_d_R, tau_max)", depends=_DYN_IN),
        Var("tau_d_L", O, 0.0, "N.m", "left desired torque tau_d of (139), unclipped", depends=_DYN_IN),
        Var("tau_d_R", O, 0.0, "N.m", "right desired torque tau_d of (139), unclipped", depends=_DYN_IN),
        Var("coupling_L", O, 0.0, "N.m/s", "left component of B2^T u~ for (145)", depends=_DYN_UT),
        Var("coupling_R", O, 0.0, "N.m/s", "right component of B2^T u~ for (145)", depends=_DYN_UT),
        Var("u_tilde1", O, 0.0, "rad/s", "velocity error u~1 = u_d1 - u1 (120)", depends=_DYN_UT),
        Var("u_tilde2", O, 0.0, "m/s", "velocity error u~2 = u_d2 - u2 (120)", depends=_DYN_UT),
    ),
    DynamicGains,
)

_MOT_IN = ("tau_d_L", "tau_d_R", "coupling_L", "coupling_R", "i_L", "i_R", "omega_L", "omega_R")

MOTOR_CONTROLLER = Interface(
    "MotorController", "SSMR motor-level controller (145), corrected", (0.0, 0.1, 1e-4),
    (
        *parameter_vars(MotorGains),
        Var("step_hint", P, 1e-4, "s", "communication step of this instance, for the zoh gain"),
        Var("tau_d_L", I, 0.1, "N.m", "left desired torque tau_d"),
        Var("tau_d_R", I, 0.1, "N.m", "right desired torque tau_d"),
        Var("coupling_L", I, 0.0, "N.m/s", "left component of B2^T u~"),
        Var("coupling_R", I, 0.0, "N.m/s", "right component of B2^T u~"),
        Var("i_L", I, 0.0, "A", "measured left current"),
        Var("i_R", I, 0.0, "A", "measured right current"),
        Var("omega_L", I, 0.0, "rad/s", "measured left wheel speed"),
        Var("omega_R", I, 0.0, "rad/s", "measured right wheel speed"),
        Var("u_L", O, 0.0, "V", "left voltage command, clipped to u_max", depends=_MOT_IN),
        Var("u_R", O, 0.0, "V", "right voltage command, clipped to u_max", depends=_MOT_IN),
        Var("u_L_demand", O, 0.0, "V", "left voltage demand of (145), unclipped", depends=_MOT_IN),
        Var("u_R_demand", O, 0.0, "V", "right voltage demand of (145), unclipped", depends=_MOT_IN),
        Var("tau_d_dot_L", O, 0.0, "N.m/s", "filtered derivative of tau_d_L", depends=("tau_d_L",)),
        Var("tau_d_dot_R", O, 0.0, "N.m/s", "filtered derivative of tau_d_R", depends=("tau_d_R",)),
    ),
    MotorGains,
)

INTERFACES: dict[str, Interface] = {i.model: i for i in (
    PLANT, KINEMATIC_PLANT, DRIVE, REFERENCE, KINEMATIC_CONTROLLER, DYNAMIC_CONTROLLER, MOTOR_CONTROLLER)}
"""Interfaces by FMU model identifier."""
