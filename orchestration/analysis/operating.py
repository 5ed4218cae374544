"""Operating points of a level and their linearizations.

Kinds (the `--at` argument of ``ssmr-cosim analyze``):

``standstill[@T]``
    The end state of a regulation: q at the set-point up to the oscillator circle, z = z_d with
    ||z_d|| = delta_d(T), w = 0, at rest. psi is fixed at the scenario's phi (every psi is an
    equilibrium: the set is a circle, docs/paper-notes.md). Found with `ct.find_operating_point`.
``straight:V[@T]`` / ``turn:R[,V][@T]``
    Steady motion along an analysis-only reference (systems.ANALYSIS_REFERENCE): a straight line
    at V m/s (default 0.2), or a circle of signed radius R m (R > 0 turns left) at V m/s. The
    closed loop has no equilibrium in the world frame there, but it has a relative equilibrium
    (the error coordinates w, z, u~, tau~ are constant while the pose translates or rotates
    about the circle's centre with the reference); `ct.find_operating_point` finds it on the
    closed loop with that rigid motion subtracted from the pose rates. The oscillator sits at a
    stable root of psi_dot = 0 (e.g. z_d = (0, -delta_d) on a straight line: the robot trails the
    reference by delta_d, the delay the paper observes).
``reference:T``
    A point on the scenario's own (time-varying) reference at time T: q~ from z = z_d at the
    quasi-steady oscillator phase, the robot at the desired velocity, the torque at the demand.
    Not an equilibrium (the reference accelerates); an explicit point on a trajectory.
``csv:FILE@T``
    The state of a recorded co-simulation (columns ``plant.X``, ``kinematic.z_d1``, ...) at
    the row nearest T. The CSV must come from the same level.
``start``
    The scenario's initial pose and oscillator phase at t = 0, the robot already moving at the
    velocity the kinematic law demands (u~ = 0, tau~ = 0): a proxy of the first instants of the
    transient, where l is largest (`rest`: the same at zero velocity, the wrapper's initial
    state, dominated by the steep friction smooth sign at v = 0).

T defaults to the scenario's stop time (delta_d(T) is then eps1 to within 1e-5 for the shipped
scenarios). The time-varying laws are linearized with t frozen at T: A = df/dx(T, x*, u*).

Linearization: `linearize` uses central differences with steps 1e-6 max(1, |x_j|) by default
(`method="central"`); `method="ct"` is `ct.linearize`, i.e. forward differences with the fixed
step 1e-6 (python-control 0.10.2), which is not scaled to the variable. Both are compared with
the analytic velocity Jacobians of modelmath.dynamics in the tests.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import control as ct
import numpy as np
import pandas as pd
from numpy.typing import NDArray

from modelmath import kinematic_law as kl
from modelmath import transform as tr

from . import systems as S

__all__ = ["OperatingPoint", "parse_at", "check_at", "reachable_speed", "icr_mismatch_effect",
           "operating_point", "standstill_point", "steady_point",
           "reference_point", "csv_point", "start_point", "linearize", "linear_components",
           "linear_closed_loop", "oscillator_phase", "with_states"]


@dataclass
class OperatingPoint:
    """A state of a level at a frozen time t, with every signal evaluated.

    Attributes
    ----------
    name : str
        The `--at` text that produced it (e.g. ``"turn:0.5"``).
    kind : str
        standstill, straight, turn, reference, csv or start.
    t : float
        Time at which the time-varying laws are frozen [s].
    models : list of systems.Model
        The instances (with the steady reference substituted for straight/turn).
    connections : tuple of (source, target)
    states, inputs, outputs : dict instance -> array
        In each system's state/input/output order.
    notes : dict
        Derived quantities: delta_d, psi, w, l, g, Omega1, lambda_min(M2), ||Y_d||, the ICR
        mismatch v_y + x0 omega, the residual of the equilibrium conditions.
    """

    name: str
    kind: str
    t: float
    models: list
    connections: tuple
    states: dict
    inputs: dict = field(default_factory=dict)
    outputs: dict = field(default_factory=dict)
    notes: dict = field(default_factory=dict)

    def signal(self, port: str) -> float:
        """Value of ``"instance.variable"`` (an output, else an input) at the point."""
        inst, var = port.split(".", 1)
        m = next(m for m in self.models if m.name == inst)
        if var in m.outputs:
            return float(self.outputs[inst][m.outputs.index(var)])
        if var in m.inputs:
            return float(self.inputs[inst][m.inputs.index(var)])
        return float(self.states[inst][m.states.index(var)])

    @property
    def x(self) -> NDArray[np.float64]:
        """Closed-loop state vector (interconnect order)."""
        return S.stack_states(self.models, self.states)

    def model(self, name: str):
        return next(m for m in self.models if m.name == name)

    def refresh(self) -> "OperatingPoint":
        """Re-evaluate inputs, outputs and notes from the states."""
        self.inputs, self.outputs = S.evaluate_signals(self.models, self.connections, self.t, self.states)
        self.notes.update(_notes(self))
        return self


def _number(text: str, what: str, whole: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"--at {whole!r}: {what} {text.strip()!r} is not a number") from None
    if not math.isfinite(value):
        raise ValueError(f"--at {whole!r}: {what} must be a finite number, found {text.strip()!r}")
    return value


def _time(text: str, whole: str) -> float:
    t = _number(text, "the time T", whole)
    if t < 0:
        raise ValueError(f"--at {whole!r}: the time T = {t:g} s is negative; expected T >= 0 s")
    return t


def parse_at(text: str) -> tuple[str, dict[str, Any]]:
    """Parse an `--at` value into (kind, arguments).

    Numbers must be finite and times >= 0; `check_at` adds the checks that need the system.

    >>> parse_at("turn:0.5,0.1@30")
    ('turn', {'radius': 0.5, 'v': 0.1, 't': 30.0})

    Raises
    ------
    ValueError
        Naming the `--at` text and what is wrong.
    """
    whole = text
    text = text.strip()
    kind, _, rest = text.partition(":")
    args: dict[str, Any] = {}
    if kind == "csv":
        path, at, t = rest.rpartition("@")
        if not at or not path:
            raise ValueError(f"--at {text!r}: expected csv:FILE@T")
        return "csv", {"path": path, "t": _time(t, whole)}
    if "@" in kind:
        kind, _, t = kind.partition("@")
        args["t"] = _time(t, whole)
    if "@" in rest:
        rest, _, t = rest.partition("@")
        args["t"] = _time(t, whole)
    values = [_number(v, "the value", whole) for v in rest.split(",") if v.strip()] if rest else []
    if kind == "straight":
        args["v"] = values[0] if values else 0.2
    elif kind == "turn":
        if not values:
            raise ValueError(f"--at {text!r}: expected turn:R[,V], R the signed radius [m]")
        args["radius"] = values[0]
        args["v"] = values[1] if len(values) > 1 else 0.2
    elif kind == "reference":
        if values:
            if values[0] < 0:
                raise ValueError(f"--at {text!r}: the time T = {values[0]:g} s is negative; expected T >= 0 s")
            args["t"] = values[0]
    elif kind in ("standstill", "start", "rest", "auto"):
        pass
    else:
        raise ValueError(f"--at {text!r}: unknown operating point; use standstill, straight:V, "
                         "turn:R[,V], reference:T, csv:FILE@T or start")
    return kind, args


def reachable_speed(system, info) -> tuple[float, str]:
    """The largest wheel rim speed the drive can reach [m/s], and what limits it.

    The free-running wheel speed of (59) at the supply limit, u_max / (2 k_e n), times the wheel radius r;
    the drive of the system's Drive instance, else Table 1's (the robot has that drive at every level).
    """
    drive = next((i for i in system.instances if S.model_of(i, info) == "Drive"), None)
    dp = S.drive_params(dict(drive.parameters) if drive is not None else {})
    plant = next((i for i in system.instances if S.model_of(i, info) == "Plant"), None)
    pp = S.plant_params(dict(plant.parameters) if plant is not None else {})
    from modelmath import drive as drv
    speed = pp.r * drv.free_running_speed(dp.u_max, dp)
    return speed, f"the {dp.u_max:g} V drive (free-running wheel speed x r = {speed:.3g} m/s)"


def check_at(text: str, system, info) -> None:
    """Refuse an `--at` point outside the analysis' domain or beyond the actuator limits.

    ``turn:R``: |R| must exceed |x0| (the ICR offset; asin(x0 / R) of the analysis reference);
    ``straight:V`` and ``turn:R,V``: the wheels' rim speed |V| (1 + c / |R|) must be within
    `reachable_speed`; ``csv:FILE@T``: the file must exist and be a readable result with a ``time`` column.

    Raises
    ------
    ValueError
        Naming the point, the limit and the value.
    """
    kind, args = parse_at(text)
    if kind not in ("straight", "turn", "csv"):
        return
    if kind == "csv":
        from ..compare import read_csv_result
        path = Path(args["path"])
        if not path.is_file():
            raise ValueError(f"--at {text!r}: the CSV {path} does not exist")
        try:
            read_csv_result(path)
        except Exception as exc:
            raise ValueError(f"--at {text!r}: {exc}") from None
        return
    kin = next((i for i in system.instances if S.model_of(i, info) == "KinematicController"), None)
    x0 = float(kin.parameters.get("x0", -0.015)) if kin is not None else -0.015
    plant = next((i for i in system.instances if S.model_of(i, info) == "Plant"), None)
    c = S.plant_params(dict(plant.parameters) if plant is not None else {}).c
    v = args["v"]
    radius = args.get("radius", math.inf)
    if kind == "turn" and not abs(radius) > abs(x0):
        raise ValueError(f"--at {text!r}: the radius R = {radius:g} m must exceed |x0| = {abs(x0):g} m in "
                         "magnitude (a circle about a point inside the ICR offset has no steady motion)")
    rim = abs(v) * (1.0 + (c / abs(radius) if math.isfinite(radius) else 0.0))
    limit, what = reachable_speed(system, info)
    if rim > limit:
        raise ValueError(f"--at {text!r}: the wheels would need {rim:.3g} m/s, beyond {what}; "
                         f"choose |V| <= {limit / (rim / abs(v)):.3g} m/s")


# ---------------------------------------------------------------------------------------------

def _instance(models, model_id: str):
    return next((m for m in models if m.model == model_id), None)


def _kin_model(models):
    return _instance(models, "KinematicController")


def _plant_model(models):
    return _instance(models, "Plant") or _instance(models, "KinematicPlant")


def _ref_model(models):
    return _instance(models, "Reference") or _instance(models, S.ANALYSIS_REFERENCE)


def _notes(op: OperatingPoint) -> dict[str, float]:
    notes: dict[str, float] = {}
    kin = _kin_model(op.models)
    if kin is not None:
        s = S.kinematic_signals(op.t, op.states[kin.name][0], op.inputs[kin.name], kin.params)
        notes.update({k: float(s[k]) for k in ("delta_d", "w", "z1", "z2", "l", "g", "Omega1", "f",
                                               "psi_dot")})
        notes["psi"] = float(op.states[kin.name][0])
        notes["z_tilde"] = math.hypot(s["z_d1"] - s["z1"], s["z_d2"] - s["z2"])
        k = S.kinematic_gains(kin.params)
        notes["w_gain"] = k.k1 / s["delta_d"]           # |d u_a / d w| through g J z_d
    dyn_ = _instance(op.models, "DynamicController")
    if dyn_ is not None:
        s = S.dynamic_signals(op.inputs[dyn_.name], dyn_.params)
        g = S.dynamic_gains(dyn_.params)
        Y = np.array(s["Y_d"])
        l = s["l"]
        plant = _instance(op.models, "Plant")
        pp = S.plant_params(plant.params) if plant is not None else None
        m, I = (pp.m, pp.I) if pp else (g.m0, g.I0)
        T = np.array([[l, 1.0], [1.0, 0.0]])
        M2 = T.T @ np.diag([m, I + m * g.x0 ** 2]) @ T
        notes["lambda_min_M2"] = float(np.linalg.eigvalsh(M2)[0])
        notes["Y_d_norm"] = float(np.linalg.norm(Y))
        notes["robust_gain"] = float(g.rho ** 2 * np.linalg.norm(Y, 2) ** 2 / g.eps2)
        notes["k3_over_lambda_min"] = g.k3 / notes["lambda_min_M2"]
        notes["u_tilde1"], notes["u_tilde2"] = float(s["u_tilde1"]), float(s["u_tilde2"])
    plant = _instance(op.models, "Plant")
    if plant is not None:
        pp = S.plant_params(plant.params)
        y = dict(zip(plant.outputs, op.outputs[plant.name]))
        x0 = S.kinematic_gains(kin.params).x0 if kin is not None else pp.x_icr0
        notes["icr_mismatch"] = float(y["v_y"] + x0 * y["omega"])
        notes["v_x"], notes["omega"], notes["v_y"] = float(y["v_x"]), float(y["omega"]), float(y["v_y"])
    return notes


def with_states(models, connections, t, states, name, kind, **notes) -> OperatingPoint:
    """An OperatingPoint of `models` at time t with the given per-instance states (`notes` go to .notes)."""
    op = OperatingPoint(name, kind, float(t), list(models), tuple(S.connection_pairs(connections)),
                        {k: np.asarray(v, float) for k, v in states.items()})
    op.notes.update(notes)
    return op.refresh()


def _settle_motor_filter(op: OperatingPoint) -> None:
    """x_f = tau_d input (the filtered derivative of a constant demand is zero)."""
    motor = _instance(op.models, "MotorController")
    if motor is None:
        return
    for _ in range(3):
        op.refresh()
        op.states[motor.name] = np.array(op.inputs[motor.name][:2], float)
    op.refresh()


def oscillator_phase(t: float, kin_params, v_r: float, omega_r: float, guess: float | None = None) -> float:
    """A stable root of psi_dot = f(z_d(psi)) / delta_d^2 = 0 with w = 0, z = z_d (quasi-steady).

    f of (92) with z1 = delta cos psi, z2 = delta sin psi: to first order in delta the roots are
    tan psi = v_r / omega_r; the stable one (d psi_dot / d psi < 0) is atan2(-v_r, -omega_r).
    At rest every psi is a root; `guess` (or 0) is returned.
    """
    from scipy.optimize import brentq
    k = S.kinematic_gains(kin_params)
    if math.hypot(v_r, omega_r) < 1e-12:
        return float(guess if guess is not None else k.phi)
    d = kl.delta_d(t, k)[0]

    def rate(psi):
        return tr.drift_f(d * math.cos(psi), d * math.sin(psi), v_r, omega_r, k.x0)

    psi0 = math.atan2(-v_r, -omega_r)
    lo, hi = psi0 - 1.0, psi0 + 1.0
    if rate(lo) * rate(hi) < 0:
        return brentq(rate, lo, hi, xtol=1e-14)
    return psi0


def _error_pose(q_r: Sequence[float], z1: float, z2: float, x0: float) -> tuple[float, float, float]:
    """Pose q with theta~ = z1, z2 given and w = 0 of (88): l = x0 z1 + z1 z2 / 2."""
    theta = q_r[2] + z1
    l = x0 * z1 + 0.5 * z1 * z2
    c, s = math.cos(theta), math.sin(theta)
    return (q_r[0] + z2 * c + l * s, q_r[1] + z2 * s - l * c, theta)


def _explicit_tracking_state(models, connections, t, psi=None, ref_state=None) -> dict[str, NDArray]:
    """States with z = z_d(psi), w = 0, the robot at the desired velocity, tau = tau_d.

    psi defaults to the quasi-steady phase (`oscillator_phase`); the reference state to the
    steady value (steady reference) or the FMU's initial heading; `ref_state` overrides it.
    """
    states = {m.name: S.initial_state(m.model, m.params, t) for m in models}
    ref, kin, plant = _ref_model(models), _kin_model(models), _plant_model(models)
    if ref is not None and ref_state is not None:
        states[ref.name] = np.asarray(ref_state, float)
    ins, outs = S.evaluate_signals(models, connections, t, states)
    r = dict(zip(ref.outputs, outs[ref.name])) if ref is not None else {
        "X_r": 0.0, "Y_r": 0.0, "theta_r": 0.0, "v_r": 0.0, "omega_r": 0.0}
    k = S.kinematic_gains(kin.params)
    if psi is None:
        psi = oscillator_phase(t, kin.params, r["v_r"], r["omega_r"])
    states[kin.name] = np.array([psi])
    d = kl.delta_d(t, k)[0]
    x = states[plant.name]
    x[:3] = _error_pose((r["X_r"], r["Y_r"], r["theta_r"]), d * math.cos(psi), d * math.sin(psi), k.x0)
    for _ in range(4):   # the robot at the desired velocity eta_d = T u_d + Pi (u~ = 0)
        ins, outs = S.evaluate_signals(models, connections, t, states)
        ks = dict(zip(kin.outputs, outs[kin.name]))
        if plant.model == "Plant":
            x[3] = ks["v_d"]
            x[-1] = ks["omega_d"]
            if len(x) == 6:
                x[4] = -k.x0 * ks["omega_d"]
    if plant.model == "Plant" and len(states[plant.name]) == 6:
        states[plant.name] = trim_plant(plant, states[plant.name], t)[0]
    drive, dyn_ = _instance(models, "Drive"), _instance(models, "DynamicController")
    if drive is not None and dyn_ is not None:
        ins, outs = S.evaluate_signals(models, connections, t, states)
        dd = dict(zip(dyn_.outputs, outs[dyn_.name]))
        p = S.drive_params(drive.params)
        states[drive.name] = np.array([dd["tau_d_L"], dd["tau_d_R"]]) / (2.0 * p.k_i * p.n)
    return states


def trim_plant(plant, x, t: float = 0.0) -> tuple[NDArray, NDArray]:
    """`ct.find_operating_point` on the Plant alone: pose, v_x and omega held, the torques and
    (free body) v_y free, velocity derivatives zero. Returns (state, torques)."""
    x = np.asarray(x, float).copy()
    nx = len(x)
    vel = list(range(3, nx))
    y0 = np.asarray(plant.system.output(t, x, np.zeros(2)), float)
    iy = [plant.outputs.index("v_x"), plant.outputs.index("omega")]
    res = ct.find_operating_point(plant.system, x, np.zeros(2), y0=y0, iy=iy, ix=[0, 1, 2], idx=vel, t=t,
                                  return_result=True)
    if res.states is None:
        return x, np.zeros(2)
    return np.asarray(res.states, float), np.asarray(res.inputs, float)


def _rigid_motion(models, ref_params, t):
    """Pose rates of the rigid motion the reference makes at t (straight: translation; circle:
    rotation about its centre), as a function of the closed-loop state."""
    p = {**S.STEADY_REFERENCE_PARAMETERS, **ref_params}
    v, R, h0 = p["v"], p["radius"], p["heading"]
    plant = _plant_model(models)
    offset, k = 0, None
    for m in models:
        if m.name == plant.name:
            k = offset
        offset += m.system.nstates
    n = offset

    if not math.isfinite(R):
        vel = (v * math.cos(h0), v * math.sin(h0))

        def motion(x):
            out = np.zeros(n)
            out[k], out[k + 1] = vel
            return out
        return motion, 0.0
    om = v / R
    cx, cy = p["X_r0"] - R * math.sin(h0), p["Y_r0"] + R * math.cos(h0)

    def motion(x):
        out = np.zeros(n)
        out[k] = -om * (x[k + 1] - cy)
        out[k + 1] = om * (x[k] - cx)
        out[k + 2] = om
        return out
    return motion, om


def _find(models, connections, t, x_guess, fixed: Sequence[int], motion, name: str):
    """`ct.find_operating_point` on the closed loop minus the rigid motion, states `fixed` held."""
    loop = S.closed_loop(models, connections)
    u = S.closed_loop_inputs(models, loop)

    def rhs(tt, x, uu, params):
        return loop.dynamics(tt, x, uu) - motion(x)

    search = ct.nlsys(rhs, None, states=loop.nstates, inputs=loop.ninputs, outputs=0,
                      name="operating_point_search")
    free = [i for i in range(loop.nstates) if i not in fixed]
    res = ct.find_operating_point(search, x_guess, u, t=t, iu=list(range(loop.ninputs)),
                                  ix=list(fixed), idx=free, return_result=True,
                                  root_kwargs={"tol": 1e-13})
    xs = res.states if res.states is not None else res.result.x
    x = np.array(x_guess, float)
    x[free] = np.asarray(res.result.x[:len(free)] if res.states is None else np.asarray(xs)[free])
    residual = float(np.max(np.abs(rhs(t, x, u, None)[free]))) if free else 0.0
    return x, residual, residual < 1e-8


def _residual(models, connections, t, x, fixed, motion) -> float:
    loop = S.closed_loop(models, connections)
    u = S.closed_loop_inputs(models, loop)
    free = [i for i in range(loop.nstates) if i not in fixed]
    return float(np.max(np.abs((loop.dynamics(t, x, u) - motion(x))[free]))) if free else 0.0


def _state_index(models, inst: str, state: str) -> int:
    k = 0
    for m in models:
        if m.name == inst:
            return k + m.states.index(state)
        k += m.system.nstates
    raise KeyError(f"{inst}.{state}")


def standstill_point(system, info, t: float | None = None, psi: float | None = None,
                     continuous_motor: bool = True, limits: bool = True) -> OperatingPoint:
    """Rest at the set-point on the oscillator circle (see the module docstring)."""
    models = S.level_models(system, info, continuous_motor=continuous_motor, limits=limits)
    t = float(system.stop_time if t is None else t)
    kin = _kin_model(models)
    if kin is None:
        raise ValueError("standstill needs the kinematic controller")
    ref = _ref_model(models)
    if ref is not None and int(ref.params.get("kind", 0)) != 0:
        raise ValueError("standstill is the end state of a regulation (reference kind 0); "
                         "use reference:T, straight:V or turn:R for a tracking scenario")
    psi = float(S.kinematic_gains(kin.params).phi if psi is None else psi)
    states = _explicit_tracking_state(models, system.connections, t, psi)
    op = with_states(models, system.connections, t, states, f"standstill@{t:g}", "standstill")
    _settle_motor_filter(op)
    fixed = [_state_index(models, kin.name, "psi")]
    if ref is not None:
        fixed.append(_state_index(models, ref.name, "theta_r"))
    x, residual, ok = _find(models, system.connections, t, op.x, fixed, lambda x: 0.0 * x, "standstill")
    op.states = S.split_states(models, x)
    op.notes.update(residual=residual, found=ok)
    return op.refresh()


def steady_point(system, info, v: float = 0.2, radius: float = math.inf, t: float | None = None,
                 continuous_motor: bool = True, limits: bool = True) -> OperatingPoint:
    """Relative equilibrium on a straight line or a circle (see the module docstring)."""
    ref_inst = next((m.name for m in S.level_models(system, info) if m.model == "Reference"), "reference")
    kin_inst = next(i for i in system.instances if S.model_of(i, info) == "KinematicController")
    x0 = float(kin_inst.parameters.get("x0", S.SPECS["KinematicController"].parameters["x0"]))
    ref_params = {"v": v, "radius": radius, "heading": 0.0, "X_r0": 0.0, "Y_r0": 0.0, "x0": x0}
    models = S.level_models(system, info, continuous_motor=continuous_motor, limits=limits,
                            replace={ref_inst: (S.ANALYSIS_REFERENCE, ref_params)})
    t = float(system.stop_time if t is None else t)
    kind = "straight" if not math.isfinite(radius) else "turn"
    name = f"straight:{v:g}@{t:g}" if kind == "straight" else f"turn:{radius:g},{v:g}@{t:g}"
    states = _explicit_tracking_state(models, system.connections, t)
    op = with_states(models, system.connections, t, states, name, kind)
    _settle_motor_filter(op)
    motion, _ = _rigid_motion(models, ref_params, t)
    fixed = [_state_index(models, ref_inst, "theta_r")]
    x, residual, ok = _find(models, system.connections, t, op.x, fixed, motion, name)
    guess_residual = _residual(models, system.connections, t, op.x, fixed, motion)
    if ok or residual < guess_residual:
        op.states = S.split_states(models, x)
    else:
        residual = guess_residual   # keep the explicit point (robot at eta_d, plant trimmed)
    op.notes.update(residual=residual, found=ok, v_ref=v, radius=radius)
    return op.refresh()


def reference_point(system, info, t: float, continuous_motor: bool = True, limits: bool = True) -> OperatingPoint:
    """Quasi-steady point on the scenario's own reference at t (explicit, not an equilibrium)."""
    from modelmath import reference as rf
    from modelmath.integrate import rk4, substeps_for
    models = S.level_models(system, info, continuous_motor=continuous_motor, limits=limits)
    ref = _ref_model(models)
    t = float(t)
    ref_state = None
    if ref is not None and ref.model == "Reference" and int(ref.params.get("kind", 1)) != 0 and t > 0:
        # theta_r(t) of (64), integrated from theta_r(0) as the FMU does (RK4, <= 1 ms)
        p = ref.params
        th = [rf.initial_heading(int(p["kind"]), 0.0)]
        ref_state = rk4(rf.theta_r_rate, 0.0, th, int(p["kind"]), t, p["x0"], substeps_for(t, 1e-3))
    states = _explicit_tracking_state(models, system.connections, t, ref_state=ref_state)
    op = with_states(models, system.connections, t, states, f"reference:{t:g}", "reference")
    _settle_motor_filter(op)
    return op


