"""Plant dynamics: the free body (42) and the reduced model (46)-(50) with constraint (60).

States (SI, rad):
- constrained: x = [X, Y, theta, v_x, omega]; v_y = -x_icr0 omega by (60).
- free body:   x = [X, Y, theta, v_x, v_y, omega]; (v_x, v_y) in the local frame.
Inputs u = [tau_L, tau_R] [N.m], (39). Friction from friction.py with mu(X, Y).
"""
from __future__ import annotations

from collections.abc import Sequence

from .friction import (friction_coefficients, normal_forces, resultant_body, sgn_hat,
                       sgn_hat_slope)
from .kinematics import Mat2, Mat3, Vec3, Vec4, pose_rate, body_to_world, wheel_positions
from .records import Plant, PlantConstants, plant_constants

__all__ = ["CONSTRAINED_STATES", "FREE_BODY_STATES", "INPUT_NAMES", "friction_body",
           "constrained_rhs", "free_body_rhs", "constrained_velocity_jacobian",
           "free_body_velocity_jacobian", "constrained_rhs_jacobian", "free_body_rhs_jacobian", "M_bar", "C_bar", "B_bar", "R_bar"]

CONSTRAINED_STATES = ("X", "Y", "theta", "v_x", "omega")
FREE_BODY_STATES = ("X", "Y", "theta", "v_x", "v_y", "omega")
INPUT_NAMES = ("tau_L", "tau_R")


def friction_body(X: float, Y: float, v_x: float, v_y: float, omega: float, p: Plant) -> Vec3:
    """Friction resultant (sum F_s, sum F_l, M_r) of (23)-(24), (30)-(32) at the pose (X, Y)."""
    return _friction(X, Y, v_x, v_y, omega, plant_constants(p))[0]


def _friction(X: float, Y: float, v_x: float, v_y: float, omega: float, p: PlantConstants
              ) -> tuple[Vec3, Vec4, Vec4, Vec4, Vec4]:
    """(resultant, sx, sy, xs, ys): the friction resultant of `friction_body`, the per-wheel slopes
    mu_s N_i sgn_hat'(v_ix), mu_l N_i sgn_hat'(v_iy) used by the integrator's Jacobian and the
    wheel positions (7).

    The wheels of (7) pair up: 1, 2 share y_i = c and 3, 4 y_i = -c, so they share v_ix of (10);
    1, 4 share x_i = -a and 2, 3 x_i = b, so they share v_iy. Each smooth sign (21) is evaluated
    once per pair (the same numbers as per wheel).
    """
    mu_l, mu_s = friction_coefficients(X, Y, p.friction_map, p.mu_l, p.mu_s, p.friction_wavelength)
    xs, ys = wheel_positions(p.a, p.b, p.c)
    n1, n2, n3, n4 = normal_forces(p.a, p.b, p.m)
    k_s = p.k_s
    v12, v34 = v_x - omega * ys[0], v_x - omega * ys[2]     # v_ix of wheels 1, 2 and 3, 4
    v14, v23 = v_y + omega * xs[0], v_y + omega * xs[1]     # v_iy of wheels 1, 4 and 2, 3
    g12, g34 = sgn_hat(v12, k_s), sgn_hat(v34, k_s)
    g14, g23 = sgn_hat(v14, k_s), sgn_hat(v23, k_s)
    fs = (mu_s * n1 * g12, mu_s * n2 * g12, mu_s * n3 * g34, mu_s * n4 * g34)
    fl = (mu_l * n1 * g14, mu_l * n2 * g23, mu_l * n3 * g23, mu_l * n4 * g14)
    res = resultant_body(fs, fl, p.a, p.b, p.c)
    d12, d34 = sgn_hat_slope(v12, k_s), sgn_hat_slope(v34, k_s)
    d14, d23 = sgn_hat_slope(v14, k_s), sgn_hat_slope(v23, k_s)
    sx = (mu_s * n1 * d12, mu_s * n2 * d12, mu_s * n3 * d34, mu_s * n4 * d34)
    sy = (mu_l * n1 * d14, mu_l * n2 * d23, mu_l * n3 * d23, mu_l * n4 * d14)
    return res, sx, sy, xs, ys


