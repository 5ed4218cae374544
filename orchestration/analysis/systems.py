"""Each SSMR component as a `ct.nlsys` built from the modelmath functions, and the closed loops.

One factory per FMU model identifier (`Plant`, `KinematicPlant`, `Drive`, `Reference`,
`KinematicController`, `DynamicController`, `MotorController`). Every system has the FMU's
input, output and parameter names (the VARIABLES tables of components/ssmr_*.py) and calls the
same modelmath functions the wrapper calls in `evaluate`/`advance`; nothing is re-derived here.
States are the wrapper's internal states:

=====================  ==========================================================================
model                  states
=====================  ==========================================================================
Plant (model 0)        X, Y, theta, v_x, omega  (modelmath.dynamics.CONSTRAINED_STATES)
Plant (model 1)        X, Y, theta, v_x, v_y, omega  (FREE_BODY_STATES)
KinematicPlant         X, Y, theta
Drive                  i_L, i_R
Reference              theta_r  (constant for kind 0)
KinematicController    psi, the oscillator phase: z_d = delta_d(t) [cos psi, sin psi]
DynamicController      none (memoryless)
MotorController        x_f_L, x_f_R, the derivative filter of tau_d
=====================  ==========================================================================

Time: the kinematic controller (delta_d(t) of (102)) and the reference are time-varying. The
systems use the absolute time t, i.e. they start at t = 0 like the FMUs of `build_system`;
linearizations freeze t at the operating point's time (`operating.OperatingPoint.t`).

Continuous-time stand-ins for the sampled parts of the wrappers (the only places where a
continuous system cannot be the wrapper itself):

- Drive: the wrapper integrates (59) exactly over a step with the voltage held; here (59) is
  the ODE, with the supply clip on u and the current limit as a rate that stops at +-i_max:
  a rate pushing |i_a| outward is scaled by (i_max - |i_a|) / (I_LAYER i_max), clipped to
  [0, 1], i.e. it fades over the last 0.1 % of i_max. A rate that switches off exactly at
  i_max (the wrapper's exact step with its clip) makes the ODE discontinuous, and LSODA then
  crawls through the sliding motion along the limit (paper-tracking-1, motor level: 3 s of
  the start in 17 s, the fourth second not within 300 s; with the layer all 8 s in 25 s).
- MotorController: discretization 0 ("zoh") makes the wrapper use the gain
  zoh_gain(step_hint) in place of L_a, which realises (145) exactly at the sample points of a
  zero-order-held voltage. Its continuous-time equivalent is (145) with L_a itself, so the
  continuous analysis uses L_a (`continuous_motor=True`, default); `sampled.py` uses the
  wrapper's own gain.
- Plant: ROS2 with internal steps <= h_max in the wrapper; the ODE here.
- The outputs u_*_applied (Drive) and v_y (KinematicPlant) are held values of the last step in
  the wrappers; here they are the instantaneous values (no loop uses them).

`ANALYSIS_REFERENCE` is not an FMU: the steady references (straight line, circle) of the
operating points `straight:V` and `turn:R`, with the Reference FMU's outputs, using the
reference model (64) of modelmath.reference for theta_r.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, Callable, Mapping, Sequence

import control as ct
import numpy as np
from numpy.typing import NDArray

from modelmath import drive as drv
from modelmath import dynamic_law as dl
from modelmath import dynamics as dyn
from modelmath import kinematic_law as kl
from modelmath import motor_law as ml
from modelmath import reference as rf
from modelmath import transform as tr
from modelmath.friction import friction_coefficients
from modelmath.kinematics import icr_x, pose_rate, side_wheel_speeds
from modelmath.params import DriveParams, DynamicGains, KinematicGains, MotorGains, PlantParams

__all__ = ["ComponentSpec", "SPECS", "ANALYSIS_REFERENCE", "component_system", "initial_state",
           "label", "closed_loop", "closed_loop_inputs", "stack_states", "split_states", "Model", "model_of", "level_models", "evaluate_signals", "steady_reference_system",
           "plant_params", "drive_params", "kinematic_gains", "dynamic_gains", "motor_gains"]

PLANT_MODELS = {0: "constrained", 1: "free_body"}
MOTOR_DISCRETIZATIONS = {0: "zoh", 1: "continuous"}


@dataclass(frozen=True)
class ComponentSpec:
    """FMU interface of one model: inputs with their start values, outputs, parameters.

    `depends` maps each output with direct feedthrough to the inputs it depends on, as the
    wrapper declares them in modelDescription.xml (an output not listed depends on no input).
    """

    model: str
    inputs: Mapping[str, float]
    outputs: tuple[str, ...]
    parameters: Mapping[str, float]
    depends: Mapping[str, tuple[str, ...]] = field(default_factory=dict)

    @property
    def feedthrough_inputs(self) -> frozenset[str]:
        """Inputs some output depends on directly."""
        return frozenset(i for deps in self.depends.values() for i in deps)


_POSE = ("X", "Y", "theta")
_REF = ("X_r", "Y_r", "theta_r", "v_r", "omega_r")
_KIN_ALL = _POSE + ("v_x", "omega") + _REF + ("v_r_dot", "omega_r_dot")
_DYN_IN = ("X", "Y", "theta", "v_x", "omega", "X_r", "Y_r", "theta_r", "v_r", "omega_r",
           "v_r_dot", "omega_r_dot", "u_d1", "u_d2", "u_d1_dot", "u_d2_dot", "z_d1", "z_d2")
_DYN_UT = ("X", "Y", "theta", "v_x", "omega", "X_r", "Y_r", "theta_r", "v_r", "omega_r", "u_d1", "u_d2")
_MOT_IN = ("tau_d_L", "tau_d_R", "coupling_L", "coupling_R", "i_L", "i_R", "omega_L", "omega_R")
_REF_OUT = ("X_r", "Y_r", "theta_r", "v_r", "omega_r", "v_r_dot", "omega_r_dot", "X_r_dot", "Y_r_dot")

SPECS: dict[str, ComponentSpec] = {
    "Plant": ComponentSpec(
        "Plant", {"tau_L": 0.05, "tau_R": 0.08},
        ("X", "Y", "theta", "v_x", "v_y", "omega", "omega_L", "omega_R", "x_icr", "mu_l_now", "mu_s_now"),
        {"model": 0, "X0": 0.0, "Y0": 0.0, "theta0": 0.0, "v_x0": 0.0, "omega0": 0.0, "a": 0.039,
         "b": 0.039, "c": 0.034, "r": 0.0265, "m": 1.0, "I": 0.0036, "k_s": 1000.0, "x_icr0": -0.015,
         "friction_map": 1, "mu_l": 0.5, "mu_s": 0.1, "friction_wavelength": 2.0, "h_max": 5e-4}),
    "KinematicPlant": ComponentSpec(
        "KinematicPlant", {"v": 0.2, "omega": 0.5}, ("X", "Y", "theta", "v_y"),
        {"X0": 0.0, "Y0": 0.0, "theta0": 0.0, "x0": -0.015, "a": 0.039, "b": 0.039}),
    "Drive": ComponentSpec(
        "Drive", {"u_L": 6.0, "u_R": 6.0, "omega_L": 0.0, "omega_R": 0.0},
        ("tau_L", "tau_R", "i_L", "i_R", "u_L_applied", "u_R_applied"),
        {"L_a": 0.22e-3, "R_a": 3.9, "k_e": 8.52e-3, "k_i": 8.55e-3, "n": 12.0, "i_max": 1.2,
         "u_max": 12.0, "i_L0": 0.0, "i_R0": 0.0}),
    "Reference": ComponentSpec(
        "Reference", {}, _REF_OUT,
        {"kind": 1, "X_r0": 0.0, "Y_r0": 0.0, "theta_r0": 0.0, "x0": -0.015, "a": 0.039, "b": 0.039}),
    "KinematicController": ComponentSpec(
        "KinematicController",
        {"X": 0.0, "Y": 1.0, "theta": 0.0, "v_x": 0.0, "omega": 0.0, "X_r": 0.0, "Y_r": 0.0,
         "theta_r": 0.0, "v_r": 0.0, "omega_r": 0.0, "v_r_dot": 0.0, "omega_r_dot": 0.0},
        ("v_d", "omega_d", "u_d1", "u_d2", "u_d1_dot", "u_d2_dot", "w", "z1", "z2", "z_d1", "z_d2",
         "delta_d", "X_err", "Y_err", "theta_err", "V1"),
        {"k1": 1.0, "k2": 1.0, "alpha1": 0.5, "eps1": 0.01, "delta_d0": 2.0, "phi": 0.0,
         "x0": -0.015, "a": 0.039, "b": 0.039},
        {"v_d": _POSE + _REF, "omega_d": _POSE + _REF, "u_d1": _POSE + _REF, "u_d2": _POSE + _REF,
         "u_d1_dot": _KIN_ALL, "u_d2_dot": _KIN_ALL, "w": _POSE + _REF[:3], "z1": _POSE + _REF[:3],
         "z2": _POSE + _REF[:3], "X_err": ("X", "X_r"), "Y_err": ("Y", "Y_r"),
         "theta_err": ("theta", "theta_r"), "V1": _POSE + _REF[:3]}),
    "DynamicController": ComponentSpec(
        "DynamicController",
        {"X": 0.0, "Y": 0.0, "theta": 0.0, "v_x": 0.0, "omega": 0.0, "X_r": 0.0, "Y_r": 0.0,
         "theta_r": 0.0, "v_r": 0.0, "omega_r": 0.0, "v_r_dot": 0.0, "omega_r_dot": 0.0,
         "u_d1": 0.1, "u_d2": 0.0, "u_d1_dot": 0.0, "u_d2_dot": 0.0, "z_d1": 0.0, "z_d2": 0.0},
        ("tau_L", "tau_R", "tau_d_L", "tau_d_R", "coupling_L", "coupling_R", "u_tilde1", "u_tilde2"),
        {"k3": 5.0, "eps2": 0.02, "rho": 2.0, "m0": 1.2, "I0": 0.0054, "mu_l0": 0.5, "mu_s0": 0.1,
         "tau_max": 0.25, "k_s": 1000.0, "x0": -0.015, "a": 0.039, "b": 0.039, "c": 0.034,
         "r": 0.0265},
        {**{o: _DYN_IN for o in ("tau_L", "tau_R", "tau_d_L", "tau_d_R")},
         **{o: _DYN_UT for o in ("coupling_L", "coupling_R", "u_tilde1", "u_tilde2")}}),
    "MotorController": ComponentSpec(
        "MotorController",
        {"tau_d_L": 0.1, "tau_d_R": 0.1, "coupling_L": 0.0, "coupling_R": 0.0, "i_L": 0.0,
         "i_R": 0.0, "omega_L": 0.0, "omega_R": 0.0},
        ("u_L", "u_R", "u_L_demand", "u_R_demand", "tau_d_dot_L", "tau_d_dot_R"),
        {"k4": 2.0, "tau_f": 0.002, "discretization": 0, "step_hint": 1e-4, "L_a": 0.22e-3,
         "R_a": 3.9, "k_e": 8.52e-3, "k_i": 8.55e-3, "n": 12.0, "u_max": 12.0},
        {"u_L": _MOT_IN, "u_R": _MOT_IN, "u_L_demand": _MOT_IN, "u_R_demand": _MOT_IN,
         "tau_d_dot_L": ("tau_d_L",), "tau_d_dot_R": ("tau_d_R",)}),
}
"""FMU interfaces by model identifier (names and start values as in components/ssmr_*.py)."""

ANALYSIS_REFERENCE = "SteadyReference"
"""Model name of the analysis-only steady reference (not an FMU), with the Reference outputs."""

STEADY_REFERENCE_PARAMETERS = {"v": 0.2, "radius": math.inf, "heading": 0.0, "X_r0": 0.0, "Y_r0": 0.0,
                               "x0": -0.015}


# ---------------------------------------------------------------------------------------------
# parameter adapters: FMU parameter dicts -> modelmath dataclasses

def _key(params: Mapping[str, Any]) -> tuple:
    return tuple(sorted(params.items()))


@lru_cache(maxsize=256)
def _plant(key: tuple) -> PlantParams:
    p = dict(key)
    return PlantParams(p["a"], p["b"], p["c"], p["r"], p["m"], p["I"], p["k_s"], p["x_icr0"],
                       p["mu_l"], p["mu_s"], int(p["friction_map"]), p["friction_wavelength"],
                       PLANT_MODELS[int(p["model"])]).validate()


@lru_cache(maxsize=256)
def _drive(key: tuple) -> DriveParams:
    p = dict(key)
    return DriveParams(p["L_a"], p["R_a"], p["k_e"], p["k_i"], p["n"], p["i_max"], p["u_max"]).validate()


@lru_cache(maxsize=256)
def _kin(key: tuple) -> KinematicGains:
    p = dict(key)
    return KinematicGains(p["k1"], p["k2"], p["alpha1"], p["eps1"], p["delta_d0"], p["phi"], p["x0"],
                          p["a"], p["b"]).validate()


@lru_cache(maxsize=256)
def _dyn(key: tuple) -> DynamicGains:
    p = dict(key)
    return DynamicGains(p["k3"], p["eps2"], p["rho"], p["m0"], p["I0"], p["mu_l0"], p["mu_s0"],
                        p["tau_max"], p["k_s"], p["x0"], p["a"], p["b"], p["c"], p["r"]).validate()


@lru_cache(maxsize=256)
def _motor(key: tuple) -> MotorGains:
    p = dict(key)
    drive = DriveParams(p["L_a"], p["R_a"], p["k_e"], p["k_i"], p["n"], 1.0, p["u_max"])
    return MotorGains(p["k4"], p["tau_f"], MOTOR_DISCRETIZATIONS[int(p["discretization"])], drive).validate()


def plant_params(params: Mapping[str, Any]) -> PlantParams:
    """PlantParams from Plant FMU parameters (missing ones take the FMU defaults)."""
    return _plant(_key({**SPECS["Plant"].parameters, **params}))


def drive_params(params: Mapping[str, Any]) -> DriveParams:
    """DriveParams from Drive FMU parameters."""
    return _drive(_key({**SPECS["Drive"].parameters, **params}))


def kinematic_gains(params: Mapping[str, Any]) -> KinematicGains:
    """KinematicGains from KinematicController FMU parameters."""
    return _kin(_key({**SPECS["KinematicController"].parameters, **params}))


def dynamic_gains(params: Mapping[str, Any]) -> DynamicGains:
    """DynamicGains from DynamicController FMU parameters."""
    return _dyn(_key({**SPECS["DynamicController"].parameters, **params}))


def motor_gains(params: Mapping[str, Any]) -> MotorGains:
    """MotorGains from MotorController FMU parameters."""
    return _motor(_key({**SPECS["MotorController"].parameters, **params}))


def motor_gain_L(params: Mapping[str, Any], continuous: bool) -> float:
    """The inductance gain of (145): L_a (continuous) or the wrapper's zoh_gain(step_hint)."""
    g = motor_gains(params)
    p = {**SPECS["MotorController"].parameters, **params}
    if continuous or g.discretization == "continuous":
        return g.drive.L_a
    return ml.zoh_gain(float(p["step_hint"]), g.drive)


