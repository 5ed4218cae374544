"""Linearized-loop analysis of the SSMR co-simulation with python-control (docs/analysis.md).

Modules: `systems` (a `ct.nlsys` per FMU model from the modelmath functions, the closed loop of
a level with `ct.interconnect`), `operating` (operating points, linearization), `loops` (loop
transfer functions, margins, bandwidth, poles, figures), `sampled` (the master's sampled-data
loop at the chosen rates at quasi-steady points, slowest rates, `predict_unstable`), `composition` (the
continuous closed loop of a level from `modelmath.blocks`), `tangent` (its trajectory and linearizations,
composed at the master's step events), `horizon` (the verdict of ``ssmr-cosim run`` over the whole run;
`horizon_rates` its slowest stable rates, `horizon_report` its messages and figure), `chatter` (a short
co-simulation of the start), `report` (tables and markdown), `cli`
(`ssmr-cosim analyze`).
"""
from __future__ import annotations

import os
from collections.abc import Iterator

from ..compiled import activate as _activate_compiled_modelmath

_activate_compiled_modelmath()   # before any analysis module imports modelmath: the compiled modules, if built

__all__ = ["systems", "operating", "loops", "sampled", "composition", "tangent", "horizon", "horizon_rates", "horizon_report",
           "chatter", "report", "cli", "HORIZON_ENV", "HORIZON_MODES", "horizon_mode", "precheck_messages",
           "predict_unstable"]

HORIZON_ENV = "SSMR_COSIM_HORIZON"
"""Environment variable: ``on`` (default) computes the whole-horizon check of a run when it is not
cached (about a minute at the motor level over 40 s, once per scenario and parameters), ``cached``
uses a cached verdict only, ``off`` checks the quasi-steady points only."""
HORIZON_MODES = ("on", "cached", "off")


def horizon_mode() -> str:
    """HORIZON_ENV's value (default ``on``; case and spaces ignored).

    Raises
    ------
    ConfigError
        For another value, naming the variable and the values it takes.
    """
    from ..engine.errors import ConfigError
    raw = os.environ.get(HORIZON_ENV, "on")
    mode = raw.strip().lower()
    if mode not in HORIZON_MODES:
        raise ConfigError(f"{HORIZON_ENV}={raw!r}: expected one of {', '.join(HORIZON_MODES)} (on: compute the "
                          "whole-horizon rate check when not cached; cached: only a cached verdict; off: the "
                          "quasi-steady points only)")
    return mode


def precheck_messages(system, info, compute: bool | None = None) -> Iterator[str]:
    """`ssmr-cosim run`'s warnings and notes (``note: ...``), one at a time, so a note on a
    first-time computation is printed before it.

    The whole-horizon verdict (`horizon_report.horizon_messages`; `compute`: True computes it when not
    cached, False only reads it, None follows HORIZON_ENV). When it is off or not available, the
    quasi-steady points (`sampled.predict_unstable`) as before. Imported lazily: python-control
    loads only when used."""
    from ..engine.errors import StepFailed
    from .sampled import predict_unstable as _predict
    mode = horizon_mode()
    if compute is None:
        compute = {"on": True, "cached": False, "off": None}[mode]
    if compute is None:
        yield from _predict(system, info)
        return
    verdict = False
    try:
        from .horizon_report import horizon_lines
        for line in horizon_lines(system, info, compute):
            verdict = verdict or line.verdict
            yield line.text
    except StepFailed as exc:     # its co-simulated start crashed or hung (the FMU's doing): the run will say too
        yield f"note: whole-horizon check stopped: {exc.message}; the quasi-steady points instead"
    except Exception as exc:      # the analysis must never stop a run
        yield f"note: whole-horizon check failed ({type(exc).__name__}: {exc}); the quasi-steady points instead"
    if not verdict:               # not cached, or failed: the quasi-steady points as before
        yield from _predict(system, info)


def predict_unstable(system, info, compute: bool | None = None) -> list[str]:
    """`precheck_messages` as a list."""
    return list(precheck_messages(system, info, compute))
