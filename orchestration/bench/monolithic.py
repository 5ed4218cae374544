"""One monolithic ODE of a level's equations, built from modelmath and solved by scipy (the bench's yardstick).

`monolithic_run` composes the instances of a resolved system from `modelmath.blocks` (each component's
``*_rhs`` and ``*_outputs``, the functions its FMU wrapper and the analysis call too), with every controller
continuous (the motor law with the inductance L_a of (145), not its ZOH gain), connects them as the system's
connections say, and integrates the stacked state with `scipy.integrate.solve_ivp` (Radau by default). It is
the bench's reference for the cost of simulating the same equations without co-simulation, and for how far
the co-simulation's late errors are from the continuous closed loop's.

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

__all__ = ["Composition", "compose", "monolithic_run", "MonolithicResult"]

from ..analysis.composition import Composition, compose  # noqa: E402  (the one composition)


@dataclass(frozen=True)
class MonolithicResult:
    """`monolithic_run`'s outcome: the recorded signals, the solver's wall time and its statistics."""

    frame: pd.DataFrame
    wall_seconds: float
    nfev: int
    njev: int
    success: bool
    message: str


def monolithic_run(system, *, method: str = "Radau", rtol: float = 1e-8, atol: float = 1e-8,
                   output_interval: float = 0.01) -> MonolithicResult:
    """Integrate the system's `Composition` from its start to its stop time with `solve_ivp`.

    Parameters
    ----------
    system : orchestration.engine.system.System
        The resolved system (its instances' models, parameters and connections).
    method, rtol, atol : str, float, float
        `solve_ivp`'s method and tolerances.
    output_interval : float
        Spacing of the recorded rows [s] (dense output, evaluated after the timing).

    Returns
    -------
    MonolithicResult
        ``frame`` (``time`` then ``instance.output``), ``wall_seconds`` of composition plus integration.
    """
    from scipy.integrate import solve_ivp

    started = time.perf_counter()
    comp = compose(system)
    x0 = comp.initial_state()
    sol = solve_ivp(comp.rhs, (system.start_time, system.stop_time), x0, method=method, rtol=rtol, atol=atol,
                    dense_output=True)
    wall = time.perf_counter() - started
    n = int(round((system.stop_time - system.start_time) / output_interval))
    times = system.start_time + output_interval * np.arange(n + 1)
    rows = [comp.signals(t, sol.sol(t)) for t in times] if sol.success else []
    frame = pd.DataFrame(rows)
    frame.insert(0, "time", times[:len(rows)])
    return MonolithicResult(frame, wall, int(sol.nfev), int(sol.njev), bool(sol.success), str(sol.message))
