"""Kinematic error transformation (63), (76)-(97).

q_tilde = q - q_r (63); Z = [w, z1, z2] = P(theta, theta_tilde) q_tilde (76), (93);
u = T^-1 eta - [omega_r, v_r cos z1 - x0 omega_r sin z1] (94); eta = T u + Pi (96), (97).
theta_tilde is never wrapped (docs/paper-notes.md): the law is smooth on the real line.
"""
from __future__ import annotations

import math

__all__ = ["errors", "auxiliary", "P_matrix", "drift_f", "T_matrix", "T_inverse", "Pi_vector",
           "u_from_eta", "eta_from_u", "l_rate", "Pi_rate"]


def errors(q: tuple[float, float, float], q_r: tuple[float, float, float]) -> tuple[float, float, float]:
    """(63): q_tilde = q - q_r = [X~, Y~, theta~] (theta~ not wrapped)."""
    return (q[0] - q_r[0], q[1] - q_r[1], q[2] - q_r[2])


def auxiliary(q_tilde: tuple[float, float, float], theta: float, x0: float) -> tuple[float, float, float, float]:
    """(78), (79), (88) and l of (95): returns (w, z1, z2, l).

    z1 = theta~, z2 = X~ cos(theta) + Y~ sin(theta), l = X~ sin(theta) - Y~ cos(theta),
    w = -z1 z2 + 2 (l - x0 z1).
    """
    ct, st = math.cos(theta), math.sin(theta)
    X_t, Y_t, z1 = q_tilde[0], q_tilde[1], q_tilde[2]
    z2 = X_t * ct + Y_t * st
    l = X_t * st - Y_t * ct
    return (-z1 * z2 + 2.0 * (l - x0 * z1), z1, z2, l)


def P_matrix(theta: float, theta_tilde: float, x0: float):
    """(93): the matrix with Z = P q_tilde (nonsingular: det P = -2 for every argument)."""
    ct, st = math.cos(theta), math.sin(theta)
    return ((-theta_tilde * ct + 2.0 * st, -theta_tilde * st - 2.0 * ct, -2.0 * x0),
            (0.0, 0.0, 1.0),
            (ct, st, 0.0))


def drift_f(z1: float, z2: float, v_r: float, omega_r: float, x0: float) -> float:
    """(92): f = 2 [-v_r sin z1 + omega_r (x0 + z2 - x0 cos z1)]."""
    return 2.0 * (-v_r * math.sin(z1) + omega_r * (x0 + z2 - x0 * math.cos(z1)))


def T_matrix(l: float):
    """(95): T = [[l, 1], [1, 0]]."""
    return ((l, 1.0), (1.0, 0.0))


def T_inverse(l: float):
    """(95): T^-1 = [[0, 1], [1, -l]]."""
    return ((0.0, 1.0), (1.0, -l))


def Pi_vector(z1: float, l: float, v_r: float, omega_r: float, x0: float) -> tuple[float, float]:
    """(97): Pi = [v_r cos z1 + omega_r (-x0 sin z1 + l), omega_r]."""
    return (v_r * math.cos(z1) + omega_r * (-x0 * math.sin(z1) + l), omega_r)


def u_from_eta(v_x: float, omega: float, z1: float, l: float, v_r: float, omega_r: float,
               x0: float) -> tuple[float, float]:
    """(94): u = T^-1 eta - [omega_r, v_r cos z1 - x0 omega_r sin z1]."""
    return (omega - omega_r, v_x - l * omega - (v_r * math.cos(z1) - x0 * omega_r * math.sin(z1)))


def eta_from_u(u1: float, u2: float, z1: float, l: float, v_r: float, omega_r: float,
               x0: float) -> tuple[float, float]:
    """(96): eta = T u + Pi = [l u1 + u2 + Pi_1, u1 + omega_r]."""
    pi1, pi2 = Pi_vector(z1, l, v_r, omega_r, x0)
    return (l * u1 + u2 + pi1, u1 + pi2)


def l_rate(omega: float, z1: float, z2: float, v_r: float, omega_r: float, x0: float) -> float:
    """d l / dt along the constrained kinematics (14), (62), (64).

    l_dot = omega z2 + (X_dot sin th - Y_dot cos th) - (X_r_dot sin th - Y_r_dot cos th)
          = omega z2 + x0 omega - v_r sin z1 - x0 omega_r cos z1.
    """
    return omega * z2 + x0 * omega - v_r * math.sin(z1) - x0 * omega_r * math.cos(z1)


def Pi_rate(z1: float, z1_dot: float, l: float, l_dot: float, v_r: float, omega_r: float,
            v_r_dot: float, omega_r_dot: float, x0: float) -> tuple[float, float]:
    """Time derivative of Pi (97) (chain rule)."""
    s, c = math.sin(z1), math.cos(z1)
    return (v_r_dot * c - v_r * s * z1_dot + omega_r_dot * (-x0 * s + l)
            + omega_r * (-x0 * c * z1_dot + l_dot), omega_r_dot)
