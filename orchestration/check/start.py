"""The co-simulated start: the first ``start.window`` seconds run by the master at the rates, and the limited
actuation of the last ``start.last`` seconds classified per channel (docs/rate-check.md): *locked* if a channel
reverses on more than ``start.chatter_max`` of its steps (both steps beyond ``start.band`` of the limit) or sits
at the limit (``start.at_limit``) more than ``start.pinned_max`` of the rows, else *recovered*; *failed* if the
run fails. None at the kinematic level (no limit).
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, replace
from typing import Mapping

import numpy as np

from . import rules

__all__ = ["StartRun", "StartInBackground", "start_run"]


@dataclass
class StartRun:
    """What the co-simulated start showed."""

    outcome: str
    """"recovered", "locked" or "failed"."""
    window: float
    chatter: float
    """Largest share of reversing steps over the last ``start.last`` seconds (among the channels)."""
    pinned: float
    """Largest share of rows at the limit over the last ``start.last`` seconds."""
    channel: str
    seconds: float
    message: str = ""

    def to_dict(self) -> dict:
        return asdict(self)

    def summary(self) -> str:
        if self.outcome == "failed":
            return f"the co-simulated start fails ({self.message})"
        what = "dies out" if self.outcome == "recovered" else "locks"
        return (f"co-simulated over {self.window:g} s, the chatter {what} (last {rules.get('start.last'):g} s: "
                f"{self.chatter:.0%} of the steps reverse, {self.pinned:.0%} at the limit, {self.channel})")


def _classify(last, signals, limit: float) -> tuple[float, float, str]:
    """(chatter, pinned, channel) of the worst channel over the rows `last`."""
    band, at_limit = rules.get("start.band"), rules.get("start.at_limit")
    chatter_max, pinned_max = rules.get("start.chatter_max"), rules.get("start.pinned_max")
    worst = (0.0, 0.0, signals[0])
    for c in signals:
        u = last[c].to_numpy(float)
        d = np.diff(u)
        d = d[d != 0.0]          # the steps where it changed: an actuation held by a slower instance
        big = np.abs(d) > band * limit
        rev = big[1:] & big[:-1] & (np.sign(d[1:]) != np.sign(d[:-1]))
        chatter = float(rev.mean()) if rev.size else 0.0
        pinned = float(np.mean(np.abs(u) >= at_limit * limit)) if u.size else 0.0
        if max(chatter / chatter_max, pinned / pinned_max) > max(worst[0] / chatter_max, worst[1] / pinned_max):
            worst = (chatter, pinned, c)
    return worst


def start_run(case, rates: Mapping[str, float], window: float | None = None) -> StartRun | None:
    """Co-simulate the start of `case` at `rates` [Hz] and classify its actuation (module docstring); None if the
    level has no limited actuation. Raises `orchestration.engine.errors.Interrupted` on a stop signal."""
    from orchestration.engine.master import run_system
    act = case.actuation
    if act is None:
        return None
    window = rules.get("start.window") if window is None else float(window)
    window = min(window, float(case.system.stop_time - case.system.start_time))
    short = case.at(rates, span=window).system
    step = next(i.step for i in short.instances if i.name == act.instance)   # the actuation changes only there
    short = replace(short, outputs=tuple(act.signals), output_interval=step)
    window = short.stop_time - short.start_time      # a whole number of the base tick at these rates
    t0 = time.perf_counter()
    res = run_system(short, timing=False)
    seconds = time.perf_counter() - t0
    if res.status == "interrupted":
        raise res.error
    if res.status in ("crashed", "timed_out"):   # the FMU, not the rates: no verdict
        from orchestration.engine.errors import StepFailed
        err = res.error
        raise StepFailed(err.instance, err.time, err.status, f"the rate check's co-simulated start failed "
                         f"({err.status}): {err.message}", err.call, err.cause)
    if not res.success:
        return StartRun("failed", window, math.nan, math.nan, "", seconds, res.message)
    frame = res.frame
    last = frame[frame["time"] >= short.stop_time - rules.get("start.last") - rules.get("time.tol")]
    chatter, pinned, channel = _classify(last, act.signals, act.limit)
    locked = chatter > rules.get("start.chatter_max") or pinned > rules.get("start.pinned_max")
    return StartRun("locked" if locked else "recovered", window, chatter, pinned, channel, seconds)


class StartInBackground:
    """`start_run` in a forked process beside the growth; `result` waits for it (where no process can be forked:
    `start_run` here, when `result` is called). `close` (idempotent) stops the child: SIGINT, SIGKILL after 5 s."""

    def __init__(self, case, rates: Mapping[str, float], window: float | None = None):
        self.args = (case, dict(rates), window)
        self.proc = self.conn = None
        if case.actuation is None or not _can_fork():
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
            from orchestration.engine.errors import Interrupted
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


def _start_child(conn, case, rates, window) -> None:
    """The forked process: `start_run`, its StartRun (or what stopped it) sent back. The FMU folders it
    extracts are removed as it ends (a forked process ends without the interpreter's exit handlers)."""
    from orchestration.engine import unzip
    from orchestration.engine.errors import Interrupted, StepFailed
    inherited = unzip.root()
    try:
        conn.send(("ok", start_run(case, rates, window)))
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
