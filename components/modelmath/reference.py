"""Reference motions of section 4 and the reference model (64) with S of (62).

Kinds: 0 set-point q_r = const; 1 spiral of Fig. 14; 2 curve (153)-(154).
Both curves have the form X_r = rho(t) cos(a t) - 1, Y_r = rho(t) sin(a t); their derivatives
are analytic. theta_r follows (64) with (62), as docs/paper-notes.md fixes it:
v_r = cos(theta_r) X_r_dot + sin(theta_r) Y_r_dot,
omega_r = (sin(theta_r) X_r_dot - cos(theta_r) Y_r_dot) / x0,
from theta_r(0) = atan2(Y_r_dot(0), X_r_dot(0)). For x0 = 0, theta_r is the path tangent.
"""
from __future__ import annotations

import math

__all__ = ["KINDS", "path", "initial_heading", "theta_r_rate", "velocities", "velocity_rates"]

KINDS = {0: "setpoint", 1: "spiral", 2: "curve153"}


def _rho(kind: int, t: float) -> tuple[float, float, float, float]:
    """(rho, rho', rho'', a) of the two curves."""
    if kind == 1:   # Fig. 14: X_r = cos(0.2 t)/(1 + 0.2 t) - 1, Y_r = sin(0.2 t)/(1 + 0.2 t)
        s = 1.0 + 0.2 * t
        return (1.0 / s, -0.2 / (s * s), 2.0 * 0.04 / (s * s * s), 0.2)
    if kind == 2:   # (153)-(154): rho = 1 + 0.2 sin(0.9 t), a = 0.15
        return (1.0 + 0.2 * math.sin(0.9 * t), 0.18 * math.cos(0.9 * t),
                -0.162 * math.sin(0.9 * t), 0.15)
    raise ValueError(f"reference kind {kind} has no path; allowed {KINDS}")


def path(kind: int, t: float, setpoint=(0.0, 0.0)) -> tuple[float, float, float, float, float, float]:
    """(X_r, Y_r, X_r_dot, Y_r_dot, X_r_ddot, Y_r_ddot) at t."""
    if kind == 0:
        return (setpoint[0], setpoint[1], 0.0, 0.0, 0.0, 0.0)
    rho, d1, d2, a = _rho(kind, t)
    c, s = math.cos(a * t), math.sin(a * t)
    return (rho * c - 1.0, rho * s,
            d1 * c - rho * a * s, d1 * s + rho * a * c,
            d2 * c - 2.0 * d1 * a * s - rho * a * a * c, d2 * s + 2.0 * d1 * a * c - rho * a * a * s)


def initial_heading(kind: int, t0: float = 0.0) -> float:
    """theta_r(0) = atan2(Y_r_dot, X_r_dot) at t0 (this project's convention, docs/paper-notes.md)."""
    p = path(kind, t0)
    return math.atan2(p[3], p[2])


def velocities(theta_r: float, xd: float, yd: float, x0: float) -> tuple[float, float]:
    """(64) with (62) solved for eta_r = [v_r, omega_r] given theta_r and (X_r_dot, Y_r_dot)."""
    c, s = math.cos(theta_r), math.sin(theta_r)
    return (c * xd + s * yd, (s * xd - c * yd) / x0)


def theta_r_rate(t: float, theta_r, kind, x0: float) -> list[float]:
    """d theta_r / dt = omega_r of (64); signature (t, x, u, params) for integrate.rk4."""
    p = path(kind, t)
    return [velocities(theta_r[0], p[2], p[3], x0)[1]]


def velocity_rates(theta_r: float, omega_r: float, xd: float, yd: float, xdd: float, ydd: float,
                   x0: float) -> tuple[float, float]:
    """(v_r_dot, omega_r_dot), differentiating `velocities` with theta_r_dot = omega_r."""
    c, s = math.cos(theta_r), math.sin(theta_r)
    v_dot = -s * omega_r * xd + c * xdd + c * omega_r * yd + s * ydd
    w_dot = (c * omega_r * xd + s * xdd + s * omega_r * yd - c * ydd) / x0
    return v_dot, w_dot