def start_point(system, info, t: float = 0.0, moving: bool = True,
                continuous_motor: bool = True, limits: bool = True) -> OperatingPoint:
    """The scenario's initial pose and oscillator phase at time t (default 0).

    With `moving` (default) the robot already has the velocity the kinematic law demands there
    (u~ = 0) and the drive the torque the dynamic law demands (tau~ = 0): a proxy of the first
    instants of the transient, where l (hence M2 and B2) and the friction regressor are largest.
    Without it the robot is at rest (the wrapper's initial state), where the linearization is
    dominated by the steep smooth sign of the friction at zero velocity.
    """
    models = S.level_models(system, info, continuous_motor=continuous_motor, limits=limits)
    states = {m.name: S.initial_state(m.model, m.params, 0.0) for m in models}
    op = with_states(models, system.connections, t, states, "start" if moving else "rest", "start")
    if moving:
        kin, plant = _kin_model(models), _plant_model(models)
        if kin is not None and plant is not None and plant.model == "Plant":
            k = S.kinematic_gains(kin.params)
            for _ in range(4):
                op.refresh()
                ks = dict(zip(kin.outputs, op.outputs[kin.name]))
                x = op.states[plant.name]
                x[3], x[-1] = ks["v_d"], ks["omega_d"]
                if len(x) == 6:
                    x[4] = -k.x0 * ks["omega_d"]
            drive, dyn_ = _instance(models, "Drive"), _instance(models, "DynamicController")
            if drive is not None and dyn_ is not None:
                op.refresh()
                dd = dict(zip(dyn_.outputs, op.outputs[dyn_.name]))
                p = S.drive_params(drive.params)
                op.states[drive.name] = np.array([dd["tau_d_L"], dd["tau_d_R"]]) / (2.0 * p.k_i * p.n)
    _settle_motor_filter(op)
    return op


