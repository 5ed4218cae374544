"""The linear map of each interval of the rate check, composed of the master's step events (`tangent.growth`).

Every step event (a base tick where some instance is due) is one linear map made of the schedule's Read / Set /
Step operations for the instances due there. The map of an event depends on the interval (the linearization
of the point that stands for it) and on which instances are due (its *pattern*), not on the perturbation:
so the maps of one pattern are built for a chunk of consecutive intervals at once (stacked matrix products),
as are the powers of a map for long runs of one pattern. What stays sequential is the (N x N) @ (N x P)
products of the events with the perturbations and one QR per interval (`tangent._growth`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Iterator, Sequence

import numpy as np
from numpy.typing import NDArray

from ..engine.master import due_ticks

__all__ = ["CHUNK", "EventRuns", "event_runs", "chunk_maps", "iter_chunks"]

CHUNK = 64
"""Consecutive intervals whose maps are built together: bounds the memory to CHUNK x patterns x N^2 floats."""


@dataclass(frozen=True)
class EventRuns:
    """The step events of a run, as runs of consecutive events with the same due instances inside an interval."""

    interval: NDArray
    """Per run: the interval it lies in (ascending)."""
    code: NDArray
    """Per run: its pattern, the due instances as bits (instance i: bit i)."""
    length: NDArray
    """Per run: how many consecutive events it has."""
    events: int
    """All the step events of the run."""

    def due(self, code: int, n_instances: int) -> tuple[bool, ...]:
        return tuple(bool((code >> i) & 1) for i in range(n_instances))


def event_runs(k_start: NDArray, k_end: NDArray, counts: Sequence[int]) -> EventRuns:
    """The events in the base ticks [k_start[0], k_end[-1]) of instances due every `counts[i]` ticks, interval j
    being [k_start[j], k_end[j]) (consecutive: k_start[j] = k_end[j - 1])."""
    tk = np.asarray(counts, np.int64)
    ev = due_ticks(int(k_start[0]), int(k_end[-1]), tk) if k_end.size else np.zeros(0, np.int64)
    if ev.size == 0:
        z = np.zeros(0, np.int64)
        return EventRuns(z, z, z, 0)
    code = ((ev[:, None] % tk[None, :]) == 0) @ (np.int64(1) << np.arange(tk.size, dtype=np.int64))
    where = np.searchsorted(k_end, ev, side="right")
    brk = np.flatnonzero((code[1:] != code[:-1]) | (where[1:] != where[:-1])) + 1
    starts = np.concatenate([[0], brk])
    lengths = np.diff(np.concatenate([starts, [ev.size]]))
    return EventRuns(where[starts], code[starts], lengths, int(ev.size))


def chunk_maps(runs: EventRuns, j0: int, j1: int, n: int, p: int,
               pattern_map: Callable[[int, slice], NDArray],
               stretch_max: float = math.inf) -> list[list[tuple[NDArray, int]]]:
    """Per interval j0 <= j < j1, its runs in time order as (event map, count) (empty: no event, the identity).
    `pattern_map(code, chunk)`: the event map of a pattern at each interval of the chunk slice, stacked
    (len(chunk), n, n). A run of `count` events whose `count` products with an (n x p) perturbation cost more
    than squaring (n x n) maps is one power of the map, shared by the chunk's intervals that have that run, unless an
    entry of the power passes `stretch_max` (its directions past the first would have lost their digits): then the
    events one by one."""
    r0, r1 = np.searchsorted(runs.interval, [j0, j1])
    where = (runs.interval[r0:r1] - j0).tolist()
    codes, lengths = runs.code[r0:r1].tolist(), runs.length[r0:r1].tolist()
    chunk = slice(j0, j1)
    maps: dict[int, NDArray] = {}
    powers: dict[tuple[int, int], tuple[NDArray, NDArray]] = {}
    out: list[list[tuple[NDArray, int]]] = [[] for _ in range(j1 - j0)]
    for local, code, count in zip(where, codes, lengths):
        m = maps.get(code)
        if m is None:
            m = maps[code] = pattern_map(code, chunk)
        if count > 1 and count * p > 2 * n * math.log2(count):
            key = (code, count)
            if key not in powers:
                pw = np.linalg.matrix_power(m, count)
                powers[key] = (pw, np.abs(pw).max(axis=(1, 2)) <= stretch_max)
            pw, fine = powers[key]
            out[local].append((pw[local], 1) if fine[local] else (m[local], count))
        else:
            out[local].append((m[local], count))
    return out


def iter_chunks(k: int, size: int = CHUNK) -> Iterator[tuple[int, int]]:
    """(j0, j1) over 0..k in chunks of `size`."""
    for j0 in range(0, k, size):
        yield j0, min(k, j0 + size)
