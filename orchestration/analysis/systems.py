"""Each SSMR component as a `ct.nlsys` built from the modelmath functions, and the closed loops.

One system per FMU model identifier (`Plant`, `KinematicPlant`, `Drive`, `Reference`,
`KinematicController`, `DynamicController`, `MotorController`). Names, start values, parameter
defaults and output dependencies come from the interface data the FMUs are built from
(modelmath.interfaces.INTERFACES, here as `SPECS`); the update and output functions are the
component functions of modelmath.blocks that the wrappers call, wrapped with the parameter
record built by field name (`Interface.params`). Nothing is re-derived here.
States are the wrapper's internal states (names from modelmath.blocks):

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

Continuous-time stand-ins for the sampled parts of the wrappers (the wrappers call the
`*_step` functions of modelmath.blocks, their discretisations of the same continuous law; the
systems here use the `*_rhs` functions):

- Drive: the wrapper integrates (59) exactly over a step with the voltage held
  (`blocks.drive_step`); here (59) is the ODE (`blocks.drive_rhs`), with the supply clip on u
  and the current limit as a rate that stops at +-i_max: a rate pushing |i_a| outward is
  scaled by (i_max - |i_a|) / (I_LAYER i_max), clipped to [0, 1], i.e. it fades over the last
  0.1 % of i_max. A rate that switches off exactly at i_max (the wrapper's exact step with its
  clip) makes the ODE discontinuous, and LSODA then crawls through the sliding motion along the
  limit (paper-tracking-1, motor level: 3 s of the start in 17 s, the fourth second not within
  300 s; with the layer all 8 s in 25 s).
- MotorController: discretization 0 ("zoh") makes the wrapper use the gain
  zoh_gain(step_hint) in place of L_a (`blocks.motor_gain_L`), which realises (145) exactly at
  the sample points of a zero-order-held voltage. Its continuous-time equivalent is (145) with
  L_a itself, so the continuous analysis uses L_a (`continuous_motor=True`, default);
  `sampled.py` uses the wrapper's own gain. The wrapper's filter step is exact for tau_d held.
- Plant: ROS2 with internal steps <= h_max in the wrapper (`blocks.plant_step`); the ODE here.
- Reference and KinematicController: RK4 of theta_r and of psi (substeps <= 1 ms) in the
  wrappers; the ODEs here.
- The outputs u_*_applied (Drive) and v_y (KinematicPlant) are held values of the last step in
  the wrappers (they pass the input held over the last step to the output function); here they
  are the instantaneous values (no loop uses them).

`ANALYSIS_REFERENCE` is not an FMU: the steady references (straight line, circle) of the
operating points `straight:V` and `turn:R`, with the Reference FMU's outputs, using the
reference model (64) of modelmath.reference for theta_r.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, Mapping, Sequence

import control as ct
import numpy as np
from numpy.typing import NDArray

from .composition import model_of

from modelmath import blocks as B
from modelmath import dynamic_law as dl
from modelmath import reference as rf
from modelmath.interfaces import INTERFACES, REFERENCE, Interface
from modelmath.params import (DriveParams, DynamicGains, KinematicGains, KinematicPlantParams,
                              MotorGains, PlantParams, ReferenceParams)

__all__ = ["ComponentSpec", "connection_pairs", "SPECS", "ANALYSIS_REFERENCE", "STEADY_REFERENCE_PARAMETERS", "I_LAYER",
           "component_system", "initial_state", "label", "closed_loop", "closed_loop_inputs",
           "stack_states", "split_states", "Model", "model_of", "level_models", "evaluate_signals",
           "steady_reference_system", "steady_path", "steady_heading_lag", "kinematic_signals",
           "dynamic_signals", "plant_states", "motor_gain_L", "params_record",
           "plant_params", "kinematic_plant_params", "drive_params", "reference_params",
           "kinematic_gains", "dynamic_gains", "motor_gains"]

I_LAYER = B.I_LAYER
"""Width of the continuous current limit's boundary layer, relative to i_max (modelmath.blocks)."""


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

    @classmethod
    def of(cls, interface: Interface) -> "ComponentSpec":
        """The spec of a modelmath interface (names, starts and dependencies as declared)."""
        return cls(interface.model, dict(interface.input_starts), interface.output_names,
                   dict(interface.parameter_starts), dict(interface.depends))

    @property
    def feedthrough_inputs(self) -> frozenset[str]:
        """Inputs some output depends on directly."""
        return frozenset(i for deps in self.depends.values() for i in deps)