def csv_point(system, info, source: str | Path | pd.DataFrame, t: float,
              continuous_motor: bool = True, limits: bool = True) -> OperatingPoint:
    """The recorded state at the row of `source` nearest t (see the module docstring)."""
    frame = pd.read_csv(source) if not isinstance(source, pd.DataFrame) else source
    models = S.level_models(system, info, continuous_motor=continuous_motor, limits=limits)
    row = frame.iloc[int(np.argmin(np.abs(frame["time"].to_numpy() - t)))]
    t_row = float(row["time"])
    pairs = S.connection_pairs(system.connections)

    def col(port):
        if port not in row.index:
            raise ValueError(f"CSV has no column {port!r}; it must be a run of this level with all outputs")
        return float(row[port])

    states = {}
    for m in models:
        if m.model in ("Plant", "KinematicPlant"):
            states[m.name] = np.array([col(f"{m.name}.{s}") for s in m.states])
        elif m.model == "Drive":
            states[m.name] = np.array([col(f"{m.name}.i_L"), col(f"{m.name}.i_R")])
        elif m.model == "Reference":
            states[m.name] = np.array([col(f"{m.name}.theta_r")])
        elif m.model == "KinematicController":
            states[m.name] = np.array([math.atan2(col(f"{m.name}.z_d2"), col(f"{m.name}.z_d1"))])
        elif m.model == "MotorController":
            tf = S.motor_gains(m.params).tau_f
            xs = []
            for side in ("L", "R"):
                src = next(s for s, tgt in pairs if tgt == f"{m.name}.tau_d_{side}")
                xs.append(col(src) - tf * col(f"{m.name}.tau_d_dot_{side}"))
            states[m.name] = np.array(xs)
        else:
            states[m.name] = np.zeros(m.system.nstates)
    name = f"csv:{Path(str(source)).name if not isinstance(source, pd.DataFrame) else 'frame'}@{t_row:g}"
    return with_states(models, system.connections, t_row, states, name, "csv")


