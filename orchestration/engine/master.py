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
compiles too); the master compiles each tick's plan into ctypes calls (`orchestration.engine.calls`), leaving
out the sets that would pass an FMU the values it holds (`orchestration.engine.held`: no source read since).
An algebraic loop (a cycle in the direct-feedthrough graph) is rejected. An output whose model structure entry
has no ``dependencies`` attribute is assumed to depend on every input, as FMI 2.0 prescribes.

The run is split by role: `orchestration.engine.layout` (model descriptions, validation, value-table layout),
`orchestration.engine.lifecycle` (instantiate, initialize, terminate, free), `orchestration.engine.fmulog` (FMU
log messages and failure messages), `orchestration.engine.calls` (ctypes call tables, compiled plans),
`orchestration.engine.recording` (value tables, recorded rows, the frame), `orchestration.engine.interrupts`
(internal failure signals, Ctrl-C). This module runs the phases of a run (`_Runner.run`: the initial plan, the
tick loop, the final plan) and returns `CosimResult`. Each kind of FMU call is made, and its status checked, in
one place: `_call_all` for the fmi2Get/fmi2Set calls of every phase, the tick loop for doStep. Timing the FMU
calls (`CosimResult.fmu_seconds`) is optional (``run_system(..., timing=False)``).
"""

from __future__ import annotations

import ctypes
import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
from fmpy.fmi2 import fmi2LastSuccessfulTime, fmi2Terminated, fmi2True

from .calls import IDLE, CallTable, c_function, call_code, describe_call
from .errors import ConfigError, Interrupted, StepFailed
from .fmulog import STATUS_LABELS, FmuLog, MessageCallback, deliver
from .interrupts import CallFailed, NonFinite, UserInterrupt, interrupt_message, stop_flag
from .layout import STORAGE, Layout, compile_layout
from .held import held_plans
from .lifecycle import Instances, extract_all
from .recording import Recording
from .schedule import TickPlan
from .shared import RunMemory
from .supervisor import Death, can_supervise, supervise
from .system import System, check_call_timeout
from .ticks import MAX_PERIOD
from .unmark import without_marks

__all__ = ["CosimResult", "run_system", "native_instances", "due_ticks", "STATUS_LABELS", "MessageCallback", "DEFAULT_MAX_TICKS", "WorkEstimate",
           "estimate_work", "check_work"]

logger = logging.getLogger(__name__)

_CHUNK = 256
"""Ticks between checks for Ctrl-C, progress updates and record bookkeeping."""
_PROGRESS_PERIOD = 0.05
"""Minimum wall time between progress bar updates [s]."""
_clock = time.perf_counter
"""The clock of the FMU-call timing."""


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
        (FMI 2.0: the FMU asks to end the simulation; the frame ends with a row at its fmi2LastSuccessfulTime);
        or why the run failed: ``"error"``, ``"discard"``, ``"fatal"``, ``"nan"``, ``"interrupted"``;
        ``"crashed"`` (the master's process died in an FMU call: a signal or an exit), ``"timed_out"`` (an FMU
        call did not return within the call timeout).
    message : str
        Empty on ``"ok"``; for ``"ended_by_fmu"`` one line naming the instance and time; else one line
        ``"instance <name> at t=<time>: <what>, <FMU log message>"``; after a crash ``"instance <name> died in
        <FMI call> at t=<time> (<cause>)"``.
    messages : list of tuple of str
        ``(instance, status, text)`` of every FMU log message with status warning or worse.
    wall_seconds : float
        Wall time of the stepping loop (ticks, transfers, recording) [s].
    fmu_seconds : float
        Part of `wall_seconds` spent inside FMU calls [s] (NaN for a run without FMU timing, or whose master's
        process died).
    steps : dict of str to int
        Number of doStep calls per instance (empty after a crash or a call timeout: the count died with the
        master's process).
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
        """Share of the loop's wall time spent outside FMU calls (0 to 1; NaN for an empty loop or a run
        without FMU timing)."""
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


class _Plans:
    """The compiled plans of a run, by phase: the initial plan (Jacobi's initial values resolved through the
    feedthrough graph, read before tick 0), each tick's two phases (compiled once per distinct plan), the final
    plan (the reads of the row at stop time). The tick plans leave out the held sets (`held`)."""

    def __init__(self, schedule: Any, calls: CallTable, connections: list[tuple[int, str, int, str]]) -> None:
        self.schedule = schedule
        self.calls = calls
        self.initial = calls.compile_ops(schedule.initial)
        self.final = calls.compile_ops(schedule.final)
        self._cache: dict[tuple[bool, ...], tuple[Any, ...]] = {}
        """`plan_for`'s, by pattern of due instances (a long hyperperiod asks at every tick)."""
        self._compiled: dict[TickPlan, tuple[Any, ...]] = {}
        """Every compiled tick, by plan: equal plans (of any pattern, held sets dropped or not) share one."""
        self.ticks = self.first = None
        """Per tick of the hyperperiod, its (phase A, phase B) (`first`: in the first hyperperiod); None for a
        long one (then `plan_for` per tick, every set made)."""
        if schedule.period <= MAX_PERIOD:
            split = held_plans(schedule, connections)
            if split is None:
                self.ticks = self.first = [self.plan_for(k) for k in range(schedule.period)]
            else:
                self.first, self.ticks = ([self._compile(p) for p in part] for part in split)

    def _compile(self, plan: TickPlan) -> tuple[Any, ...]:
        """`plan` compiled (`calls.CallTable.compile_tick`), once per distinct plan."""
        if plan not in self._compiled:
            self._compiled[plan] = self.calls.compile_tick(plan)
        return self._compiled[plan]

    def plan_for(self, k: int) -> tuple[Any, ...]:
        """(phase A, phase B) of tick `k`, in `calls.CallTable.compile_tick`'s form."""
        due = self.schedule.due(k)
        if due not in self._cache:
            self._cache[due] = self._compile(self.schedule.tick(due))
        return self._cache[due]


