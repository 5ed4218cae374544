"""Exceptions raised by the orchestration package, and the exit codes of every `ssmr-cosim` command.

Every error of this project derives from `CosimError`, so a command-line front end can catch that one class,
print its one-line message (never a traceback) and exit with the code of the convention below.

Exit codes (the same for every command):

=====================  ===  ======================================================================
`EXIT_OK`                0  success
`EXIT_FAILED`            1  the work ran and failed: an FMU failure, crash or call timeout, or a
                            non-finite output (`StepFailed`), a comparison that does not pass, a
                            paper bound missed
`EXIT_USAGE`             2  bad input or usage: `ConfigError` (unknown scenario, instance, parameter,
                            an override that does not apply, a bad file) and argparse's own usage
                            errors
`EXIT_INTERRUPTED`     130  interrupted (Ctrl-C, `Interrupted`)
=====================  ===  ======================================================================

`exit_code` maps an exception to its code.
"""

from __future__ import annotations

__all__ = ["CosimError", "ConfigError", "StepFailed", "Interrupted", "EXIT_OK", "EXIT_FAILED", "EXIT_USAGE",
           "EXIT_INTERRUPTED", "exit_code"]

EXIT_OK = 0
"""Success."""
EXIT_FAILED = 1
"""The work ran and failed (FMU failure or NaN, a comparison or a bound that does not pass)."""
EXIT_USAGE = 2
"""Bad input or usage (`ConfigError`, argparse's usage errors)."""
EXIT_INTERRUPTED = 130
"""Interrupted (128 + SIGINT, the shell's convention)."""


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
        ``"discard"``, ``"error"``, ``"fatal"`` or ``"nan"``; ``"crashed"`` when the master's process died in an FMU
        call, ``"timed_out"`` when a call did not return within the call timeout.
    message : str
        One line: ``"instance <name> at t=<time>: <what happened>, <last FMU log message>"``; for a crash
        ``"instance <name> died in <FMI call> at t=<time> (<cause>)"``.
    call : str
        The FMI call in progress (``"fmi2DoStep"``) for ``"crashed"`` and ``"timed_out"``, else empty.
    cause : str
        How the master's process ended (``"SIGSEGV"``, ``"abort"``, ``"exit 7"``, ``"call timeout"``), else empty.
    """

    def __init__(self, instance: str, time: float, status: str, message: str, call: str = "",
                 cause: str = "") -> None:
        super().__init__(message)
        self.instance = instance
        self.time = time
        self.status = status
        self.message = message
        self.call = call
        self.cause = cause

    def __reduce__(self):  # keep the exception picklable (multiprocessing, pytest-xdist, the supervised run)
        return (type(self), (self.instance, self.time, self.status, self.message, self.call, self.cause))


class Interrupted(CosimError):
    """The user pressed Ctrl-C."""


def exit_code(exc: BaseException) -> int:
    """The exit code of the convention (module docstring) for an exception that ended a command.

    `KeyboardInterrupt` and `Interrupted` -> `EXIT_INTERRUPTED`; `ConfigError` -> `EXIT_USAGE`; any other
    `CosimError` (e.g. `StepFailed`) -> `EXIT_FAILED`. Other exceptions are bugs and have no code here.

    Raises
    ------
    TypeError
        If `exc` is none of those (the caller lets it propagate with its traceback).
    """
    if isinstance(exc, (KeyboardInterrupt, Interrupted)):
        return EXIT_INTERRUPTED
    if isinstance(exc, ConfigError):
        return EXIT_USAGE
    if isinstance(exc, CosimError):
        return EXIT_FAILED
    raise TypeError(f"no exit code for {type(exc).__name__}: only CosimError and KeyboardInterrupt have one")
