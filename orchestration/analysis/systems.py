"""The SSMR components as python-control systems, from the model math of `modelmath.blocks` (docs/analysis.md).

`component_system` (a `ct.nlsys`), `linear_component` (a `ct.StateSpace` from the one linearizer,
`orchestration.check.linearization.linearize_block`) and `closed_loop` (`ct.interconnect` along the master's
connections). `STEADY_REFERENCE` is not an FMU: the straight line or circle of ``straight:V`` and ``turn:R``, with
the Reference FMU's outputs and (64) for theta_r.
"""
from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import control as ct
import numpy as np

from modelmath import blocks as B
from modelmath import dynamic_law as dl
from modelmath import reference as rf
from modelmath.interfaces import INTERFACES, REFERENCE
from modelmath.params import ReferenceParams

from ..check.case import record
from ..check.linearization import linearize_block

__all__ = ["STEADY_REFERENCE", "STEADY_REFERENCE_PARAMETERS", "steady_path", "steady_heading_lag", "steady_block",
           "interface", "block_of", "component_system", "linear_component", "closed_loop", "label", "connection_pairs",
           "kinematic_signals", "dynamic_signals"]

STEADY_REFERENCE = "SteadyReference"
"""Model name of the analysis-only steady reference (not an FMU), with the Reference outputs."""
STEADY_REFERENCE_PARAMETERS = {"v": 0.2, "radius": math.inf, "heading": 0.0, "X_r0": 0.0, "Y_r0": 0.0,
                               "x0": ReferenceParams().x0}


def steady_path(t: float, params: Mapping[str, Any]) -> tuple[float, ...]:
    """(X_r, Y_r, X_r_dot, Y_r_dot, X_r_ddot, Y_r_ddot) of the steady reference at t: a straight line (radius inf)
    or a circle of signed radius R (R > 0 turns left) at speed v from (X_r0, Y_r0), path tangent `heading` at 0."""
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


def steady_block(params: Mapping[str, Any]) -> B.Block:
    """The steady reference as a `modelmath.blocks.Block` (state theta_r of (64); the Reference FMU's outputs)."""
    p = {**STEADY_REFERENCE_PARAMETERS, **params}

    def rhs(t, x, u):
        _, _, xd, yd, _, _ = steady_path(t, p)
        return [rf.velocities(x[0], xd, yd, p["x0"])[1]]

    def outputs(t, x, u):
        X, Y, xd, yd, xdd, ydd = steady_path(t, p)
        v_r, om_r = rf.velocities(x[0], xd, yd, p["x0"])
        v_dot, om_dot = rf.velocity_rates(x[0], om_r, xd, yd, xdd, ydd, p["x0"])
        return (X, Y, x[0], v_r, om_r, v_dot, om_dot, xd, yd)

    def initial(start, t0=0.0):
        _, _, xd, yd, _, _ = steady_path(t0, p)
        return [math.atan2(yd, xd) + steady_heading_lag(p)]
    return B.Block(STEADY_REFERENCE, B.REFERENCE_STATES, rhs, outputs, initial)


def interface(model: str):
    """The interface of a model (`modelmath.interfaces.INTERFACES`; the Reference's for the steady reference)."""
    return REFERENCE if model == STEADY_REFERENCE else INTERFACES[model]


def block_of(model: str, params: Mapping[str, Any], limits: bool = True) -> B.Block:
    """The `modelmath.blocks.Block` of a model with FMU parameter values (missing ones: defaults; validated), or
    the steady reference's."""
    if model == STEADY_REFERENCE:
        return steady_block(params)
    if model not in INTERFACES:
        raise ValueError(f"unknown model {model!r}; valid: {', '.join(INTERFACES)}")
    unknown = sorted(set(params) - set(INTERFACES[model].parameter_starts))
    if unknown:
        raise ValueError(f"unknown parameter(s) {', '.join(unknown)} for {model}")
    return B.block(model, record(model, params), limits=limits)


def component_system(model: str, name: str, params: Mapping[str, Any] | None = None, *,
                     limits: bool = True) -> ct.NonlinearIOSystem:
    """The `ct.nlsys` of one model (`modelmath.blocks.block`), named `name`, with the FMU's parameters (missing
    ones: the defaults; validated); `limits`: with the wrappers' limits."""
    params = dict(params or {})
    blk, iface = block_of(model, params, limits), interface(model)
    n = len(iface.output_names)

    def rhs(t, x, u, p):
        return np.array(blk.rhs(t, x, u))

    def out(t, x, u, p):
        return np.array(blk.outputs(t, x, u)[:n])
    full = {**(STEADY_REFERENCE_PARAMETERS if model == STEADY_REFERENCE else iface.parameter_starts), **params}
    return ct.nlsys(rhs if blk.rhs is not None else None, out, states=blk.states or None,
                    inputs=iface.input_names, outputs=iface.output_names, params=full, name=name)