# ---------------------------------------------------------------------------------------------
# component functions (the wrappers' evaluate/advance, continuous time)

def _plant_rhs(t, x, u, params):
    p = plant_params(params)
    f = dyn.constrained_rhs if p.model == "constrained" else dyn.free_body_rhs
    return np.array(f(t, x, u, p))


def _plant_out(t, x, u, params):
    p = plant_params(params)
    X, Y, theta, v_x = x[0], x[1], x[2], x[3]
    if p.model == "constrained":
        omega = x[4]
        v_y = -p.x_icr0 * omega
        x_icr = p.x_icr0
    else:
        v_y, omega = x[4], x[5]
        x_icr = icr_x(v_y, omega)
    om_l, om_r = side_wheel_speeds(v_x, omega, p.c, p.r)
    mu_l, mu_s = friction_coefficients(X, Y, p.friction_map, p.mu_l, p.mu_s, p.friction_wavelength)
    return np.array([X, Y, theta, v_x, v_y, omega, om_l, om_r, x_icr, mu_l, mu_s])


def _kplant_rhs(t, x, u, params):
    p = {**SPECS["KinematicPlant"].parameters, **params}
    return np.array(pose_rate(x[2], u[0], u[1], p["x0"]))


def _kplant_out(t, x, u, params):
    p = {**SPECS["KinematicPlant"].parameters, **params}
    return np.array([x[0], x[1], x[2], -p["x0"] * u[1]])