def _call_all(calls: tuple[tuple[Any, ...], ...], t: float, timed: bool, mark: Any) -> float:
    """Make the fmi2Get<Kind> and fmi2Set<Kind> calls `calls` (`calls.Call` tuples) in order, each checked, each
    call's code stored in `mark` (`shared.RunMemory.call`) just before it. `_call_all_plain` (`unmark`): the
    same without `mark`, for the tuples without a code of a run that is not supervised.

    Returns the seconds spent inside the calls (0 when not `timed`). Raises `CallFailed` on a status above
    warning.
    """
    spent = 0.0
    for fn, comp, vr, nv, ptr, gather, ii, code in calls:
        if gather is not None:
            gather[0][:] = gather[1][gather[2]]
        mark.value = code
        if timed:
            t1 = _clock()
        st = fn(comp, vr, nv, ptr)
        if timed:
            spent += _clock() - t1
        if st > 1:
            raise CallFailed(ii, f"{fn.__name__} returned {STATUS_LABELS[min(st, 5)]}", st, t)
    return spent


_call_all_plain = without_marks(_call_all)


class _Runner:
    """One run: its FMU log, instances, value tables and call tables, and the run by phases."""

    def __init__(self, system: System, layout: Layout, on_message: MessageCallback | None,
                 timed: bool = True, memory: RunMemory | None = None, marked: bool = False) -> None:
        self.layout = layout
        self.marked = marked
        """Store each FMU call's code in `mark` before making it (a supervised run); else the loop without."""
        self.grid = layout.grid
        self.memory = memory if memory is not None else RunMemory.for_layout(layout)
        self.mark = self.memory.call
        """Where the code of each FMU call goes just before it is made (`calls.call_code`)."""
        self.log = FmuLog(layout.names, on_message)
        self.instances = Instances(system, layout, self.log, self.mark)
        self.recording = Recording(layout, self.memory)
        self.calls: CallTable | None = None
        self.timed = timed
        self.fmu_seconds_loop = 0.0
        self.interrupted = [False]
        self.steps = [0] * len(layout.names)
        self.t_c = self.memory.time
        """doStep's currentCommunicationPoint, updated in place (in the shared memory: the time of the tick)."""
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
            function = c_function(slave, "fmi2GetBooleanStatus")
        except Exception:  # no such function: not terminated
            return False
        self.mark.value = call_code(ii, "fmi2GetBooleanStatus")
        st = function(ctypes.c_void_p(slave.component), fmi2Terminated, ctypes.byref(value))
        return st == 0 and bool(value.value)

    def last_successful_time(self, ii: int, t: float) -> float:
        """fmi2GetRealStatus(fmi2LastSuccessfulTime) of instance `ii`, which ended the simulation in its step from
        `t` (FMI 2.0 section 4.2.3: how far it got); `t` if it does not say, or says something outside
        [t, stop time]."""
        slave = self.instances.slaves[ii]
        value = ctypes.c_double(t)
        try:
            function = c_function(slave, "fmi2GetRealStatus")
        except Exception:  # no such function: it got no further than t
            return t
        self.mark.value = call_code(ii, "fmi2GetRealStatus")
        st = function(ctypes.c_void_p(slave.component), fmi2LastSuccessfulTime, ctypes.byref(value))
        got = value.value
        return got if st <= 1 and math.isfinite(got) and t <= got <= self.grid.stop_time else t

    def setup(self) -> None:
        """Instantiate and initialize the instances, then build their call tables."""
        self.instances.setup()
        self.calls = CallTable.for_instances(self.instances.slaves, self.layout, self.recording.tables,
                                             marked=self.marked)
        self.mark.value = IDLE

    def call_all(self, calls: tuple[tuple[Any, ...], ...], t: float) -> float:
        """`_call_all` (marked) or `_call_all_plain` of compiled `calls` at `t`: the seconds spent in them."""
        if self.marked:
            return _call_all(calls, t, self.timed, self.mark)
        return _call_all_plain(calls, t, self.timed)

    def non_finite_failure(self, t: float) -> StepFailed:
        """The failure of the instance whose output in the value table is NaN or Inf at `t`."""
        ii, name, value = self.recording.first_non_finite()
        self.log.mark = self.log.seq  # FMU messages are not the cause here
        causality = self.layout.models[ii].variables[name].causality
        return self.log.failure(ii, t, "nan", f"{causality} {name} is {value!r}")

    def check_finite(self, t: float) -> None:
        """Raise `NonFinite` if the Real value table holds a NaN or Inf (its dot product may overflow for large
        finite values: then nothing is raised)."""
        if not np.isfinite(self.recording.tables["real"]).all():
            raise NonFinite(t)

    def run(self, progress: bool) -> None:
        """The run by phases: the initial plan, the tick loop (ticks 0 to K-1), the final plan at stop time."""
        plans = _Plans(self.layout.schedule, self.calls, _connections(self.layout))
        grid = self.grid
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=grid.stop_time - grid.start_time, unit="s", unit_scale=False, leave=False,
                       bar_format="{l_bar}{bar}| {n:.4g}/{total:.4g} s [{elapsed}, ETA {remaining}]")
        t = grid.start_time
        # no RuntimeWarning line for an overflow of the NaN test's dot product (check_finite then decides)
        with np.errstate(over="ignore"):
            try:
                self.fmu_seconds_loop += self.call_all(plans.initial, t)
                self.check_finite(t)
                if (self._tick_loop if self.marked else self._tick_loop_plain)(plans, bar):
                    return
                t = grid.start_time + grid.n_ticks * grid.base_step
                self._final(plans, t)
            except KeyboardInterrupt:  # a second Ctrl-C while the loop was in Python code
                self.interrupted[0] = self.interrupted[0] or "SIGINT"
                raise UserInterrupt(t) from None
            finally:
                if bar is not None:
                    bar.close()

    def _final(self, plans: _Plans, t: float) -> None:
        """The final plan: the reads at stop time, their NaN check and the last row."""
        self.t_c.value = t
        self.log.mark = self.log.seq
        self.fmu_seconds_loop += self.call_all(plans.final, t)
        self.check_finite(t)
        self.recording.record()
        if self.interrupted[0]:
            raise UserInterrupt(t)

    def _end_row(self, ii: int, t: float, recorded: bool, snap: list[np.ndarray] | None) -> None:
        """The last row of a run that instance `ii` ended in its step from `t` (Discard, then fmi2Terminated).

        As fmpy's ``simulate_fmu`` does: the outputs of `ii` at its fmi2LastSuccessfulTime, read after the
        discard, at that time; the other instances' columns are those of the row at `t` (the tick's values before
        its steps: held, as between any two of their steps). An FMU that got no further than `t` (pythonfmu's
        report after any discard), or whose outputs cannot be read then, leaves the row at `t` as the last
        (recorded now if `t` is off the output grid). `recorded`: the row at `t` is recorded; `snap`: the value
        tables at `t` if outputs were read after a step of this tick (`Recording.snapshot`).
        """
        recording = self.recording
        t_end = self.last_successful_time(ii, t)
        if t_end > t:
            recording.restore(recording.rows - 1 if recorded else None, snap)   # the values at t
            self.t_c.value = t_end
            try:
                self.fmu_seconds_loop += self.call_all(tuple(map(self.calls.entry, self.calls.reads[ii])), t_end)
            except CallFailed:
                t_end = t
            else:
                recording.record()
                recording.end_time = t_end
        if t_end == t and not recorded:
            recording.record(snap)
            recording.end_time = t
        self.ended = (ii, t_end)

    def _chunks(self, plans: _Plans, bar: Any):
        """The ticks 0 to K-1 in chunks of `_CHUNK` ticks; between chunks, Ctrl-C and the progress bar."""
        grid = self.grid
        t0, h, K, every = grid.start_time, grid.base_step, grid.n_ticks, grid.output_every
        ticks = self.layout.schedule.ticks
        chunk = _CHUNK if plans.ticks is not None else _CHUNK * max(1, min(*ticks, every))
        shown_tick, last_shown = 0, time.perf_counter()
        for k_begin in range(0, K, chunk):
            k_end = min(K, k_begin + chunk)
            # a long hyperperiod (79 Hz beside 1 kHz: a base tick of 1/79000 s): only the ticks where an
            # instance is due or a row is recorded do anything; the others are skipped, not looped over
            yield range(k_begin, k_end) if plans.ticks is not None else _busy_ticks(k_begin, k_end, ticks, every)
            if self.interrupted[0]:
                raise UserInterrupt(t0 + k_end * h)
            if bar is not None and time.perf_counter() - last_shown >= _PROGRESS_PERIOD:
                bar.update((k_end - shown_tick) * h)
                shown_tick, last_shown = k_end, time.perf_counter()

    def _tick_loop(self, plans: _Plans, bar: Any) -> bool:
        """Ticks 0 to K-1, each: its sample (phase A: `calls.Call` tuples), its NaN check, its row at an output
        point, its advance (phase B: `calls.StepCall` tuples: sets, doStep, post-step reads). Returns True if
        an FMU ended the simulation (its row at that tick recorded), False at stop time. Marked: each call's code
        stored in `mark` just before it; `_tick_loop_plain` (`unmark`), the same loop without, is the one of a run
        that is not supervised."""
        grid, log, steps, timed, call_all = self.grid, self.log, self.steps, self.timed, _call_all
        mark = self.mark
        t0, h, K, every = grid.start_time, grid.base_step, grid.n_ticks, grid.output_every
        recording = self.recording
        table_real, record, pc = recording.tables["real"], recording.record, _clock
        check_nan, dot, isfinite = table_real.size > 0, table_real.dot, math.isfinite
        tick_plans, first_plans, plan_for = plans.ticks, plans.first, plans.plan_for
        period = plans.schedule.period
        t_c, true_c = self.t_c, ctypes.c_int(fmi2True)  # true_c: noSetFMUStatePriorToCurrentPoint
        fmu, k, t, next_row, rec_k, snap_k, snap = 0.0, 0, t0, 0, -1, -1, None
        try:
            for span in self._chunks(plans, bar):
                for k in span:
                    t = t0 + k * h
                    t_c.value = t
                    log.mark = log.seq
                    phase_a, phase_b = (plan_for(k) if tick_plans is None else tick_plans[k % period] if k >= period
                                        else first_plans[k])
                    fmu += call_all(phase_a, t, timed, mark)
                    if check_nan and not isfinite(dot(table_real)):
                        self.check_finite(t)  # raises unless it was a harmless overflow of the dot product
                    if k == next_row:
                        record()
                        next_row += every
                        rec_k = k
                    for sets, fn, comp, size, nt, ii, post, code in phase_b:
                        if sets:
                            fmu += call_all(sets, t, timed, mark)
                        if k + nt > K:  # the last step of a slow instance ends at stop time
                            size = ctypes.c_double((K - k) * h)
                        mark.value = code
                        if timed:
                            t1 = pc()
                        st = fn(comp, t_c, size, true_c)
                        if timed:
                            fmu += pc() - t1
                        if st > 1:
                            raise CallFailed(ii, f"doStep(t={t:.12g}, h={size.value:.12g}) returned "
                                             f"{STATUS_LABELS[min(st, 5)]}", st, t, True)
                        steps[ii] += 1
                        if post:
                            if rec_k != k and snap_k != k:  # the row at t_k, should an FMU end here
                                snap, snap_k = recording.snapshot(), k
                            fmu += call_all(post, t, timed, mark)
        except CallFailed as exc:
            if not (exc.step and exc.status == 2 and self.terminated(exc.instance)):
                raise
            self._end_row(exc.instance, t, rec_k == k, snap if snap_k == k else None)
            return True
        except KeyboardInterrupt:  # a second Ctrl-C while the loop was in Python code: at this tick
            self.interrupted[0] = self.interrupted[0] or "SIGINT"
            raise UserInterrupt(t) from None
        finally:
            self.fmu_seconds_loop += fmu
        return False


