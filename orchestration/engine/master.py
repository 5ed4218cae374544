"""Generic fixed-step co-simulation master for FMI 2.0 co-simulation FMUs (through fmpy).

The master knows nothing about what the FMUs model. It validates a `orchestration.engine.system.System` against the
FMUs' model descriptions, instantiates every instance with fmpy's `FMU2Slave`, then advances an integer tick
counter ``k`` (``t_k = start_time + k * base_step``). Instance ``i`` makes one communication step every
``n_i = step_i / base_step`` ticks; between its steps its inputs and outputs are held (zero-order hold).

Gauss-Seidel (default), per tick ``k``:

1. every due instance's outputs are read into the value table (values at ``t_k``);
2. the due instances with direct feedthrough, in topological order of the feedthrough graph, get their inputs
   from the table and their outputs are read again;
3. a row is recorded if ``t_k`` is an output point;
4. the due instances step from ``t_k``: first those with feedthrough (their inputs are those of step 2), then
   the others (those with steps longer than one tick first), in instance order, each getting its inputs from
   the table just before its step. An instance
   without feedthrough whose step is one base tick has its outputs read right after its step, so the
   instances stepped after it in the same tick see its newest outputs (classic sequential Gauss-Seidel:
   e.g. a fast drive listed before the plant gives the plant the torque at ``t_k + h``, which is what a drive
   whose electrical time constant is far below ``h`` really delivers over the step). The outputs of an
   instance with a longer step become visible when its step ends, never earlier.

A sampled-data loop therefore has no extra delay: the plant steps with the controller output computed at
``t_k``. Jacobi (classic, as libcosim's fixed-step algorithm): every due instance's outputs are read at
``t_k``, then every due instance gets its inputs from that table and steps; a feedthrough controller's outputs
are thus those computed from its previous inputs, one step of delay per connection. Before the first step
the initial values are resolved once through the feedthrough graph (topological order), so the first step
starts from consistent inputs.

The ordering is `orchestration.engine.schedule`'s (the one description of it, which the sampled-data analysis
compiles too); the master compiles each tick's plan into ctypes calls (`orchestration.engine.calls`). An algebraic
loop (a cycle in the direct-feedthrough graph) is rejected. An output whose model structure entry
has no ``dependencies`` attribute is assumed to depend on every input, as FMI 2.0 prescribes.

The run is split by role: `orchestration.engine.layout` (model descriptions, validation, value-table layout),
`orchestration.engine.lifecycle` (instantiate, initialize, terminate, free), `orchestration.engine.fmulog` (FMU log
messages and failure messages), `orchestration.engine.calls` (ctypes call tables, compiled plans),
`orchestration.engine.recording` (value tables, recorded rows, the frame), `orchestration.engine.interrupts` (internal
failure signals, Ctrl-C). This module runs the stepping loop (inlined for speed) and returns `CosimResult`.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
from fmpy.fmi2 import fmi2Terminated, fmi2True

from .calls import CallTable, c_function
from .errors import ConfigError, Interrupted, StepFailed
from .fmulog import STATUS_LABELS, FmuLog, MessageCallback
from .interrupts import CallFailed, NonFinite, UserInterrupt, interrupt_message, stop_flag
from .layout import Layout, compile_layout
from .lifecycle import Instances
from .recording import Recording
from .system import System
from .ticks import MAX_PERIOD

__all__ = ["CosimResult", "run_system", "due_ticks", "STATUS_LABELS", "MessageCallback", "DEFAULT_MAX_TICKS", "WorkEstimate",
           "estimate_work", "check_work"]

logger = logging.getLogger(__name__)

_CHUNK = 256
"""Ticks between checks for Ctrl-C, progress updates and record bookkeeping."""
_PROGRESS_PERIOD = 0.05
"""Minimum wall time between progress bar updates [s]."""


@dataclass(frozen=True)
class CosimResult:
    """Outcome of `run_system`.

    Parameters
    ----------
    frame : pandas.DataFrame
        Recorded signals: ``time`` then ``<instance>.<variable>`` in instance order, then variable order. After
        a failure it holds the rows recorded before it.
    success : bool
        True if the run reached stop time, or an FMU ended it (status ``"ended_by_fmu"``).
    status : str
        ``"ok"``; ``"ended_by_fmu"`` when an FMU's doStep returned discard and it then reported fmi2Terminated
        (FMI 2.0: the FMU asks to end the simulation; the frame ends with the row at that time); or why the run
        failed: ``"error"``, ``"discard"``, ``"fatal"``, ``"nan"``, ``"interrupted"``.
    message : str
        Empty on ``"ok"``; for ``"ended_by_fmu"`` one line naming the instance and time; else one line
        ``"instance <name> at t=<time>: <what>, <FMU log message>"``.
    messages : list of tuple of str
        ``(instance, status, text)`` of every FMU log message with status warning or worse.
    wall_seconds : float
        Wall time of the stepping loop (ticks, transfers, recording) [s].
    fmu_seconds : float
        Part of `wall_seconds` spent inside FMU calls [s].
    steps : dict of str to int
        Number of doStep calls per instance.
    base_step : float
        The tick length [s].
    setup_seconds : float
        Wall time outside the loop: reading, extracting, instantiating, initializing and freeing the FMUs [s].
    fmus : dict of str to dict
        Per instance: ``fmu`` path, ``guid``, ``version``, ``model_identifier`` and ``generation_tool`` of the
        FMU's model description.
    error : StepFailed or Interrupted or None
        The failure as an exception object (not raised); None on success. `check` raises it.
    """

    frame: pd.DataFrame
    success: bool
    status: str
    message: str
    messages: list[tuple[str, str, str]]
    wall_seconds: float
    fmu_seconds: float
    steps: dict[str, int]
    base_step: float
    setup_seconds: float = 0.0
    fmus: dict[str, dict[str, str | None]] = field(default_factory=dict)
    error: StepFailed | Interrupted | None = None

    @property
    def overhead(self) -> float:
        """Share of the loop's wall time spent outside FMU calls (0 to 1; NaN for an empty loop)."""
        if self.wall_seconds <= 0.0:
            return math.nan
        return 1.0 - self.fmu_seconds / self.wall_seconds

    def check(self) -> CosimResult:
        """Return the result if the run succeeded, else raise.

        Returns
        -------
        CosimResult
            This result.

        Raises
        ------
        Interrupted
            If the user pressed Ctrl-C.
        StepFailed
            If an FMU failed or produced a non-finite value.
        """
        if self.success:
            return self
        if self.error is not None:
            raise self.error
        raise StepFailed(instance="", time=math.nan, status=self.status, message=self.message)


