"""Each SSMR component's law as pure functions of (t, x, u, params), in python-control's form.

One set per FMU model (the interfaces of modelmath.interfaces): `*_rhs(t, x, u, p)` the state
derivative, `*_outputs(t, x, u, p)` the outputs as a tuple in the interface's output order
(some add named extra signals after the outputs, see `*_EXTRAS`), `*_initial_state` the state
an FMU starts from. `p` is the component's params record (modelmath.params, built by field name
with `Interface.params`). `x` and `u` follow the state names below and the interface's input
order. The FMU wrappers gather their inputs, call these functions and assign the outputs; the
analysis (orchestration/analysis/systems.py) wraps the same functions in `ct.nlsys`.

The `*_step(t, x, u, h, p)` functions are the wrappers' discretisations of the continuous law
over one communication step with the inputs held (sampled realisations the analysis replaces
by the ODE, listed in systems.py's module docstring):

- Plant: ROS2 Rosenbrock-W with internal steps <= h_max (modelmath.integrate.ros2).
- KinematicPlant: the exact circular arc for eta held over the step.
- Drive: the exact solution of (59) with the voltage held, then the current limit.
- Reference: RK4 of theta_r from (64), substeps <= 1 ms.
- KinematicController: RK4 of the oscillator phase psi, substeps <= 1 ms, with w and f held at
  their values at the step's start (the `held` argument, from `kinematic_held`).
- MotorController: the derivative filter integrated exactly with tau_d held; the ZOH gain of
  (145) (`motor_gain_L`) replaces L_a for a sampled voltage.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Final, Mapping, Sequence

from . import dynamic_law as dl
from . import dynamics as dyn
from . import kinematic_law as kl
from . import motor_law as ml
from . import reference as rf
from . import transform as tr
from .drive import clip, current_rate, current_step, torque
from .friction import friction_coefficients
from .integrate import rk4, ros2, substeps_for
from .kinematics import icr_x, pose_rate, side_wheel_speeds
from .params import DriveParams, KinematicPlantParams, MotorGains, PlantParams, ReferenceParams
from .records import (Dynamic, Kinematic, KinematicConstants, Plant, dynamic_constants, kinematic_constants,
                      plant_constants)

__all__ = [
    "plant_states", "plant_rhs", "plant_outputs", "plant_step", "plant_initial_state",
    "KINEMATIC_PLANT_STATES", "kinematic_plant_rhs", "kinematic_plant_outputs", "kinematic_plant_step",
    "kinematic_plant_initial_state",
    "DRIVE_STATES", "I_LAYER", "drive_rhs", "drive_outputs", "drive_step", "drive_initial_state",
    "REFERENCE_STATES", "reference_rhs", "reference_outputs", "reference_step", "reference_initial_state",
    "KINEMATIC_STATES", "KINEMATIC_EXTRAS", "kinematic_rhs", "kinematic_outputs", "kinematic_held",
    "kinematic_step", "kinematic_initial_state",
    "DYNAMIC_EXTRAS", "dynamic_outputs",
    "MOTOR_STATES", "motor_rhs", "motor_outputs", "motor_step", "motor_decay", "motor_gain_L",
    "MODELS", "Block", "block", "initial_state",
]


# ---------------------------------------------------------------------------------------------
# Plant: x = CONSTRAINED_STATES (model "constrained") or FREE_BODY_STATES; u = (tau_L, tau_R)

def plant_states(p: PlantParams) -> tuple[str, ...]:
    """State names of the plant for its model."""
    return dyn.CONSTRAINED_STATES if p.model == "constrained" else dyn.FREE_BODY_STATES


def plant_rhs(t: float, x: Sequence[float], u: Sequence[float], p: PlantParams) -> list[float]:
    """Reduced dynamics (46)-(50) (constrained) or the free body (42), friction (19)-(24)."""
    f = dyn.constrained_rhs if p.model == "constrained" else dyn.free_body_rhs
    return f(t, x, u, p)


def plant_outputs(t: float, x: Sequence[float], u: Sequence[float], p: Plant) -> tuple:
    """Pose, velocities, wheel speeds (10), the ICR (6)/(60) and the friction at the COM."""
    c = plant_constants(p)
    X, Y, theta, v_x = x[0], x[1], x[2], x[3]
    if c.model == "constrained":
        omega = x[4]
        v_y = -c.x_icr0 * omega
        x_icr = c.x_icr0
    else:
        v_y, omega = x[4], x[5]
        x_icr = icr_x(v_y, omega)
    om_l, om_r = side_wheel_speeds(v_x, omega, c.c, c.r)
    mu_l, mu_s = friction_coefficients(X, Y, c.friction_map, c.mu_l, c.mu_s, c.friction_wavelength)
    return (X, Y, theta, v_x, v_y, omega, om_l, om_r, x_icr, mu_l, mu_s)


def plant_step(t: float, x: Sequence[float], u: Sequence[float], h: float, p: Plant,
               h_max: float) -> list[float]:
    """The wrapper's discretisation: ROS2 over [t, t + h], u held, internal steps <= h_max,
    with the analytic Jacobian of the stiff velocity block."""
    c = plant_constants(p)
    if c.model == "constrained":
        return ros2(dyn.constrained_rhs, dyn.constrained_velocity_jacobian, (3, 4), t, x, u, h, c,
                    substeps_for(h, h_max), dyn.constrained_rhs_jacobian)
    return ros2(dyn.free_body_rhs, dyn.free_body_velocity_jacobian, (3, 4, 5), t, x, u, h, c,
                substeps_for(h, h_max), dyn.free_body_rhs_jacobian)


def plant_initial_state(start: Mapping[str, float], p: PlantParams) -> list[float]:
    """State from the FMU's start parameters X0, Y0, theta0, v_x0, omega0 (v_y = -x_icr0 omega
    of (60) for the free body)."""
    q = [float(start["X0"]), float(start["Y0"]), float(start["theta0"])]
    if p.model == "constrained":
        return q + [float(start["v_x0"]), float(start["omega0"])]
    return q + [float(start["v_x0"]), -p.x_icr0 * float(start["omega0"]), float(start["omega0"])]


# ---------------------------------------------------------------------------------------------
# KinematicPlant: x = (X, Y, theta); u = (v, omega)

KINEMATIC_PLANT_STATES = ("X", "Y", "theta")


def kinematic_plant_rhs(t: float, x: Sequence[float], u: Sequence[float], p: KinematicPlantParams):
    """q_dot = S(q) eta, (14) with S of (62)."""
    return pose_rate(x[2], u[0], u[1], p.x0)


def kinematic_plant_outputs(t: float, x: Sequence[float], u: Sequence[float], p: KinematicPlantParams):
    """(X, Y, theta, v_y) with v_y = -x0 omega of (60). The wrapper passes the input held over
    its last step (its outputs depend on no input)."""
    return (x[0], x[1], x[2], -p.x0 * u[1])


def kinematic_plant_step(t: float, x: Sequence[float], u: Sequence[float], h: float,
                         p: KinematicPlantParams) -> list[float]:
    """The wrapper's discretisation: the exact arc about the ICR at x0 for eta held over h
    (midpoint rule when |omega h| <= 1e-7, error O((omega h)^2 v h))."""
    X, Y, th = x[0], x[1], x[2]
    v, w, x0 = u[0], u[1], p.x0
    th1 = th + w * h
    if abs(w * h) > 1e-7:   # exact arc
        s0, c0, s1, c1 = math.sin(th), math.cos(th), math.sin(th1), math.cos(th1)
        X += v / w * (s1 - s0) - x0 * (c1 - c0)
        Y += -v / w * (c1 - c0) - x0 * (s1 - s0)
    else:                   # midpoint rule
        dX, dY, _ = pose_rate(th + 0.5 * w * h, v, w, x0)
        X, Y = X + dX * h, Y + dY * h
    return [X, Y, th1]


def kinematic_plant_initial_state(start: Mapping[str, float], p: KinematicPlantParams) -> list[float]:
    """(X0, Y0, theta0) from the FMU's start parameters."""
    return [float(start["X0"]), float(start["Y0"]), float(start["theta0"])]


