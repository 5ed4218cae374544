"""DC drive of the SSMR: (51)-(59), one side = two series motors on one gear pair.

Per side: tau = 2 k_i n i_a (58); u_va = 2 L_a di_a/dt + 2 R_a i_a + 2 k_e n omega_w (59).
"""
from __future__ import annotations

import math

from .params import DriveParams

__all__ = ["torque", "current_rate", "current_step", "steady_current", "free_running_speed",
           "clip"]


def clip(value: float, limit: float) -> float:
    """Saturate `value` to [-limit, limit]."""
    return limit if value > limit else (-limit if value < -limit else value)


def torque(i_a: float, p: DriveParams) -> float:
    """(58): side torque tau = 2 k_i n i_a [N.m]."""
    return 2.0 * p.k_i * p.n * i_a


def current_rate(i_a: float, u_va: float, omega_w: float, p: DriveParams) -> float:
    """(59) solved for di_a/dt: (u_va - 2 R_a i_a - 2 k_e n omega_w) / (2 L_a)."""
    return (u_va - 2.0 * p.R_a * i_a - 2.0 * p.k_e * p.n * omega_w) / (2.0 * p.L_a)


def steady_current(u_va: float, omega_w: float, p: DriveParams) -> float:
    """Steady state of (59): i_a = (u_va - 2 k_e n omega_w) / (2 R_a)."""
    return (u_va - 2.0 * p.k_e * p.n * omega_w) / (2.0 * p.R_a)


def free_running_speed(u_va: float, p: DriveParams) -> float:
    """Wheel speed at zero current of (59): omega_w = u_va / (2 k_e n) [rad/s]."""
    return u_va / (2.0 * p.k_e * p.n)


def current_step(i_a: float, u_va: float, omega_w: float, h: float, p: DriveParams) -> float:
    """Exact solution of (59) over h with u_va and omega_w held, then the current limit.

    i(h) = i_ss + (i0 - i_ss) exp(-h R_a / L_a). The electrical time constant L_a/R_a (56 us)
    is far below any communication step, so no explicit integrator is used. The limit
    |i_a| <= i_max (Table 1) models a current-limited amplifier: the response is monotonic
    within a step, so clipping the end value equals clipping the whole trajectory, and the
    current then stays at the limit.
    """
    i_ss = steady_current(u_va, omega_w, p)
    i_new = i_ss + (i_a - i_ss) * math.exp(-h * p.R_a / p.L_a)
    return clip(i_new, p.i_max)
