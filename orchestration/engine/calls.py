"""The master's ctypes call tables, and the compilation of a coupling schedule into them.

Per instance, `CallTable` holds ready-made ctypes calls: the fmi2Get<Kind> calls that read its outputs into
the value tables, the fmi2Set<Kind> calls that set its inputs from them, and its fmi2DoStep. `compile_tick`
turns a tick's `orchestration.engine.schedule.TickPlan` into the two phases the stepping loop executes:

- phase A, the plan's ``sample``: a tuple of calls in `Call` field order;
- phase B, the plan's ``advance``: a tuple of steps in `StepCall` field order, each with the sets just before
  it and the reads just after it.

Sets whose sources are not contiguous in the value table copy them into a buffer first (``gather``); the sets
of a run with no read between them (Jacobi's, after every read of the tick) share one buffer and one copy.

The compiled entries are plain tuples, not the NamedTuples that name their fields: CPython 3.11 unpacks an
exact tuple in a ``for`` statement about twice as fast as a tuple subclass, and the loop unpacks one per call.

In a supervised run (`orchestration.engine.supervisor`) each compiled call carries one more field, a code
(`call_code`) that the loop stores, just before the call, where the supervising process can read it
(`orchestration.engine.shared.RunMemory.call`): the instance, the FMI function, and a serial number unique to the
call's place in the compiled plans, so that the supervisor sees a new code at every call and can name the call a
master died or hung in (`describe_call`). A table built with ``marked=False`` (every other run) compiles the
tuples without it, for the loop that stores nothing (`orchestration.engine.master`).
"""

from __future__ import annotations

import ctypes
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
from fmpy.fmi2 import FMU2Slave

from .layout import DTYPE, FMI_NAME, KINDS, STORAGE, Layout
from .schedule import Op, Read, Set, Step, TickPlan

__all__ = ["CTYPE", "Call", "StepCall", "CallTable", "c_function", "FMI_CALLS", "IDLE", "call_code", "describe_call"]

CTYPE = {"real": ctypes.c_double, "int": ctypes.c_int, "bool": ctypes.c_int}
"""C type of each kind's values."""

FMI_CALLS = ("", "loading the FMU binary", "fmi2Instantiate", "fmi2SetupExperiment", "fmi2EnterInitializationMode",
             "fmi2ExitInitializationMode", "fmi2GetReal", "fmi2GetInteger", "fmi2GetBoolean", "fmi2SetReal",
             "fmi2SetInteger", "fmi2SetBoolean", "fmi2SetString", "fmi2DoStep", "fmi2GetBooleanStatus",
             "fmi2GetRealStatus", "fmi2Terminate", "fmi2FreeInstance")
"""What a master process can be doing with an instance, by function index (`call_code`); index 0: none."""
IDLE = 0
"""The code of the master's own work between FMU calls (no FMU call in progress)."""
_SERIAL = 1 << 24
"""`call_code` layout: serial * 2**24 + instance * 2**8 + function index."""


def call_code(instance: int, function: str, serial: int = 0) -> int:
    """The code of a call of `function` (one of `FMI_CALLS`) on instance `instance` at place `serial`."""
    if not 0 <= instance < 1 << 16:
        raise ValueError(f"instance index {instance} out of range for a call code")
    return serial * _SERIAL + (instance << 8) + FMI_CALLS.index(function)


def describe_call(code: int) -> tuple[int, str] | None:
    """(instance index, FMI function) of a `call_code`; None for `IDLE` (no FMU call in progress)."""
    function = code & 0xFF
    if function == IDLE or function >= len(FMI_CALLS):
        return None
    return (code >> 8) & 0xFFFF, FMI_CALLS[function]