I_LAYER = 1e-3
"""Width of the continuous current limit's boundary layer, relative to i_max."""


def _drive_rhs_factory(limits: bool) -> Callable:
    def rhs(t, x, u, params):
        p = drive_params(params)
        out = []
        for s in range(2):
            rate = drv.current_rate(x[s], drv.clip(u[s], p.u_max) if limits else u[s], u[2 + s], p)
            if limits and rate * x[s] > 0.0:     # current-limited amplifier (module docstring)
                rate *= min(1.0, max(0.0, (p.i_max - abs(x[s])) / (I_LAYER * p.i_max)))
            out.append(rate)
        return np.array(out)
    return rhs


def _drive_out_factory(limits: bool) -> Callable:
    def out(t, x, u, params):
        p = drive_params(params)
        ua = (drv.clip(u[0], p.u_max), drv.clip(u[1], p.u_max)) if limits else (u[0], u[1])
        return np.array([drv.torque(x[0], p), drv.torque(x[1], p), x[0], x[1], ua[0], ua[1]])
    return out


def _reference_values(t: float, theta_r: float, params) -> list[float]:
    p = {**SPECS["Reference"].parameters, **params}
    kind = int(p["kind"])
    X, Y, xd, yd, xdd, ydd = rf.path(kind, t, (p["X_r0"], p["Y_r0"]))
    if kind == 0:
        return [X, Y, theta_r, 0.0, 0.0, 0.0, 0.0, xd, yd]
    v_r, om_r = rf.velocities(theta_r, xd, yd, p["x0"])
    v_dot, om_dot = rf.velocity_rates(theta_r, om_r, xd, yd, xdd, ydd, p["x0"])
    return [X, Y, theta_r, v_r, om_r, v_dot, om_dot, xd, yd]


