"""Wheel-ground friction: (18)-(24) and the resultant forces (30)-(33), plus the surface maps.

Departure from (23)-(24), per docs/paper-notes.md: the per-wheel forces use the normal force N_i of (19),
F_li = mu_l N_i sgn_hat(v_iy), F_si = mu_s N_i sgn_hat(v_ix), instead of m g.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Final

from .kinematics import Vec2, Vec3, Vec4
from .params import G

__all__ = ["sgn_hat", "sgn_hat_slope", "normal_forces", "wheel_forces", "friction_coefficients",
           "resultant_body"]

_TWO_OVER_PI: Final = 2.0 / math.pi
_ATAN: Final = math.atan   # mypyc has no native atan: a Final is a C static, math.atan a module lookup per call
_G: Final = G   # compiled, a Final global is a C static (a plain one is a dict lookup per read)


def sgn_hat(sigma: float, k_s: float) -> float:
    """Smooth sign (21): (2/pi) arctan(k_s sigma); tends to sgn(sigma) as k_s -> inf (22)."""
    return _TWO_OVER_PI * _ATAN(k_s * sigma)


def sgn_hat_slope(sigma: float, k_s: float) -> float:
    """d sgn_hat / d sigma of (21): (2/pi) k_s / (1 + (k_s sigma)^2)."""
    ks = k_s * sigma
    return _TWO_OVER_PI * k_s / (1.0 + ks * ks)


def normal_forces(a: float, b: float, m: float) -> Vec4:
    """(19): N_1 = N_4 = b m g / (2(a+b)), N_2 = N_3 = a m g / (2(a+b))."""
    rear = b * m * _G / (2.0 * (a + b))
    front = a * m * _G / (2.0 * (a + b))
    return (rear, front, front, rear)


def friction_coefficients(X: float, Y: float, friction_map: int, mu_l: float, mu_s: float,
                          wavelength: float) -> Vec2:
    """Friction coefficients (mu_l, mu_s) at the COM position (X, Y) (section 4, Fig. 10).

    The paper's Fig. 10 is not in the text. Map 0 ("constant") returns (mu_l, mu_s). Map 1
    ("waves", this project's choice) is smooth and spans Table 1's ranges exactly:
    mu_l = 0.5 + 0.3 sin(kX) cos(kY), mu_s = 0.1 + 0.08 cos(kX) sin(kY), k = 2 pi / wavelength.
    """
    if friction_map == 0:
        return mu_l, mu_s
    k = 2.0 * math.pi / wavelength
    return (0.5 + 0.3 * math.sin(k * X) * math.cos(k * Y),
            0.1 + 0.08 * math.cos(k * X) * math.sin(k * Y))


def wheel_forces(v_ix: Sequence[float], v_iy: Sequence[float], normals: Sequence[float],
                 mu_l: float, mu_s: float, k_s: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Per-wheel friction (23)-(24) with N_i: (F_s1..F_s4, F_l1..F_l4), resisting motion."""
    fs = tuple(mu_s * n * sgn_hat(v, k_s) for v, n in zip(v_ix, normals))
    fl = tuple(mu_l * n * sgn_hat(v, k_s) for v, n in zip(v_iy, normals))
    return fs, fl


def resultant_body(fs: Vec4, fl: Vec4, a: float, b: float, c: float) -> Vec3:
    """Resultant friction in the local frame: (sum F_si, sum F_li, M_r) with M_r of (32).

    (30)-(31) are these sums rotated into the inertial frame.
    """
    m_r = (-a * (fl[0] + fl[3]) + b * (fl[1] + fl[2])
           + c * (-(fs[0] + fs[1]) + fs[2] + fs[3]))
    return (fs[0] + fs[1] + fs[2] + fs[3], fl[0] + fl[1] + fl[2] + fl[3], m_r)
