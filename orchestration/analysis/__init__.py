"""Linearized-loop analysis of the SSMR co-simulation with python-control (docs/analysis.md).

Modules: `systems` (a `ct.nlsys` per FMU model from the modelmath functions, the closed loop of
a level with `ct.interconnect`), `operating` (operating points, linearization), `loops` (loop
transfer functions, margins, bandwidth, poles, figures), `sampled` (the master's sampled-data
loop at the chosen rates, slowest rates, `predict_unstable`), `transient` (the same check along
the continuous-time start of a run), `report` (tables and markdown), `cli` (`ssmr-cosim analyze`).
"""
from __future__ import annotations

__all__ = ["systems", "operating", "loops", "sampled", "transient", "report", "cli", "predict_unstable"]


def predict_unstable(system, info, start: bool | None = None) -> list[str]:
    """`ssmr-cosim run`'s warnings: `sampled.predict_unstable` (the quasi-steady loops), then
    `transient.start_messages` (the start; `start` as its `compute`: by default only when the
    continuous-time start is cached). Imported lazily: python-control loads only when used."""
    from .sampled import predict_unstable as _predict
    messages = _predict(system, info)
    if any("UNSTABLE" in m for m in messages):
        return messages           # the start does not matter when the end state cannot be held
    try:
        from .transient import start_messages
        messages += start_messages(system, info, start)
    except Exception as exc:      # the analysis must never stop a run
        messages.append(f"start check skipped: {exc}")
    return messages
