"""Robust dynamic-level law (110)-(139) and the transformed dynamics it rests on.

Variables: T, Pi of (95), (97); eta_d = T u_d + Pi; u from the measured eta by (94).
Matrices of (111), with the reduced model (46)-(50) at x_ICR = x0:
M2 = T^T M_bar T,  C2 = T^T (C_bar T + M_bar T_dot),  R2 = T^T (C_bar Pi + M_bar Pi_dot + R_bar),
B2 = T^T B_bar.  (M2, C2, R2, B2 stand for the double-barred matrices.)
"""
from __future__ import annotations

import math

from .dynamics import B_bar, C_bar, M_bar, R_bar
from .friction import normal_forces, sgn_hat
from .kinematics import Mat2, Vec2, Vec4, wheel_positions
from .transform import Pi_rate, Pi_vector, l_rate

Regressor = tuple[Vec4, Vec4]
"""Y_d of (116) as its two rows."""

__all__ = ["Kinematics2", "transformed_state", "transformed_matrices", "regressor",
           "robust_term", "torque_law", "mat_vec", "transpose", "mat_mul", "solve2"]


def mat_vec(a: Mat2, v: Vec2) -> Vec2:
    """2x2 matrix times 2-vector."""
    return (a[0][0] * v[0] + a[0][1] * v[1], a[1][0] * v[0] + a[1][1] * v[1])


def transpose(a: Mat2) -> Mat2:
    """Transpose of a 2x2 matrix."""
    return ((a[0][0], a[1][0]), (a[0][1], a[1][1]))


def mat_mul(a: Mat2, b: Mat2) -> Mat2:
    """2x2 matrix product."""
    return ((a[0][0] * b[0][0] + a[0][1] * b[1][0], a[0][0] * b[0][1] + a[0][1] * b[1][1]),
            (a[1][0] * b[0][0] + a[1][1] * b[1][0], a[1][0] * b[0][1] + a[1][1] * b[1][1]))


def solve2(a: Mat2, v: Vec2) -> Vec2:
    """Solve the 2x2 system a x = v."""
    det = a[0][0] * a[1][1] - a[0][1] * a[1][0]
    return ((v[0] * a[1][1] - a[0][1] * v[1]) / det, (a[0][0] * v[1] - a[1][0] * v[0]) / det)


class Kinematics2:
    """What the transformed dynamics (110) need from the motion at one instant, built once per
    controller evaluation (a plain class: compiled, a native one, built and read in C)."""

    l: float
    l_dot: float
    omega: float
    Pi: tuple[float, float]
    Pi_dot: tuple[float, float]
    v_x: float

    def __init__(self, l: float, l_dot: float, omega: float, Pi: tuple[float, float],
                 Pi_dot: tuple[float, float], v_x: float) -> None:
        self.l, self.l_dot, self.omega, self.Pi, self.Pi_dot, self.v_x = l, l_dot, omega, Pi, Pi_dot, v_x


def transformed_state(v_x: float, omega: float, z1: float, z2: float, l: float, v_r: float,
                      omega_r: float, v_r_dot: float, omega_r_dot: float, x0: float) -> Kinematics2:
    """T, T_dot, Pi, Pi_dot of (95)-(97) along the measured motion (eta = [v_x, omega])."""
    l_dot = l_rate(omega, z1, z2, v_r, omega_r, x0)
    z1_dot = omega - omega_r
    return Kinematics2(l, l_dot, omega, Pi_vector(z1, l, v_r, omega_r, x0),
                       Pi_rate(z1, z1_dot, l, l_dot, v_r, omega_r, v_r_dot, omega_r_dot, x0), v_x)