def _reference_rhs(t, x, u, params):
    p = {**SPECS["Reference"].parameters, **params}
    if int(p["kind"]) == 0:
        return np.zeros(1)
    return np.array(rf.theta_r_rate(t, [x[0]], int(p["kind"]), p["x0"]))


def _reference_out(t, x, u, params):
    return np.array(_reference_values(t, x[0], params))


def steady_path(t: float, params: Mapping[str, Any]) -> tuple[float, ...]:
    """(X_r, Y_r, X_r_dot, Y_r_dot, X_r_ddot, Y_r_ddot) of the steady reference at t.

    Straight line (radius = inf) or circle of signed radius R (R > 0 turns left) at speed v from
    (X_r0, Y_r0) with path tangent `heading` at t = 0.
    """
    p = {**STEADY_REFERENCE_PARAMETERS, **params}
    v, R, h0 = p["v"], p["radius"], p["heading"]
    if not math.isfinite(R):
        c, s = math.cos(h0), math.sin(h0)
        return (p["X_r0"] + v * t * c, p["Y_r0"] + v * t * s, v * c, v * s, 0.0, 0.0)
    om = v / R
    phi = h0 + om * t
    c, s = math.cos(phi), math.sin(phi)
    return (p["X_r0"] + R * (s - math.sin(h0)), p["Y_r0"] - R * (c - math.cos(h0)),
            v * c, v * s, -v * om * s, v * om * c)


def steady_heading_lag(params: Mapping[str, Any]) -> float:
    """theta_r - path tangent in steady state of (64): asin(x0 / R) (0 on a straight line)."""
    p = {**STEADY_REFERENCE_PARAMETERS, **params}
    return 0.0 if not math.isfinite(p["radius"]) else math.asin(p["x0"] / p["radius"])


