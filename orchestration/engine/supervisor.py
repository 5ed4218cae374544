"""The supervised run: the master in a process of its own, watched by the process that called `run_system`.

FMUs are native code and native code crashes: a segmentation fault, an ``abort``, an ``_exit`` or an endless loop
inside an FMU call ends or freezes the process that makes the call, and with it whatever that process held.
`supervise` therefore forks the master's process from the caller's (`os.fork`: the child starts with the
caller's modules, system and layout, and costs no interpreter start) and waits for it:

- the master records into the run's shared memory (`orchestration.engine.shared.RunMemory`), stores the code of
  each FMU call just before making it (`orchestration.engine.calls.call_code`) and the tick's time, and sends
  what it has to say over a pipe (the FMU messages of status warning or worse, as they come, and at the end
  the result without its rows);
- if its process dies, the supervisor (this process) reads there the rows completed, the instance and FMI call
  in progress and the simulated time, and names the cause: the signal (``SIGSEGV``, ``abort`` for SIGABRT, ...)
  or the exit code (``exit 7``);
- with a call timeout, an FMU call whose code and time stay the same longer than it ends the master's process
  (SIGKILL): ``timed_out``;
- a stop signal (SIGINT, SIGTERM, SIGHUP) is passed on to the master, which stops at its next check (between
  calls); if it is stuck inside a call (the call and time it stored unchanged for `STUCK` seconds after the
  signal), or has not ended `GRACE` seconds later, its process is killed: ``interrupted``, the rows kept.

The master's process dies with its supervisor (``prctl(PR_SET_PDEATHSIG, SIGKILL)``) and leaves with
``os._exit`` (so it never runs the interpreter's finalization, nor any FMU library's exit-time code). Its
standard streams are the caller's. The cost, against the master in the caller's process (docs/interop.md
section 10): one fork per run, the FMUs loaded again in each run's process, and the store of a call code before
each FMU call (about 1 percentage point of the master's share at the motor level), which is why
`orchestration.engine.run_system` supervises by default only runs with a native FMU or a call timeout.

Messages from the master, over the pipe, each a length-prefixed pickle: ``("m", instance, status, text)`` an
FMU message; ``("d", payload)`` the run ended; ``("e", exception, traceback text)`` the master raised.
"""

from __future__ import annotations

import ctypes
import faulthandler
import logging
import os
import pickle
import select
import signal
import struct
import sys
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from .calls import IDLE
from .interrupts import STOP_SIGNALS
from .shared import RunMemory

__all__ = ["GRACE", "STUCK", "POLL", "Death", "Supervised", "can_supervise", "supervise", "cause_of"]

logger = logging.getLogger("orchestration.engine.master")

GRACE = 1.0
"""Seconds a stop signal gives the master to stop by itself before its process is ended."""
STUCK = 0.25
"""Seconds after a stop signal with the master's call and time unchanged, inside an FMU call, after which it is
taken to be stuck there and its process is ended (a master that is not stores a new call code every few us)."""
POLL = 0.05
"""Seconds between the supervisor's looks at the master (its messages, its end, its progress, the signals)."""
_FRAME = struct.Struct("<Q")


@dataclass(frozen=True)
class Death:
    """How the master's process ended without a result.

    Parameters
    ----------
    how : str
        ``"crashed"`` (it died by itself), ``"timed_out"`` (ended by the call timeout) or ``"interrupted"``
        (ended after a stop signal).
    cause : str
        ``"SIGSEGV"``, ``"abort"``, ``"exit 7"``, ...: how the process ended (`cause_of`).
    call : int
        The code of the FMU call in progress (`orchestration.engine.calls.call_code`; `IDLE`: none).
    time : float
        The simulated time of that call [s].
    seconds : float
        Wall time from the start of the master's stepping loop to its end (0 if the loop had not started) [s].
    """

    how: str
    cause: str
    call: int
    time: float
    seconds: float


@dataclass
class Supervised:
    """What `supervise` got: the master's payload, or how its process died; and the FMU messages sent."""

    payload: Any = None
    death: Death | None = None
    messages: list[tuple[str, str, str]] = field(default_factory=list)


def can_supervise() -> str | None:
    """Why a run cannot be supervised here (no ``fork``), or None."""
    if not hasattr(os, "fork"):
        return f"this platform ({sys.platform}) has no fork"
    return None


