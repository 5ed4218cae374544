"""The linear map of each interval of the rate check, composed of the master's step events (`tangent.growth`).

Every step event (a base tick where some instance is due) is one linear map made of the schedule's Read / Set /
Step operations for the instances due there. The map of an event depends on the interval (the linearization
of the point that stands for it) and on which instances are due (its *pattern*), not on the perturbation:
so the maps of one pattern are built for a chunk of consecutive intervals at once (stacked matrix products),
as are the powers of a map for long runs of one pattern. What stays sequential is the (N x N) @ (N x P)
products of the events with the perturbations and one QR per interval (`tangent._growth`).

Where an interval's events repeat (its run list is periodic: at 2 kHz beside 5 kHz and 1 kHz the six events of
every millisecond; at 80 Hz beside 1 kHz the runs of every 25 ms), `interval_maps` composes the whole interval
into one map instead: the period once, raised to its repeat count by squaring, the rest from the period's
partial products, stacked over the chunk's intervals that have the same run list. The same products in another
order: the growth is the same to rounding (tests/test_event_maps.py). It does so only where its cost model says
the (N x N) products cost less than pushing the perturbations event by event (not at one common rate: there
every interval is one run, whose power costs more than its pushes).

Every map is kept as its columns that are not zero (`live_columns`, `Item`): an event overwrites most of the
inputs and table entries before it uses them (at one common rate at the motor level, 27 of 85 columns are
live), and a product needs only the live columns. The same sums without their terms 0 x z.

Measured (session 13, docs/analysis.md 3.5, minimum of 3 in one process): paper-tracking-2's dynamic level at 2 kHz
beside 5 and 1 kHz, 192000 events, 1.09 -> 0.50 s; paper-regulation-1's at its default rates 0.72 -> 0.16 s; the
motor level at one common rate 0.18-0.27 -> 0.14-0.23 s; growths equal to 1e-10 relative (9e-7 where the sixth
direction decides).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Iterator, NamedTuple, Sequence

import numpy as np
from numpy.typing import NDArray

from ..engine.master import due_ticks

__all__ = ["CHUNK", "CALL_COST", "EventRuns", "Item", "event_runs", "chunk_maps", "interval_maps", "iter_chunks", "period",
           "live_columns"]

CHUNK = 64
"""Consecutive intervals whose maps are built together: bounds the memory to CHUNK x patterns x N^2 floats."""
CALL_COST = 15_000.0
"""[flops] What one matrix product called from Python costs beyond its arithmetic (about 1.5 us on these machines,
where numpy multiplies these small matrices at about 10 Gflop/s): `interval_maps`' cost model."""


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


class Item(NamedTuple):
    """One step of an interval's product: an event map (or a product of them) applied `count` times, kept as its
    columns `cols` only (`live_columns`; all of them when None)."""

    map: NDArray
    count: int
    cols: NDArray | None = None

    def full(self) -> NDArray:
        """The whole (n x n) map."""
        if self.cols is None:
            return self.map
        out = np.zeros((self.map.shape[0], self.map.shape[0]))
        out[:, self.cols] = self.map
        return out


def _items(m: NDArray) -> tuple[NDArray, NDArray | None]:
    """(the stack `m` cut to its `live_columns`, those columns)."""
    cols = live_columns(m)
    return (m if cols is None else np.ascontiguousarray(m[..., cols])), cols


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
               stretch_max: float = math.inf, maps: dict[int, NDArray] | None = None,
               skip: Sequence[int] = ()) -> list[list[Item]]:
    """Per interval j0 <= j < j1, its runs in time order as `Item`s (event map, count; empty: no event, the identity).
    `pattern_map(code, chunk)`: the event map of a pattern at each interval of the chunk slice, stacked
    (len(chunk), n, n). A run of `count` events whose `count` products with an (n x p) perturbation cost more
    than squaring (n x n) maps is one power of the map, shared by the chunk's intervals that have that run, unless an
    entry of the power passes `stretch_max` (its directions past the first would have lost their digits): then the
    events one by one. `maps`: the chunk's pattern maps by code, filled here (shared with `interval_maps`); `skip`:
    intervals (local to the chunk) left empty (`interval_maps` composes them)."""
    r0, r1 = np.searchsorted(runs.interval, [j0, j1])
    local = runs.interval[r0:r1] - j0
    keep = ~np.isin(local, np.asarray(skip, np.int64)) if len(skip) else slice(None)
    where = local[keep].tolist()
    codes, lengths = runs.code[r0:r1][keep].tolist(), runs.length[r0:r1][keep].tolist()
    chunk = slice(j0, j1)
    maps = {} if maps is None else maps
    cut: dict[int, tuple[NDArray, NDArray | None]] = {}
    powers: dict[tuple[int, int], tuple[NDArray, NDArray | None, NDArray]] = {}
    out: list[list[Item]] = [[] for _ in range(j1 - j0)]
    for local, code, count in zip(where, codes, lengths):
        if code not in cut:
            if code not in maps:
                maps[code] = pattern_map(code, chunk)
            cut[code] = _items(maps[code])
        m, cols = cut[code]
        if _powered(count, n, p):
            key = (code, count)
            if key not in powers:
                with np.errstate(over="ignore", invalid="ignore"):   # past 1e308: not fine, the events one by one
                    pw = _power(maps[code], count)
                powers[key] = (*_items(pw), np.abs(pw).max(axis=(1, 2)) <= stretch_max)
            pw, pcols, fine = powers[key]
            out[local].append(Item(pw[local], 1, pcols) if fine[local] else Item(m[local], count, cols))
        else:
            out[local].append(Item(m[local], count, cols))
    return out


