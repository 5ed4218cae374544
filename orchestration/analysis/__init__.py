"""Linearized-loop analysis of the SSMR co-simulation with python-control (docs/analysis.md).

Modules: `systems` (a `ct.nlsys` per FMU model from the modelmath functions, the closed loop of
a level with `ct.interconnect`), `operating` (operating points, linearization), `loops` (loop
transfer functions, margins, bandwidth, poles, figures), `sampled` (the master's sampled-data
loop at the chosen rates, slowest rates, `predict_unstable`), `report` (tables and markdown),
`cli` (`ssmr-cosim analyze`).
"""
from __future__ import annotations

__all__ = ["systems", "operating", "loops", "sampled", "report", "cli", "predict_unstable"]


def predict_unstable(system, info) -> list[str]:
    """`sampled.predict_unstable`, imported lazily (python-control loads only when it is used)."""
    from .sampled import predict_unstable as _predict
    return _predict(system, info)
