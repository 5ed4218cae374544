"""Motor-level control law (136)-(145), with the factor-2 correction of docs/paper-notes.md."""
from __future__ import annotations

import math
from collections.abc import Sequence

from .params import DriveParams

__all__ = ["voltage_law", "zoh_gain"]


def zoh_gain(h: float, p: DriveParams) -> float:
    """Gain that replaces L_a in (145) for a voltage held over a step h (exact ZOH equivalent).

    With u held, (59) gives tau(h) - tau(0) = 2 k_i n (1 - e^{-h/T_e}) (i_ss - i_0), T_e = L_a/R_a.
    Asking for the increment h (tau_d_dot + k4 tau_tilde + B^T u_tilde) that (144) prescribes
    gives the gain R_a h / (1 - e^{-h/T_e}), which tends to L_a as h -> 0. Departure from the
    paper: (145) is a continuous-time law; applied through a ZOH at steps h >> T_e it would
    deliver only T_e/h of the prescribed torque rate (see docs/equations.md).
    """
    if h <= 0.0:
        return p.L_a
    x = h * p.R_a / p.L_a
    return p.R_a * h / (-math.expm1(-x))


def voltage_law(tau_d_dot: Sequence[float], tau_tilde: Sequence[float],
                coupling: Sequence[float], i_a: Sequence[float],
                omega_w: Sequence[float], p: DriveParams, k4: float, gain_L: float
                ) -> tuple[float, float]:
    """(145) corrected: u_va = gain_L (k_i n)^-1 (tau_d_dot + k4 tau_tilde + B^T u_tilde)
    + 2 R_a i_a + 2 k_e n omega_w, per side (L, R).

    The paper's (145) drops the factor 2 of (137) on the last two terms (docs/paper-notes.md); this is
    the law that makes (144) hold. `coupling` is B_bar_bar^T u_tilde from the dynamic level;
    `gain_L` is L_a (continuous) or zoh_gain(h) (sampled).
    """
    a = gain_L / (p.k_i * p.n)
    r2, e2 = 2.0 * p.R_a, 2.0 * p.k_e * p.n
    return (a * (tau_d_dot[0] + k4 * tau_tilde[0] + coupling[0]) + r2 * i_a[0] + e2 * omega_w[0],
            a * (tau_d_dot[1] + k4 * tau_tilde[1] + coupling[1]) + r2 * i_a[1] + e2 * omega_w[1])