# ---------------------------------------------------------------------------------------------
# Drive: x = (i_L, i_R); u = (u_L, u_R, omega_L, omega_R)

DRIVE_STATES = ("i_L", "i_R")

I_LAYER: Final = 1e-3
"""Width of the continuous current limit's boundary layer, relative to i_max (`drive_rhs`)."""


def drive_rhs(t: float, x: Sequence[float], u: Sequence[float], p: DriveParams, limits: bool = True):
    """(59) per side, with the supply clip |u| <= u_max and the current limit |i_a| <= i_max.

    Continuous stand-in for the limit of `drive_step`: a rate pushing |i_a| outward is scaled by
    (i_max - |i_a|) / (I_LAYER i_max), clipped to [0, 1] (it fades over the last 0.1 % of
    i_max), so the ODE stays continuous (see systems.py). `limits=False`: (59) alone.
    """
    out = []
    for s in range(2):
        rate = current_rate(x[s], clip(u[s], p.u_max) if limits else u[s], u[2 + s], p)
        if limits and rate * x[s] > 0.0:     # current-limited amplifier
            rate *= min(1.0, max(0.0, (p.i_max - abs(x[s])) / (I_LAYER * p.i_max)))
        out.append(rate)
    return out


def drive_outputs(t: float, x: Sequence[float], u: Sequence[float], p: DriveParams, limits: bool = True):
    """(tau_L, tau_R, i_L, i_R, u_L_applied, u_R_applied): torques (58), currents, the voltage
    after the supply clip. The wrapper passes the input held over its last step."""
    ua = (clip(u[0], p.u_max), clip(u[1], p.u_max)) if limits else (u[0], u[1])
    return (torque(x[0], p), torque(x[1], p), x[0], x[1], ua[0], ua[1])