def _steady_rhs(t, x, u, params):
    p = {**STEADY_REFERENCE_PARAMETERS, **params}
    _, _, xd, yd, _, _ = steady_path(t, p)
    return np.array([rf.velocities(x[0], xd, yd, p["x0"])[1]])


def _steady_out(t, x, u, params):
    p = {**STEADY_REFERENCE_PARAMETERS, **params}
    X, Y, xd, yd, xdd, ydd = steady_path(t, p)
    v_r, om_r = rf.velocities(x[0], xd, yd, p["x0"])
    v_dot, om_dot = rf.velocity_rates(x[0], om_r, xd, yd, xdd, ydd, p["x0"])
    return np.array([X, Y, x[0], v_r, om_r, v_dot, om_dot, xd, yd])


def kinematic_signals(t: float, psi: float, u: Sequence[float], params) -> dict[str, float]:
    """Every signal of KinematicController.evaluate at t (plus g, Omega1, f, l, psi_dot)."""
    k = kinematic_gains(params)
    X, Y, theta, v_x, omega, X_r, Y_r, theta_r, v_r, om_r, v_r_dot, om_r_dot = u
    qt = tr.errors((X, Y, theta), (X_r, Y_r, theta_r))
    w, z1, z2, l = tr.auxiliary(qt, theta, k.x0)
    f = tr.drift_f(z1, z2, v_r, om_r, k.x0)
    d = kl.delta_d(t, k)[0]
    zd = (d * math.cos(psi), d * math.sin(psi))
    terms = kl.law(t, w, (z1, z2), f, zd, k)
    ud = terms.u_d
    v_d, om_d = tr.eta_from_u(ud[0], ud[1], z1, l, v_r, om_r, k.x0)
    um = tr.u_from_eta(v_x, omega, z1, l, v_r, om_r, k.x0)
    f_dot = kl.drift_rate(z1, z2, um, v_r, om_r, v_r_dot, om_r_dot, k.x0)
    ud_dot = kl.u_d_rate(t, w, (z1, z2), f, zd, um, f_dot, k)
    return {"v_d": v_d, "omega_d": om_d, "u_d1": ud[0], "u_d2": ud[1], "u_d1_dot": ud_dot[0],
            "u_d2_dot": ud_dot[1], "w": w, "z1": z1, "z2": z2, "z_d1": zd[0], "z_d2": zd[1],
            "delta_d": d, "X_err": qt[0], "Y_err": qt[1], "theta_err": qt[2],
            "V1": 0.5 * w * w + 0.5 * ((zd[0] - z1) ** 2 + (zd[1] - z2) ** 2),
            "g": terms.g, "Omega1": terms.omega1, "f": f, "l": l,
            "psi_dot": kl.phase_rate(t, w, f, k)}


_KIN_OUT = SPECS["KinematicController"].outputs


def _kin_rhs(t, x, u, params):
    k = kinematic_gains(params)
    X, Y, theta, v_x, omega, X_r, Y_r, theta_r, v_r, om_r = u[:10]
    qt = tr.errors((X, Y, theta), (X_r, Y_r, theta_r))
    w, z1, z2, _ = tr.auxiliary(qt, theta, k.x0)
    f = tr.drift_f(z1, z2, v_r, om_r, k.x0)
    return np.array([kl.phase_rate(t, w, f, k)])


def _kin_out(t, x, u, params):
    s = kinematic_signals(t, x[0], u, params)
    return np.array([s[name] for name in _KIN_OUT])


def dynamic_signals(u: Sequence[float], params) -> dict[str, Any]:
    """Every signal of DynamicController.evaluate (plus Y_d, tau_a and the matrices M2, B2)."""
    g = dynamic_gains(params)
    (X, Y, theta, v_x, omega, X_r, Y_r, theta_r, v_r, om_r, v_r_dot, om_r_dot,
     ud1, ud2, ud1_dot, ud2_dot, zd1, zd2) = u
    qt = tr.errors((X, Y, theta), (X_r, Y_r, theta_r))
    w, z1, z2, l = tr.auxiliary(qt, theta, g.x0)
    kin = dl.transformed_state(v_x, omega, z1, z2, l, v_r, om_r, v_r_dot, om_r_dot, g.x0)
    um = tr.u_from_eta(v_x, omega, z1, l, v_r, om_r, g.x0)
    ut = (ud1 - um[0], ud2 - um[1])
    Yd = dl.regressor(kin, (ud1, ud2), (ud1_dot, ud2_dot), g.x0, g.a, g.b, g.c, g.k_s)
    zt = (zd1 - z1, zd2 - z2)
    tau_d, coupling = dl.torque_law(w, (z1, z2), zt, Yd, g.theta0, ut, l, g.k3, g.rho, g.eps2, g.r, g.c)
    return {"tau_L": drv.clip(tau_d[0], g.tau_max), "tau_R": drv.clip(tau_d[1], g.tau_max),
            "tau_d_L": tau_d[0], "tau_d_R": tau_d[1], "coupling_L": coupling[0],
            "coupling_R": coupling[1], "u_tilde1": ut[0], "u_tilde2": ut[1],
            "Y_d": Yd, "l": l, "tau_a": dl.robust_term(Yd, ut, g.rho, g.eps2)}


