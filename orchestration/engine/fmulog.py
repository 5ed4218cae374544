"""FMU log messages of one run: the fmi2 logger callbacks, the message list and failure messages.

Messages with status warning or worse are kept as ``(instance, status, text)`` and passed to the caller's
``on_message`` (default: the ``orchestration.fmu`` logger); status ok goes to that logger at debug level. A
failure message quotes the messages the failing instance logged since the current tick (or call) began.
"""

from __future__ import annotations

import ctypes
import itertools
import logging
from collections.abc import Callable
from typing import Any

from fmpy import calloc, free
from fmpy.fmi2 import (
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)

from .errors import StepFailed

__all__ = ["STATUS_LABELS", "MessageCallback", "FmuLog", "status_label", "deliver"]

logger = logging.getLogger("orchestration.engine.master")
fmu_logger = logging.getLogger("orchestration.fmu")

STATUS_LABELS = ("ok", "warning", "discard", "error", "fatal", "pending")
"""fmi2Status values as lower-case labels, indexed by the status code."""

MessageCallback = Callable[[str, str, str], None]
"""``on_message(instance, status, text)``."""


def status_label(status: int) -> str:
    """The label of an fmi2Status code, ``"status <n>"`` for an unknown code."""
    return STATUS_LABELS[status] if 0 <= status < len(STATUS_LABELS) else f"status {status}"


class FmuLog:
    """The log messages of the instances of one run.

    Parameters
    ----------
    names : list of str
        Instance names, in instance order.
    on_message : callable, optional
        Receives every message with status warning or worse.
    """

    def __init__(self, names: list[str], on_message: MessageCallback | None) -> None:
        self.names = names
        self.on_message = on_message
        self.callbacks: list[Any] = []
        """(Python function, fmi2CallbackFunctions) of each instance: they must outlive the instance."""
        self.messages: list[tuple[str, str, str]] = []
        self._message_seq: list[int] = []
        self.seq = 0
        """Number of messages received so far."""
        self.mark = 0
        """`seq` when the current tick (or call) began; `failure` quotes the messages after it."""
        self._last: list[tuple[int, str] | None] = [None] * len(names)
        self._index = {name: ii for ii, name in enumerate(names)}
        self._keys: list[int] = []

    def callbacks_for(self, ii: int) -> Any:
        """fmi2CallbackFunctions for instance `ii` (kept alive by this object).

        fmpy's logger proxy (which formats the variadic message natively) keeps one process-wide pointer to the
        Python logger it was last given, so a callback per instance would tag every message with the
        instance instantiated last. All instances therefore share one process-wide logger, `_DISPATCH`,
        and each instance's ``componentEnvironment`` is its own key into `_ROUTES`, which names the run's
        `FmuLog` and the instance (the instance-name argument is the fallback).
        """
        key = next(_KEYS)
        _ROUTES[key] = (self, ii)
        self._keys.append(key)
        callbacks = fmi2CallbackFunctions()
        callbacks.logger = _DISPATCH
        callbacks.allocateMemory = _ALLOCATE
        callbacks.freeMemory = _FREE
        callbacks.componentEnvironment = ctypes.c_void_p(key)
        if _PROXY is not None:
            _PROXY(ctypes.byref(callbacks))
        self.callbacks.append((key, callbacks))
        return callbacks

    def release(self) -> None:
        """Stop routing this run's messages (an unfreed instance that logs later is ignored, never a crash)."""
        for key in self._keys:
            _ROUTES.pop(key, None)
        self._keys.clear()

    def route(self, instance_name: bytes | None, fallback: int) -> int:
        """Index of the instance called `instance_name`, else `fallback`."""
        if instance_name:
            name = instance_name.decode("utf-8", errors="replace")
            if name in self._index:
                return self._index[name]
        return fallback

    def receive(self, ii: int, status: int, message: bytes | None) -> None:
        """Handle one message of instance `ii`."""
        text = (message or b"").decode("utf-8", errors="replace").strip()
        label = status_label(status)
        name = self.names[ii]
        self.seq += 1
        self._last[ii] = (self.seq, text)
        if status == 0:
            fmu_logger.debug("%s: %s", name, text)
            return
        self.messages.append((name, label, text))
        self._message_seq.append(self.seq)
        deliver(self.on_message, name, label, text)

    def recent(self, ii: int) -> str:
        """Messages of instance `ii` since `mark`, as one line."""
        name = self.names[ii]
        texts = [
            text for (inst, _, text), seq in zip(self.messages, self._message_seq) if inst == name and seq > self.mark
        ]
        if not texts and self._last[ii] is not None and self._last[ii][0] > self.mark:
            texts = [self._last[ii][1]]
        return " ".join("; ".join(t for t in texts if t).split())

    def erred_since_mark(self, ii: int) -> bool:
        """Instance `ii` logged a message of status error or fatal since `mark`."""
        name = self.names[ii]
        return any(inst == name and label in ("error", "fatal") and seq > self.mark
                   for (inst, label, _), seq in zip(self.messages, self._message_seq))

    def last_error(self, ii: int) -> str | None:
        """The last message of status error or fatal (else discard) instance `ii` logged, if any."""
        name = self.names[ii]
        for wanted in (("error", "fatal"), ("discard",)):
            for inst, label, text in reversed(self.messages):
                if inst == name and label in wanted and text:
                    return text
        return None

    def failure(self, ii: int, t: float, status: str, what: str) -> StepFailed:
        """The `StepFailed` of instance `ii` at time `t`, quoting its recent messages."""
        log = self.recent(ii)
        if not log and status != "nan":
            log = self.last_error(ii) or ""
        message = f"instance {self.names[ii]} at t={t:.12g}: {what}" + (f", {log}" if log else "")
        return StepFailed(instance=self.names[ii], time=t, status=status, message=message)


def deliver(on_message: MessageCallback | None, name: str, label: str, text: str) -> None:
    """Hand one message (status `label`, warning or worse) of instance `name` to `on_message`, else to the
    ``orchestration.fmu`` logger (warning and discard as warnings, the others as errors)."""
    if on_message is None:
        level = logging.WARNING if label in ("warning", "discard") else logging.ERROR
        fmu_logger.log(level, "%s: [%s] %s", name, label, text)
        return
    try:
        on_message(name, label, text)
    except Exception:
        logger.exception("on_message raised for a message of instance %s", name)


_ROUTES: dict[int, tuple[FmuLog, int]] = {}
"""componentEnvironment key -> (FmuLog, instance index) of the live instances of every run."""
_KEYS = itertools.count(1)


def _dispatch(env: Any, instance_name: bytes, status: int, category: bytes, message: bytes) -> None:
    """The one process-wide fmi2 logger: route a message to its run's `FmuLog` (never raises into C)."""
    try:
        route = _ROUTES.get(env or 0)
        if route is None:
            return
        log, ii = route
        log.receive(log.route(instance_name, ii), status, message)
    except Exception:  # never let an exception cross the C boundary
        logger.exception("failed to handle an FMU log message")


_DISPATCH = fmi2CallbackLoggerTYPE(_dispatch)
_ALLOCATE = fmi2CallbackAllocateMemoryTYPE(calloc)
_FREE = fmi2CallbackFreeMemoryTYPE(free)
try:
    from fmpy.logging import addLoggerProxy as _PROXY  # formats the variadic message natively
except Exception as _exc:  # pragma: no cover - no proxy binary for this platform
    logger.warning("fmpy's logger proxy is unavailable, FMU messages are not formatted: %s", _exc)
    _PROXY = None