def cause_of(status: int) -> str:
    """The cause of a process's end from its `os.waitpid` status: the signal's name (``"SIGSEGV"``;
    ``"abort"`` for SIGABRT) or ``"exit 7"``."""
    if os.WIFSIGNALED(status):
        sig = os.WTERMSIG(status)
        try:
            name = signal.Signals(sig).name
        except ValueError:
            name = f"signal {sig}"
        return "abort" if sig == signal.SIGABRT else name
    if os.WIFEXITED(status):
        return f"exit {os.WEXITSTATUS(status)}"
    return f"wait status {status}"


def supervise(work: Callable[[Callable[[str, str, str], None], list[Any]], Any], memory: RunMemory, *,
              stop: list[Any], on_message: Callable[[str, str, str], None], call_timeout: float | None = None,
              grace: float = GRACE) -> Supervised:
    """Run ``work(forward, flag)`` in a forked process and wait for it.

    Parameters
    ----------
    work : callable
        Run in the child: ``forward(instance, status, text)`` sends an FMU message to this process, ``flag`` is the
        child's stop flag (``[False]``, or the name of the first stop signal it got). Its return value (picklable)
        is the payload.
    memory : RunMemory
        The run's shared memory (its ``call`` and ``time`` are watched for the call timeout and read after a
        death).
    stop : list
        This process's stop flag (`orchestration.engine.interrupts.stop_flag`): once it is set, the signal is
        passed on to the child and the child is ended `grace` seconds later if it is still there.
    on_message : callable
        Receives each FMU message the child sends, in this process.
    call_timeout : float, optional
        End the child when one FMU call has not returned after this many seconds.
    grace : float
        Seconds between passing on a stop signal and ending the child.

    Returns
    -------
    Supervised
        The payload, or the `Death`; the messages the child sent.

    Raises
    ------
    BaseException
        What `work` raised in the child (its traceback as a note), re-raised here.
    """
    signals = threading.current_thread() is threading.main_thread()
    threads = threading.active_count() > 1
    read_end, write_end = os.pipe()
    for stream in (sys.stdout, sys.stderr):   # else the child would write this process's buffered text again
        _flush(stream)
    parent = os.getpid()
    pid = os.fork()
    if pid == 0:   # pragma: no cover - the child (covered through the tests that run systems)
        os.close(read_end)
        _child(work, write_end, parent, signals, threads)
    os.close(write_end)
    os.set_blocking(read_end, False)
    got = Supervised()
    inbox = _Inbox()
    killed: str | None = None
    forwarded_at: float | None = None
    seen, changed = (memory.call.value, memory.time.value), time.monotonic()
    status = None
    stuck = min(grace, STUCK)
    try:
        while status is None:
            try:
                ready, _, _ = select.select([read_end], [], [], POLL)
                if ready:
                    _receive(read_end, inbox, got, on_message)
                done, wait_status = os.waitpid(pid, os.WNOHANG)
                if done:
                    status = wait_status
                    break
                now = time.monotonic()
                current = (memory.call.value, memory.time.value)
                if current != seen:
                    seen, changed = current, now
                if stop[0] and forwarded_at is None:
                    forwarded_at = now
                    _kill(pid, getattr(signal, stop[0], signal.SIGINT) if isinstance(stop[0], str) else signal.SIGINT)
                if forwarded_at is not None and killed is None and (
                        now - forwarded_at > grace
                        or (current[0] != IDLE and now - max(changed, forwarded_at) > stuck)):
                    killed = "interrupted"
                    _kill(pid, signal.SIGKILL)
                if call_timeout is not None and killed is None and current[0] != IDLE and now - changed > call_timeout:
                    killed = "timed_out"
                    _kill(pid, signal.SIGKILL)
            except KeyboardInterrupt:   # a second stop signal here (the first one restored the handlers)
                stop[0] = stop[0] or "SIGINT"
                if killed is None:
                    killed = "interrupted"
                _kill(pid, signal.SIGKILL)
        _receive(read_end, inbox, got, on_message)   # what it wrote before it ended
    finally:
        if status is None:   # this process is leaving by an exception: the child must not outlive the run
            _kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
        os.close(read_end)
    if inbox.error is not None:
        exc, text = inbox.error
        exc.add_note(f"raised in the master's process:\n{text}")
        raise exc
    if got.payload is None:   # (a payload that came before the child was ended is the run's result)
        how = killed or "crashed"
        cause = cause_of(status) if how == "crashed" else ("call timeout" if how == "timed_out" else str(stop[0]))
        started = memory.loop_started.value
        got.death = Death(how, cause, memory.call.value, memory.time.value,
                          time.perf_counter() - started if started else 0.0)
    return got