def live_columns(m: NDArray) -> NDArray | None:
    """The columns of the map `m` (or of any map of a stack) that are not zero, where they are fewer than three
    quarters of them (None otherwise): an event map's column is zero where the event overwrites that entry before
    it uses it (an input Set before its instance steps, a table entry Read again), and a product needs only those
    columns and the rows of the other factor that match them (the same sums without their terms 0 x z)."""
    nz = np.flatnonzero(np.abs(m).max(axis=tuple(range(m.ndim - 1))) > 0.0)
    return nz if nz.size < 0.75 * m.shape[-1] else None


def _times(m: NDArray, z: NDArray) -> NDArray:
    """m @ z (stacked or not) over `live_columns(m)` only."""
    nz = live_columns(m)
    return m @ z if nz is None else m[..., nz] @ z[..., nz, :]


def period(seq: Sequence) -> int:
    """The smallest p >= 1 with seq[i] == seq[i - p] for every i >= p (len(seq) if none is shorter; 0 if empty);
    `seq` a sequence of values or of rows (an (R, 2) array of runs' codes and counts)."""
    a = np.asarray(seq)
    n = len(a)
    if n <= 1:
        return n
    same = (a[1:] == a[0]).reshape(n - 1, -1).all(axis=1)
    for q in np.flatnonzero(same) + 1:        # a period starts again where the first value comes back
        if np.array_equal(a[q:], a[:n - q]):
            return int(q)
    return n


def _powered(count: int, n: int, p: int) -> bool:
    """Whether `chunk_maps` pushes a run of `count` events as one power of its map (fewer flops than the pushes)."""
    return count > 1 and count * p > 2 * n * math.log2(count)


def _push_cost(seq: Sequence[tuple[int, int]], n: int, p: int) -> float:
    """[flops] Pushing (n x p) perturbations through the runs `seq` as `chunk_maps` gives them."""
    return sum(1 if _powered(c, n, p) else c for _, c in seq) * (2.0 * n * n * p + CALL_COST)


def _squarings(k: int) -> int:
    """Products in raising a map to the power k by squaring."""
    return max(k.bit_length() - 1, 0) + bin(k).count("1") - 1 if k > 0 else 0


def _compose_cost(seq: Sequence[tuple[int, int]], per: int, n: int, p: int, group: int) -> float:
    """[flops per interval] `interval_maps`' way for `group` intervals (stacked) with the runs `seq` of period `per`:
    the powers of the period's runs, the period's products, its power and the rest, then one push."""
    block, k, rest = seq[:per], len(seq) // per, len(seq) % per
    products = sum(_squarings(c) for c in {c for _, c in block}) + (per - 1) + _squarings(k) + (1 if rest else 0)
    return products * (2.0 * n ** 3 + CALL_COST / group) + 2.0 * n * n * p + CALL_COST


def _power(m: NDArray, k: int, top: NDArray | None = None) -> NDArray:
    """m^k (stacked) by squaring, over live columns (`_times`); `top` (per slice), when given, raised to the largest
    |entry| of every factor formed."""
    out = None
    while True:
        if k & 1:
            out = m if out is None else _times(m, out)
            if top is not None:
                np.maximum(top, np.abs(out).max(axis=(1, 2)), out=top)
        k >>= 1
        if not k:
            return out
        m = _times(m, m)
        if top is not None:
            np.maximum(top, np.abs(m).max(axis=(1, 2)), out=top)


