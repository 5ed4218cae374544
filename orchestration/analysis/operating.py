"""Operating points of a level (the `--at` kinds of ``ssmr-cosim analyze``, docs/analysis.md): ``standstill[@T]``,
``straight:V[@T]``, ``turn:R[,V][@T]``, ``reference:T``, ``csv:FILE@T``, ``start`` (``rest``: at zero velocity).

T defaults to the stop time; the time-varying laws are frozen at T. The nonlinear closed loop is
`modelmath.composition.Composition`; the linearization is `systems.linear_component`.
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
from modelmath.blocks import Block
from modelmath.composition import Composition

from ..check.case import record
from . import systems as S

__all__ = ["Component", "OperatingPoint", "parse_at", "check_at", "reachable_speed", "operating_point",
           "oscillator_phase", "trim_plant", "linear_components", "linear_closed_loop", "icr_mismatch_effect"]


@dataclass(frozen=True)
class Component:
    """One instance at an operating point: its model, FMU parameter values, communication step and block."""

    name: str
    model: str
    params: Mapping[str, Any]
    step: float
    block: Block
    limits: bool = True
    """Whether the block keeps the wrapper's limits."""

    @property
    def nx(self) -> int:
        return len(self.block.states)

    @property
    def states(self) -> list[str]:
        return list(self.block.states)

    @property
    def inputs(self) -> list[str]:
        return list(S.interface(self.model).input_names)

    @property
    def outputs(self) -> list[str]:
        return list(S.interface(self.model).output_names)


@dataclass
class OperatingPoint:
    """A state of a level at a frozen time t, with every signal evaluated (`states`, `inputs`, `outputs` by
    instance in interface order; `notes`: derived quantities)."""

    name: str
    kind: str
    t: float
    models: list
    connections: tuple
    comp: Composition
    states: dict
    inputs: dict = field(default_factory=dict)
    outputs: dict = field(default_factory=dict)
    notes: dict = field(default_factory=dict)

    def signal(self, port: str) -> float:
        """Value of ``"instance.variable"`` (an output, else an input, else a state) at the point."""
        inst, var = port.split(".", 1)
        m = self.model(inst)
        if var in m.outputs:
            return float(self.outputs[inst][m.outputs.index(var)])
        if var in m.inputs:
            return float(self.inputs[inst][m.inputs.index(var)])
        return float(self.states[inst][m.states.index(var)])

    @property
    def x(self) -> NDArray[np.float64]:
        """Closed-loop state vector (instance order)."""
        return np.concatenate([np.asarray(self.states[m.name], float).reshape(-1) for m in self.models] or
                              [np.zeros(0)])

    def split(self, x: Sequence[float]) -> dict[str, NDArray]:
        """Per-instance states from a closed-loop state vector."""
        out, k = {}, 0
        for m in self.models:
            out[m.name] = np.asarray(x[k:k + m.nx], float)
            k += m.nx
        return out

    def model(self, name: str) -> Component:
        return next(m for m in self.models if m.name == name)

    def refresh(self) -> "OperatingPoint":
        """Re-evaluate inputs, outputs and notes from the states."""
        ports = self.comp.ports(self.t, self.x.tolist())
        self.inputs = {m.name: np.array(ports[m.name][0], float) for m in self.models}
        self.outputs = {m.name: np.array(ports[m.name][1], float) for m in self.models}
        self.notes.update(_notes(self))
        return self


def _params(case, model: str) -> dict:
    """The parameters of the case's instance of `model` (empty: the defaults, Table 1's)."""
    inst = next((i for i in case.system.instances if case.models[i.name] == model), None)
    return dict(inst.parameters) if inst is not None else {}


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
    """Parse an `--at` value into (kind, arguments): ``"turn:0.5,0.1@30"`` -> ``('turn', {'radius': 0.5, 'v': 0.1,
    't': 30.0})``. Raises ValueError naming the text and what is wrong (a number not finite, a time < 0)."""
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


