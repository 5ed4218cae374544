"""How a run stops early: the master's internal failure signals and the stop flag (Ctrl-C, SIGTERM, SIGHUP).

The stepping loop raises `CallFailed`, `NonFinite` or `UserInterrupt`; `orchestration.engine.master.run_system`
turns them into the public `orchestration.engine.errors.StepFailed` / `Interrupted` carried by the result. They
never leave the master. `stop_flag` also guards the command line's writing of a result (a signal then takes
effect once the files are written).

`stop_on_signal` marks work during which a stop signal must stop the whole command, not only the
co-simulation it arrives in: the rate check of `ssmr-cosim run` runs co-simulations of its own
(`orchestration.check.start`); a signal inside one stops that run at its next check, and its
`stop_flag` then raises `KeyboardInterrupt` when it is left, so the check does not go on to the real run.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

__all__ = ["CallFailed", "NonFinite", "UserInterrupt", "STOP_SIGNALS", "stop_flag", "stop_on_signal", "sigint_flag",
           "interrupt_message"]


class CallFailed(Exception):
    """An FMU call returned discard, error or fatal (instance index, what was called, status, time; ``step``:
    the call was fmi2DoStep)."""

    def __init__(self, instance: int, what: str, status: int, time: float, step: bool = False) -> None:
        super().__init__(what)
        self.instance, self.what, self.status, self.time, self.step = instance, what, status, time, step


class NonFinite(Exception):
    """The value table holds NaN or Inf at `time`."""

    def __init__(self, time: float) -> None:
        super().__init__(time)
        self.time = time


class UserInterrupt(Exception):
    """Ctrl-C was pressed; the loop stopped at `time`."""

    def __init__(self, time: float) -> None:
        super().__init__(time)
        self.time = time


STOP_SIGNALS = tuple(getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name))
"""The signals that stop a run cleanly: Ctrl-C, kill's default and a closed terminal."""


@contextmanager
def stop_flag() -> Iterator[list[Any]]:
    """Turn the first SIGINT, SIGTERM or SIGHUP into a flag, checked between FMU calls and chunks of ticks.

    The FMUs of pythonfmu run Python code in this interpreter, so an exception raised by a signal handler
    inside an FMU callback would surface as an FMU error (or worse, inside fmi2Instantiate). The handler only
    sets the flag, so the run stops at the next check: between set-up calls, or after the current chunk of
    ticks. It then restores the previous handlers, so a second signal acts as it would without the run (a
    second Ctrl-C raises KeyboardInterrupt). Outside the main thread nothing is installed.

    Yields
    ------
    list
        A one-element list: False, or the name of the signal (``"SIGTERM"``) once one arrived.
    """
    flag: list[Any] = [False]
    if threading.current_thread() is not threading.main_thread():
        yield flag
        return
    previous = {sig: signal.getsignal(sig) for sig in STOP_SIGNALS}

    def restore() -> None:
        for sig, handler in previous.items():
            signal.signal(sig, handler if handler is not None else signal.SIG_DFL)

    def handler(signum: int, frame: Any) -> None:
        flag[0] = signal.Signals(signum).name
        restore()

    for sig in STOP_SIGNALS:
        signal.signal(sig, handler)
    try:
        yield flag
    finally:
        restore()
        if flag[0] and _raising[0]:   # inside `stop_on_signal`: the whole command stops
            raise KeyboardInterrupt(flag[0])


_raising = [0]
"""Depth of `stop_on_signal` scopes (main thread)."""


@contextmanager
def stop_on_signal() -> Iterator[None]:
    """A stop signal (SIGINT, SIGTERM, SIGHUP) raises `KeyboardInterrupt` (its name as the message), also when
    it arrives inside a nested `stop_flag` (a co-simulation run by the work inside): that run stops at its next
    check and `KeyboardInterrupt` is raised as it is left. Outside the main thread nothing is installed."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {sig: signal.getsignal(sig) for sig in STOP_SIGNALS}

    def handler(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt(signal.Signals(signum).name)

    for sig in STOP_SIGNALS:
        signal.signal(sig, handler)
    _raising[0] += 1
    try:
        yield
    finally:
        _raising[0] -= 1
        for sig, old in previous.items():
            signal.signal(sig, old if old is not None else signal.SIG_DFL)


sigint_flag = stop_flag
"""The former name of `stop_flag`."""


def interrupt_message(flag: list[Any], time: float) -> str:
    """``interrupted by the user at t=...`` (Ctrl-C), ``interrupted by SIGTERM at t=...`` (another signal)."""
    name = flag[0] if isinstance(flag[0], str) else "SIGINT"
    what = "the user" if name == "SIGINT" else name
    return f"interrupted by {what} at t={time:.12g}"