def interval_maps(runs: EventRuns, j0: int, j1: int, n: int, p: int,
                  pattern_map: Callable[[int, slice], NDArray],
                  stretch_max: float = math.inf) -> list[list[Item]]:
    """`chunk_maps`' runs with an interval composed into one map where that is cheaper (module docstring): per
    interval j0 <= j < j1, [Item(its map, 1)], or its runs as `chunk_maps` gives them where composing costs more
    (`_compose_cost` against `_push_cost`) or where an entry of any product formed on the way passes `stretch_max`
    or is not finite (the directions past the first would have lost their digits there)."""
    r0, r1 = np.searchsorted(runs.interval, [j0, j1])
    codes, lengths = runs.code[r0:r1], runs.length[r0:r1]
    bounds = np.searchsorted(runs.interval[r0:r1] - j0, np.arange(j1 - j0 + 1)).tolist()   # each interval's runs
    groups: dict[tuple[bytes, bytes], tuple[int, int, list[int]]] = {}
    for local in range(j1 - j0):
        a, b = bounds[local], bounds[local + 1]
        if b - a > 1 or (b - a == 1 and lengths[a] > 1 and not _powered(int(lengths[a]), n, p)):
            groups.setdefault((codes[a:b].tobytes(), lengths[a:b].tobytes()), (a, b, []))[2].append(local)
    chunk = slice(j0, j1)
    maps: dict[int, NDArray] = {}
    composed: dict[int, list[Item]] = {}
    for a, b, members in groups.values():
        seq = list(zip(codes[a:b].tolist(), lengths[a:b].tolist()))
        per = period(seq)
        if _compose_cost(seq, per, n, p, len(members)) < _push_cost(seq, n, p):
            with np.errstate(over="ignore", invalid="ignore"):   # a power past 1e308: that interval is pushed
                composed.update(_compose(seq, per, members, maps, pattern_map, chunk, stretch_max))
    seqs = chunk_maps(runs, j0, j1, n, p, pattern_map, stretch_max, maps, skip=list(composed))
    for local, items in composed.items():
        seqs[local] = items
    return seqs


def _compose(seq, per: int, members: list[int], maps: dict, pattern_map, chunk: slice,
             stretch_max: float) -> dict[int, list[Item]]:
    """`interval_maps` for the intervals `members` (local) of one run list `seq` of period `per`: their items, by
    interval, where every product formed stays within `stretch_max` (the others are left to the pushes)."""
    idx = np.asarray(members)
    top = np.zeros(idx.size)
    k, rest = len(seq) // per, len(seq) % per
    partial, phi, powers = None, None, {}   # the period's product m_per ... m_1 and its first `rest` factors'
    for i, (code, count) in enumerate(seq[:per]):
        if code not in maps:
            maps[code] = pattern_map(code, chunk)
        if (code, count) not in powers:
            powers[code, count] = _power(maps[code][idx], count, top) if count > 1 else maps[code][idx]
        m = powers[code, count]
        phi = m if phi is None else _times(m, phi)
        np.maximum(top, np.abs(phi).max(axis=(1, 2)), out=top)
        if i == rest - 1:
            partial = phi
    top_period = top.copy()
    whole = _power(phi, k, top) if k > 1 else phi
    if rest:
        whole = _times(partial, whole)
        np.maximum(top, np.abs(whole).max(axis=(1, 2)), out=top)
    whole, wcols = _items(whole)
    phi, pcols = _items(phi)
    last = _items(partial) if rest else None
    out = {}
    for g, local in enumerate(members):
        if top[g] <= stretch_max:            # also false where an entry is nan
            out[local] = [Item(whole[g], 1, wcols)]
        elif top_period[g] <= stretch_max:   # the period's map pushed k times, the rest once
            out[local] = [Item(phi[g], k, pcols)] + ([Item(last[0][g], 1, last[1])] if rest else [])
    return out


def iter_chunks(k: int, size: int = CHUNK) -> Iterator[tuple[int, int]]:
    """(j0, j1) over 0..k in chunks of `size`."""
    for j0 in range(0, k, size):
        yield j0, min(k, j0 + size)