def reachable_speed(case) -> tuple[float, str]:
    """(largest wheel rim speed [m/s], what limits it): r times the free-running wheel speed of (59) at u_max, of
    the system's Drive (else Table 1's)."""
    dp, pp = record("Drive", _params(case, "Drive")), record("Plant", _params(case, "Plant"))
    from modelmath import drive as drv
    speed = pp.r * drv.free_running_speed(dp.u_max, dp)
    return speed, f"the {dp.u_max:g} V drive (free-running wheel speed x r = {speed:.3g} m/s)"


def check_at(text: str, case) -> None:
    """Raise ValueError (naming the point, the limit and the value) for an `--at` point outside the domain:
    ``turn:R`` with |R| <= |x0|, a rim speed |V| (1 + c / |R|) beyond `reachable_speed`, an unreadable CSV."""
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
    x0 = record("KinematicController", _params(case, "KinematicController")).x0
    c = record("Plant", _params(case, "Plant")).c
    v = args["v"]
    radius = args.get("radius", math.inf)
    if kind == "turn" and not abs(radius) > abs(x0):
        raise ValueError(f"--at {text!r}: the radius R = {radius:g} m must exceed |x0| = {abs(x0):g} m in "
                         "magnitude (a circle about a point inside the ICR offset has no steady motion)")
    rim = abs(v) * (1.0 + (c / abs(radius) if math.isfinite(radius) else 0.0))
    limit, what = reachable_speed(case)
    if rim > limit:
        raise ValueError(f"--at {text!r}: the wheels would need {rim:.3g} m/s, beyond {what}; "
                         f"choose |V| <= {limit / (rim / abs(v)):.3g} m/s")


def _model(models, model_id: str):
    return next((m for m in models if m.model == model_id), None)


def _plant(models):
    return _model(models, "Plant") or _model(models, "KinematicPlant")


def _reference(models):
    return _model(models, "Reference") or _model(models, S.STEADY_REFERENCE)


def _notes(op: OperatingPoint) -> dict[str, float]:
    notes: dict[str, float] = {}
    kin = _model(op.models, "KinematicController")
    if kin is not None:
        s = S.kinematic_signals(op.t, op.states[kin.name][0], op.inputs[kin.name], kin.params)
        notes.update({k: float(s[k]) for k in ("delta_d", "w", "z1", "z2", "l", "g", "Omega1", "f", "psi_dot")})
        notes["psi"] = float(op.states[kin.name][0])
        notes["z_tilde"] = math.hypot(s["z_d1"] - s["z1"], s["z_d2"] - s["z2"])
        notes["w_gain"] = record("KinematicController", kin.params).k1 / s["delta_d"]   # |d u_a / d w| through g J z_d
    dyn = _model(op.models, "DynamicController")
    if dyn is not None:
        s = S.dynamic_signals(op.inputs[dyn.name], dyn.params)
        g = record("DynamicController", dyn.params)
        Y, l = np.array(s["Y_d"]), s["l"]
        plant = _model(op.models, "Plant")
        m, I = (record("Plant", plant.params).m, record("Plant", plant.params).I) if plant else (g.m0, g.I0)
        T = np.array([[l, 1.0], [1.0, 0.0]])
        M2 = T.T @ np.diag([m, I + m * g.x0 ** 2]) @ T
        notes["lambda_min_M2"] = float(np.linalg.eigvalsh(M2)[0])
        notes["Y_d_norm"] = float(np.linalg.norm(Y))
        notes["robust_gain"] = float(g.rho ** 2 * np.linalg.norm(Y, 2) ** 2 / g.eps2)
        notes["k3_over_lambda_min"] = g.k3 / notes["lambda_min_M2"]
        notes["u_tilde1"], notes["u_tilde2"] = float(s["u_tilde1"]), float(s["u_tilde2"])
    plant = _model(op.models, "Plant")
    if plant is not None:
        pp = record("Plant", plant.params)
        y = dict(zip(plant.outputs, op.outputs[plant.name]))
        x0 = record("KinematicController", kin.params).x0 if kin is not None else pp.x_icr0
        notes["icr_mismatch"] = float(y["v_y"] + x0 * y["omega"])
        notes["v_x"], notes["omega"], notes["v_y"] = float(y["v_x"]), float(y["omega"]), float(y["v_y"])
    return notes