_Runner._tick_loop_plain = without_marks(_Runner._tick_loop)


def _connections(layout: Layout) -> list[tuple[int, str, int, str]]:
    """(source instance, output, target instance, input) of every connection, from the layout's slots."""
    owner = {(STORAGE[kind], slot): key for key, (kind, slot) in layout.slots.items()}
    return [(*owner[(STORAGE[kind], slot)], ti, tv) for ti, per_kind in enumerate(layout.inputs)
            for kind, entries in per_kind.items() for tv, slot in entries]


def due_ticks(a: int, b: int, counts) -> np.ndarray:
    """The ticks in [a, b) at which an instance stepping every `counts[i]` ticks is due (a step event of the
    master), ascending (the rate check composes its maps at these: `orchestration.check.maps`)."""
    parts = [np.arange(-(-a // n) * n, b, n, dtype=np.int64) for n in counts]
    return np.unique(np.concatenate(parts)) if parts else np.zeros(0, np.int64)


def _busy_ticks(a: int, b: int, ticks: tuple[int, ...], every: int) -> list[int]:
    """The ticks in [a, b) at which some instance is due or a row is recorded (multiples of `every`),
    ascending. A tick with nothing due changes nothing: no call is made there, and the value table, hence its
    NaN check, is the one of the tick before."""
    return due_ticks(a, b, (*ticks, every)).tolist()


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


def native_instances(layout: Layout) -> list[str]:
    """The instances of `layout` whose FMU is native code: not made by pythonfmu (its model description's
    ``generationTool`` does not start with ``PythonFMU``). Such an FMU can crash or hang its host's process;
    `run_system` supervises a run with one."""
    return [name for name, model in zip(layout.names, layout.models)
            if not (model.md.generationTool or "").lower().startswith("pythonfmu")]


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
    timing: bool = True,
    call_timeout: float | None = None,
    supervised: bool | None = None,
) -> CosimResult:
    """Co-simulate `system` from start to stop time.

    A run with a native FMU (one not made by pythonfmu, `native_instances`) or a call timeout is supervised: the
    master runs in a process of its own, watched by this one (`orchestration.engine.supervisor`), so that an FMU
    that crashes the process (a segmentation fault, an abort, an exit) or does not return from a call ends the
    run with a result, never this process. A run of pythonfmu FMUs only (the project's) runs in this process,
    as ever: their code is Python, whose failures are error statuses, and supervision would cost each run a fork
    and a second loading of its FMUs (docs/interop.md section 10).

    Parameters
    ----------
    system : System
        Instances, connections, time grid and coupling scheme.
    progress : bool
        Show a tqdm progress bar over simulated time (updated at most 20 times a second).
    on_message : callable, optional
        ``on_message(instance, status, text)`` for each FMU log message with status warning or worse, called in
        this process. By default they go to the ``orchestration.fmu`` logger. Messages with status ok go to that
        logger at debug level only (in the master's process).
    max_ticks : int, optional
        Refuse, before any FMU is loaded, a run whose `estimate_work` exceeds this (None: no limit; the
        command line's default is `DEFAULT_MAX_TICKS`, lifted by ``--max-ticks``).
    timing : bool
        Time every FMU call (`CosimResult.fmu_seconds`, `CosimResult.overhead`); False skips the two clock
        reads per call (then both are NaN).
    call_timeout : float, optional
        End the run (status ``"timed_out"``) when one FMU call has not returned after this many seconds
        (default: the system's `System.call_timeout`; None there too: no limit).
    supervised : bool, optional
        None (default): supervised when a native FMU or a call timeout asks for it (and the platform can fork;
        else in this process). True: supervised whatever the FMUs. False: in this process (no fork; an FMU that
        crashes takes this process with it, and `call_timeout` cannot be kept), e.g. to debug an FMU here.

    Returns
    -------
    CosimResult
        The recorded frame and run statistics. A failure during the run (an FMU call returning discard, error
        or fatal; a NaN or Inf value; Ctrl-C; the master's process dying in an FMU call, status ``"crashed"``;
        a call timeout, ``"timed_out"``) does not raise: it gives ``success=False``, a `status`, a one-line
        `message` and the rows recorded before the failure. Use `CosimResult.check` to raise instead.

    Raises
    ------
    ConfigError
        If the system does not match its FMUs: unknown instance, variable or parameter (the message lists the
        valid names), a connection from a non-output or to a non-input, mismatched types or units, an input
        connected twice, or an algebraic loop (the message names its instances); if the work exceeds
        `max_ticks`; if `call_timeout` is not a number of seconds > 0 or cannot be kept (unsupervised); or if
        `supervised` is True where the platform cannot fork.
    """
    started = time.perf_counter()
    layout = compile_layout(system)
    if max_ticks is not None:
        check_work(layout, system, max_ticks)
    timeout = check_call_timeout(system.call_timeout if call_timeout is None else call_timeout)
    unsupervisable = can_supervise() if supervised is not False else "supervised=False"
    if unsupervisable is not None and timeout is not None:
        raise ConfigError(f"a call timeout ({timeout:g} s) needs the supervised run, which is not possible here "
                          f"({unsupervisable}); drop the timeout")
    if unsupervisable is not None and supervised:
        raise ConfigError(f"a supervised run is not possible here ({unsupervisable}); run it unsupervised")
    wanted = supervised if supervised is not None else timeout is not None or bool(native_instances(layout))
    with stop_flag() as flag:
        if wanted and unsupervisable is None:
            return _run_supervised(system, layout, on_message, progress, flag, started, timing, timeout)
        parts, recording = _run(system, layout, on_message, progress, flag, started, timing)
        try:
            return _result(layout, recording.frame(), **parts)
        finally:
            recording.memory.close()


def _outcome(layout: Layout, error: StepFailed | Interrupted | None, ended: tuple[int, float] | None,
             said: str) -> tuple[str, str]:
    """The status and one-line message of a finished run (`said`: what the ending instance logged)."""
    if error is None and ended is not None:
        ii, t_end = ended
        message = (f"instance {layout.names[ii]} ended the simulation at t={t_end:.12g} (doStep returned "
                   f"discard and fmi2Terminated is true)" + (f": {said}" if said else ""))
        return "ended_by_fmu", message
    if error is None:
        return "ok", ""
    if isinstance(error, Interrupted):
        return "interrupted", str(error)
    return error.status, error.message


def _result(layout: Layout, frame: pd.DataFrame, *, status: str, message: str, error: StepFailed | Interrupted | None,
            **fields: Any) -> CosimResult:
    """The `CosimResult` of a run from its parts (logged unless ``"ok"``)."""
    if status == "ended_by_fmu":
        logger.info("run ended: %s", message)
    elif status != "ok":
        logger.info("run stopped: %s", message)
    return CosimResult(frame=frame, success=error is None, status=status, message=message,
                       base_step=layout.grid.base_step, fmus=_fmu_metadata(layout), error=error, **fields)


def _run(system: System, layout: Layout, on_message: MessageCallback | None, progress: bool, flag: list[Any],
         started: float, timing: bool, memory: RunMemory | None = None) -> tuple[dict[str, Any], Recording]:
    """`run_system` with its layout compiled and the stop flag installed, in this process: the parts of its
    `CosimResult` but the frame (`_result`), and the recording (rows in `memory`, a new one by default). Given
    a `memory` (a supervised run), the loop stores there the code of each call before making it."""
    runner = _Runner(system, layout, on_message, timing, memory, marked=memory is not None)
    runner.interrupted = runner.instances.stop = flag
    error: StepFailed | Interrupted | None = None
    loop_seconds = 0.0
    try:
        try:
            runner.setup()
            loop_start = time.perf_counter()
            runner.memory.loop_started.value = loop_start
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
    runner.mark.value = IDLE
    said = runner.log.recent(runner.ended[0]) if error is None and runner.ended is not None else ""
    status, message = _outcome(layout, error, runner.ended, said)
    parts = dict(status=status, message=message, error=error, messages=list(runner.log.messages),
                 wall_seconds=loop_seconds, fmu_seconds=runner.fmu_seconds_loop if timing else math.nan,
                 steps=dict(zip(layout.names, runner.steps)), setup_seconds=time.perf_counter() - started - loop_seconds)
    return parts, runner.recording


def _run_supervised(system: System, layout: Layout, on_message: MessageCallback | None, progress: bool,
                    flag: list[Any], started: float, timing: bool, timeout: float | None) -> CosimResult:
    """`run_system` in a process of its own (`supervisor.supervise`), its rows in shared memory."""
    memory = RunMemory.for_layout(layout)
    try:
        try:
            extract_all(system)   # here: every run's process then finds the folders extracted
        except KeyboardInterrupt:
            flag[0] = flag[0] or "SIGINT"
        if flag[0]:   # a stop signal while extracting: no FMU was loaded
            error = Interrupted(interrupt_message(flag, layout.grid.start_time))
            return _result(layout, Recording(layout, memory).frame(), status="interrupted", message=str(error),
                           error=error, messages=[], wall_seconds=0.0, fmu_seconds=math.nan,
                           steps=dict.fromkeys(layout.names, 0), setup_seconds=time.perf_counter() - started)

        def work(forward: MessageCallback, child_flag: list[Any]) -> dict[str, Any]:
            parts, recording = _run(system, layout, forward, progress, child_flag, started, timing, memory)
            return {**parts, "rows": recording.rows, "end_time": recording.end_time}

        outcome = supervise(work, memory, stop=flag, on_message=lambda *m: deliver(on_message, *m),
                            call_timeout=timeout)
        recording = Recording(layout, memory)
        if outcome.death is None:
            parts = dict(outcome.payload)
            recording.rows, recording.end_time = parts.pop("rows"), parts.pop("end_time")
            return _result(layout, recording.frame(), **parts)
        recording.rows = memory.rows.value
        death = outcome.death
        error = _death_error(layout, death, flag, timeout)
        status = "interrupted" if isinstance(error, Interrupted) else error.status
        return _result(layout, recording.frame(), status=status, message=str(error), error=error,
                       messages=outcome.messages, wall_seconds=death.seconds, fmu_seconds=math.nan, steps={},
                       setup_seconds=time.perf_counter() - started - death.seconds)
    finally:
        memory.close()


def _death_error(layout: Layout, death: Death, flag: list[Any], timeout: float | None) -> StepFailed | Interrupted:
    """The error of a run whose master's process ended without a result (`supervisor.Death`)."""
    where = describe_call(death.call)
    name, call = (layout.names[where[0]], where[1]) if where is not None else ("", "")
    t = death.time
    if death.how == "interrupted":
        stuck = (f"; instance {name} did not return from {call}, so the master's process was ended" if name else
                 "; the master's process did not stop, so it was ended")
        return Interrupted(interrupt_message(flag, t) + stuck)
    if death.how == "timed_out":
        message = (f"instance {name} did not return from {call} at t={t:.12g} within the call timeout of "
                   f"{timeout:g} s; the master's process was ended")
        return StepFailed(instance=name, time=t, status="timed_out", message=message, call=call, cause=death.cause)
    message = (f"instance {name} died in {call} at t={t:.12g} ({death.cause})" if name else
               f"the master's process died at t={t:.12g} ({death.cause}), outside any FMU call")
    return StepFailed(instance=name, time=t, status="crashed", message=message, call=call, cause=death.cause)