def M_bar(m: float, I: float, x0: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """(48) with x_ICR = x0: diag(m, m x0^2 + I)."""
    return ((m, 0.0), (0.0, m * x0 * x0 + I))


def C_bar(m: float, x0: float, omega: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """(47) with constant x0 (x_ICR dot = 0): m x0 omega [[0, 1], [-1, 0]]."""
    k = m * x0 * omega
    return ((0.0, k), (-k, 0.0))


def B_bar(r: float, c: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """(50): (1/r) [[1, 1], [-c, c]]."""
    return ((1.0 / r, 1.0 / r), (-c / r, c / r))


def R_bar(sum_fs: float, sum_fl: float, m_r: float, x0: float) -> tuple[float, float]:
    """S^T R with S of (62). Departure: (49) mixes frames; computed directly (docs/paper-notes.md) it is
    [sum F_si, -x0 sum F_li + M_r]."""
    return (sum_fs, -x0 * sum_fl + m_r)


def constrained_rhs(t: float, x: Sequence[float], u: Sequence[float], p: Plant) -> list[float]:
    """Reduced dynamics (46) with (47)-(50), x_ICR = x_icr0 constant, and kinematics (14), (62).

    M_bar eta_dot = B_bar tau - C_bar eta - R_bar, eta = [v_x, omega].
    """
    c = plant_constants(p)
    X, Y, theta, v, w = x[0], x[1], x[2], x[3], x[4]
    x0 = c.x_icr0
    return _constrained_rates(theta, v, w, u[0], u[1], _friction(X, Y, v, -x0 * w, w, c)[0], c)


def constrained_velocity_jacobian(x: Sequence[float], u: Sequence[float], p: Plant) -> Mat2:
    """d(v_x_dot, omega_dot)/d(v_x, omega) of constrained_rhs (analytic; mu(X, Y) held)."""
    c = plant_constants(p)
    X, Y, v, w = x[0], x[1], x[3], x[4]
    x0 = c.x_icr0
    _, sx, sy, xs, ys = _friction(X, Y, v, -x0 * w, w, c)
    return _constrained_jacobian(v, w, sx, sy, xs, ys, c)


def constrained_rhs_jacobian(t: float, x: Sequence[float], u: Sequence[float], p: Plant
                             ) -> tuple[list[float], Mat2]:
    """(constrained_rhs, constrained_velocity_jacobian) at one point from one friction evaluation
    (the integrator needs both at the start of each step; the same arithmetic as the two)."""
    c = plant_constants(p)
    X, Y, theta, v, w = x[0], x[1], x[2], x[3], x[4]
    x0 = c.x_icr0
    res, sx, sy, xs, ys = _friction(X, Y, v, -x0 * w, w, c)
    return _constrained_rates(theta, v, w, u[0], u[1], res, c), _constrained_jacobian(v, w, sx, sy, xs, ys, c)


def _constrained_rates(theta: float, v: float, w: float, tau_l: float, tau_r: float, res: Vec3,
                       p: PlantConstants) -> list[float]:
    """(46) with (47)-(50) and (14), (62), given the friction resultant `res` of friction_body."""
    x0 = p.x_icr0
    sfs, sfl, mr = res
    m = p.m
    m22 = m * x0 * x0 + p.I
    dv = ((tau_l + tau_r) / p.r - m * x0 * w * w - sfs) / m
    dw = (p.c * (tau_r - tau_l) / p.r + m * x0 * w * v - (-x0 * sfl + mr)) / m22
    dX, dY, dth = pose_rate(theta, v, w, x0)
    return [dX, dY, dth, dv, dw]


def _constrained_jacobian(v: float, w: float, sx: Vec4, sy: Vec4, xs: Vec4, ys: Vec4, p: PlantConstants
                          ) -> Mat2:
    """The velocity block of d constrained_rhs / dx from friction_body's per-wheel slopes."""
    x0, m = p.x_icr0, p.m
    m22 = m * x0 * x0 + p.I
    sum_sx = sx[0] + sx[1] + sx[2] + sx[3]
    sum_sxy = sx[0] * ys[0] + sx[1] * ys[1] + sx[2] * ys[2] + sx[3] * ys[3]
    sum_sxyy = sx[0] * ys[0] * ys[0] + sx[1] * ys[1] * ys[1] + sx[2] * ys[2] * ys[2] + sx[3] * ys[3] * ys[3]
    # ** 2 stays: compiled, math.pow(d, 2.0) becomes d * d (the C compiler folds it), which can differ from
    # Python's libm pow(d, 2) in the last bit (seen at the kinematic controller's V1)
    sum_syd2 = (sy[0] * (xs[0] - x0) ** 2 + sy[1] * (xs[1] - x0) ** 2 + sy[2] * (xs[2] - x0) ** 2
                + sy[3] * (xs[3] - x0) ** 2)
    return ((-sum_sx / m, (-2.0 * m * x0 * w + sum_sxy) / m),
            ((m * x0 * w + sum_sxy) / m22, (m * x0 * v - sum_syd2 - sum_sxyy) / m22))


def free_body_rhs(t: float, x: Sequence[float], u: Sequence[float], p: Plant) -> list[float]:
    """Free-body dynamics (42) written in the local frame, with (1) for the pose.

    m (v_x_dot - omega v_y) = (tau_L + tau_R)/r - sum F_si,
    m (v_y_dot + omega v_x) = -sum F_li,
    I omega_dot = c (tau_R - tau_L)/r - M_r   (the rows of (42) rotated by -theta).
    """
    c = plant_constants(p)
    X, Y, theta, vx, vy, w = x[0], x[1], x[2], x[3], x[4], x[5]
    return _free_body_rates(theta, vx, vy, w, u[0], u[1], _friction(X, Y, vx, vy, w, c)[0], c)


def free_body_velocity_jacobian(x: Sequence[float], u: Sequence[float], p: Plant) -> Mat3:
    """d(v_x_dot, v_y_dot, omega_dot)/d(v_x, v_y, omega) of free_body_rhs (analytic; mu held)."""
    c = plant_constants(p)
    X, Y, vx, vy, w = x[0], x[1], x[3], x[4], x[5]
    _, sx, sy, xs, ys = _friction(X, Y, vx, vy, w, c)
    return _free_body_jacobian(vx, vy, w, sx, sy, xs, ys, c)


def free_body_rhs_jacobian(t: float, x: Sequence[float], u: Sequence[float], p: Plant
                           ) -> tuple[list[float], Mat3]:
    """(free_body_rhs, free_body_velocity_jacobian) at one point from one friction evaluation."""
    c = plant_constants(p)
    X, Y, theta, vx, vy, w = x[0], x[1], x[2], x[3], x[4], x[5]
    res, sx, sy, xs, ys = _friction(X, Y, vx, vy, w, c)
    return (_free_body_rates(theta, vx, vy, w, u[0], u[1], res, c),
            _free_body_jacobian(vx, vy, w, sx, sy, xs, ys, c))


def _free_body_rates(theta: float, vx: float, vy: float, w: float, tau_l: float, tau_r: float, res: Vec3,
                     p: PlantConstants) -> list[float]:
    """(42) in the local frame and (1), given the friction resultant `res` of friction_body."""
    sfs, sfl, mr = res
    m = p.m
    dvx = ((tau_l + tau_r) / p.r - sfs) / m + w * vy
    dvy = -sfl / m - w * vx
    dw = (p.c * (tau_r - tau_l) / p.r - mr) / p.I
    dX, dY = body_to_world(theta, vx, vy)
    return [dX, dY, w, dvx, dvy, dw]


def _free_body_jacobian(vx: float, vy: float, w: float, sx: Vec4, sy: Vec4, xs: Vec4, ys: Vec4,
                        p: PlantConstants) -> Mat3:
    """The velocity block of d free_body_rhs / dx from friction_body's per-wheel slopes."""
    m, I = p.m, p.I
    ssx, ssy = sx[0] + sx[1] + sx[2] + sx[3], sy[0] + sy[1] + sy[2] + sy[3]
    sxy = sx[0] * ys[0] + sx[1] * ys[1] + sx[2] * ys[2] + sx[3] * ys[3]
    syx = sy[0] * xs[0] + sy[1] * xs[1] + sy[2] * xs[2] + sy[3] * xs[3]
    rot = ((sy[0] * xs[0] * xs[0] + sy[1] * xs[1] * xs[1] + sy[2] * xs[2] * xs[2] + sy[3] * xs[3] * xs[3])
           + (sx[0] * ys[0] * ys[0] + sx[1] * ys[1] * ys[1] + sx[2] * ys[2] * ys[2] + sx[3] * ys[3] * ys[3]))
    return ((-ssx / m, w, sxy / m + vy),
            (-w, -ssy / m, -syx / m - vx),
            (sxy / I, -syx / I, -rot / I))