class Call(NamedTuple):
    """One fmi2Get<Kind> or fmi2Set<Kind> call: ``fn(comp, vr, nv, ptr)``."""

    fn: Any
    """The ctypes function."""
    comp: ctypes.c_void_p
    """The fmi2Component."""
    vr: Any
    """Value references (a ``c_uint`` array)."""
    nv: ctypes.c_size_t
    """Number of values."""
    ptr: Any
    """Typed pointer into the value table (or, for a gathered set, into `gather`'s buffer)."""
    gather: tuple[np.ndarray, np.ndarray, np.ndarray] | None
    """For a set whose sources are not contiguous: (buffer, table, source slots), ``buffer[:] = table[slots]``
    before the call; None otherwise."""
    instance: int
    """Index of the instance called."""
    code: int = 0
    """`call_code` of the call (its serial filled in when compiled)."""


class StepCall(NamedTuple):
    """One fmi2DoStep with the sets before it and the reads after it."""

    sets: tuple[tuple[Any, ...], ...]
    """`Call` tuples setting the instance's inputs just before its step."""
    fn: Any
    """fmi2DoStep."""
    comp: ctypes.c_void_p
    size: ctypes.c_double
    """Communication step size (``ticks`` base ticks) [s]."""
    ticks: int
    instance: int
    post: tuple[tuple[Any, ...], ...]
    """`Call` tuples reading the instance's outputs right after its step."""
    code: int = 0
    """`call_code` of the doStep."""


def c_function(slave: FMU2Slave, name: str) -> Any:
    """A fresh ctypes handle on an FMI function of the slave's library, returning fmi2Status.

    It has no ``argtypes``: the hot loop passes ready-made ctypes objects of the exact C types (``c_void_p``,
    ``c_uint`` arrays, ``c_size_t``, typed pointers, ``c_double``, ``c_int``), which skips the per-call argument
    conversion of ctypes (about 0.4 us per call).
    """
    function = slave.dll[name]
    function.argtypes = None
    function.restype = ctypes.c_int
    return function