def linear_component(name: str, model: str, blk: B.Block, t: float, x: Sequence[float], u: Sequence[float]
                     ) -> ct.StateSpace:
    """The block `blk` of instance `name` linearized at (t, x, u) by central differences (`linearize_block`), named
    as in its FMU; one state without inputs gets an unused input ``_pad`` (python-control cannot hold a 1 x 0 B)."""
    iface = interface(model)
    ni, no = len(iface.input_names), len(iface.output_names)
    A, Bm, C, D = linearize_block(blk.rhs, blk.outputs, t, x, u, range(ni), range(no), central=True)
    inputs = list(iface.input_names)
    if len(x) == 1 and ni == 0:
        Bm, D, inputs = np.zeros((1, 1)), np.zeros((no, 1)), ["_pad"]
    return ct.ss(A, Bm, C, D, states=list(blk.states), inputs=inputs, outputs=list(iface.output_names), name=name)


def connection_pairs(connections) -> list[tuple[str, str]]:
    """(source, target) port pairs of Connection objects or of (source, target) tuples."""
    return [(c.source, c.target) if hasattr(c, "source") else (c[0], c[1]) for c in connections]


def label(port: str) -> str:
    """Closed-loop signal label of ``"instance.variable"``: ``"instance:variable"``."""
    return port.replace(".", ":", 1)


def closed_loop(linear: Sequence[ct.StateSpace], connections, *, open_at: Sequence[tuple[str, str]] = (),
                inject_at: Sequence[tuple[str, str]] = (), name: str = "closed_loop"):
    """`ct.interconnect` of the linearized components along the connections (source, target). `open_at`: cut
    (input ``in:<target>``, output ``out:<source>``); `inject_at`: closed with an additive input ``d:<target>``.
    Outputs: every component output, then the break outputs; inputs: the unconnected ones, then the break and
    injection inputs."""
    pairs = connection_pairs(connections)
    opened = {tuple(p) for p in open_at}
    missing = sorted(f"{s} -> {t}" for s, t in opened | {tuple(p) for p in inject_at} if (s, t) not in set(pairs))
    if missing:
        raise ValueError(f"no connection {', '.join(missing)} in this level")
    conns = [[t, s] for s, t in pairs if (s, t) not in opened]
    connected = {t for s, t in pairs}
    free = [f"{m.name}.{i}" for m in linear for i in m.input_labels if f"{m.name}.{i}" not in connected]
    inplist = free + [t for _, t in open_at] + [t for _, t in inject_at]
    inputs = ([label(p) for p in free] + [f"in:{label(t)}" for _, t in open_at]
              + [f"d:{label(t)}" for _, t in inject_at])
    outlist = [f"{m.name}.{o}" for m in linear for o in m.output_labels]
    broken = list(dict.fromkeys(s for s, _ in open_at))
    outputs = [label(p) for p in outlist] + [f"out:{label(s)}" for s in broken]
    return ct.interconnect(list(linear), connections=conns, inplist=inplist, inputs=inputs, outlist=outlist + broken,
                           outputs=outputs, name=name, check_unused=False)


def kinematic_signals(t: float, psi: float, u: Sequence[float], params) -> dict[str, float]:
    """Every signal of the KinematicController's outputs at t (plus g, Omega1, f, l, psi_dot)."""
    k = record("KinematicController", params)
    y = B.kinematic_outputs(t, (psi,), u, k)
    s = dict(zip(INTERFACES["KinematicController"].output_names + B.KINEMATIC_EXTRAS, y))
    s["psi_dot"] = B.kinematic_rhs(t, (psi,), u, k)[0]
    return s


def dynamic_signals(u: Sequence[float], params) -> dict[str, Any]:
    """Every signal of the DynamicController's outputs (plus Y_d, l and tau_a of (131))."""
    g = record("DynamicController", params)
    y = B.dynamic_outputs(0.0, (), u, g)
    s = dict(zip(INTERFACES["DynamicController"].output_names + B.DYNAMIC_EXTRAS, y))
    s["tau_a"] = dl.robust_term(s["Y_d"], (s["u_tilde1"], s["u_tilde2"]), g.rho, g.eps2)
    return s
