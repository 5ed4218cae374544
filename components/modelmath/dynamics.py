"""Plant dynamics: the free body (42) and the reduced model (46)-(50) with constraint (60).

States (SI, rad):
- constrained: x = [X, Y, theta, v_x, omega]; v_y = -x_icr0 omega by (60).
- free body:   x = [X, Y, theta, v_x, v_y, omega]; (v_x, v_y) in the local frame.
Inputs u = [tau_L, tau_R] [N.m], (39). Friction from friction.py with mu(X, Y).
"""
from __future__ import annotations

from .friction import (friction_coefficients, normal_forces, resultant_body, sgn_hat,
                       sgn_hat_slope)
from .kinematics import pose_rate, body_to_world, wheel_positions
from .params import PlantParams

__all__ = ["CONSTRAINED_STATES", "FREE_BODY_STATES", "INPUT_NAMES", "friction_body",
           "constrained_rhs", "free_body_rhs", "constrained_velocity_jacobian",
           "free_body_velocity_jacobian", "M_bar", "C_bar", "B_bar", "R_bar"]

CONSTRAINED_STATES = ("X", "Y", "theta", "v_x", "omega")
FREE_BODY_STATES = ("X", "Y", "theta", "v_x", "v_y", "omega")
INPUT_NAMES = ("tau_L", "tau_R")


def friction_body(X: float, Y: float, v_x: float, v_y: float, omega: float, p: PlantParams,
                  slopes: bool = False):
    """Friction resultant (sum F_s, sum F_l, M_r) of (23)-(24), (30)-(32) at the pose (X, Y).

    With `slopes`, also return the per-wheel slopes mu_s N_i sgn_hat'(v_ix), mu_l N_i sgn_hat'(v_iy)
    used by the integrator's Jacobian.
    """
    mu_l, mu_s = friction_coefficients(X, Y, p.friction_map, p.mu_l, p.mu_s, p.friction_wavelength)
    xs, ys = wheel_positions(p.a, p.b, p.c)
    normals = normal_forces(p.a, p.b, p.m)
    vix = [v_x - omega * y for y in ys]
    viy = [v_y + omega * x for x in xs]
    k_s = p.k_s
    fs = [mu_s * n * sgn_hat(v, k_s) for v, n in zip(vix, normals)]
    fl = [mu_l * n * sgn_hat(v, k_s) for v, n in zip(viy, normals)]
    res = resultant_body(fs, fl, p.a, p.b, p.c)
    if not slopes:
        return res
    sx = [mu_s * n * sgn_hat_slope(v, k_s) for v, n in zip(vix, normals)]
    sy = [mu_l * n * sgn_hat_slope(v, k_s) for v, n in zip(viy, normals)]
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


def constrained_rhs(t: float, x, u, p: PlantParams) -> list[float]:
    """Reduced dynamics (46) with (47)-(50), x_ICR = x_icr0 constant, and kinematics (14), (62).

    M_bar eta_dot = B_bar tau - C_bar eta - R_bar, eta = [v_x, omega].
    """
    X, Y, theta, v, w = x[0], x[1], x[2], x[3], x[4]
    tau_l, tau_r = u[0], u[1]
    x0 = p.x_icr0
    sfs, sfl, mr = friction_body(X, Y, v, -x0 * w, w, p)
    m = p.m
    m22 = m * x0 * x0 + p.I
    dv = ((tau_l + tau_r) / p.r - m * x0 * w * w - sfs) / m
    dw = (p.c * (tau_r - tau_l) / p.r + m * x0 * w * v - (-x0 * sfl + mr)) / m22
    dX, dY, dth = pose_rate(theta, v, w, x0)
    return [dX, dY, dth, dv, dw]


def constrained_velocity_jacobian(x, u, p: PlantParams) -> tuple[tuple[float, float], tuple[float, float]]:
    """d(v_x_dot, omega_dot)/d(v_x, omega) of constrained_rhs (analytic; mu(X, Y) held)."""
    X, Y, v, w = x[0], x[1], x[3], x[4]
    x0, m = p.x_icr0, p.m
    m22 = m * x0 * x0 + p.I
    _, sx, sy, xs, ys = friction_body(X, Y, v, -x0 * w, w, p, slopes=True)
    sum_sx = sum(sx)
    sum_sxy = sum(s * y for s, y in zip(sx, ys))
    sum_sxyy = sum(s * y * y for s, y in zip(sx, ys))
    sum_syd2 = sum(s * (xi - x0) ** 2 for s, xi in zip(sy, xs))
    return ((-sum_sx / m, (-2.0 * m * x0 * w + sum_sxy) / m),
            ((m * x0 * w + sum_sxy) / m22, (m * x0 * v - sum_syd2 - sum_sxyy) / m22))


def free_body_rhs(t: float, x, u, p: PlantParams) -> list[float]:
    """Free-body dynamics (42) written in the local frame, with (1) for the pose.

    m (v_x_dot - omega v_y) = (tau_L + tau_R)/r - sum F_si,
    m (v_y_dot + omega v_x) = -sum F_li,
    I omega_dot = c (tau_R - tau_L)/r - M_r   (the rows of (42) rotated by -theta).
    """
    X, Y, theta, vx, vy, w = x[0], x[1], x[2], x[3], x[4], x[5]
    tau_l, tau_r = u[0], u[1]
    sfs, sfl, mr = friction_body(X, Y, vx, vy, w, p)
    m = p.m
    dvx = ((tau_l + tau_r) / p.r - sfs) / m + w * vy
    dvy = -sfl / m - w * vx
    dw = (p.c * (tau_r - tau_l) / p.r - mr) / p.I
    dX, dY = body_to_world(theta, vx, vy)
    return [dX, dY, w, dvx, dvy, dw]


def free_body_velocity_jacobian(x, u, p: PlantParams):
    """d(v_x_dot, v_y_dot, omega_dot)/d(v_x, v_y, omega) of free_body_rhs (analytic; mu held)."""
    X, Y, vx, vy, w = x[0], x[1], x[3], x[4], x[5]
    m, I = p.m, p.I
    _, sx, sy, xs, ys = friction_body(X, Y, vx, vy, w, p, slopes=True)
    ssx, ssy = sum(sx), sum(sy)
    sxy = sum(s * y for s, y in zip(sx, ys))
    syx = sum(s * xi for s, xi in zip(sy, xs))
    rot = sum(s * xi * xi for s, xi in zip(sy, xs)) + sum(s * y * y for s, y in zip(sx, ys))
    return ((-ssx / m, w, sxy / m + vy),
            (-w, -ssy / m, -syx / m - vx),
            (sxy / I, -syx / I, -rot / I))