_DYN_OUT = SPECS["DynamicController"].outputs


def _dyn_out_factory(limits: bool) -> Callable:
    def out(t, x, u, params):
        s = dynamic_signals(u, params)
        if not limits:
            s["tau_L"], s["tau_R"] = s["tau_d_L"], s["tau_d_R"]
        return np.array([s[name] for name in _DYN_OUT])
    return out


def _motor_rhs(t, x, u, params):
    g = motor_gains(params)
    return np.array([(u[0] - x[0]) / g.tau_f, (u[1] - x[1]) / g.tau_f])


def _motor_out_factory(continuous: bool, limits: bool = True) -> Callable:
    def out(t, x, u, params):
        g = motor_gains(params)
        p = g.drive
        gain = motor_gain_L(params, continuous)
        tau_d = (u[0], u[1])
        tdd = ((tau_d[0] - x[0]) / g.tau_f, (tau_d[1] - x[1]) / g.tau_f)
        i_a = (u[4], u[5])
        tau = (2 * p.k_i * p.n * i_a[0], 2 * p.k_i * p.n * i_a[1])
        ut = ml.voltage_law(tdd, (tau_d[0] - tau[0], tau_d[1] - tau[1]), (u[2], u[3]), i_a,
                            (u[6], u[7]), p, g.k4, gain)
        uc = (drv.clip(ut[0], p.u_max), drv.clip(ut[1], p.u_max)) if limits else ut
        return np.array([uc[0], uc[1], ut[0], ut[1], tdd[0], tdd[1]])
    return out


# ---------------------------------------------------------------------------------------------
# factories

def plant_states(params: Mapping[str, Any]) -> tuple[str, ...]:
    """State names of the Plant system for its `model` parameter."""
    model = int({**SPECS["Plant"].parameters, **params}["model"])
    return dyn.CONSTRAINED_STATES if model == 0 else dyn.FREE_BODY_STATES


def component_system(model: str, name: str, params: Mapping[str, Any] | None = None, *,
                     continuous_motor: bool = True, limits: bool = True) -> ct.NonlinearIOSystem:
    """The `ct.nlsys` of one FMU model, named `name`, with the FMU's parameters.

    Parameters
    ----------
    model : str
        FMU model identifier (see `SPECS`) or `ANALYSIS_REFERENCE`.
    name : str
        System name (the instance name, e.g. ``"plant"``).
    params : mapping, optional
        FMU parameter values; missing ones take the FMU defaults. Validated here.
    continuous_motor : bool
        MotorController only: use L_a in (145) (the continuous-time equivalent of the wrapper's
        zoh gain) instead of the wrapper's sampled gain.
    limits : bool
        Keep the wrappers' limits (torque clip of the DynamicController, voltage clip of the
        MotorController, supply and current limits of the Drive). Without them the system is
        the law as designed: a linearization where a limit is active then describes the loop
        as it behaves once the demand is back inside the limit (the rate check uses that).

    Returns
    -------
    control.NonlinearIOSystem
        Inputs, outputs and parameters named as in the FMU; `params` holds all parameters.
    """
    if model == ANALYSIS_REFERENCE:
        full = {**STEADY_REFERENCE_PARAMETERS, **(params or {})}
        return ct.nlsys(_steady_rhs, _steady_out, states=("theta_r",), inputs=(),
                        outputs=_REF_OUT, params=full, name=name)
    if model not in SPECS:
        raise ValueError(f"unknown model {model!r}; valid: {', '.join(SPECS)}")
    spec = SPECS[model]
    full = {**spec.parameters, **(params or {})}
    unknown = sorted(set(full) - set(spec.parameters))
    if unknown:
        raise ValueError(f"{name}: unknown parameter(s) {', '.join(unknown)} for {model}")
    ins, outs = tuple(spec.inputs), spec.outputs
    if model == "Plant":
        plant_params(full)
        return ct.nlsys(_plant_rhs, _plant_out, states=plant_states(full), inputs=ins,
                        outputs=outs, params=full, name=name)
    if model == "KinematicPlant":
        return ct.nlsys(_kplant_rhs, _kplant_out, states=("X", "Y", "theta"), inputs=ins,
                        outputs=outs, params=full, name=name)
    if model == "Drive":
        drive_params(full)
        return ct.nlsys(_drive_rhs_factory(limits), _drive_out_factory(limits), states=("i_L", "i_R"),
                        inputs=ins, outputs=outs, params=full, name=name)
    if model == "Reference":
        return ct.nlsys(_reference_rhs, _reference_out, states=("theta_r",), inputs=ins,
                        outputs=outs, params=full, name=name)
    if model == "KinematicController":
        kinematic_gains(full)
        return ct.nlsys(_kin_rhs, _kin_out, states=("psi",), inputs=ins, outputs=outs,
                        params=full, name=name)
    if model == "DynamicController":
        dynamic_gains(full)
        return ct.nlsys(None, _dyn_out_factory(limits), inputs=ins, outputs=outs, params=full, name=name)
    motor_gains(full)
    return ct.nlsys(_motor_rhs, _motor_out_factory(continuous_motor, limits), states=("x_f_L", "x_f_R"),
                    inputs=ins, outputs=outs, params=full, name=name)


