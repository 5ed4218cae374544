"""Exceptions raised by the orchestration package.

Every error of this project derives from `CosimError`, so a command-line front end can catch that one class,
print its one-line message and exit with a non-zero code.
"""

from __future__ import annotations

__all__ = ["CosimError", "ConfigError", "StepFailed", "Interrupted"]


class CosimError(Exception):
    """Base class for this project's errors."""


class ConfigError(CosimError, ValueError):
    """Invalid system, scenario, connection or parameter."""


class StepFailed(CosimError, RuntimeError):
    """An FMU failed in doStep or produced a non-finite output.

    Parameters
    ----------
    instance : str
        Name of the FMU instance that failed.
    time : float
        Simulated time [s] of the failing call (the communication point at the start of the step).
    status : str
        ``"discard"``, ``"error"``, ``"fatal"`` or ``"nan"``.
    message : str
        One line: ``"instance <name> at t=<time>: <what happened>, <last FMU log message>"``.
    """

    def __init__(self, instance: str, time: float, status: str, message: str) -> None:
        super().__init__(message)
        self.instance = instance
        self.time = time
        self.status = status
        self.message = message

    def __reduce__(self):  # keep the exception picklable (multiprocessing, pytest-xdist)
        return (type(self), (self.instance, self.time, self.status, self.message))


class Interrupted(CosimError):
    """The user pressed Ctrl-C."""