def drive_step(t: float, x: Sequence[float], u: Sequence[float], h: float, p: DriveParams) -> list[float]:
    """The wrapper's discretisation: (59) solved exactly over h with the clipped voltage and the
    wheel speed held, then the current limit (modelmath.drive.current_step)."""
    return [current_step(x[0], clip(u[0], p.u_max), u[2], h, p),
            current_step(x[1], clip(u[1], p.u_max), u[3], h, p)]


def drive_initial_state(start: Mapping[str, float], p: DriveParams) -> list[float]:
    """(i_L0, i_R0) from the FMU's start parameters, within the current limit."""
    return [clip(float(start["i_L0"]), p.i_max), clip(float(start["i_R0"]), p.i_max)]


# ---------------------------------------------------------------------------------------------
# Reference: x = (theta_r,); no inputs

REFERENCE_STATES = ("theta_r",)


def reference_rhs(t: float, x: Sequence[float], u: Sequence[float], p: ReferenceParams) -> list[float]:
    """theta_r_dot = omega_r of (64) with S of (62); 0 for the set-point (kind 0)."""
    if p.kind == 0:
        return [0.0]
    return rf.theta_r_rate(t, x, p.kind, p.x0)


def reference_outputs(t: float, x: Sequence[float], u: Sequence[float], p: ReferenceParams) -> tuple:
    """(X_r, Y_r, theta_r, v_r, omega_r, v_r_dot, omega_r_dot, X_r_dot, Y_r_dot): the path
    (Fig. 14, (153)-(154)) and eta_r, eta_r_dot from (64) at theta_r = x[0]."""
    theta_r = x[0]
    X, Y, xd, yd, xdd, ydd = rf.path(p.kind, t, (p.X_r0, p.Y_r0))
    if p.kind == 0:
        return (X, Y, theta_r, 0.0, 0.0, 0.0, 0.0, xd, yd)
    v_r, om_r = rf.velocities(theta_r, xd, yd, p.x0)
    v_dot, om_dot = rf.velocity_rates(theta_r, om_r, xd, yd, xdd, ydd, p.x0)
    return (X, Y, theta_r, v_r, om_r, v_dot, om_dot, xd, yd)


def reference_step(t: float, x: Sequence[float], u: Sequence[float], h: float, p: ReferenceParams) -> list[float]:
    """The wrapper's discretisation: RK4 of (64) over h, substeps <= 1 ms (kind 0: constant)."""
    if p.kind == 0:
        return list(x)
    return rk4(rf.theta_r_rate, t, x, p.kind, h, p.x0, substeps_for(h, 1e-3))


def reference_initial_state(p: ReferenceParams, t0: float = 0.0) -> list[float]:
    """theta_r(t0): the set-point heading (kind 0), else atan2(Y_r_dot, X_r_dot) (docs/paper-notes.md)."""
    return [p.theta_r0 if p.kind == 0 else rf.initial_heading(p.kind, t0)]


# ---------------------------------------------------------------------------------------------
# KinematicController: x = (psi,); u = the 12 inputs of the interface

KINEMATIC_STATES = ("psi",)
KINEMATIC_EXTRAS = ("g", "Omega1", "f", "l")
"""Signals `kinematic_outputs` returns after the outputs: g and Omega1 of (101), f, l of (95)."""