def _point(case, t: float, name: str, kind: str, limits: bool, replace: Mapping[str, tuple] | None = None,
           ref_state=None) -> OperatingPoint:
    """The point of `case` at t with every instance at its initial state (the steady reference in place of the
    instances of `replace`: name -> (model, params)), signals evaluated."""
    models, blocks = [], {}
    for inst in case.system.instances:
        model, params = case.models[inst.name], dict(inst.parameters)
        if replace and inst.name in replace:
            model, params = replace[inst.name][0], dict(replace[inst.name][1])
            blocks[inst.name] = S.steady_block(params)
        elif model not in S.INTERFACES:
            raise ValueError(f"{inst.name}: unknown model {model!r}")
        models.append(Component(inst.name, model, params, inst.step, blocks.get(inst.name)
                                or S.block_of(model, params, limits), limits))
    comp = Composition(case.system, case.models, limits, blocks)
    states = {}
    for m in models:
        start = {**S.interface(m.model).parameter_starts, **m.params}
        states[m.name] = np.array(m.block.initial(start, float(t)), float)
    ref = _reference(models)
    if ref is not None and ref_state is not None:
        states[ref.name] = np.asarray(ref_state, float)
    op = OperatingPoint(name, kind, float(t), models, tuple(S.connection_pairs(case.system.connections)), comp, states)
    return op.refresh()


def _settle_motor_filter(op: OperatingPoint) -> None:
    """x_f = tau_d input (the filtered derivative of a constant demand is zero)."""
    motor = _model(op.models, "MotorController")
    if motor is None:
        return
    for _ in range(3):
        op.refresh()
        op.states[motor.name] = np.array(op.inputs[motor.name][:2], float)
    op.refresh()


def oscillator_phase(t: float, kin_params, v_r: float, omega_r: float, guess: float | None = None) -> float:
    """A stable root of psi_dot = f(z_d(psi)) / delta_d^2 = 0 (f of (92), w = 0, z = z_d), near
    atan2(-v_r, -omega_r); at rest `guess` (or phi)."""
    from scipy.optimize import brentq
    k = record("KinematicController", kin_params)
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


def _at_demand(op: OperatingPoint, trim: bool = False) -> None:
    """The robot at the desired velocity eta_d = T u_d + Pi (u~ = 0), a free-body plant trimmed with `trim`
    (`trim_plant`), and the drive at the demanded torque (tau~ = 0), in place."""
    kin, plant = _model(op.models, "KinematicController"), _plant(op.models)
    if kin is None or plant is None or plant.model != "Plant":
        return
    x0 = record("KinematicController", kin.params).x0
    for _ in range(4):
        op.refresh()
        ks = dict(zip(kin.outputs, op.outputs[kin.name]))
        x = op.states[plant.name]
        x[3], x[-1] = ks["v_d"], ks["omega_d"]
        if len(x) == 6:
            x[4] = -x0 * ks["omega_d"]
    if trim and len(op.states[plant.name]) == 6:
        op.states[plant.name] = trim_plant(plant, op.states[plant.name], op.t)[0]
    drive, dyn = _model(op.models, "Drive"), _model(op.models, "DynamicController")
    if drive is not None and dyn is not None:
        op.refresh()
        dd = dict(zip(dyn.outputs, op.outputs[dyn.name]))
        p = record("Drive", drive.params)
        op.states[drive.name] = np.array([dd["tau_d_L"], dd["tau_d_R"]]) / (2.0 * p.k_i * p.n)


