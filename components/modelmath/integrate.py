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
from typing import Any, Callable, Final, Sequence

__all__ = ["rk4", "ros2", "substeps_for"]

GAMMA: Final = 1.0 + 1.0 / math.sqrt(2.0)


def substeps_for(h: float, h_max: float) -> int:
    """Number of equal substeps so that each is <= h_max (at least 1)."""
    return max(1, math.ceil(h / h_max - 1e-9))


def rk4(f: Callable[[float, list[float], Any, Any], list[float]], t: float, x: Sequence[float], u: Any,
        h: float, params: Any, substeps: int = 1) -> list[float]:
    """Integrate x' = f(t, x, u, params) over [t, t + h] with `substeps` RK4 steps, u held."""
    xs: list[float] = list(x)
    dt = h / substeps
    n = len(xs)
    for k in range(substeps):
        tk = t + k * dt
        k1 = f(tk, xs, u, params)
        k2 = f(tk + dt / 2, [xs[i] + dt / 2 * k1[i] for i in range(n)], u, params)
        k3 = f(tk + dt / 2, [xs[i] + dt / 2 * k2[i] for i in range(n)], u, params)
        k4 = f(tk + dt, [xs[i] + dt * k3[i] for i in range(n)], u, params)
        xs = [xs[i] + dt / 6 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]) for i in range(n)]
    return xs


def _solve_block(w: list[list[float]], v: list[float], block: list[int]) -> None:
    """v[block] <- w^-1 v[block] for the 2x2 or 3x3 matrix w, by Cramer's rule (small,
    well-conditioned here)."""
    if len(block) == 2:
        i1, i2 = block[0], block[1]
        a11, a12, a21, a22 = w[0][0], w[0][1], w[1][0], w[1][1]
        r1, r2 = v[i1], v[i2]
        det = a11 * a22 - a12 * a21
        v[i1], v[i2] = (r1 * a22 - a12 * r2) / det, (a11 * r2 - a21 * r1) / det
        return
    (a11, a12, a13), (a21, a22, a23), (a31, a32, a33) = w[0], w[1], w[2]
    c11 = a22 * a33 - a23 * a32
    c12 = a23 * a31 - a21 * a33
    c13 = a21 * a32 - a22 * a31
    det = a11 * c11 + a12 * c12 + a13 * c13
    b1, b2, b3 = v[block[0]], v[block[1]], v[block[2]]
    v[block[0]] = (b1 * c11 + a12 * (a23 * b3 - b2 * a33) + a13 * (b2 * a32 - a22 * b3)) / det
    v[block[1]] = (a11 * (b2 * a33 - a23 * b3) + b1 * c12 + a13 * (a21 * b3 - b2 * a31)) / det
    v[block[2]] = (a11 * (a22 * b3 - b2 * a32) + a12 * (b2 * a31 - a21 * b3) + b1 * c13) / det


def ros2(f: Callable[[float, list[float], Any, Any], list[float]],
         jac_block: Callable[[list[float], Any, Any], Sequence[Sequence[float]]], block: Sequence[int],
         t: float, x: Sequence[float], u: Any, h: float, params: Any, substeps: int = 1,
         f_jac: Callable[[float, list[float], Any, Any], tuple[list[float], Sequence[Sequence[float]]]]
         | None = None) -> list[float]:
    """Integrate x' = f(t, x, u, params) over [t, t + h] with `substeps` ROS2 steps, u held.

    W = I - gamma dt J, where J is zero except the square block `block` x `block`, given by
    jac_block(x, u, params) at the start of each substep. `f_jac(t, x, u, params)`, if given,
    returns ``(f(t, x, u, params), jac_block(x, u, params))`` together (one evaluation of what
    they share) and replaces the two calls at the start of each substep.
    """
    xs: list[float] = list(x)
    n = len(xs)
    blk: list[int] = list(block)
    nb = len(blk)
    dt = h / substeps
    gdt = GAMMA * dt
    for k in range(substeps):
        tk = t + k * dt
        if f_jac is not None:
            f0, jb = f_jac(tk, xs, u, params)
        else:
            jb = jac_block(xs, u, params)
            f0 = f(tk, xs, u, params)
        w: list[list[float]] = [[(1.0 if i == j else 0.0) - gdt * jb[i][j] for j in range(nb)] for i in range(nb)]
        k1 = f0.copy()
        _solve_block(w, k1, blk)
        x1 = [xs[i] + dt * k1[i] for i in range(n)]
        f1 = f(tk + dt, x1, u, params)
        k2 = [f1[i] - 2.0 * k1[i] for i in range(n)]
        _solve_block(w, k2, blk)
        xs = [xs[i] + dt * (1.5 * k1[i] + 0.5 * k2[i]) for i in range(n)]
    return xs