def _kinematic_wf(u: Sequence[float], k: KinematicConstants) -> tuple[float, float]:
    X, Y, theta, v_x, omega, X_r, Y_r, theta_r, v_r, om_r = u[:10]
    qt = tr.errors((X, Y, theta), (X_r, Y_r, theta_r))
    w, z1, z2, _ = tr.auxiliary(qt, theta, k.x0)
    return w, tr.drift_f(z1, z2, v_r, om_r, k.x0)


def kinematic_rhs(t: float, x: Sequence[float], u: Sequence[float], k: Kinematic) -> list[float]:
    """psi_dot = g + w Omega1: the oscillator (100) in polar form z_d = delta_d [cos psi, sin psi]."""
    kc = kinematic_constants(k)
    w, f = _kinematic_wf(u, kc)
    return [kl.phase_rate(t, w, f, kc)]


def kinematic_outputs(t: float, x: Sequence[float], u: Sequence[float], k: Kinematic) -> tuple:
    """The interface's outputs, then KINEMATIC_EXTRAS: errors (63), auxiliary states (78)-(88),
    the law (98)-(102) with eta_d of (96), the analytic u_d_dot and V1 of (107)."""
    kc = kinematic_constants(k)
    X, Y, theta, v_x, omega, X_r, Y_r, theta_r, v_r, om_r, v_r_dot, om_r_dot = u
    qt = tr.errors((X, Y, theta), (X_r, Y_r, theta_r))
    w, z1, z2, l = tr.auxiliary(qt, theta, kc.x0)
    f = tr.drift_f(z1, z2, v_r, om_r, kc.x0)
    d = kl.delta_d(t, kc)[0]
    psi = x[0]
    zd = (d * math.cos(psi), d * math.sin(psi))
    terms = kl.law(t, w, (z1, z2), f, zd, kc)
    ud = terms.u_d
    v_d, om_d = tr.eta_from_u(ud[0], ud[1], z1, l, v_r, om_r, kc.x0)
    um = tr.u_from_eta(v_x, omega, z1, l, v_r, om_r, kc.x0)
    f_dot = kl.drift_rate(z1, z2, um, v_r, om_r, v_r_dot, om_r_dot, kc.x0)
    ud_dot = kl.u_d_rate(t, w, (z1, z2), f, zd, um, f_dot, kc)
    V1 = 0.5 * w * w + 0.5 * ((zd[0] - z1) ** 2 + (zd[1] - z2) ** 2)
    return (v_d, om_d, ud[0], ud[1], ud_dot[0], ud_dot[1], w, z1, z2, zd[0], zd[1], d,
            qt[0], qt[1], qt[2], V1, terms.g, terms.omega1, f, l)


def kinematic_held(y: Sequence[float]) -> tuple[float, float]:
    """(w, f) from `kinematic_outputs`' result: what `kinematic_step` holds over a step."""
    return (y[6], y[18])


def kinematic_step(t: float, x: Sequence[float], held: Sequence[float], h: float,
                   k: Kinematic) -> list[float]:
    """The wrapper's discretisation: RK4 of psi over h (substeps <= 1 ms) with (w, f) held at
    their values at t (`kinematic_held`), i.e. the inputs held.

    With (w, f) held, psi_dot = phase_rate(t) does not depend on psi, so RK4's second and third
    stages are the same number: this is `integrate.rk4` of that rate with the third evaluation
    reused, the same arithmetic in the same order (bit for bit, tests/test_interfaces.py), without
    its four calls through a Python callable per substep."""
    kc = kinematic_constants(k)
    w, f = held[0], held[1]
    substeps = substeps_for(h, 1e-3)
    dt = h / substeps
    psi = x[0]
    for j in range(substeps):
        tk = t + j * dt
        k1 = kl.phase_rate(tk, w, f, kc)
        k2 = kl.phase_rate(tk + dt / 2, w, f, kc)
        k4 = kl.phase_rate(tk + dt, w, f, kc)
        psi = psi + dt / 6 * (k1 + 2 * k2 + 2 * k2 + k4)
    return [psi]


def kinematic_initial_state(k: Kinematic) -> list[float]:
    """psi(0) = phi of (109)."""
    return [float(k.phi)]


# ---------------------------------------------------------------------------------------------
# DynamicController: no state; u = the 18 inputs of the interface