def operating_point(system, info, at: str = "auto", *, continuous_motor: bool = True,
                    limits: bool = True) -> OperatingPoint:
    """The operating point named by an `--at` text (see the module docstring).

    `limits=False` linearizes the laws without their clips (see systems.component_system).

    ``"auto"``: standstill for a regulation (reference kind 0), else ``reference:T`` with T the
    paper's settling time (or the stop time).
    """
    kind, args = parse_at(at)
    if kind == "auto":
        ref = next((i for i in system.instances if S.model_of(i, info) == "Reference"), None)
        kind_ref = int(ref.parameters.get("kind", 1)) if ref is not None else 0
        if kind_ref == 0:
            kind = "standstill"
        else:
            kind = "reference"
            args = {"t": float((info.get("paper") or {}).get("settling_time", system.stop_time))}
    kw = dict(continuous_motor=continuous_motor, limits=limits)
    if kind == "standstill":
        return standstill_point(system, info, args.get("t"), **kw)
    if kind == "straight":
        return steady_point(system, info, args["v"], math.inf, args.get("t"), **kw)
    if kind == "turn":
        return steady_point(system, info, args["v"], args["radius"], args.get("t"), **kw)
    if kind == "reference":
        return reference_point(system, info, args.get("t", system.stop_time), **kw)
    if kind == "csv":
        return csv_point(system, info, args["path"], args["t"], **kw)
    if kind == "rest":
        return start_point(system, info, moving=False, **kw)
    return start_point(system, info, args.get("t", 0.0), **kw)