class _Inbox:
    """Bytes received and not yet a whole message; the master's exception, if it sent one."""

    def __init__(self) -> None:
        self.buffer = b""
        self.error: tuple[BaseException, str] | None = None


def _receive(fd: int, inbox: _Inbox, got: Supervised, on_message: Callable[[str, str, str], None]) -> None:
    """Read what the child wrote (without blocking) and act on every whole message in it."""
    while True:
        try:
            chunk = os.read(fd, 1 << 16)
        except BlockingIOError:
            break
        if not chunk:
            break
        inbox.buffer += chunk
    while len(inbox.buffer) >= _FRAME.size:
        (size,) = _FRAME.unpack_from(inbox.buffer)
        if len(inbox.buffer) < _FRAME.size + size:
            break
        message = pickle.loads(inbox.buffer[_FRAME.size:_FRAME.size + size])
        inbox.buffer = inbox.buffer[_FRAME.size + size:]
        kind = message[0]
        if kind == "m":
            got.messages.append(message[1:])
            on_message(*message[1:])
        elif kind == "d":
            got.payload = message[1]
        elif kind == "e":
            inbox.error = (message[1], message[2])


def _kill(pid: int, sig: int) -> None:
    try:
        os.kill(pid, sig)
    except ProcessLookupError:   # already gone
        pass


def _flush(stream: Any) -> None:
    try:
        stream.flush()
    except (OSError, ValueError, AttributeError):   # closed or no stream
        pass


def _send(fd: int, message: tuple[Any, ...]) -> None:
    data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    view = memoryview(_FRAME.pack(len(data)) + data)
    while view:
        view = view[os.write(fd, view):]


def _child(work: Callable[..., Any], fd: int, parent: int, signals: bool,
           threads: bool) -> None:  # pragma: no cover - forked
    """The master's process: die with the supervisor, take the stop signals, run `work`, send its outcome, leave
    without finalization. Never returns. `threads`: the supervisor had other threads when it forked."""
    code = 1
    try:
        _die_with(parent)
        if threads:
            _fresh_streams()
        if faulthandler.is_enabled():   # a crash in an FMU is reported by the supervisor, in one line
            faulthandler.disable()
        flag: list[Any] = [False]
        for sig in STOP_SIGNALS:
            if signals:   # the supervisor takes them: here only a flag, checked between FMU calls
                signal.signal(sig, lambda signum, frame: flag.__setitem__(0, flag[0] or signal.Signals(signum).name))
            else:         # as the caller's thread had them: what it ignored stays ignored, the rest ends the run
                signal.signal(sig, signal.SIG_IGN if signal.getsignal(sig) == signal.SIG_IGN else signal.SIG_DFL)

        def forward(instance: str, status: str, text: str) -> None:
            _send(fd, ("m", instance, status, text))

        payload = work(forward, flag)
        _send(fd, ("d", payload))
        code = 0
    except BaseException as exc:   # sent whole: the supervisor raises it
        text = traceback.format_exc()
        try:
            _send(fd, ("e", exc, text))
        except Exception:          # not picklable: its text
            _send(fd, ("e", RuntimeError(f"{type(exc).__name__}: {exc}"), text))
    finally:
        for stream in (sys.stdout, sys.stderr):
            _flush(stream)
        os._exit(code)


def _fresh_streams() -> None:  # pragma: no cover - forked
    """New ``sys.stdout`` and ``sys.stderr`` on file descriptors 1 and 2 (and in the logging handlers that wrote
    to the old ones): a thread of the supervisor may have held the old ones' locks when it forked, and nothing
    releases them in this process (CPython issue 84579)."""
    for name, fd in (("stdout", 1), ("stderr", 2)):
        old = getattr(sys, name)
        try:
            new = open(fd, "w", encoding=getattr(old, "encoding", None) or "utf-8", errors="backslashreplace",
                       buffering=1, closefd=False)
        except (OSError, ValueError):
            continue
        setattr(sys, name, new)
        loggers = [logging.getLogger(), *(v for v in logging.Logger.manager.loggerDict.values()
                                          if isinstance(v, logging.Logger))]
        for handler in (h for lg in loggers for h in lg.handlers):
            if isinstance(handler, logging.StreamHandler) and handler.stream is old:
                handler.stream = new


def _die_with(parent: int) -> None:  # pragma: no cover - forked
    """Have the kernel kill this process when its parent thread ends (Linux); leave if the parent is gone."""
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)   # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent:
        os._exit(1)