SPECS: dict[str, ComponentSpec] = {model: ComponentSpec.of(i) for model, i in INTERFACES.items()}
"""FMU interfaces by model identifier (from modelmath.interfaces, the data the FMUs are built from)."""

ANALYSIS_REFERENCE = "SteadyReference"
"""Model name of the analysis-only steady reference (not an FMU), with the Reference outputs."""

STEADY_REFERENCE_PARAMETERS = {"v": 0.2, "radius": math.inf, "heading": 0.0, "X_r0": 0.0, "Y_r0": 0.0,
                               "x0": ReferenceParams().x0}


# ---------------------------------------------------------------------------------------------
# parameter records: FMU parameter dicts -> modelmath records, by field name

@lru_cache(maxsize=1024)
def _record(model: str, key: tuple):
    return INTERFACES[model].params(dict(key))


def params_record(model: str, params: Mapping[str, Any]):
    """The validated params record of `model` from FMU parameter values (missing ones take the
    FMU defaults), built by field name (`modelmath.interfaces.Interface.params`); cached."""
    return _record(model, tuple(sorted({**SPECS[model].parameters, **params}.items())))


def plant_params(params: Mapping[str, Any]) -> PlantParams:
    """PlantParams from Plant FMU parameters (missing ones take the FMU defaults)."""
    return params_record("Plant", params)


def kinematic_plant_params(params: Mapping[str, Any]) -> KinematicPlantParams:
    """KinematicPlantParams from KinematicPlant FMU parameters."""
    return params_record("KinematicPlant", params)


def drive_params(params: Mapping[str, Any]) -> DriveParams:
    """DriveParams from Drive FMU parameters."""
    return params_record("Drive", params)


def reference_params(params: Mapping[str, Any]) -> ReferenceParams:
    """ReferenceParams from Reference FMU parameters."""
    return params_record("Reference", params)


def kinematic_gains(params: Mapping[str, Any]) -> KinematicGains:
    """KinematicGains from KinematicController FMU parameters."""
    return params_record("KinematicController", params)


def dynamic_gains(params: Mapping[str, Any]) -> DynamicGains:
    """DynamicGains from DynamicController FMU parameters."""
    return params_record("DynamicController", params)


def motor_gains(params: Mapping[str, Any]) -> MotorGains:
    """MotorGains from MotorController FMU parameters."""
    return params_record("MotorController", params)


def motor_gain_L(params: Mapping[str, Any], continuous: bool) -> float:
    """The inductance gain of (145): L_a (continuous) or the wrapper's zoh_gain(step_hint)."""
    p = {**SPECS["MotorController"].parameters, **params}
    return B.motor_gain_L(motor_gains(params), float(p["step_hint"]), continuous)


# ---------------------------------------------------------------------------------------------
# component functions: modelmath.blocks with the record, as nlsys update/output functions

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
    """Every signal of the KinematicController's outputs at t (plus g, Omega1, f, l, psi_dot)."""
    k = kinematic_gains(params)
    y = B.kinematic_outputs(t, (psi,), u, k)
    s = dict(zip(SPECS["KinematicController"].outputs + B.KINEMATIC_EXTRAS, y))
    s["psi_dot"] = B.kinematic_rhs(t, (psi,), u, k)[0]
    return s