def steady_reference_system(name: str = "reference", **params: float) -> ct.NonlinearIOSystem:
    """The analysis-only steady reference (straight line or circle), see `steady_path`."""
    return component_system(ANALYSIS_REFERENCE, name, params)


def initial_state(model: str, params: Mapping[str, Any], t0: float = 0.0) -> NDArray[np.float64]:
    """The state the wrapper starts from at time t0 (the motor's filter excepted: it starts at
    the first tau_d input, which `evaluate_signals` can supply; zeros here)."""
    if model == "Plant":
        p = {**SPECS["Plant"].parameters, **params}
        q = [p["X0"], p["Y0"], p["theta0"]]
        if int(p["model"]) == 0:
            return np.array(q + [p["v_x0"], p["omega0"]], float)
        return np.array(q + [p["v_x0"], -p["x_icr0"] * p["omega0"], p["omega0"]], float)
    if model == "KinematicPlant":
        p = {**SPECS["KinematicPlant"].parameters, **params}
        return np.array([p["X0"], p["Y0"], p["theta0"]], float)
    if model == "Drive":
        p = {**SPECS["Drive"].parameters, **params}
        d = drive_params(p)
        return np.array([drv.clip(p["i_L0"], d.i_max), drv.clip(p["i_R0"], d.i_max)], float)
    if model == "Reference":
        p = {**SPECS["Reference"].parameters, **params}
        kind = int(p["kind"])
        return np.array([p["theta_r0"] if kind == 0 else rf.initial_heading(kind, t0)], float)
    if model == ANALYSIS_REFERENCE:
        p = {**STEADY_REFERENCE_PARAMETERS, **params}
        _, _, xd, yd, _, _ = steady_path(t0, p)
        return np.array([math.atan2(yd, xd) + steady_heading_lag(p)], float)
    if model == "KinematicController":
        return np.array([float({**SPECS[model].parameters, **params}["phi"])])
    if model == "MotorController":
        return np.zeros(2)
    return np.zeros(0)


# ---------------------------------------------------------------------------------------------
# a level: instances, connections, closed loop

@dataclass(frozen=True)
class Model:
    """One instance of a level for the analysis: its nlsys and what the master knows of it."""

    name: str
    model: str
    params: Mapping[str, Any]
    system: ct.NonlinearIOSystem
    step: float
    """Communication step of the instance in the co-simulation [s]."""
    limits: bool = True
    """Whether the system keeps the wrapper's limits (see `component_system`)."""
    custom_spec: ComponentSpec | None = None
    """Interface of a model that is not an SSMR FMU (tests, other systems)."""

    @property
    def spec(self) -> ComponentSpec:
        if self.custom_spec is not None:
            return self.custom_spec
        if self.model == ANALYSIS_REFERENCE:
            return ComponentSpec(ANALYSIS_REFERENCE, {}, _REF_OUT, STEADY_REFERENCE_PARAMETERS)
        return SPECS[self.model]

    @property
    def states(self) -> list[str]:
        return list(self.system.state_labels)

    @property
    def inputs(self) -> list[str]:
        return list(self.system.input_labels)

    @property
    def outputs(self) -> list[str]:
        return list(self.system.output_labels)


def model_of(instance, info: Mapping[str, Any] | None = None) -> str:
    """FMU model identifier of a System instance: from `build_system`'s info if it names it
    (``"models"``, formerly ``"fmus"``), else the FMU file name (model identifier = file name)."""
    for key in ("models", "fmus"):
        table = (info or {}).get(key)
        if isinstance(table, Mapping) and isinstance(table.get(instance.name), str):
            return table[instance.name]
    from pathlib import Path
    return Path(instance.fmu).stem


def level_models(system, info: Mapping[str, Any], *, continuous_motor: bool = True, limits: bool = True,
                 replace: Mapping[str, tuple[str, Mapping[str, Any]]] | None = None) -> list[Model]:
    """The analysis models of a resolved scenario (`build_system`'s System and info).

    Parameters
    ----------
    system : orchestration.system.System
        Instances (steps, parameters) in instance order.
    info : mapping
        `build_system`'s info (see `model_of`).
    continuous_motor, limits : bool
        See `component_system`.
    replace : mapping, optional
        instance -> (model, params) to substitute (e.g. the steady reference).
    """
    models = []
    for inst in system.instances:
        model = model_of(inst, info)
        params = dict(inst.parameters)
        if replace and inst.name in replace:
            model, params = replace[inst.name][0], dict(replace[inst.name][1])
        sys_ = component_system(model, inst.name, params, continuous_motor=continuous_motor, limits=limits)
        models.append(Model(inst.name, model, dict(sys_.params), sys_, inst.step, limits))
    return models


def _pairs(connections) -> list[tuple[str, str]]:
    return [(c.source, c.target) if hasattr(c, "source") else (c[0], c[1]) for c in connections]


def label(port: str) -> str:
    """Closed-loop signal label of ``"instance.variable"``: ``"instance:variable"`` (python-control
    signal names cannot contain dots)."""
    return port.replace(".", ":", 1)