def _friction_unit(v_x: float, omega: float, x0: float, a: float, b: float, c: float,
                   k_s: float) -> tuple[Vec2, Vec2]:
    """R_bar per unit (mu_s m) and per unit (mu_l m): R_bar = mu_s m Rs + mu_l m Rl.

    From (19), (23)-(24) with N_i, (32) and R_bar = [sum F_s, -x0 sum F_l + M_r] (docs/paper-notes.md),
    with v_ix = v_x - omega y_i and v_iy = omega (x_i - x0) (constraint (60)).
    """
    xs, ys = wheel_positions(a, b, c)
    n_rear, n_front, _, _ = normal_forces(a, b, 1.0)     # N_i / m of (19) (b 1.0 G = b G: the same numbers)
    # wheels 1, 2 share y_i (so v_ix) and 1, 4 share x_i (so v_iy): one smooth sign per pair
    g12, g34 = sgn_hat(v_x - omega * ys[0], k_s), sgn_hat(v_x - omega * ys[2], k_s)
    g14, g23 = sgn_hat(omega * (xs[0] - x0), k_s), sgn_hat(omega * (xs[1] - x0), k_s)
    ss = (n_rear * g12, n_front * g12, n_front * g34, n_rear * g34)
    sl = (n_rear * g14, n_front * g23, n_front * g23, n_rear * g14)
    rs = (ss[0] + ss[1] + ss[2] + ss[3], -(ys[0] * ss[0] + ys[1] * ss[1] + ys[2] * ss[2] + ys[3] * ss[3]))
    rl = (0.0, (xs[0] - x0) * sl[0] + (xs[1] - x0) * sl[1] + (xs[2] - x0) * sl[2] + (xs[3] - x0) * sl[3])
    return rs, rl


def transformed_matrices(kin: Kinematics2, m: float, I: float, mu_s: float, mu_l: float,
                         x0: float, a: float, b: float, c: float, r: float,
                         k_s: float) -> tuple[Mat2, Mat2, Vec2, Mat2]:
    """(110)-(111): (M2, C2, R2, B2) for the given physical parameters (a second, matrix-form
    route to the same quantities as `regressor`, used to check (114))."""
    T = ((kin.l, 1.0), (1.0, 0.0))
    Tt = transpose(T)
    T_dot = ((kin.l_dot, 0.0), (0.0, 0.0))
    Mb = M_bar(m, I, x0)
    Cb = C_bar(m, x0, kin.omega)
    rs, rl = _friction_unit(kin.v_x, kin.omega, x0, a, b, c, k_s)
    Rb = (mu_s * m * rs[0] + mu_l * m * rl[0], mu_s * m * rs[1] + mu_l * m * rl[1])
    M2 = mat_mul(Tt, mat_mul(Mb, T))
    CT = mat_mul(Cb, T)
    MTd = mat_mul(Mb, T_dot)
    C2 = mat_mul(Tt, ((CT[0][0] + MTd[0][0], CT[0][1] + MTd[0][1]), (CT[1][0] + MTd[1][0], CT[1][1] + MTd[1][1])))
    cp = mat_vec(Cb, kin.Pi)
    mp = mat_vec(Mb, kin.Pi_dot)
    R2 = mat_vec(Tt, (cp[0] + mp[0] + Rb[0], cp[1] + mp[1] + Rb[1]))
    B2 = mat_mul(Tt, B_bar(r, c))
    return M2, C2, R2, B2


