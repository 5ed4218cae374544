"""The one linearizer of the model math (`linearize_block`: the rate check's and `ssmr-cosim analyze`'s), and the
linearized instances stacked over points."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from . import rules

__all__ = ["Part", "parts_of", "linearize_block", "Linear", "closed_loop"]


@dataclass(frozen=True)
class Part:
    """One instance as the check composes it: its model, states, and which of its inputs and outputs are
    connected (indices in interface order)."""

    name: str
    model: str
    nx: int
    inputs: tuple[int, ...]
    """Its connected inputs."""
    outputs: tuple[int, ...]
    """Its outputs that are the source of a connection."""
    feedthrough: frozenset[str]
    """Its inputs some output depends on directly."""
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]

    @classmethod
    def of(cls, name: str, model: str, nx: int, iface, pairs: Sequence[tuple[str, str]]) -> "Part":
        """Instance `name` of `model` with `nx` states and the interface `iface`, connected by `pairs`."""
        consumed, connected = {s for s, _ in pairs}, {t for _, t in pairs}
        return cls(name, model, nx, tuple(k for k, n in enumerate(iface.input_names) if f"{name}.{n}" in connected),
                   tuple(k for k, n in enumerate(iface.output_names) if f"{name}.{n}" in consumed),
                   frozenset(i for deps in iface.depends.values() for i in deps),
                   tuple(iface.input_names), tuple(iface.output_names))


def parts_of(case) -> list[Part]:
    """The `Part` of every instance of `case` (an `orchestration.check.Case`), in instance order."""
    from modelmath import blocks
    from modelmath.interfaces import INTERFACES
    pairs = [(c.source, c.target) for c in case.system.connections]
    ifaces = [(inst.name, INTERFACES[case.models[inst.name]]) for inst in case.system.instances]
    return [Part.of(name, iface.model, len(blocks.block(iface.model, case.record(name)).states), iface, pairs)
            for name, iface in ifaces]


def linearize_block(rhs: Callable | None, outputs: Callable, t: float, x: Sequence[float], u: Sequence[float],
                    cols: Sequence[int], rows: Sequence[int], central: bool = True
                    ) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """(A, B, C, D) of one block (`modelmath.blocks.Block`'s `rhs` and `outputs`) at (t, x, u) by central (or
    forward) differences with steps ``points.rel_step`` max(1, |v|): B and D over the inputs `cols` only, C and D
    over the outputs `rows` only."""
    rel = rules.get("points.rel_step")
    # lists of Python floats, not arrays: the compiled model math reads a list's items directly (the same doubles)
    x = [float(v) for v in x]
    u = [float(v) for v in u]
    nx, rows, cols = len(x), list(rows), list(cols)
    has_rhs = rhs is not None and nx > 0

    def ev(xx, uu):          # [f..., y_rows...] as one list (one array per block below, not per evaluation)
        y = outputs(t, xx, uu)
        return (list(rhs(t, xx, uu)) if has_rhs else []) + [y[r] for r in rows]
    plus, minus, widths = [], [], []
    base = None if central else ev(x, u)

    def column(v, j, at):    # one difference quotient's evaluations: v[j] moved, `at` evaluates the moved copy
        h = rel * max(1.0, abs(v[j]))
        vp, vm = v.copy(), v.copy()
        vp[j] += h
        vm[j] -= h if central else 0.0
        plus.append(at(vp))
        minus.append(at(vm) if central else base)
        widths.append(2 * h if central else h)
    for j in range(nx):
        column(x, j, lambda xx: ev(xx, u))
    for j in cols:
        column(u, j, lambda uu: ev(x, uu))
    nf = nx if has_rhs else 0
    width = nf + len(rows)
    if plus:
        J = ((np.array(plus, float).reshape(len(plus), width) - np.array(minus, float).reshape(len(plus), width))
             / np.array(widths)[:, None]).T           # column k: the difference quotient of variable k
    else:
        J = np.zeros((width, 0))
    A, B = (J[:nf, :nx].copy(), J[:nf, nx:].copy()) if nf else (np.zeros((nx, nx)), np.zeros((nx, len(cols))))
    C, D = J[nf:, :nx].copy(), J[nf:, nx:].copy()
    return A, B, C, D


@dataclass
class Linear:
    """One instance linearized at K points: (A, B, C, D) stacked, shapes (K, nx, nx), (K, nx, nu), (K, ny, nx),
    (K, ny, nu)."""

    A: NDArray
    B: NDArray
    C: NDArray
    D: NDArray

    @classmethod
    def stack(cls, mats: Sequence[tuple[NDArray, NDArray, NDArray, NDArray]]) -> "Linear":
        """The linearizations of `linearize_block` at each point, stacked."""
        return cls(*(np.stack([m[p] for m in mats]) for p in range(4)))

    def __iter__(self):
        return iter((self.A, self.B, self.C, self.D))

    def zoh(self, h: float) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """(Ad, Bd, C, D): zero-order hold over the step `h` [s] at every point (one batched expm; where A is zero
        at every point, exactly I + [[0, B h], [0, 0]] without one)."""
        A, B = self.A, self.B
        K, n, m = B.shape
        if n == 0:
            return np.zeros((K, 0, 0)), np.zeros((K, 0, m)), self.C, self.D
        if not A.any():
            return np.broadcast_to(np.eye(n), (K, n, n)).copy(), B * h, self.C, self.D
        import scipy.linalg as sla
        M = np.zeros((K, n + m, n + m))
        M[:, :n, :n] = A * h
        M[:, :n, n:] = B * h
        E = sla.expm(M)
        return E[:, :n, :n], E[:, :n, n:], self.C, self.D


def _port_index(parts: Sequence[Part]):
    out_pos = {p.name: {n: k for k, n in enumerate(p.output_names)} for p in parts}
    in_pos = {p.name: {n: k for k, n in enumerate(p.input_names)} for p in parts}
    return out_pos, in_pos


def closed_loop(parts: Sequence[Part], pairs: Sequence[tuple[str, str]], lin: dict[str, Linear]) -> NDArray:
    """The continuous closed loop's Jacobian A + B P (I - D P)^-1 C stacked over the points (P: connected inputs
    from connected outputs), states in instance order."""
    K = next(iter(lin.values())).A.shape[0]
    nx = sum(p.nx for p in parts)
    nu = sum(len(p.inputs) for p in parts)
    ny = sum(len(p.outputs) for p in parts)
    A, B = np.zeros((K, nx, nx)), np.zeros((K, nx, nu))
    C, D = np.zeros((K, ny, nx)), np.zeros((K, ny, nu))
    xo = uo = yo = 0
    urow, yrow = {}, {}
    out_pos, in_pos = _port_index(parts)
    for p in parts:
        Ai, Bi, Ci, Di = lin[p.name]
        A[:, xo:xo + p.nx, xo:xo + p.nx] = Ai
        B[:, xo:xo + p.nx, uo:uo + len(p.inputs)] = Bi
        C[:, yo:yo + len(p.outputs), xo:xo + p.nx] = Ci
        D[:, yo:yo + len(p.outputs), uo:uo + len(p.inputs)] = Di
        for c, j in enumerate(p.inputs):
            urow[(p.name, j)] = uo + c
        for r, j in enumerate(p.outputs):
            yrow[(p.name, j)] = yo + r
        xo, uo, yo = xo + p.nx, uo + len(p.inputs), yo + len(p.outputs)
    P = np.zeros((nu, ny))
    for s, tg in pairs:
        si, sv = s.split(".", 1)
        ti, tv = tg.split(".", 1)
        P[urow[(ti, in_pos[ti][tv])], yrow[(si, out_pos[si][sv])]] = 1.0
    Y = np.linalg.solve(np.eye(ny)[None] - D @ P[None], C)         # y = (I - D P)^-1 C x
    return A + B @ P[None] @ Y