def dynamic_signals(u: Sequence[float], params) -> dict[str, Any]:
    """Every signal of the DynamicController's outputs (plus Y_d, l and tau_a of (131))."""
    g = dynamic_gains(params)
    y = B.dynamic_outputs(0.0, (), u, g)
    s = dict(zip(SPECS["DynamicController"].outputs + B.DYNAMIC_EXTRAS, y))
    s["tau_a"] = dl.robust_term(s["Y_d"], (s["u_tilde1"], s["u_tilde2"]), g.rho, g.eps2)
    return s


# ---------------------------------------------------------------------------------------------
# factories

def plant_states(params: Mapping[str, Any]) -> tuple[str, ...]:
    """State names of the Plant system for its `model` parameter."""
    return B.plant_states(plant_params(params))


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
        return ct.nlsys(_steady_rhs, _steady_out, states=B.REFERENCE_STATES, inputs=(),
                        outputs=REFERENCE.output_names, params=full, name=name)
    if model not in SPECS:
        raise ValueError(f"unknown model {model!r}; valid: {', '.join(SPECS)}")
    spec = SPECS[model]
    full = {**spec.parameters, **(params or {})}
    unknown = sorted(set(full) - set(spec.parameters))
    if unknown:
        raise ValueError(f"{name}: unknown parameter(s) {', '.join(unknown)} for {model}")
    record = params_record(model, full)
    io = dict(inputs=tuple(spec.inputs), outputs=spec.outputs, params=full, name=name)
    gain = None if continuous_motor else motor_gain_L(full, False)
    blk = B.block(model, record, limits=limits, gain_L=gain)
    n = len(spec.outputs)

    def rhs(t, x, u, params):
        return np.array(blk.rhs(t, x, u))

    def out(t, x, u, params):
        return np.array(blk.outputs(t, x, u)[:n])
    rhs.__name__, out.__name__ = f"{model}.rhs", f"{model}.outputs"
    return ct.nlsys(rhs if blk.rhs is not None else None, out, states=blk.states or None, **io)


def steady_reference_system(name: str = "reference", **params: float) -> ct.NonlinearIOSystem:
    """The analysis-only steady reference (straight line or circle), see `steady_path`."""
    return component_system(ANALYSIS_REFERENCE, name, params)


def initial_state(model: str, params: Mapping[str, Any], t0: float = 0.0) -> NDArray[np.float64]:
    """The state the wrapper starts from at time t0 (the motor's filter excepted: it starts at
    the first tau_d input, which `evaluate_signals` can supply; zeros here)."""
    if model == ANALYSIS_REFERENCE:
        p = {**STEADY_REFERENCE_PARAMETERS, **params}
        _, _, xd, yd, _, _ = steady_path(t0, p)
        return np.array([math.atan2(yd, xd) + steady_heading_lag(p)], float)
    if model not in SPECS:
        return np.zeros(0)
    start = {**SPECS[model].parameters, **params}
    return np.array(B.initial_state(model, start, params_record(model, start), t0), float)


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
            return ComponentSpec(ANALYSIS_REFERENCE, {}, REFERENCE.output_names, STEADY_REFERENCE_PARAMETERS)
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


def level_models(system, info: Mapping[str, Any], *, continuous_motor: bool = True, limits: bool = True,
                 replace: Mapping[str, tuple[str, Mapping[str, Any]]] | None = None) -> list[Model]:
    """The analysis models of a resolved scenario (`build_system`'s System and info).

    Parameters
    ----------
    system : orchestration.engine.system.System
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


def connection_pairs(connections) -> list[tuple[str, str]]:
    """(source, target) port pairs of Connection objects or of (source, target) tuples."""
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
        ``"instance.variable"`` pairs, source first (orchestration.engine.system.Connection).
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
    pairs = connection_pairs(connections)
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
    pairs = connection_pairs(connections)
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