def regressor(kin: Kinematics2, u_d: Vec2, u_d_dot: Vec2,
              x0: float, a: float, b: float, c: float, k_s: float) -> Regressor:
    """Regressor Y_d of (114)-(116): Y_d theta = M2 u_d_dot + C2 u_d + R2, theta = [m, I, mu_s m, mu_l m].

    Derivation (this project's; the paper gives Y_d only by name). Substituting eta = T u + Pi
    in (46) and multiplying by T^T:
        M2 u_d_dot + C2 u_d + R2 = T^T [ M_bar A + C_bar E + R_bar ],
    with the desired acceleration and velocity in eta coordinates
        A = T u_d_dot + T_dot u_d + Pi_dot,    E = T u_d + Pi,
    and T_dot = [[l_dot, 0], [0, 0]]. M_bar = m diag(1, x0^2) + I diag(0, 1),
    C_bar = m x0 omega [[0, 1], [-1, 0]], R_bar = mu_s m Rs + mu_l m Rl with
        Rs = [sum_i n_i s(v_ix), -sum_i y_i n_i s(v_ix)],  Rl = [0, sum_i (x_i - x0) n_i s(v_iy)],
        n_i = N_i / m from (19), s = sgn_hat (21), v_ix = v_x - omega y_i, v_iy = omega (x_i - x0).
    Hence the four columns of Y_d (each a 2-vector y_dj = [y_dj1, y_dj2] of (116)):
        y_d1 = T^T [A_1 + x0 omega E_2,  x0^2 A_2 - x0 omega E_1]     (mass m)
        y_d2 = T^T [0, A_2]                                            (inertia I)
        y_d3 = T^T Rs                                                  (mu_s m)
        y_d4 = T^T Rl                                                  (mu_l m)
    The friction columns use the measured velocities (the reduced model's R_bar depends on eta,
    not on the desired eta_d), as (125)-(128) require.
    Returns the 2x4 matrix as a tuple of two rows.
    """
    l, w = kin.l, kin.omega
    A = (l * u_d_dot[0] + u_d_dot[1] + kin.l_dot * u_d[0] + kin.Pi_dot[0],
         u_d_dot[0] + kin.Pi_dot[1])
    E = (l * u_d[0] + u_d[1] + kin.Pi[0], u_d[0] + kin.Pi[1])
    rs, rl = _friction_unit(kin.v_x, w, x0, a, b, c, k_s)
    c1, c2 = (A[0] + x0 * w * E[1], x0 * x0 * A[1] - x0 * w * E[0]), (0.0, A[1])   # the columns in eta
    # T^T = [[l, 1], [1, 0]] (T is symmetric)
    return ((l * c1[0] + c1[1], l * c2[0] + c2[1], l * rs[0] + rs[1], l * rl[0] + rl[1]),
            (c1[0], c2[0], rs[0], rl[0]))


def robust_term(Y: Regressor, u_tilde: Vec2, rho: float, eps2: float) -> Vec2:
    """(131): tau_a = Y_d rho^2 Y_d^T u~ / (||Y_d^T u~|| rho + eps2)."""
    y1, y2 = Y
    u1, u2 = u_tilde
    t1, t2, t3, t4 = (y1[0] * u1 + y2[0] * u2, y1[1] * u1 + y2[1] * u2, y1[2] * u1 + y2[2] * u2,
                      y1[3] * u1 + y2[3] * u2)
    norm = math.sqrt(t1 * t1 + t2 * t2 + t3 * t3 + t4 * t4)
    scale = rho * rho / (norm * rho + eps2)
    return (scale * (y1[0] * t1 + y1[1] * t2 + y1[2] * t3 + y1[3] * t4),
            scale * (y2[0] * t1 + y2[1] * t2 + y2[2] * t3 + y2[3] * t4))


def torque_law(w: float, z: Vec2, z_tilde: Vec2, Y: Regressor, theta0: Vec4, u_tilde: Vec2, l: float,
               k3: float, rho: float, eps2: float, r: float, c: float) -> tuple[Vec2, Vec2]:
    """(130)/(139): tau_d = B2^-1 (w J z + z~ + Y_d theta0 + tau_a + k3 u~), B2 = T^T B_bar.

    Returns (tau_d, B2^T u~); the second is the coupling term of the motor law (145).
    """
    ta = robust_term(Y, u_tilde, rho, eps2)
    y1, y2 = Y
    y0 = (y1[0] * theta0[0] + y1[1] * theta0[1] + y1[2] * theta0[2] + y1[3] * theta0[3],
          y2[0] * theta0[0] + y2[1] * theta0[1] + y2[2] * theta0[2] + y2[3] * theta0[3])
    rhs = (-w * z[1] + z_tilde[0] + y0[0] + ta[0] + k3 * u_tilde[0],
           w * z[0] + z_tilde[1] + y0[1] + ta[1] + k3 * u_tilde[1])
    T = ((l, 1.0), (1.0, 0.0))
    B2 = mat_mul(T, B_bar(r, c))
    return solve2(B2, rhs), mat_vec(transpose(B2), u_tilde)