class _Runner:
    """One run: its FMU log, instances, value tables and call tables, and the stepping loop."""

    def __init__(self, system: System, layout: Layout, on_message: MessageCallback | None) -> None:
        self.layout = layout
        self.grid = layout.grid
        self.log = FmuLog(layout.names, on_message)
        self.instances = Instances(system, layout, self.log)
        self.recording = Recording(layout)
        self.calls: CallTable | None = None
        self.fmu_seconds_loop = 0.0
        self.interrupted = [False]
        self.steps = [0] * len(layout.names)
        self.ended: tuple[int, float] | None = None
        """(instance, time) when an FMU ended the simulation itself (Discard, then fmi2Terminated)."""

    def terminated(self, ii: int) -> bool:
        """Instance `ii` just discarded a step and reports fmi2Terminated (it asks the master to end the
        simulation, FMI 2.0 section 4.2.3), and logged no message of status error or fatal in that step (then
        it failed, whatever it reports)."""
        if self.interrupted[0] or self.log.erred_since_mark(ii):
            return False
        slave = self.instances.slaves[ii]
        value = ctypes.c_int(0)
        try:
            st = c_function(slave, "fmi2GetBooleanStatus")(ctypes.c_void_p(slave.component), fmi2Terminated,
                                                            ctypes.byref(value))
        except Exception:  # no such function: not terminated
            return False
        return st == 0 and bool(value.value)

    def setup(self) -> None:
        """Instantiate and initialize the instances, then build their call tables."""
        self.instances.setup()
        self.calls = CallTable.for_instances(self.instances.slaves, self.layout, self.recording.tables)

    def non_finite_failure(self, t: float) -> StepFailed:
        """The failure of the instance whose output in the value table is NaN or Inf at `t`."""
        ii, name, value = self.recording.first_non_finite()
        self.log.mark = self.log.seq  # FMU messages are not the cause here
        causality = self.layout.models[ii].variables[name].causality
        return self.log.failure(ii, t, "nan", f"{causality} {name} is {value!r}")

    def run(self, progress: bool) -> None:
        """Initial read, then every tick, then the final row at stop time."""
        grid = self.grid
        schedule = self.layout.schedule
        calls = self.calls
        period = schedule.period
        cache: dict[tuple[bool, ...], tuple[Any, ...]] = {}

        def plan_for(k: int) -> tuple[Any, ...]:
            due = schedule.due(k)
            if due not in cache:
                cache[due] = calls.compile_tick(schedule.tick(due))
            return cache[due]

        plans = [plan_for(k) for k in range(period)] if period <= MAX_PERIOD else None
        final_a = calls.compile_ops(schedule.final)
        initial = calls.compile_ops(schedule.initial)  # Jacobi: initial values resolved through the feedthrough graph
        log = self.log
        recording = self.recording
        tables = recording.tables

        def check_finite(t: float) -> None:
            if not np.isfinite(tables["real"]).all():
                raise NonFinite(t)

        pc = time.perf_counter
        t0, h, K = grid.start_time, grid.base_step, grid.n_ticks
        every = grid.output_every
        table_real = tables["real"]
        check_nan = table_real.size > 0
        dot = table_real.dot
        isfinite = math.isfinite
        record_pairs = recording.pairs()
        steps = self.steps
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=grid.stop_time - grid.start_time, unit="s", unit_scale=False, leave=False,
                       bar_format="{l_bar}{bar}| {n:.4g}/{total:.4g} s [{elapsed}, ETA {remaining}]")
        shown_tick = 0
        last_shown = pc()
        fmu = 0.0
        k = 0
        t = t0
        r = 0
        t_c = ctypes.c_double(t0)  # doStep's currentCommunicationPoint, updated in place
        true_c = ctypes.c_int(fmi2True)  # noSetFMUStatePriorToCurrentPoint
        # the stop flag is run_system's; the NaN test's dot product may overflow for large finite values
        # (check_finite then decides): no RuntimeWarning line for it
        with contextlib.nullcontext(self.interrupted) as interrupted, np.errstate(over="ignore"):
            try:
                # initial values (used by Jacobi at tick 0 and checked for NaN)
                for fn, comp, vr, nv, ptr, gather, ii in initial:
                    if gather is not None:
                        gather[0][:] = gather[1][gather[2]]
                    t1 = pc()
                    st = fn(comp, vr, nv, ptr)
                    fmu += pc() - t1
                    if st > 1:
                        raise CallFailed(ii, f"{fn.__name__} returned {STATUS_LABELS[min(st, 5)]}", st, t)
                if check_nan and not isfinite(dot(table_real)):
                    check_finite(t)
                rec_k = snap_k = -1
                snap: list[np.ndarray] = []
                next_row = 0
                k_begin = 0
                chunk = _CHUNK if plans is not None else _CHUNK * max(1, min(*schedule.ticks, every))
                while k_begin <= K:
                    k_end = min(K + 1, k_begin + chunk)
                    # a long hyperperiod (79 Hz beside 1 kHz: a base tick of 1/79000 s): only the ticks where an
                    # instance is due or a row is recorded do anything; the others are skipped, not looped over
                    span = range(k_begin, k_end) if plans is not None else _busy_ticks(
                        k_begin, k_end, schedule.ticks, every, K)
                    for k in span:
                        t = t0 + k * h
                        t_c.value = t
                        log.mark = log.seq
                        if k < K:
                            phase_a, phase_b = plans[k % period] if plans is not None else plan_for(k)
                        else:
                            phase_a, phase_b = final_a, ()
                        # phase A (the plan's sample): `calls.Call` tuples, in plan order
                        for fn, comp, vr, nv, ptr, gather, ii in phase_a:
                            if gather is not None:
                                gather[0][:] = gather[1][gather[2]]
                            t1 = pc()
                            st = fn(comp, vr, nv, ptr)
                            fmu += pc() - t1
                            if st > 1:
                                raise CallFailed(ii, f"{fn.__name__} returned {STATUS_LABELS[min(st, 5)]}", st, t)
                        if check_nan and not isfinite(dot(table_real)):
                            check_finite(t)  # raises unless it was a harmless overflow of the dot product
                        if k == next_row or k == K:
                            for rec, tab in record_pairs:
                                rec[r] = tab
                            r += 1
                            next_row += every
                            rec_k = k
                        # phase B (the plan's advance): `calls.StepCall` tuples: sets, doStep, post-step reads
                        for sets, fn, comp, size, nt, ii, post in phase_b:
                            for sfn, scomp, vr, nv, ptr, gather, _ in sets:
                                if gather is not None:
                                    gather[0][:] = gather[1][gather[2]]
                                t1 = pc()
                                st = sfn(scomp, vr, nv, ptr)
                                fmu += pc() - t1
                                if st > 1:
                                    raise CallFailed(ii, f"{sfn.__name__} returned {STATUS_LABELS[min(st, 5)]}",
                                                      st, t)
                            if k + nt > K:  # the last step of a slow instance ends at stop time
                                size = ctypes.c_double((K - k) * h)
                            t1 = pc()
                            st = fn(comp, t_c, size, true_c)
                            fmu += pc() - t1
                            if st > 1:
                                raise CallFailed(
                                    ii,
                                    f"doStep(t={t:.12g}, h={size.value:.12g}) returned {STATUS_LABELS[min(st, 5)]}",
                                    st, t, True,
                                )
                            steps[ii] += 1
                            if post and rec_k != k and snap_k != k:  # the row at t_k, should an FMU end here
                                snap = [tab.copy() for _, tab in record_pairs]
                                snap_k = k
                            for rfn, rcomp, vr, nv, ptr, _, _ in post:  # newest outputs for later instances
                                t1 = pc()
                                st = rfn(rcomp, vr, nv, ptr)
                                fmu += pc() - t1
                                if st > 1:
                                    raise CallFailed(ii, f"{rfn.__name__} returned {STATUS_LABELS[min(st, 5)]}",
                                                      st, t)
                    k_begin = k_end
                    if interrupted[0]:
                        raise UserInterrupt(t0 + min(k_end, K) * h)
                    if bar is not None and pc() - last_shown >= _PROGRESS_PERIOD:
                        shown = min(k_end, K)
                        bar.update((shown - shown_tick) * h)
                        shown_tick, last_shown = shown, pc()
            except CallFailed as exc:
                if not (exc.step and exc.status == 2 and self.terminated(exc.instance)):
                    raise
                # the FMU ended the simulation: the row at t_k (the values before this tick's steps) is the last
                if rec_k != k:
                    for (rec, tab), old in zip(record_pairs, snap if snap_k == k else [tab for _, tab in record_pairs]):
                        rec[r] = old
                    r += 1
                    recording.end_time = t
                self.ended = (exc.instance, t)
            except KeyboardInterrupt:  # a second Ctrl-C while the loop was in Python code
                interrupted[0] = interrupted[0] or "SIGINT"
                raise UserInterrupt(t) from None
            finally:
                self.fmu_seconds_loop = fmu
                recording.rows = r
                if bar is not None:
                    bar.close()