def _tracking(op: OperatingPoint, psi: float | None = None) -> OperatingPoint:
    """The point with z = z_d(psi), w = 0, the robot at the desired velocity, tau = tau_d; psi defaults to the
    quasi-steady phase (`oscillator_phase`)."""
    ref, kin, plant = _reference(op.models), _model(op.models, "KinematicController"), _plant(op.models)
    r = dict(zip(ref.outputs, op.outputs[ref.name])) if ref is not None else {
        "X_r": 0.0, "Y_r": 0.0, "theta_r": 0.0, "v_r": 0.0, "omega_r": 0.0}
    k = record("KinematicController", kin.params)
    if psi is None:
        psi = oscillator_phase(op.t, kin.params, r["v_r"], r["omega_r"])
    op.states[kin.name] = np.array([psi])
    d = kl.delta_d(op.t, k)[0]
    op.states[plant.name][:3] = _error_pose((r["X_r"], r["Y_r"], r["theta_r"]), d * math.cos(psi), d * math.sin(psi),
                                            k.x0)
    _at_demand(op, trim=True)
    _settle_motor_filter(op)
    return op.refresh()


def trim_plant(plant: Component, x, t: float = 0.0) -> tuple[NDArray, NDArray]:
    """`ct.find_operating_point` on the Plant alone: pose, v_x and omega held, the torques and (free body) v_y
    free, velocity derivatives zero. Returns (state, torques)."""
    sys_ = S.component_system(plant.model, plant.name, plant.params)
    x = np.asarray(x, float).copy()
    y0 = np.asarray(sys_.output(t, x, np.zeros(2)), float)
    iy = [plant.outputs.index("v_x"), plant.outputs.index("omega")]
    res = ct.find_operating_point(sys_, x, np.zeros(2), y0=y0, iy=iy, ix=[0, 1, 2], idx=list(range(3, len(x))),
                                  t=t, return_result=True)
    if res.states is None:
        return x, np.zeros(2)
    return np.asarray(res.states, float), np.asarray(res.inputs, float)


def _rigid_motion(models, ref_params):
    """Pose rates of the rigid motion the reference makes at t (straight: translation; circle:
    rotation about its centre), as a function of the closed-loop state."""
    p = {**S.STEADY_REFERENCE_PARAMETERS, **ref_params}
    v, R, h0 = p["v"], p["radius"], p["heading"]
    plant = _plant(models)
    offset, k = 0, None
    for m in models:
        if m.name == plant.name:
            k = offset
        offset += m.nx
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


def _find(op: OperatingPoint, fixed: Sequence[int], motion) -> tuple[NDArray, float, bool]:
    """`ct.find_operating_point` on the closed loop minus the rigid motion, states `fixed` held: (x, residual,
    found)."""
    comp, t, guess = op.comp, op.t, op.x

    def rhs(tt, x, u, params):
        return np.asarray(comp.rhs(tt, x), float) - motion(x)

    search = ct.nlsys(rhs, None, states=guess.size, inputs=0, outputs=0, name="operating_point_search")
    free = [i for i in range(guess.size) if i not in fixed]
    res = ct.find_operating_point(search, guess, [], t=t, ix=list(fixed), idx=free, return_result=True,
                                  root_kwargs={"tol": 1e-13})
    x = np.array(guess, float)
    x[free] = np.asarray(res.result.x[:len(free)] if res.states is None else np.asarray(res.states)[free])
    residual = float(np.max(np.abs(rhs(t, x, None, None)[free]))) if free else 0.0
    return x, residual, residual < 1e-8


def _state_index(op: OperatingPoint, inst: str, state: str) -> int:
    k = 0
    for m in op.models:
        if m.name == inst:
            return k + m.states.index(state)
        k += m.nx
    raise KeyError(f"{inst}.{state}")


def standstill_point(case, t: float | None = None, psi: float | None = None, limits: bool = True) -> OperatingPoint:
    """Rest at the set-point: z = z_d, ||z_d|| = delta_d(t), psi at phi (or `psi`), w = 0."""
    t = float(case.system.stop_time if t is None else t)
    op = _point(case, t, f"standstill@{t:g}", "standstill", limits)
    kin, ref = _model(op.models, "KinematicController"), _reference(op.models)
    if kin is None:
        raise ValueError("standstill needs the kinematic controller")
    if ref is not None and int(ref.params.get("kind", 0)) != 0:
        raise ValueError("standstill is the end state of a regulation (reference kind 0); "
                         "use reference:T, straight:V or turn:R for a tracking scenario")
    _tracking(op, float(record("KinematicController", kin.params).phi if psi is None else psi))
    fixed = [_state_index(op, kin.name, "psi")] + ([_state_index(op, ref.name, "theta_r")] if ref is not None else [])
    x, residual, ok = _find(op, fixed, lambda x: 0.0 * x)
    op.states = op.split(x)
    op.notes.update(residual=residual, found=ok)
    return op.refresh()


