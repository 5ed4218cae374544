"""Fixed-step integrators (pure functions) used by the FMU wrappers.

- `rk4`: classical Runge-Kutta 4 for the non-stiff parts (reference model, oscillator).
- `ros2`: the two-stage L-stable Rosenbrock-W method ROS2 (Verwer, Spee, Blom, Hundsdorfer 1999,
  gamma = 1 + 1/sqrt(2)). It is second order for ANY approximation of the Jacobian, so the plant
  passes only the analytic Jacobian of its stiff velocity block (the friction slopes, which
  reach ~5000 1/s with k_s = 1000 s/m); the pose rows use the identity. Each step costs two
  right-hand sides, one Jacobian and two small linear solves, and is stable for any step.
"""
from __future__ import annotations

import math
from typing import Callable, Sequence

__all__ = ["rk4", "ros2", "substeps_for"]

GAMMA = 1.0 + 1.0 / math.sqrt(2.0)


def substeps_for(h: float, h_max: float) -> int:
    """Number of equal substeps so that each is <= h_max (at least 1)."""
    return max(1, math.ceil(h / h_max - 1e-9))


def rk4(f: Callable, t: float, x: Sequence[float], u, h: float, params, substeps: int = 1) -> list[float]:
    """Integrate x' = f(t, x, u, params) over [t, t + h] with `substeps` RK4 steps, u held."""
    x = list(x)
    dt = h / substeps
    n = len(x)
    for k in range(substeps):
        tk = t + k * dt
        k1 = f(tk, x, u, params)
        k2 = f(tk + dt / 2, [x[i] + dt / 2 * k1[i] for i in range(n)], u, params)
        k3 = f(tk + dt / 2, [x[i] + dt / 2 * k2[i] for i in range(n)], u, params)
        k4 = f(tk + dt, [x[i] + dt * k3[i] for i in range(n)], u, params)
        x = [x[i] + dt / 6 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]) for i in range(n)]
    return x


def _solve(a: Sequence[Sequence[float]], rhs: Sequence[float]) -> list[float]:
    """Solve a 2x2 or 3x3 linear system by Cramer's rule (small, well-conditioned here)."""
    if len(rhs) == 2:
        (a11, a12), (a21, a22) = a
        det = a11 * a22 - a12 * a21
        return [(rhs[0] * a22 - a12 * rhs[1]) / det, (a11 * rhs[1] - a21 * rhs[0]) / det]
    (a11, a12, a13), (a21, a22, a23), (a31, a32, a33) = a
    c11 = a22 * a33 - a23 * a32
    c12 = a23 * a31 - a21 * a33
    c13 = a21 * a32 - a22 * a31
    det = a11 * c11 + a12 * c12 + a13 * c13
    b1, b2, b3 = rhs
    x1 = (b1 * c11 + a12 * (a23 * b3 - b2 * a33) + a13 * (b2 * a32 - a22 * b3)) / det
    x2 = (a11 * (b2 * a33 - a23 * b3) + b1 * c12 + a13 * (a21 * b3 - b2 * a31)) / det
    x3 = (a11 * (a22 * b3 - b2 * a32) + a12 * (b2 * a31 - a21 * b3) + b1 * c13) / det
    return [x1, x2, x3]


def ros2(f: Callable, jac_block: Callable, block: Sequence[int], t: float, x: Sequence[float], u,
         h: float, params, substeps: int = 1, f_jac: Callable | None = None) -> list[float]:
    """Integrate x' = f(t, x, u, params) over [t, t + h] with `substeps` ROS2 steps, u held.

    W = I - gamma dt J, where J is zero except the square block `block` x `block`, given by
    jac_block(x, u, params) at the start of each substep. `f_jac(t, x, u, params)`, if given,
    returns ``(f(t, x, u, params), jac_block(x, u, params))`` together (one evaluation of what
    they share) and replaces the two calls at the start of each substep.
    """
    x = list(x)
    dt = h / substeps
    gdt = GAMMA * dt
    nb = len(block)
    for k in range(substeps):
        tk = t + k * dt
        if f_jac is not None:
            f0, jb = f_jac(tk, x, u, params)
        else:
            jb = jac_block(x, u, params)
            f0 = f(tk, x, u, params)
        if nb == 2:     # the constrained plant's block, written out (the same numbers as the general rows)
            (j11, j12), (j21, j22) = jb
            w: Sequence[Sequence[float]] = ((1.0 - gdt * j11, 0.0 - gdt * j12), (0.0 - gdt * j21, 1.0 - gdt * j22))
        else:
            w = [[(1.0 if i == j else 0.0) - gdt * jb[i][j] for j in range(nb)] for i in range(nb)]
        k1 = list(f0)
        sol = _solve(w, [f0[i] for i in block])
        for i, bi in enumerate(block):
            k1[bi] = sol[i]
        x1 = [xi + dt * ki for xi, ki in zip(x, k1)]
        f1 = f(tk + dt, x1, u, params)
        k2 = [fi - 2.0 * ki for fi, ki in zip(f1, k1)]
        sol = _solve(w, [k2[i] for i in block])
        for i, bi in enumerate(block):
            k2[bi] = sol[i]
        x = [xi + dt * (1.5 * ai + 0.5 * bi) for xi, ai, bi in zip(x, k1, k2)]
    return x