class CallTable:
    """Per instance: the calls that read its outputs, set its inputs, and its doStep.

    Build it with `CallTable.for_instances`; the constructor takes ready tables (tests give it stand-ins).

    Parameters
    ----------
    reads, sets : list of tuple of Call
        Per instance, its fmi2Get<Kind> and fmi2Set<Kind> calls (one per kind it reads or sets).
    steps : list of (function, component)
        Per instance, fmi2DoStep and its fmi2Component.
    base_step : float
        The tick length [s].
    keep : list, optional
        ctypes arrays and buffers the calls point into (kept alive with the table).
    """

    def __init__(self, reads: list[tuple[Call, ...]], sets: list[tuple[Call, ...]],
                 steps: list[tuple[Any, Any]], base_step: float, keep: list[Any] | None = None,
                 read_one: list[dict[str, Call]] | None = None, set_one: list[dict[str, Call]] | None = None,
                 marked: bool = False) -> None:
        self.reads = reads
        self.sets = sets
        self.steps = steps
        self.base_step = base_step
        self.keep = keep if keep is not None else []
        self.read_one = read_one if read_one is not None else [{} for _ in reads]
        """Per instance, per output: the call reading that output alone (`Read` with ``variables``)."""
        self.set_one = set_one if set_one is not None else [{} for _ in sets]
        """Per instance, per input: the call setting that input alone (`Set` with ``variables``)."""
        self.marked = marked
        """Compiled tuples end with their `call_code` (a supervised run); else they stop before it."""
        self.serial = 0
        """Places compiled so far (each compiled call of a marked table gets the next, `call_code`)."""

    def entry(self, call: Call | StepCall) -> tuple[Any, ...]:
        """`call` as a plain tuple for the loop: with its code and the next serial in it (its last field) when
        `marked`, else without the code."""
        if not self.marked:
            return tuple(call)[:-1]
        self.serial += 1
        return (*call[:-1], call[-1] % _SERIAL + self.serial * _SERIAL)

    @classmethod
    def for_instances(cls, slaves: Sequence[FMU2Slave], layout: Layout, tables: dict[str, np.ndarray],
                      marked: bool = False) -> CallTable:
        """The call tables of instantiated FMUs.

        Parameters
        ----------
        slaves : list of FMU2Slave
            The instantiated FMUs, in instance order.
        layout : Layout
            What each instance reads and sets, and where in the value tables.
        tables : dict of str to numpy.ndarray
            The value tables by storage (``"real"``, ``"int"``); the calls point into them.
        marked : bool
            Compile each call with its `call_code` (a supervised run).
        """
        pointer = ctypes.POINTER
        keep: list[Any] = []
        all_reads: list[tuple[Call, ...]] = []
        all_sets: list[tuple[Call, ...]] = []
        steps: list[tuple[Any, ctypes.c_void_p]] = []
        read_one: list[dict[str, Call]] = []
        set_one: list[dict[str, Call]] = []
        for ii, slave in enumerate(slaves):
            comp = ctypes.c_void_p(slave.component)
            model = layout.models[ii]
            reads, sets = [], []
            one_r: dict[str, Call] = {}
            one_s: dict[str, Call] = {}
            for kind in KINDS:
                ctype = CTYPE[kind]
                table = tables[STORAGE[kind]]
                names = layout.reads[ii][kind]
                if names:
                    fn = c_function(slave, f"fmi2Get{FMI_NAME[kind]}")
                    vrs = (ctypes.c_uint * len(names))(*(model.variables[v].valueReference for v in names))
                    first = layout.slots[(ii, names[0])][1]
                    ptr = ctypes.cast(table.ctypes.data + first * table.itemsize, pointer(ctype))
                    code = call_code(ii, f"fmi2Get{FMI_NAME[kind]}")
                    reads.append(Call(fn, comp, vrs, ctypes.c_size_t(len(names)), ptr, None, ii, code))
                    keep.append(vrs)
                    for v in names:
                        vr1 = (ctypes.c_uint * 1)(model.variables[v].valueReference)
                        at = layout.slots[(ii, v)][1]
                        p1 = ctypes.cast(table.ctypes.data + at * table.itemsize, pointer(ctype))
                        one_r[v] = Call(fn, comp, vr1, ctypes.c_size_t(1), p1, None, ii, code)
                        keep.append(vr1)
                entries = layout.inputs[ii][kind]
                if entries:
                    fn = c_function(slave, f"fmi2Set{FMI_NAME[kind]}")
                    vrs = (ctypes.c_uint * len(entries))(*(model.variables[v].valueReference for v, _ in entries))
                    src = [slot for _, slot in entries]
                    if src == list(range(src[0], src[0] + len(src))):  # contiguous: pass the table itself
                        ptr = ctypes.cast(table.ctypes.data + src[0] * table.itemsize, pointer(ctype))
                        gather = None
                    else:
                        buf = np.zeros(len(src), DTYPE[kind])
                        ptr = buf.ctypes.data_as(pointer(ctype))
                        gather = (buf, table, np.asarray(src, dtype=np.intp))
                        keep.append(buf)
                    code = call_code(ii, f"fmi2Set{FMI_NAME[kind]}")
                    sets.append(Call(fn, comp, vrs, ctypes.c_size_t(len(entries)), ptr, gather, ii, code))
                    keep.append(vrs)
                    for v, slot in entries:
                        vr1 = (ctypes.c_uint * 1)(model.variables[v].valueReference)
                        p1 = ctypes.cast(table.ctypes.data + slot * table.itemsize, pointer(ctype))
                        one_s[v] = Call(fn, comp, vr1, ctypes.c_size_t(1), p1, None, ii, code)
                        keep.append(vr1)
            all_reads.append(tuple(reads))
            all_sets.append(tuple(sets))
            read_one.append(one_r)
            set_one.append(one_s)
            steps.append((c_function(slave, "fmi2DoStep"), comp))
        return cls(all_reads, all_sets, steps, layout.grid.base_step, keep, read_one, set_one, marked)

    def compile_ops(self, ops: Sequence[Op]) -> tuple[tuple[Any, ...], ...]:
        """The calls of a sequence of `Read` and `Set` operations, as plain tuples in `Call` field order; the
        gathers of consecutive sets are made as one (`_one_gather`)."""
        calls: list[tuple[Any, ...]] = []
        sets: list[int] = []
        for op in ops:
            if not isinstance(op, (Read, Set)):
                raise ValueError(f"{op!r}: only Read and Set can be compiled into a sequence of calls")
            if isinstance(op, Read):
                if len(sets) > 1:
                    self._one_gather(calls, sets)
                sets = []
            start = len(calls)
            if op.variables is not None:
                one = (self.read_one if isinstance(op, Read) else self.set_one)[op.instance]
                calls.extend(self.entry(one[v]) for v in op.variables if v in one)
            else:
                calls.extend(self.entry(c) for c in (self.reads if isinstance(op, Read) else self.sets)[op.instance])
            if isinstance(op, Set):
                sets += range(start, len(calls))
        if len(sets) > 1:
            self._one_gather(calls, sets)
        return tuple(calls)

    def _one_gather(self, calls: list[tuple[Any, ...]], sets: list[int]) -> None:
        """The gathered sets among `calls[j]`, j in `sets` (no read between them, so their sources do not change
        between the first and the last), per value table: one ``buffer[:] = table[slots]`` before the first,
        each call pointing into its part of that buffer (one numpy copy per table instead of one per call)."""
        by_table: dict[int, list[int]] = {}
        for j in sets:
            gather = calls[j][5]
            if gather is not None:
                by_table.setdefault(id(gather[1]), []).append(j)
        for group in by_table.values():
            if len(group) < 2:
                continue
            table = calls[group[0]][5][1]
            slots = np.concatenate([calls[j][5][2] for j in group])
            buf = np.zeros(len(slots), table.dtype)
            self.keep.append(buf)
            at = 0
            for j in group:
                call = calls[j]
                ptr = ctypes.cast(buf.ctypes.data + at * buf.itemsize, type(call[4]))
                at += len(call[5][2])
                calls[j] = (*call[:4], ptr, (buf, table, slots) if j == group[0] else None, *call[6:])

    def compile_advance(self, ops: Sequence[Op]) -> tuple[tuple[Any, ...], ...]:
        """The steps of a plan's ``advance``, as plain tuples in `StepCall` field order.

        The `Set` operations before a `Step` are the sets of that step, the `Read` operations after it its
        post-step reads.
        """
        steps: list[StepCall] = []
        pending: list[Op] = []
        for op in ops:
            if isinstance(op, Step):
                fn, comp = self.steps[op.instance]
                size = ctypes.c_double(op.ticks * self.base_step)
                steps.append(StepCall(self.compile_ops(pending), fn, comp, size, op.ticks, op.instance, (),
                                      call_code(op.instance, "fmi2DoStep")))
                pending = []
            elif isinstance(op, Read) and steps and not pending:
                steps[-1] = steps[-1]._replace(post=steps[-1].post + self.compile_ops([op]))
            elif isinstance(op, Set):
                pending.append(op)
            else:
                raise ValueError(f"{op!r} in a plan's advance must follow a Step (a Read) or precede one (a Set)")
        if pending:
            raise ValueError(f"{pending!r} at the end of a plan's advance: sets must precede a Step")
        return tuple(self.entry(s) for s in steps)

    def compile_tick(self, plan: TickPlan) -> tuple[tuple[Any, ...], tuple[Any, ...]]:
        """Phase A (the plan's ``sample``) and phase B (its ``advance``) of a tick, ready for the loop."""
        return self.compile_ops(plan.sample), self.compile_advance(plan.advance)