def steady_point(case, v: float = 0.2, radius: float = math.inf, t: float | None = None,
                 limits: bool = True) -> OperatingPoint:
    """Relative equilibrium on the steady reference (`systems.STEADY_REFERENCE`): a straight line at `v` m/s or a
    circle of signed `radius` (R > 0 turns left), found with the rigid motion subtracted from the pose rates."""
    ref_inst = next((n for n, m in case.models.items() if m == "Reference"), "reference")
    x0 = record("KinematicController", _params(case, "KinematicController")).x0
    ref_params = {"v": v, "radius": radius, "heading": 0.0, "X_r0": 0.0, "Y_r0": 0.0, "x0": x0}
    t = float(case.system.stop_time if t is None else t)
    kind = "straight" if not math.isfinite(radius) else "turn"
    name = f"straight:{v:g}@{t:g}" if kind == "straight" else f"turn:{radius:g},{v:g}@{t:g}"
    op = _tracking(_point(case, t, name, kind, limits, {ref_inst: (S.STEADY_REFERENCE, ref_params)}))
    motion, _ = _rigid_motion(op.models, ref_params)
    fixed = [_state_index(op, ref_inst, "theta_r")]
    guess = op.x
    x, residual, ok = _find(op, fixed, motion)
    free = [i for i in range(guess.size) if i not in fixed]
    guess_residual = float(np.max(np.abs((np.asarray(op.comp.rhs(t, guess)) - motion(guess))[free]))) if free else 0.0
    if ok or residual < guess_residual:
        op.states = op.split(x)
    else:
        residual = guess_residual   # keep the explicit point (robot at eta_d, plant trimmed)
    op.notes.update(residual=residual, found=ok, v_ref=v, radius=radius)
    return op.refresh()


def reference_point(case, t: float, limits: bool = True) -> OperatingPoint:
    """Quasi-steady point on the scenario's own reference at t (explicit, not an equilibrium)."""
    from modelmath import reference as rf
    from modelmath.integrate import rk4, substeps_for
    t = float(t)
    ref_state = None
    ref = next((i for i in case.system.instances if case.models[i.name] == "Reference"), None)
    if ref is not None:
        p = {**S.INTERFACES["Reference"].parameter_starts, **ref.parameters}
        if int(p.get("kind", 1)) != 0 and t > 0:     # theta_r(t) of (64) from theta_r(0), as the FMU (RK4, <= 1 ms)
            ref_state = rk4(rf.theta_r_rate, 0.0, [rf.initial_heading(int(p["kind"]), 0.0)], int(p["kind"]), t,
                            p["x0"], substeps_for(t, 1e-3))
    return _tracking(_point(case, t, f"reference:{t:g}", "reference", limits, ref_state=ref_state))


def start_point(case, t: float = 0.0, moving: bool = True, limits: bool = True) -> OperatingPoint:
    """The initial pose and phase at time t; with `moving` at the demanded velocity and torque (u~ = tau~ = 0),
    else at rest (the wrapper's initial state)."""
    op = _point(case, 0.0, "start" if moving else "rest", "start", limits)
    op.t = float(t)
    if moving:
        _at_demand(op)
    _settle_motor_filter(op)
    return op.refresh()