def closed_loop(models: Sequence[Model], connections, *, open_at: Sequence[tuple[str, str]] = (),
                inject_at: Sequence[tuple[str, str]] = (), name: str = "closed_loop",
                linear: Mapping[str, Any] | None = None):
    """`ct.interconnect` of the models along the master's connections.

    Parameters
    ----------
    models : sequence of Model
    connections : iterable of Connection or (source, target)
        ``"instance.variable"`` pairs, source first (orchestration.system.Connection).
    open_at : sequence of (source, target)
        Connections to cut: the target becomes the external input ``"in:<target>"`` and the
        source the external output ``"out:<source>"`` (a loop broken there).
    inject_at : sequence of (source, target)
        Connections kept closed with an additive external input ``"d:<target>"`` (target =
        source + d).
    linear : mapping instance -> StateSpace, optional
        Use these linear systems (same names) instead of the nlsys: an LTI interconnection.

    Returns
    -------
    InterconnectedSystem or LinearICSystem
        Signal labels use `label` (``"plant:v_x"``). Outputs: every output of every instance,
        then the break outputs; inputs: the unconnected instance inputs (held at their FMU start
        values by `closed_loop_inputs`), then the break and injection inputs.
    """
    pairs = _pairs(connections)
    opened = {tuple(p) for p in open_at}
    missing = sorted(f"{s} -> {t}" for s, t in opened | {tuple(p) for p in inject_at}
                     if (s, t) not in set(pairs))
    if missing:
        raise ValueError(f"no connection {', '.join(missing)} in this level")
    syslist = [linear[m.name] if linear else m.system for m in models]
    conns = [[t, s] for s, t in pairs if (s, t) not in opened]
    connected = {t for s, t in pairs}
    free = [f"{m.name}.{i}" for m in models for i in m.inputs if f"{m.name}.{i}" not in connected]
    inplist = list(free) + [t for _, t in open_at] + [t for _, t in inject_at]
    inputs = ([label(p) for p in free] + [f"in:{label(t)}" for _, t in open_at]
              + [f"d:{label(t)}" for _, t in inject_at])
    outlist = [f"{m.name}.{o}" for m in models for o in m.outputs]
    broken_sources = list(dict.fromkeys(s for s, _ in open_at))
    outputs = [label(p) for p in outlist] + [f"out:{label(s)}" for s in broken_sources]
    outlist += broken_sources
    return ct.interconnect(syslist, connections=conns, inplist=inplist, inputs=inputs,
                           outlist=outlist, outputs=outputs, name=name, check_unused=False)


def closed_loop_inputs(models: Sequence[Model], loop) -> NDArray[np.float64]:
    """Values of the closed loop's inputs: FMU start values for unconnected inputs, 0 for the
    break and injection inputs."""
    starts = {label(f"{m.name}.{i}"): m.spec.inputs[i] for m in models for i in m.inputs}
    return np.array([starts.get(label, 0.0) for label in loop.input_labels], float)


def stack_states(models: Sequence[Model], states: Mapping[str, Sequence[float]]) -> NDArray[np.float64]:
    """Closed-loop state vector (interconnect order) from per-instance states."""
    return np.concatenate([np.asarray(states[m.name], float).reshape(-1) for m in models]
                          or [np.zeros(0)])


def split_states(models: Sequence[Model], x: Sequence[float]) -> dict[str, NDArray[np.float64]]:
    """Per-instance states from a closed-loop state vector."""
    out, k = {}, 0
    for m in models:
        n = m.system.nstates
        out[m.name] = np.asarray(x[k:k + n], float)
        k += n
    return out


def evaluate_signals(models: Sequence[Model], connections, t: float,
                     states: Mapping[str, Sequence[float]]) -> tuple[dict[str, NDArray], dict[str, NDArray]]:
    """Inputs and outputs of every instance at (t, states), connections resolved.

    Unconnected inputs hold their FMU start values. The feedthrough graph has no cycle (the
    master rejects algebraic loops), so the propagation settles in at most len(models) passes.

    Returns
    -------
    (inputs, outputs) : dict instance -> array, in each system's input/output order
    """
    pairs = _pairs(connections)
    index = {m.name: m for m in models}
    inputs = {m.name: np.array([m.spec.inputs[i] for i in m.inputs], float) for m in models}
    outputs: dict[str, NDArray] = {}
    in_pos = {m.name: {n: k for k, n in enumerate(m.inputs)} for m in models}
    out_pos = {m.name: {n: k for k, n in enumerate(m.outputs)} for m in models}
    for _ in range(len(models) + 1):
        for m in models:
            x = np.asarray(states[m.name], float)
            outputs[m.name] = np.asarray(m.system.output(t, x, inputs[m.name]), float)
        changed = False
        for s, tgt in pairs:
            si, sv = s.split(".", 1)
            ti, tv = tgt.split(".", 1)
            value = outputs[si][out_pos[si][sv]]
            k = in_pos[ti][tv]
            if inputs[ti][k] != value:
                inputs[ti][k] = value
                changed = True
        if not changed:
            break
    del index
    return inputs, outputs
