"""A generic fixed-step co-simulation engine for FMI 2.0 co-simulation FMUs (through fmpy).

It knows nothing about what the FMUs model: nothing under ``orchestration/engine/`` imports the robot's model
math, the scenarios, the analysis or the sweep (``tests/test_engine_isolation.py``). The public face:

- `load_system` reads a system TOML (instances with ``fmu`` paths, ``step`` or ``rate``, ``parameters``,
  ``[[connections]]``) into a `System`; a `System` can also be built in code (`Instance`, `Connection`);
- `run_system` co-simulates it and returns a `CosimResult` (the recorded frame, status and statistics);
- the errors: `CosimError`, `ConfigError` (bad input, raised before anything runs), `StepFailed` (an FMU
  failure or a NaN, returned in `CosimResult.error` and raised by `CosimResult.check`), `Interrupted`.

The modules behind it, by role: `system` (the description, its TOML), `ticks` (the integer time grid),
`schedule` (the coupling schedule of a tick), `layout` (model descriptions, validation, value-table layout),
`lifecycle` (instantiate, initialize, terminate, free), `calls` (ctypes call tables, compiled plans),
`recording` (value tables, rows, the frame), `master` (the run by phases), `fmulog` (FMU log messages),
`interrupts` (Ctrl-C and signals), `unzip` (each FMU file extracted once per process), `errors` and
`validation` (file key checks).
"""

from __future__ import annotations

from .errors import ConfigError, CosimError, Interrupted, StepFailed
from .master import CosimResult, run_system
from .system import Connection, Instance, System, load_system

__all__ = ["load_system", "run_system", "CosimResult", "System", "Instance", "Connection", "CosimError",
           "ConfigError", "StepFailed", "Interrupted"]