def csv_point(case, source: str | Path | pd.DataFrame, t: float, limits: bool = True) -> OperatingPoint:
    """The state of a recorded run of the same level (a CSV or a frame) at the row nearest t."""
    frame = pd.read_csv(source) if not isinstance(source, pd.DataFrame) else source
    row = frame.iloc[int(np.argmin(np.abs(frame["time"].to_numpy() - t)))]
    t_row = float(row["time"])
    name = f"csv:{Path(str(source)).name if not isinstance(source, pd.DataFrame) else 'frame'}@{t_row:g}"
    op = _point(case, t_row, name, "csv", limits)
    pairs = op.connections

    def col(port):
        if port not in row.index:
            raise ValueError(f"CSV has no column {port!r}; it must be a run of this level with all outputs")
        return float(row[port])

    for m in op.models:
        if m.model in ("Plant", "KinematicPlant"):
            op.states[m.name] = np.array([col(f"{m.name}.{s}") for s in m.states])
        elif m.model == "Drive":
            op.states[m.name] = np.array([col(f"{m.name}.i_L"), col(f"{m.name}.i_R")])
        elif m.model == "Reference":
            op.states[m.name] = np.array([col(f"{m.name}.theta_r")])
        elif m.model == "KinematicController":
            op.states[m.name] = np.array([math.atan2(col(f"{m.name}.z_d2"), col(f"{m.name}.z_d1"))])
        elif m.model == "MotorController":
            tf = record("MotorController", m.params).tau_f
            op.states[m.name] = np.array([col(next(s for s, tgt in pairs if tgt == f"{m.name}.tau_d_{side}"))
                                          - tf * col(f"{m.name}.tau_d_dot_{side}") for side in ("L", "R")])
    return op.refresh()


def operating_point(case, at: str = "auto", *, limits: bool = True) -> OperatingPoint:
    """The operating point named by an `--at` text; `limits=False`: the laws without their clips. ``"auto"``:
    standstill for a regulation, else ``reference:T`` at the paper's settling time (or the stop time)."""
    kind, args = parse_at(at)
    if kind == "auto":
        ref = next((i for i in case.system.instances if case.models[i.name] == "Reference"), None)
        if ref is None or int(ref.parameters.get("kind", 1)) == 0:
            kind = "standstill"
        else:
            kind, args = "reference", {"t": float(case.paper.get("settling_time", case.system.stop_time))}
    if kind == "standstill":
        return standstill_point(case, args.get("t"), limits=limits)
    if kind in ("straight", "turn"):
        return steady_point(case, args["v"], args.get("radius", math.inf), args.get("t"), limits=limits)
    if kind == "reference":
        return reference_point(case, args.get("t", case.system.stop_time), limits=limits)
    if kind == "csv":
        return csv_point(case, args["path"], args["t"], limits=limits)
    if kind == "rest":
        return start_point(case, moving=False, limits=limits)
    return start_point(case, args.get("t", 0.0), limits=limits)


def linear_components(op: OperatingPoint) -> dict[str, ct.StateSpace]:
    """Each instance linearized at the point (its own inputs from the connections)."""
    return {m.name: S.linear_component(m.name, m.model, m.block, op.t, op.states[m.name], op.inputs[m.name])
            for m in op.models}


def linear_closed_loop(op: OperatingPoint, *, open_at=(), inject_at=(),
                       components: Mapping[str, ct.StateSpace] | None = None):
    """The LTI closed loop (or broken loop) at the point: `systems.closed_loop` of the linearized components;
    inputs and outputs are deviations from the point."""
    lin = dict(components) if components is not None else linear_components(op)
    return S.closed_loop([lin[m.name] for m in op.models], op.connections, open_at=open_at, inject_at=inject_at,
                         name=f"lin_{op.kind}")


def icr_mismatch_effect(op: OperatingPoint) -> dict[str, float]:
    """What the ICR mismatch d = v_y + x0 omega of a free-body plant does to the kinematic loop at `op`
    (docs/analysis.md, section 4): d, w_disturbance (-2 d), w_ss_estimate (-2 d / k1), w, delta_d, eta_r,
    delta_crit (|d| / |eta_r|), equilibrium_possible, t_crit (delta_d(t) = delta_crit), w_gain (k1 / delta_d),
    g_gain (k1 / delta_d^2), psi_dot and psi_dot_estimate (k1 |w_ss| / delta_d^2)."""
    kin = _model(op.models, "KinematicController")
    ref = _reference(op.models)
    k = record("KinematicController", kin.params)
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