DYNAMIC_EXTRAS = ("Y_d", "l")
"""Signals `dynamic_outputs` returns after the outputs: the regressor Y_d and l of (95)."""


def dynamic_outputs(t: float, x: Sequence[float], u: Sequence[float], g: Dynamic,
                    limits: bool = True) -> tuple:
    """The interface's outputs, then DYNAMIC_EXTRAS: tau_d of (130)/(139) with Y_d of
    (114)-(116), clipped to tau_max (`limits=False`: unclipped), the coupling B2^T u~ and u~."""
    gc = dynamic_constants(g)
    (X, Y, theta, v_x, omega, X_r, Y_r, theta_r, v_r, om_r, v_r_dot, om_r_dot,
     ud1, ud2, ud1_dot, ud2_dot, zd1, zd2) = u
    qt = tr.errors((X, Y, theta), (X_r, Y_r, theta_r))
    w, z1, z2, l = tr.auxiliary(qt, theta, gc.x0)
    kin = dl.transformed_state(v_x, omega, z1, z2, l, v_r, om_r, v_r_dot, om_r_dot, gc.x0)
    um = tr.u_from_eta(v_x, omega, z1, l, v_r, om_r, gc.x0)
    ut = (ud1 - um[0], ud2 - um[1])
    Yd = dl.regressor(kin, (ud1, ud2), (ud1_dot, ud2_dot), gc.x0, gc.a, gc.b, gc.c, gc.k_s)
    zt = (zd1 - z1, zd2 - z2)
    tau_d, coupling = dl.torque_law(w, (z1, z2), zt, Yd, gc.theta0, ut, l, gc.k3, gc.rho, gc.eps2, gc.r, gc.c)
    if limits:
        tau = (clip(tau_d[0], gc.tau_max), clip(tau_d[1], gc.tau_max))
    else:
        tau = tau_d
    return (tau[0], tau[1], tau_d[0], tau_d[1], coupling[0], coupling[1], ut[0], ut[1], Yd, l)


# ---------------------------------------------------------------------------------------------
# MotorController: x = (x_f_L, x_f_R), the derivative filter of tau_d; u = the 8 inputs

MOTOR_STATES = ("x_f_L", "x_f_R")


def motor_gain_L(g: MotorGains, h: float, continuous: bool = False) -> float:
    """The inductance gain of (145): L_a (continuous time, or discretization "continuous"), else
    the exact ZOH equivalent zoh_gain(h) for a voltage held over h (modelmath.motor_law)."""
    if continuous or g.discretization == "continuous":
        return g.drive.L_a
    return ml.zoh_gain(h, g.drive)


def motor_rhs(t: float, x: Sequence[float], u: Sequence[float], g: MotorGains) -> list[float]:
    """Derivative filter x_f_dot = (tau_d - x_f) / tau_f, per side."""
    return [(u[0] - x[0]) / g.tau_f, (u[1] - x[1]) / g.tau_f]


def motor_outputs(t: float, x: Sequence[float], u: Sequence[float], g: MotorGains, gain_L: float,
                  limits: bool = True) -> tuple:
    """(u_L, u_R, u_L_demand, u_R_demand, tau_d_dot_L, tau_d_dot_R): (145) corrected with
    tau_d_dot ~ (tau_d - x_f)/tau_f and tau = 2 k_i n i_a (58); the command clipped to u_max
    (`limits=False`: unclipped). `gain_L` from `motor_gain_L`."""
    p = g.drive
    tdd = ((u[0] - x[0]) / g.tau_f, (u[1] - x[1]) / g.tau_f)
    kin2 = 2 * p.k_i * p.n
    ut = ml.voltage_law(tdd, (u[0] - kin2 * u[4], u[1] - kin2 * u[5]), (u[2], u[3]), (u[4], u[5]),
                        (u[6], u[7]), p, g.k4, gain_L)
    uc = (clip(ut[0], p.u_max), clip(ut[1], p.u_max)) if limits else ut
    return (uc[0], uc[1], ut[0], ut[1], tdd[0], tdd[1])


def motor_decay(h: float, g: MotorGains) -> float:
    """exp(-h / tau_f): the filter's exact decay over a step h (`motor_step`)."""
    return math.exp(-h / g.tau_f)


def motor_step(x: Sequence[float], u: Sequence[float], decay: float) -> list[float]:
    """The wrapper's discretisation of `motor_rhs`: the filter integrated exactly over a step
    with tau_d = u[0:2] held, x_f(h) = tau_d + (x_f - tau_d) decay, decay = `motor_decay(h, g)`."""
    return [u[0] + (x[0] - u[0]) * decay, u[1] + (x[1] - u[1]) * decay]


