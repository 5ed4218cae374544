"""How a run stops early: the master's internal failure signals and the Ctrl-C flag.

The stepping loop raises `CallFailed`, `NonFinite` or `UserInterrupt`; `orchestration.master.run_system`
turns them into the public `orchestration.errors.StepFailed` / `Interrupted` carried by the result. They
never leave the master.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

__all__ = ["CallFailed", "NonFinite", "UserInterrupt", "sigint_flag"]


class CallFailed(Exception):
    """An FMU call returned discard, error or fatal (instance index, what was called, status, time)."""

    def __init__(self, instance: int, what: str, status: int, time: float) -> None:
        super().__init__(what)
        self.instance, self.what, self.status, self.time = instance, what, status, time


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


@contextmanager
def sigint_flag() -> Iterator[list[bool]]:
    """Turn the first Ctrl-C into a flag, checked between chunks of ticks.

    The FMUs of pythonfmu run Python code in this interpreter, so a KeyboardInterrupt raised inside an FMU
    callback would surface as an FMU error. The first Ctrl-C only sets the flag (and restores the previous
    handler, so a second Ctrl-C raises KeyboardInterrupt). Outside the main thread nothing is installed.

    Yields
    ------
    list of bool
        A one-element list, ``[True]`` once Ctrl-C was pressed.
    """
    flag = [False]
    if threading.current_thread() is not threading.main_thread():
        yield flag
        return
    previous = signal.getsignal(signal.SIGINT)

    def handler(signum: int, frame: Any) -> None:
        flag[0] = True
        signal.signal(signal.SIGINT, previous)

    signal.signal(signal.SIGINT, handler)
    try:
        yield flag
    finally:
        signal.signal(signal.SIGINT, previous)