# ---------------------------------------------------------------------------------------------
# linearization

def linearize(sys, x, u, t: float = 0.0, method: str = "central", rel_step: float = 1e-6) -> ct.StateSpace:
    """Linearize an I/O system at (t, x, u), names copied.

    method ``"central"``: central differences with steps rel_step max(1, |v|) per variable;
    ``"ct"``: `ct.linearize` (forward differences, fixed step 1e-6).
    """
    x = np.asarray(x, float).reshape(-1)
    u = np.asarray(u, float).reshape(-1)
    names = dict(states=list(sys.state_labels), inputs=list(sys.input_labels),
                 outputs=list(sys.output_labels), name=sys.name)
    nx, nu = x.size, u.size
    if method == "ct":
        if nx == 1 and nu == 0:   # python-control 0.10.2 cannot build an (1 x 0) B matrix
            raise ValueError("ct.linearize cannot represent a 1-state system without inputs")
        lin = ct.linearize(sys, x, u, t=t)
        return ct.ss(lin.A, lin.B, lin.C, lin.D, **names)

    def f(xx, uu):
        return np.asarray(sys.dynamics(t, xx, uu), float).reshape(-1) if nx else np.zeros(0)

    def g(xx, uu):
        return np.asarray(sys.output(t, xx, uu), float).reshape(-1)

    ny = g(x, u).size
    A, B = np.zeros((nx, nx)), np.zeros((nx, nu))
    C, D = np.zeros((ny, nx)), np.zeros((ny, nu))
    for j in range(nx):
        h = rel_step * max(1.0, abs(x[j]))
        dx = np.zeros(nx)
        dx[j] = h
        A[:, j] = (f(x + dx, u) - f(x - dx, u)) / (2 * h)
        C[:, j] = (g(x + dx, u) - g(x - dx, u)) / (2 * h)
    for j in range(nu):
        h = rel_step * max(1.0, abs(u[j]))
        du = np.zeros(nu)
        du[j] = h
        if nx:
            B[:, j] = (f(x, u + du) - f(x, u - du)) / (2 * h)
        D[:, j] = (g(x, u + du) - g(x, u - du)) / (2 * h)
    if nx == 1 and nu == 0:
        # python-control 0.10.2 turns an (1 x 0) B matrix into (0 x 0) and rejects it: give the
        # system an unused input "_pad" (never connected: systems.closed_loop leaves it at 0)
        B, D = np.zeros((1, 1)), np.zeros((ny, 1))
        names["inputs"] = ["_pad"]
    return ct.ss(A, B, C, D, **names)