# ---------------------------------------------------------------------------------------------
# by model name: the one dispatch over the seven models

MODELS = ("Plant", "KinematicPlant", "Drive", "Reference", "KinematicController", "DynamicController",
          "MotorController")
"""The FMU models with a composition here (modelmath.interfaces names them)."""


@dataclass(frozen=True)
class Block:
    """One instance's continuous law with its parameters bound: what the analysis (its systems, its
    trajectory and linearizations) and the bench's monolithic run compose.

    ``rhs(t, x, u)`` (None: memoryless) and ``outputs(t, x, u)`` (the interface's outputs first,
    the model's extras after) take the state and the inputs in the interface's order; ``states``
    names the state; ``initial(start, t0)`` is the state an FMU starts from."""

    model: str
    states: tuple[str, ...]
    rhs: Callable | None
    outputs: Callable
    initial: Callable


def block(model: str, p, *, limits: bool = True, gain_L: float | None = None, t0: float = 0.0) -> Block:
    """The `Block` of `model` with its params record `p` (`Interface.params`).

    `limits`: the wrappers' limits (torque clip, voltage clip, supply and current limits; the
    plant, the references and the kinematic controller have none). `gain_L`: the
    MotorController's inductance gain of (145) (None: L_a, the continuous law; `motor_gain_L`
    gives the wrapper's ZOH gain for a step). `t0`: the experiment's start, from which the
    KinematicController counts its time (delta_d of (102)).

    Raises
    ------
    ValueError
        For a model without a composition here (MODELS lists them).
    """
    if model == "Plant":
        return Block(model, plant_states(p), lambda t, x, u: plant_rhs(t, x, u, p),
                     lambda t, x, u: plant_outputs(t, x, u, p), lambda start, t0=0.0: plant_initial_state(start, p))
    if model == "KinematicPlant":
        return Block(model, KINEMATIC_PLANT_STATES, lambda t, x, u: kinematic_plant_rhs(t, x, u, p),
                     lambda t, x, u: kinematic_plant_outputs(t, x, u, p),
                     lambda start, t0=0.0: kinematic_plant_initial_state(start, p))
    if model == "Drive":
        return Block(model, DRIVE_STATES, lambda t, x, u: drive_rhs(t, x, u, p, limits),
                     lambda t, x, u: drive_outputs(t, x, u, p, limits),
                     lambda start, t0=0.0: drive_initial_state(start, p))
    if model == "Reference":
        return Block(model, REFERENCE_STATES, lambda t, x, u: reference_rhs(t, x, u, p),
                     lambda t, x, u: reference_outputs(t, x, u, p),
                     lambda start, t0=0.0: reference_initial_state(p, t0))
    if model == "KinematicController":
        return Block(model, KINEMATIC_STATES, lambda t, x, u: kinematic_rhs(t - t0, x, u, p),
                     lambda t, x, u: kinematic_outputs(t - t0, x, u, p),
                     lambda start, t0=0.0: kinematic_initial_state(p))
    if model == "DynamicController":
        return Block(model, (), None, lambda t, x, u: dynamic_outputs(t, x, u, p, limits),
                     lambda start, t0=0.0: [])
    if model == "MotorController":     # the filter starts at its first tau_d input: the callers set it
        gain = motor_gain_L(p, 0.0, continuous=True) if gain_L is None else float(gain_L)
        return Block(model, MOTOR_STATES, lambda t, x, u: motor_rhs(t, x, u, p),
                     lambda t, x, u: motor_outputs(t, x, u, p, gain, limits),
                     lambda start, t0=0.0: [0.0] * len(MOTOR_STATES))
    raise ValueError(f"no composition for model {model!r} (models: {', '.join(MODELS)})")


def initial_state(model: str, start: Mapping[str, float], p, t0: float = 0.0) -> list[float]:
    """The state an FMU of `model` starts from at t0, from its parameter values `start` (every
    parameter, the FMU's defaults filled in) and its params record `p` (`Block.initial`): the
    motor's filter at zeros (it starts at the first tau_d input, which the callers supply), none
    for the dynamic controller.

    Raises
    ------
    ValueError
        For a model without a composition here.
    """
    return block(model, p).initial(start, t0)
