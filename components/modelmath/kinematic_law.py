"""Kinematic control law (98)-(102) with the tunable oscillator and (109).

Notation: J = [[0, -1], [1, 0]] (75), so J z = [-z2, z1]. g = (k1 w + f) / delta_d^2.
"""
from __future__ import annotations

import math
from collections.abc import Sequence

from .records import Kinematic, kinematic_constants

__all__ = ["delta_d", "z_d_initial", "LawTerms", "law", "oscillator_rate", "phase_rate",
           "u_d_rate", "kinematic_error_rate", "drift_rate"]


def delta_d(t: float, k: Kinematic) -> tuple[float, float, float]:
    """(102) and its first two time derivatives: alpha0 exp(-alpha1 t) + eps1."""
    kc = kinematic_constants(k)
    e = kc.alpha0 * math.exp(-kc.alpha1 * t)
    return (e + kc.eps1, -kc.alpha1 * e, kc.alpha1 * kc.alpha1 * e)


def z_d_initial(k: Kinematic) -> tuple[float, float]:
    """(109): z_d(0) = delta_d(0) [cos phi, sin phi]."""
    kc = kinematic_constants(k)
    return (kc.delta_d0 * math.cos(kc.phi), kc.delta_d0 * math.sin(kc.phi))


class LawTerms:
    """Signals of (98)-(101) at one instant, built at every controller evaluation (a plain class:
    compiled, a native one, built and read in C; a NamedTuple is built by Python code)."""

    g: float                          # (k1 w + f) / delta_d^2
    omega1: float                     # Omega_1 of (101)
    u_a: tuple[float, float]          # (99)
    u_d: tuple[float, float]          # (98)/(113)
    delta: tuple[float, float, float]

    def __init__(self, g: float, omega1: float, u_a: tuple[float, float], u_d: tuple[float, float],
                 delta: tuple[float, float, float]) -> None:
        self.g, self.omega1, self.u_a, self.u_d, self.delta = g, omega1, u_a, u_d, delta


def law(t: float, w: float, z: tuple[float, float], f: float, z_d: tuple[float, float],
        k: Kinematic) -> LawTerms:
    """(98)-(101): u = u_a - k2 z, u_a = g J z_d + Omega1 z_d,
    Omega1 = k2 + delta_dot/delta + w g."""
    kc = kinematic_constants(k)
    z1, z2, zd1, zd2 = z[0], z[1], z_d[0], z_d[1]
    d = delta_d(t, kc)
    g = (kc.k1 * w + f) / (d[0] * d[0])
    om1 = kc.k2 + d[1] / d[0] + w * g
    u_a = (-g * zd2 + om1 * zd1, g * zd1 + om1 * zd2)
    return LawTerms(g, om1, u_a, (u_a[0] - kc.k2 * z1, u_a[1] - kc.k2 * z2), d)


def oscillator_rate(t: float, z_d: Sequence[float], w: float, f: float,
                    k: Kinematic) -> tuple[float, float]:
    """(100): z_d_dot = (delta_dot/delta) z_d + (g + w Omega1) J z_d."""
    kc = kinematic_constants(k)
    zd1, zd2 = z_d[0], z_d[1]
    d = delta_d(t, kc)
    g = (kc.k1 * w + f) / (d[0] * d[0])
    om1 = kc.k2 + d[1] / d[0] + w * g
    rate = g + w * om1
    ratio = d[1] / d[0]
    return (ratio * zd1 - rate * zd2, ratio * zd2 + rate * zd1)


def phase_rate(t: float, w: float, f: float, k: Kinematic) -> float:
    """Angular rate of z_d in (100): writing z_d = delta_d [cos psi, sin psi], (100) is
    exactly psi_dot = g + w Omega1 with ||z_d|| = delta_d, which is (103)-(105)."""
    kc = kinematic_constants(k)
    d = delta_d(t, kc)
    g = (kc.k1 * w + f) / (d[0] * d[0])
    return g + w * (kc.k2 + d[1] / d[0] + w * g)


def kinematic_error_rate(u: Sequence[float], z: Sequence[float], f: float) -> tuple[float, float, float]:
    """(73)-(74): w_dot = u^T J^T z + f = u1 z2 - u2 z1 + f, z_dot = u."""
    return (u[0] * z[1] - u[1] * z[0] + f, u[0], u[1])


def u_d_rate(t: float, w: float, z: tuple[float, float], f: float, z_d: tuple[float, float],
             u: tuple[float, float], f_dot: float, k: Kinematic) -> tuple[float, float]:
    """Analytic time derivative of u_d (98)/(113), used by the dynamic level (114).

    `u` is the actual transformed velocity (94) from the measured eta, so z_dot = u and
    w_dot = u1 z2 - u2 z1 + f (73)-(74); `f_dot` is the derivative of (92) (see
    `drift_rate`). Chain rule through (99)-(102):
    g_dot = (k1 w_dot + f_dot)/delta^2 - 2 g delta_dot/delta,
    Omega1_dot = delta_ddot/delta - (delta_dot/delta)^2 + w_dot g + w g_dot,
    u_a_dot = g_dot J z_d + g J z_d_dot + Omega1_dot z_d + Omega1 z_d_dot,
    u_d_dot = u_a_dot - k2 u.
    """
    kc = kinematic_constants(k)
    z1, z2, zd1, zd2, u1, u2 = z[0], z[1], z_d[0], z_d[1], u[0], u[1]
    d0, d1, d2 = delta_d(t, kc)
    g = (kc.k1 * w + f) / (d0 * d0)
    ratio = d1 / d0
    om1 = kc.k2 + ratio + w * g
    w_dot = u1 * z2 - u2 * z1 + f
    g_dot = (kc.k1 * w_dot + f_dot) / (d0 * d0) - 2.0 * g * ratio
    om1_dot = d2 / d0 - ratio * ratio + w_dot * g + w * g_dot
    rot = g + w * om1
    zd_dot = (ratio * zd1 - rot * zd2, ratio * zd2 + rot * zd1)
    ua_dot = (-g_dot * zd2 - g * zd_dot[1] + om1_dot * zd1 + om1 * zd_dot[0],
              g_dot * zd1 + g * zd_dot[0] + om1_dot * zd2 + om1 * zd_dot[1])
    return (ua_dot[0] - kc.k2 * u1, ua_dot[1] - kc.k2 * u2)


def drift_rate(z1: float, z2: float, u: tuple[float, float], v_r: float, omega_r: float,
               v_r_dot: float, omega_r_dot: float, x0: float) -> float:
    """Time derivative of f (92) with z1_dot = u1, z2_dot = u2 (74)."""
    u1, u2 = u[0], u[1]
    s, c = math.sin(z1), math.cos(z1)
    return 2.0 * (-v_r_dot * s - v_r * c * u1 + omega_r_dot * (x0 + z2 - x0 * c)
                  + omega_r * (u2 + x0 * s * u1))
