"""One monolithic ODE of a level's equations, built from modelmath and solved by scipy (the bench's yardstick).

`monolithic_run` composes the instances of a resolved system from `modelmath.blocks` (each component's
``*_rhs`` and ``*_outputs``, the functions its FMU wrapper and the analysis call too), with every controller
continuous (the motor law with the inductance L_a of (145), not its ZOH gain), connects them as the system's
connections say, and integrates the stacked state with `scipy.integrate.solve_ivp` (Radau by default). It is
the bench's reference for the cost of simulating the same equations without co-simulation, and for how far
the co-simulation's late errors are from the continuous closed loop's. `fastest_accurate` picks the anchor
fairly: the fastest of scipy's solvers (`SOLVERS`, each at the loosest of `TOLERANCES` that is accurate)
whose late errors X~, Y~, theta~ stay within a tube around a reference run's.

Algebraic evaluation per right-hand side: the instances whose connected outputs depend on no input (plant,
drive, reference) first, then those with direct feedthrough (kinematic, dynamic, motor controllers) in
topological order of their connections. Like the analysis, this layer reads the model math (numpy only, no
FMU); the co-simulation never does.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import pandas as pd

__all__ = ["Composition", "compose", "monolithic_run", "MonolithicResult", "Attempt", "fastest_accurate",
           "SOLVERS", "TOLERANCES"]

SOLVERS = ("LSODA", "BDF", "Radau", "RK45")
"""The `solve_ivp` methods `fastest_accurate` tries (the order only saves time: a run slower than the
fastest accurate one so far is stopped)."""
TOLERANCES = (1e-4, 1e-6, 1e-8)
"""rtol = atol of each try, loosest first; a method stops at its first accurate one (tighter is slower)."""

from modelmath.composition import Composition, compose  # noqa: E402  (the one composition)


@dataclass(frozen=True)
class MonolithicResult:
    """`monolithic_run`'s outcome: the recorded signals, the solver's wall time and its statistics."""

    frame: pd.DataFrame
    wall_seconds: float
    nfev: int
    njev: int
    success: bool
    message: str
    over_budget: bool = False


class _OverBudget(Exception):
    pass


def monolithic_run(system, *, method: str = "Radau", rtol: float = 1e-8, atol: float = 1e-8,
                   output_interval: float = 0.01, budget: float | None = None) -> MonolithicResult:
    """Integrate the system's `Composition` from its start to its stop time with `solve_ivp`.

    Parameters
    ----------
    system : orchestration.engine.system.System
        The resolved system (its instances' models, parameters and connections).
    method, rtol, atol : str, float, float
        `solve_ivp`'s method and tolerances.
    output_interval : float
        Spacing of the recorded rows [s] (dense output, evaluated after the timing).
    budget : float, optional
        Wall seconds after which the integration is stopped (``over_budget``, not ``success``).

    Returns
    -------
    MonolithicResult
        ``frame`` (``time`` then ``instance.output``), ``wall_seconds`` of composition plus integration.
    """
    from scipy.integrate import solve_ivp

    started = time.perf_counter()
    comp = compose(system)
    x0 = comp.initial_state()
    rhs = comp.rhs
    if budget is not None:
        deadline = started + budget
        calls = [0]

        def rhs(t, x):
            calls[0] += 1
            if time.perf_counter() > deadline:
                raise _OverBudget
            return comp.rhs(t, x)
    try:
        sol = solve_ivp(rhs, (system.start_time, system.stop_time), x0, method=method, rtol=rtol, atol=atol,
                        dense_output=True)
    except _OverBudget:
        return MonolithicResult(pd.DataFrame(), time.perf_counter() - started, calls[0], 0, False,
                                f"stopped after {budget:.2f} s", over_budget=True)
    wall = time.perf_counter() - started
    n = int(round((system.stop_time - system.start_time) / output_interval))
    times = system.start_time + output_interval * np.arange(n + 1)
    rows = [comp.signals(t, sol.sol(t)) for t in times] if sol.success else []
    frame = pd.DataFrame(rows)
    frame.insert(0, "time", times[:len(rows)])
    return MonolithicResult(frame, wall, int(sol.nfev), int(sol.njev), bool(sol.success), str(sol.message))


@dataclass(frozen=True)
class Attempt:
    """One try of `fastest_accurate`: the method, rtol (= atol), its run, the late error gap to the
    reference (`bench.late_error_gap`, None when the run failed or was stopped) and whether it is accurate."""

    method: str
    rtol: float
    result: MonolithicResult
    gap: dict | None
    accurate: bool


def fastest_accurate(system, reference: pd.DataFrame, settle_time: float, tol: float, *,
                     solvers=SOLVERS, tolerances=TOLERANCES) -> tuple[Attempt | None, list[Attempt]]:
    """The fastest accurate monolithic run of `system`, and every try.

    Accurate: after `settle_time`, each of X~, Y~, theta~ (`bench.LATE_SIGNALS`) within `tol` of the
    `reference` frame's (a co-simulation on the same output grid). Each method of `solvers` runs at the
    tolerances of `tolerances`, loosest first, up to its first accurate run; a run taking longer than the
    fastest accurate run so far is stopped (it cannot win, nor can the tighter tolerances after it).

    Returns
    -------
    (Attempt or None, list of Attempt)
        The winner (None if no run was accurate) and every try in order.
    """
    from . import late_error_gap
    best: Attempt | None = None
    attempts: list[Attempt] = []
    for method in solvers:
        for rtol in tolerances:
            res = monolithic_run(system, method=method, rtol=rtol, atol=rtol,
                                 budget=None if best is None else best.result.wall_seconds)
            gap = late_error_gap(reference, res.frame, settle_time) if res.success else None
            accurate = gap is not None and all(d <= tol for _, _, d in gap.values())
            attempt = Attempt(method, rtol, res, gap, accurate)
            attempts.append(attempt)
            if res.over_budget:
                break
            if accurate:
                if best is None or res.wall_seconds < best.result.wall_seconds:
                    best = attempt
                break
    return best, attempts
