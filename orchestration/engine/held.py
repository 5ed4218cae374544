"""Held inputs: the sets of a run that would give an FMU the values it already holds, found from the schedule.

An input keeps the value it was last set to (FMI 2.0); the master sets it from a value-table slot that only a
``Read`` of the source instance writes. A ``Set`` whose inputs' sources were not read since those inputs were
last set would pass the same values again, so it is dropped from the plan; nothing else changes (the same
values reach the same FMUs before the same calls, bit for bit). This happens where an instance steps more often
than all its sources (a plant at 1 kHz behind a controller at 100 Hz is set once per controller step, not every
tick). A source read again is counted as changed whatever it returns: the decision is made once, from the
plans, with no comparison of values at run time, so a NaN reaches its targets exactly as before.

The decision depends on the history, not only on which instances are due: `held_plans` follows the ops from
the initial plan through the first two hyperperiods; where the state after each is the same, every later hyperperiod
decides as the second.
"""

from __future__ import annotations

from collections.abc import Sequence

from .schedule import Read, Schedule, Set, TickPlan

__all__ = ["HELD_MAX_PERIOD", "held_plans"]

HELD_MAX_PERIOD = 4096
"""Longest hyperperiod [ticks] whose plans are searched for held sets (beyond it every set is made)."""


class _Inputs:
    """The connected inputs as numbers, with the inputs each read makes stale."""

    def __init__(self, n: int, connections: Sequence[tuple[int, str, int, str]]) -> None:
        self.number = {(ti, tv): j for j, (_, _, ti, tv) in enumerate(connections)}
        self.of = [[j for j, (_, _, ti, _) in enumerate(connections) if ti == ii] for ii in range(n)]
        self.fed = [[j for j, (si, _, _, _) in enumerate(connections) if si == ii] for ii in range(n)]
        self.fed_by = {(si, sv): [] for si, sv, _, _ in connections}
        for j, (si, sv, _, _) in enumerate(connections):
            self.fed_by[(si, sv)].append(j)

    def set_by(self, op: Set) -> list[int]:
        if op.variables is None:
            return self.of[op.instance]
        return [self.number[(op.instance, v)] for v in op.variables if (op.instance, v) in self.number]

    def read_by(self, op: Read) -> list[int]:
        if op.variables is None:
            return self.fed[op.instance]
        return [j for v in op.variables for j in self.fed_by.get((op.instance, v), ())]


def _follow(ops: Sequence, inputs: _Inputs, stale: list[bool]) -> tuple[bool, ...]:
    """Follow `ops` from the staleness `stale` (updated in place); per op, whether it is kept."""
    kept = []
    for op in ops:
        keep = True
        if isinstance(op, Set):
            covered = inputs.set_by(op)
            keep = any(stale[j] for j in covered)
            for j in covered:
                stale[j] = False
        elif isinstance(op, Read):
            for j in inputs.read_by(op):
                stale[j] = True
        kept.append(keep)
    return tuple(kept)


def _drop(plan: TickPlan, kept: tuple[bool, ...]) -> TickPlan:
    n = len(plan.sample)
    return TickPlan(tuple(op for op, k in zip(plan.sample, kept[:n]) if k),
                    tuple(op for op, k in zip(plan.advance, kept[n:]) if k))


def held_plans(schedule: Schedule, connections: Sequence[tuple[int, str, int, str]]
               ) -> tuple[list[TickPlan], list[TickPlan]] | None:
    """The tick plans without their held sets: (first hyperperiod, every later one), or None when every set
    is made (a hyperperiod longer than `HELD_MAX_PERIOD`, or decisions that do not settle).

    Parameters
    ----------
    schedule : Schedule
        The coupling schedule; its `Schedule.initial` ops come before tick 0 (their sets count as made).
    connections : sequence of (int, str, int, str)
        (source instance, output, target instance, input) of every connection.
    """
    period = schedule.period
    if period > HELD_MAX_PERIOD:
        return None
    inputs = _Inputs(len(schedule.names), connections)
    stale = [True] * len(connections)  # never set: the first set of every input is made
    _follow(schedule.initial, inputs, stale)
    plans = [schedule.at(k) for k in range(period)]
    first = [_drop(p, _follow(p.ops, inputs, stale)) for p in plans]
    settled = list(stale)
    later = [_drop(p, _follow(p.ops, inputs, stale)) for p in plans]
    # the same state after the second hyperperiod as after the first: every later one decides as the second
    return (first, later) if stale == settled else None