def linear_components(op: OperatingPoint, method: str = "central") -> dict[str, ct.StateSpace]:
    """Each instance linearized at the point (its own inputs from the connections)."""
    return {m.name: linearize(m.system, op.states[m.name], op.inputs[m.name], op.t, method)
            for m in op.models}


def linear_closed_loop(op: OperatingPoint, *, open_at=(), inject_at=(), method: str = "central",
                       components: Mapping[str, ct.StateSpace] | None = None):
    """LTI closed loop (or broken loop) at the point: `systems.closed_loop` of the linearized
    components. Inputs and outputs are deviations from the point."""
    lin = dict(components) if components is not None else linear_components(op, method)
    return S.closed_loop(op.models, op.connections, open_at=open_at, inject_at=inject_at,
                         linear=lin, name=f"lin_{op.kind}")


def icr_mismatch_effect(op: OperatingPoint) -> dict[str, float]:
    """What the ICR mismatch of a free-body plant does to the kinematic loop at `op`.

    With a free body, X_dot sin(theta) - Y_dot cos(theta) = -v_y instead of x0 omega, so l of
    (95) and w of (88) see d = v_y + x0 omega: l_dot gets -d and w_dot gets -2 d, a disturbance
    outside the design (73). (121) then settles near w_ss = -2 d / k1, and the oscillator can only
    stop turning (psi_dot = g + w Omega1 = 0 with g = (k1 w + f) / delta_d^2) if the drift f of
    (92) can cancel k1 w: |f| <= 2 delta_d |eta_r| for ||z|| = delta_d, so it needs
    |d| <~ delta_d |eta_r|. Once delta_d(t) falls below delta_crit = |d| / |eta_r| there is no
    relative equilibrium: psi keeps turning at ~k1 |w| / delta_d^2 and the gains of (99),
    k1 / delta_d on w through g J z_d, keep growing.

    Returns
    -------
    dict
        d, w_disturbance (= -2 d), w_ss_estimate, w (at the point), delta_d, eta_r (|(v_r,
        omega_r)|), delta_crit, equilibrium_possible, t_crit (when delta_d(t) = delta_crit), w_gain
        (k1 / delta_d), g_gain (k1 / delta_d^2), psi_dot (at the point), psi_dot_estimate
        (k1 |w_ss| / delta_d^2 when no equilibrium).
    """
    kin = _kin_model(op.models)
    ref = _ref_model(op.models)
    k = S.kinematic_gains(kin.params)
    n = op.notes
    d = float(n.get("icr_mismatch", 0.0))
    r = dict(zip(ref.outputs, op.outputs[ref.name])) if ref is not None else {"v_r": 0.0, "omega_r": 0.0}
    eta_r = math.hypot(r["v_r"], r["omega_r"])
    delta = float(n["delta_d"])
    w_ss = -2.0 * d / k.k1
    crit = abs(d) / eta_r if eta_r > 0 else math.inf
    t_crit = (math.log(k.alpha0 / (crit - k.eps1)) / k.alpha1) if k.eps1 < crit < k.delta_d0 else (
        math.inf if crit <= k.eps1 else 0.0)
    return {"d": d, "w_disturbance": -2.0 * d, "w_ss_estimate": w_ss, "w": float(n["w"]),
            "delta_d": delta, "eta_r": eta_r, "delta_crit": crit, "equilibrium_possible": delta >= crit,
            "t_crit": t_crit, "w_gain": k.k1 / delta, "g_gain": k.k1 / delta ** 2,
            "psi_dot": float(n["psi_dot"]), "psi_dot_estimate": k.k1 * abs(w_ss) / delta ** 2}
