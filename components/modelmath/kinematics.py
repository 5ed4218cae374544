"""Kinematics of the SSMR: (1)-(16) and the operational constraint (60)-(62).

Frames (docs/paper-notes.md): local frame at the COM, x forward, y left. Wheels 1 rear-left (-a, +c),
2 front-left (b, +c), 3 front-right (b, -c), 4 rear-right (-a, -c).
"""
from __future__ import annotations

import math

Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]
Vec4 = tuple[float, float, float, float]
Mat2 = tuple[Vec2, Vec2]
Mat3 = tuple[Vec3, Vec3, Vec3]
"""Fixed-size vectors and matrices of the model math: mypyc passes tuples of these exact types between
compiled functions as unboxed C structs (a ``Sequence[float]`` is a Python object, indexed generically)."""

__all__ = ["body_to_world", "wheel_positions", "S_matrix", "pose_rate", "wheel_velocities",
           "side_wheel_speeds", "body_velocities", "icr_x", "pfaffian_A"]


def wheel_positions(a: float, b: float, c: float) -> tuple[Vec4, Vec4]:
    """Wheel contact points (x_i, y_i) in the local frame, i = 1..4 (Fig. 3, (7))."""
    return (-a, b, b, -a), (c, c, -c, -c)




def S_matrix(theta: float, x_icr: float) -> tuple[tuple[float, float], ...]:
    """S(q) of (16); with x_icr = x0 it is (62). Rows: X, Y, theta; columns: v_x, omega."""
    ct, st = math.cos(theta), math.sin(theta)
    return ((ct, x_icr * st), (st, -x_icr * ct), (0.0, 1.0))


def pose_rate(theta: float, v_x: float, omega: float, x_icr: float) -> tuple[float, float, float]:
    """q_dot = S(q) eta of (14) with S of (16)/(62); equivalently (1) with v_y = -x_icr omega (12)."""
    ct, st = math.cos(theta), math.sin(theta)
    return (v_x * ct + x_icr * omega * st, v_x * st - x_icr * omega * ct, omega)


def body_to_world(theta: float, v_x: float, v_y: float) -> tuple[float, float]:
    """(1): [X_dot, Y_dot] = Rot(theta) [v_x, v_y]."""
    ct, st = math.cos(theta), math.sin(theta)
    return (ct * v_x - st * v_y, st * v_x + ct * v_y)


def wheel_velocities(v_x: float, v_y: float, omega: float, a: float, b: float, c: float
                     ) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Contact-point velocities (v_ix, v_iy), i = 1..4: v_ix = v_x - omega y_i, v_iy = v_y + omega x_i.

    With v_y = -x_ICR omega this is (9): v_L = v_1x = v_2x, v_R = v_3x = v_4x,
    v_F = v_2y = v_3y = (b - x_ICR) omega, v_B = v_1y = v_4y = (-a - x_ICR) omega.
    """
    xs, ys = wheel_positions(a, b, c)
    return (tuple(v_x - omega * y for y in ys), tuple(v_y + omega * x for x in xs))


def side_wheel_speeds(v_x: float, omega: float, c: float, r: float) -> tuple[float, float]:
    """(9)-(10): omega_L = (v_x - c omega)/r, omega_R = (v_x + c omega)/r (no longitudinal slip, (2))."""
    return ((v_x - c * omega) / r, (v_x + c * omega) / r)


def body_velocities(omega_L: float, omega_R: float, c: float, r: float) -> tuple[float, float]:
    """(11): eta = [v_x, omega] = r [(omega_L + omega_R)/2, (omega_R - omega_L)/(2c)]."""
    return (r * (omega_L + omega_R) / 2.0, r * (omega_R - omega_L) / (2.0 * c))


def icr_x(v_y: float, omega: float, omega_eps: float = 1e-3) -> float:
    """x coordinate of the ICR, (6): x_ICR = -v_y / omega.

    Departure: regularised as -v_y omega / (omega^2 + omega_eps^2) so that it stays finite at
    omega = 0 (where the ICR is at infinity or undefined); exact to 1e-6 relative for
    |omega| > 1 rad/s with the default omega_eps = 1e-3 rad/s.
    """
    return -v_y * omega / (omega * omega + omega_eps * omega_eps)


def pfaffian_A(theta: float, x_icr: float) -> tuple[float, float, float]:
    """A(q) of (13): [-sin theta, cos theta, x_ICR]; A(q) S(q) = 0 is (15)."""
    return (-math.sin(theta), math.cos(theta), x_icr)