def due_ticks(a: int, b: int, counts) -> np.ndarray:
    """The ticks in [a, b) at which an instance stepping every `counts[i]` ticks is due (a step event of the
    master), ascending (the rate check composes its maps at these: `analysis.tangent`)."""
    parts = [np.arange(-(-a // n) * n, b, n, dtype=np.int64) for n in counts]
    return np.unique(np.concatenate(parts)) if parts else np.zeros(0, np.int64)


def _busy_ticks(a: int, b: int, ticks: tuple[int, ...], every: int, last: int) -> list[int]:
    """The ticks in [a, b) at which some instance is due or a row is recorded (multiples of `every`), and
    `last` (the stop time) when in range, ascending. A tick with nothing due changes nothing: no call is
    made there, and the value table, hence its NaN check, is the one of the tick before."""
    busy = due_ticks(a, b, (*ticks, every))
    if a <= last < b:
        busy = np.union1d(busy, np.array([last], np.int64))
    return busy.tolist()


DEFAULT_MAX_TICKS = 50_000_000
"""The command line's work limit (`estimate_work`): at ~20 us a tick about a quarter of an hour."""


@dataclass(frozen=True)
class WorkEstimate:
    """The work of a run, estimated before it starts.

    Parameters
    ----------
    ticks : int
        Master ticks (base steps from start to stop).
    internal_steps : dict of str to int
        Per instance whose FMU has an ``h_max`` parameter (the convention for its largest internal step):
        internal integration steps over the run, ``steps * ceil(step / h_max)``.
    """

    ticks: int
    internal_steps: dict[str, int]

    @property
    def total(self) -> int:
        """The larger of the master ticks and any instance's internal steps."""
        return max([self.ticks, *self.internal_steps.values()])


def estimate_work(layout: Layout, system: System) -> WorkEstimate:
    """Estimate the ticks and FMU-internal steps of a run from its layout (no FMU is loaded)."""
    grid = layout.grid
    internal = {}
    for inst, model, nt in zip(system.instances, layout.models, grid.instance_ticks):
        var = model.variables.get("h_max")
        if var is None or var.causality != "parameter":
            continue
        value = inst.parameters.get("h_max", var.start)
        try:
            h_max = float(value)
        except (TypeError, ValueError):
            continue
        if math.isfinite(h_max) and h_max > 0:
            n_steps = -(-grid.n_ticks // nt)
            internal[inst.name] = n_steps * max(1, math.ceil(inst.step / h_max - 1e-9))
    return WorkEstimate(grid.n_ticks, internal)


def check_work(layout: Layout, system: System, max_ticks: int) -> WorkEstimate:
    """Refuse a run whose `estimate_work` exceeds `max_ticks` (ConfigError naming ``--max-ticks``)."""
    work = estimate_work(layout, system)
    if work.total > max_ticks:
        grid = layout.grid
        parts = [f"{work.ticks:.3g} master ticks (base step {grid.base_step:g} s over "
                 f"{grid.stop_time - grid.start_time:g} s)"]
        starts = {inst.name: model.variables["h_max"].start for inst, model in zip(system.instances, layout.models)
                  if "h_max" in model.variables}
        parts += [f"{n:.3g} internal steps of {name} (h_max {system.instance(name).parameters.get('h_max', starts[name])} s)"
                  for name, n in work.internal_steps.items() if n > max_ticks]
        raise ConfigError(f"the run would take {' and '.join(parts)}, above the limit of {max_ticks:.3g}; "
                          f"check the rates, steps and h_max, or lift the limit with --max-ticks "
                          f"{int(work.total * 1.01) + 1}")
    return work


def _fmu_metadata(layout: Layout) -> dict[str, dict[str, str | None]]:
    return {
        name: {
            "fmu": str(model.path),
            "guid": model.md.guid,
            "version": model.md.version,
            "model_identifier": model.md.coSimulation.modelIdentifier,
            "generation_tool": model.md.generationTool,
        }
        for name, model in zip(layout.names, layout.models)
    }


def run_system(
    system: System,
    *,
    progress: bool = False,
    on_message: MessageCallback | None = None,
    max_ticks: int | None = None,
) -> CosimResult:
    """Co-simulate `system` from start to stop time.

    Parameters
    ----------
    system : System
        Instances, connections, time grid and coupling scheme.
    progress : bool
        Show a tqdm progress bar over simulated time (updated at most 20 times a second).
    on_message : callable, optional
        ``on_message(instance, status, text)`` for each FMU log message with status warning or worse. By
        default they go to the ``orchestration.fmu`` logger. Messages with status ok go to that logger at debug
        level only.
    max_ticks : int, optional
        Refuse, before any FMU is loaded, a run whose `estimate_work` exceeds this (None: no limit; the
        command line's default is `DEFAULT_MAX_TICKS`, lifted by ``--max-ticks``).

    Returns
    -------
    CosimResult
        The recorded frame and run statistics. A failure during the run (an FMU call returning discard, error
        or fatal; a NaN or Inf value; Ctrl-C) does not raise: it gives ``success=False``, a `status`, a one-line
        `message` and the rows recorded before the failure. Use `CosimResult.check` to raise instead.

    Raises
    ------
    ConfigError
        If the system does not match its FMUs: unknown instance, variable or parameter (the message lists the
        valid names), a connection from a non-output or to a non-input, mismatched types or units, an input
        connected twice, or an algebraic loop (the message names its instances); or if the work exceeds
        `max_ticks`.
    """
    started = time.perf_counter()
    layout = compile_layout(system)
    if max_ticks is not None:
        check_work(layout, system, max_ticks)
    with stop_flag() as flag:
        return _run(system, layout, on_message, progress, flag, started)


def _run(system: System, layout: Layout, on_message: MessageCallback | None, progress: bool, flag: list[Any],
         started: float) -> CosimResult:
    """`run_system` with its layout compiled and the stop flag installed."""
    runner = _Runner(system, layout, on_message)
    runner.interrupted = runner.instances.stop = flag
    error: StepFailed | Interrupted | None = None
    loop_seconds = 0.0
    try:
        try:
            runner.setup()
            loop_start = time.perf_counter()
            try:
                runner.run(progress)
            finally:
                loop_seconds = time.perf_counter() - loop_start
        except CallFailed as exc:
            label = STATUS_LABELS[exc.status] if 0 <= exc.status < len(STATUS_LABELS) else "error"
            label = label if label in ("discard", "error", "fatal") else "error"
            if runner.instances.state[exc.instance] != "new":
                runner.instances.state[exc.instance] = label
            if flag[0]:  # a signal inside an FMU's Python code surfaces as an FMU failure
                error = Interrupted(interrupt_message(flag, exc.time))
            else:
                error = runner.log.failure(exc.instance, exc.time, label, exc.what)
        except NonFinite as exc:
            error = runner.non_finite_failure(exc.time)
        except UserInterrupt as exc:
            error = Interrupted(interrupt_message(flag, exc.time))
        except KeyboardInterrupt:  # a second Ctrl-C during set-up
            flag[0] = flag[0] or "SIGINT"
            error = Interrupted(interrupt_message(flag, layout.grid.start_time))
    finally:
        runner.instances.teardown()
    frame = runner.recording.frame()
    fmu_loop = runner.fmu_seconds_loop
    wall = time.perf_counter() - started
    if error is None and runner.ended is not None:
        ii, t_end = runner.ended
        status = "ended_by_fmu"
        said = runner.log.recent(ii)
        message = (f"instance {layout.names[ii]} ended the simulation at t={t_end:.12g} (doStep returned discard "
                   f"and fmi2Terminated is true)" + (f": {said}" if said else ""))
        logger.info("run ended: %s", message)
    elif error is None:
        status, message = "ok", ""
    elif isinstance(error, Interrupted):
        status, message = "interrupted", str(error)
    else:
        status, message = error.status, error.message
    if error is not None:
        logger.info("run stopped: %s", message)
    return CosimResult(
        frame=frame,
        success=error is None,
        status=status,
        message=message,
        messages=list(runner.log.messages),
        wall_seconds=loop_seconds,
        fmu_seconds=fmu_loop,
        steps=dict(zip(layout.names, runner.steps)),
        base_step=layout.grid.base_step,
        setup_seconds=wall - loop_seconds,
        fmus=_fmu_metadata(layout),
        error=error,
    )
