"""Does a chattering start die out or lock? A short co-simulation of the start at the candidate
rates, and the actuation's chatter in its last second.

Why. When the start leaves the small-signal regime (the linearized growth of a perturbation is
hundreds of e-folds over a saturated start), the voltage (motor level) or torque (dynamic level) chatters
between its limits. Whether that dies out is a large-signal question no linearization settles
(docs/analysis.md 3.2): paper-tracking-1 recovers at 850 Hz and locks at 700 Hz. The master
itself answers it cheaply: the first WINDOW = 16 s of a motor-level run cost 2-8 s.

Method. `master.run_system` on the system with the candidate rates, stop time
min(WINDOW, the run's), a row at every step of the instance computing the actuation (its output changes
there only; a row every base tick cost 12.9 million rows over 16 s with a drive at 404.5 Hz beside 1 kHz, a
base tick of 1.24 us). In the last LAST = 1 s, per actuation
channel (the limited output: MotorController u_L, u_R against u_max; DynamicController tau_L,
tau_R against tau_max): the fraction of its changes that reverse the change before by more than
BAND = 4 % of the limit on both sides (the chatter; counted over the rows where it changed: an
actuation computed from a slower instance's output is held between that instance's steps, which a
count over every row would take for calm), and the
fraction of rows at the limit (within 1 %). The start is *locked* if either channel chatters on more than CHATTER_MAX = 10 %
of its steps or sits at the limit more than PINNED_MAX = 50 % of the time, else *recovered*.
A run that fails (NaN, an FMU error) is *failed*. A run whose native FMU crashed or hung (status ``crashed`` or
``timed_out``, `orchestration.engine.supervisor`) says nothing of the rates: `start_run` raises its `StepFailed`
(the instance, FMI call, time and cause), which stops the check without a verdict. The standstill limit cycle of
docs/analysis.md 2.4 (torque +-0.013 N m at 5.1 Hz) is far below BAND: it is not called locked.
The kinematic level has no limits: there is nothing to chatter (``None``).
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, replace
from typing import Mapping

import numpy as np

from ..engine.errors import StepFailed
from . import systems as S

__all__ = ["WINDOW", "LAST", "BAND", "CHATTER_MAX", "PINNED_MAX", "StartRun", "StartInBackground", "actuation",
           "start_run"]

WINDOW = 16.0
"""Length of the co-simulated start [s]: twice the frozen-time start the analysis once had (8 s,
`horizon.START_WINDOW`). The validation study had it at 8 s first: 3 runs still chattered at 8 s and settled
later (dynamic regulation at half its boundary, Jacobi; tracking-1 with a 24 Hz kinematic
controller, pinned until 9.6 s), and 1 recovered at 8 s and locked at 12.9 s (motor tracking-2,
Jacobi, 3125 Hz); at 16 s each is judged as its run ends, and none of the other 192 study runs
whose call the co-simulated start decides changes it (docs/analysis.md 7)."""
LAST = 1.0
"""Length of the end of the start that is classified [s]."""
BAND = 0.04
"""A reversal counts when both steps exceed this fraction of the limit."""
CHATTER_MAX = 0.10
"""Fraction of reversing steps above which a channel chatters."""
PINNED_MAX = 0.50
"""Fraction of rows at the limit above which a channel is pinned."""


@dataclass
class StartRun:
    """What the short co-simulation of the start showed."""

    outcome: str
    """"recovered", "locked" or "failed"."""
    window: float
    chatter: float
    """Largest fraction of reversing steps over the last LAST seconds (among the channels)."""
    pinned: float
    """Largest fraction of rows at the limit over the last LAST seconds."""
    channel: str
    seconds: float
    message: str = ""

    def to_dict(self) -> dict:
        return asdict(self)

    def summary(self) -> str:
        if self.outcome == "failed":
            return f"the co-simulated start fails ({self.message})"
        what = "dies out" if self.outcome == "recovered" else "locks"
        return (f"co-simulated over {self.window:g} s, the chatter {what} (last {LAST:g} s: {self.chatter:.0%} of the "
                f"steps reverse, {self.pinned:.0%} at the limit, {self.channel})")


def actuation(system, info) -> tuple[list[str], float] | None:
    """The limited actuation outputs of the level and their limit: MotorController u_L, u_R
    (u_max [V]) or DynamicController tau_L, tau_R (tau_max [N m]); None at the kinematic level."""
    for model, outs, limit in (("MotorController", ("u_L", "u_R"), "u_max"),
                               ("DynamicController", ("tau_L", "tau_R"), "tau_max")):
        inst = next((i for i in system.instances if S.model_of(i, info) == model), None)
        if inst is not None:
            params = {**S.SPECS[model].parameters, **dict(inst.parameters)}
            return [f"{inst.name}.{o}" for o in outs], float(params[limit])
    return None


def start_run(system, info, rates: Mapping[str, float], window: float = WINDOW) -> StartRun | None:
    """Co-simulate the start of `system` at `rates` [Hz] and classify its actuation (module
    docstring); None if the level has no limited actuation."""
    from ..engine.master import run_system
    from .sampled import with_rates
    act = actuation(system, info)
    if act is None:
        return None
    cols, limit = act
    window = min(float(window), float(system.stop_time - system.start_time))
    short = with_rates(system, rates, span=window)
    owner = cols[0].split(".", 1)[0]        # the actuation changes only at its instance's steps: a row at each
    step = next(i.step for i in short.instances if i.name == owner)
    short = replace(short, outputs=tuple(cols), output_interval=step)
    window = short.stop_time - short.start_time      # a whole number of the base tick at these rates
    t0 = time.perf_counter()
    res = run_system(short, timing=False)
    seconds = time.perf_counter() - t0
    if res.status == "interrupted":     # a stop signal: the command stops, the start is not judged "failed"
        raise res.error
    if res.status in ("crashed", "timed_out"):   # the FMU, not the rates: no verdict
        err = res.error
        raise StepFailed(err.instance, err.time, err.status, f"the rate check's co-simulated start failed "
                         f"({err.status}): {err.message}", err.call, err.cause)
    if not res.success:
        return StartRun("failed", window, math.nan, math.nan, "", seconds, res.message)
    frame = res.frame
    last = frame[frame["time"] >= short.stop_time - LAST - 1e-12]
    worst = (0.0, 0.0, cols[0])
    for c in cols:
        u = last[c].to_numpy(float)
        d = np.diff(u)
        d = d[d != 0.0]          # the steps where it changed: an actuation held by a slower instance
        big = np.abs(d) > BAND * limit
        rev = big[1:] & big[:-1] & (np.sign(d[1:]) != np.sign(d[:-1]))
        chatter = float(rev.mean()) if rev.size else 0.0
        pinned = float(np.mean(np.abs(u) >= 0.99 * limit)) if u.size else 0.0
        if max(chatter / CHATTER_MAX, pinned / PINNED_MAX) > max(worst[0] / CHATTER_MAX, worst[1] / PINNED_MAX):
            worst = (chatter, pinned, c)
    locked = worst[0] > CHATTER_MAX or worst[1] > PINNED_MAX
    return StartRun("locked" if locked else "recovered", window, worst[0], worst[1], worst[2], seconds)


class StartInBackground:
    """`start_run` in a forked process on the machine's other core while this one computes the growth; `result`
    waits for it. Where a process cannot be forked here (a daemonic Dask worker, not the main thread, no ``fork``
    start method, one core) it runs `start_run` in this process when `result` is called: the same StartRun.

    A stop signal (or any exception) in this process while it runs stops the child (SIGINT, so that its
    co-simulation tears its FMUs down; SIGKILL after 5 s); `close` does it too and is idempotent."""

    def __init__(self, system, info, rates: Mapping[str, float], window: float = WINDOW):
        self.args = (system, info, dict(rates), window)
        self.proc = self.conn = None
        if actuation(system, info) is None or not _can_fork():
            return
        import multiprocessing as mp
        ctx = mp.get_context("fork")
        self.conn, child = ctx.Pipe(duplex=False)
        self.proc = ctx.Process(target=_start_child, args=(child, *self.args), daemon=True)
        self.proc.start()
        child.close()

    def result(self) -> StartRun | None:
        """The StartRun (raises what `start_run` raised: an `errors.Interrupted` for a stop signal, its
        `errors.StepFailed` for a crash or a call timeout)."""
        if self.proc is None:
            return start_run(*self.args)
        try:
            try:
                kind, value = self.conn.recv()
            except EOFError:          # the child died without a word (killed)
                raise RuntimeError(f"the co-simulated start's process ended with code {self.proc.exitcode}") from None
            self.proc.join(5.0)          # it ends by itself once it has sent (its FMU folders removed)
            if kind == "ok":
                return value
            if kind == "failed":
                raise value
            from ..engine.errors import Interrupted
            raise Interrupted(value) if kind == "interrupted" else RuntimeError(value)
        finally:
            self.close()

    def close(self) -> None:
        if self.proc is None:
            return
        import os
        import signal as sg
        proc, self.proc = self.proc, None
        if proc.is_alive():             # unread: stopped
            os.kill(proc.pid, sg.SIGINT)
            proc.join(5.0)
            if proc.is_alive():
                proc.kill()
        proc.join()
        self.conn.close()


def _can_fork() -> bool:
    import multiprocessing as mp
    import os
    import threading
    return ("fork" in mp.get_all_start_methods() and not mp.current_process().daemon
            and threading.current_thread() is threading.main_thread() and (os.cpu_count() or 1) > 1)


def _start_child(conn, system, info, rates, window) -> None:
    """The forked process: `start_run`, its StartRun (or what stopped it) sent back. The FMU folders it
    extracts are removed as it ends (a forked process ends without the interpreter's exit handlers)."""
    from ..engine import unzip
    from ..engine.errors import Interrupted
    inherited = unzip.root()
    try:
        conn.send(("ok", start_run(system, info, rates, window)))
    except StepFailed as exc:          # a crash or call timeout of its FMU: sent whole (it pickles)
        conn.send(("failed", exc))
    except Interrupted as exc:
        conn.send(("interrupted", str(exc)))
    except KeyboardInterrupt as exc:
        conn.send(("interrupted", str(exc) or "interrupted by the user"))
    except Exception as exc:           # sent back whole: the parent raises it
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
    finally:
        conn.close()
        if unzip.root() not in (None, inherited):
            unzip.remove_root()
