"""The master's Read / Set / Step operations compiled into linear maps, and their products.

`Layout`: the perturbation vector [instance states, inputs as set in the FMUs, value table of connected outputs].
`Compiler` turns a plan of the master's schedule (`orchestration.engine.schedule`) into row updates on a stack of
maps: Read(i): table <- C_i x_i + D_i u_i; Set(i): u_i <- table; Step(i): x_i <- Ad_i x_i + Bd_i u_i (zero-order
hold over its own step). A step event is one map per pattern of due instances; runs of one pattern are a power
(`power`); `interval_maps` composes a whole interval where a cost model says it is cheaper than pushing; maps keep
only their non-zero columns (`live_columns`). `hyperperiod`: one hyperperiod of a frozen point.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Iterator, NamedTuple, Sequence

import numpy as np
from numpy.typing import NDArray

from . import rules
from .linearization import Part

__all__ = ["Layout", "Compiler", "EventRuns", "Item", "event_runs", "chunk_maps", "interval_maps", "iter_chunks",
           "period", "live_columns", "power", "hyperperiod_events", "hyperperiod"]


class Layout:
    """Where each instance's states, connected inputs and connected source outputs sit in the perturbation
    vector (of length `N`; the states first, `n_states` of them)."""

    def __init__(self, parts: Sequence[Part], pairs: Sequence[tuple[str, str]]):
        names = [p.name for p in parts]
        self.x, self.u, k = {}, {}, 0
        for p in parts:
            self.x[p.name] = slice(k, k + p.nx)
            k += p.nx
        self.n_states = k
        for p in parts:
            self.u[p.name] = slice(k, k + len(p.inputs))
            k += len(p.inputs)
        sources = sorted({s for s, _ in pairs}, key=lambda s: (names.index(s.split(".")[0]), s))
        self.table = {s: k + n for n, s in enumerate(sources)}
        self.N = k + len(sources)
        src_of = {t: s for s, t in pairs}
        self.read_rows = {p.name: [self.table[f"{p.name}.{p.output_names[j]}"] for j in p.outputs] for p in parts}
        self.set_from = {p.name: [self.table[src_of[f"{p.name}.{p.input_names[j]}"]] for j in p.inputs]
                         for p in parts}


class Compiler:
    """The maps of plans of the master's schedule for instances `parts` with their discretized linearizations
    `mats` (by instance: (Ad, Bd, C, D) stacked over points)."""

    def __init__(self, parts: Sequence[Part], layout: Layout, mats: dict, schedule):
        self.parts, self.layout, self.mats, self.schedule = parts, layout, mats, schedule
        self._plans: dict[int, tuple] = {}

    def apply(self, plan, sl: slice, M: NDArray) -> NDArray:
        """The operations of `plan` applied to M, stacked over the points `sl` (M: (len, N, N))."""
        lay = self.layout
        for op in plan:
            part = self.parts[op.instance]
            Ad, Bd, C, D = self.mats[part.name]
            x, u = lay.x[part.name], lay.u[part.name]
            kind = type(op).__name__
            if kind == "Read":
                M[:, lay.read_rows[part.name]] = C[sl] @ M[:, x] + D[sl] @ M[:, u]
            elif kind == "Set":
                M[:, u] = M[:, lay.set_from[part.name]]
            elif part.nx:
                M[:, x] = Ad[sl] @ M[:, x] + Bd[sl] @ M[:, u]
        return M

    def identity(self, n: int) -> NDArray:
        return np.broadcast_to(np.eye(self.layout.N), (n, self.layout.N, self.layout.N)).copy()

    def pattern_map(self, code: int, sl: slice) -> NDArray:
        """The map of one step event whose due instances are the bits of `code`, at the points `sl`."""
        plan = self._plans.get(code)
        if plan is None:
            due = tuple(bool((code >> i) & 1) for i in range(len(self.parts)))
            plan = self._plans[code] = self.schedule.tick(due).ops
        return self.apply(plan, sl, self.identity(sl.stop - sl.start))

    def initial(self) -> NDArray:
        """The map of the master's initialization and first sample (every instance due) at the first point."""
        plan = self.schedule.initial + self.schedule.tick((True,) * len(self.parts)).sample
        return self.apply(plan, slice(0, 1), self.identity(1))[0]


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


def event_runs(k_start: NDArray, k_end: NDArray, counts: Sequence[int]) -> EventRuns:
    """The events in the base ticks [k_start[0], k_end[-1]) of instances due every `counts[i]` ticks, interval j
    being [k_start[j], k_end[j]) (consecutive: k_start[j] = k_end[j - 1])."""
    from orchestration.engine.master import due_ticks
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


def live_columns(m: NDArray) -> NDArray | None:
    """The columns of the map `m` (or of any map of a stack) that are not zero, where they are fewer than the share
    ``maps.live_share`` of them (None otherwise): a product needs only those columns and the other factor's rows."""
    nz = np.flatnonzero(np.abs(m).max(axis=tuple(range(m.ndim - 1))) > 0.0)
    return nz if nz.size < rules.get("maps.live_share") * m.shape[-1] else None


def _items(m: NDArray) -> tuple[NDArray, NDArray | None]:
    """(the stack `m` cut to its `live_columns`, those columns)."""
    cols = live_columns(m)
    return (m if cols is None else np.ascontiguousarray(m[..., cols])), cols


def _times(m: NDArray, z: NDArray) -> NDArray:
    """m @ z (stacked or not) over `live_columns(m)` only."""
    nz = live_columns(m)
    return m @ z if nz is None else m[..., nz] @ z[..., nz, :]


def _rescaled(a: NDArray, log_a: float) -> tuple[NDArray, float]:
    """(a / its largest |entry|, log_a + log of it) once that passes ``maps.rescale_above``, else (a, log_a)."""
    big = float(np.max(np.abs(a)))
    if big > rules.get("maps.rescale_above") and math.isfinite(big):
        return a / big, log_a + math.log(big)
    return a, log_a


def power(m: NDArray, k: int, top: NDArray | None = None, scaled: bool = False) -> tuple[NDArray, float]:
    """(P, log_scale) with m^k = exp(log_scale) P (stacked), by squaring over live columns. `top` (per slice), when
    given, is raised to the largest |entry| of every factor formed. `scaled`: every factor formed is rescaled
    (`_rescaled`); unscaled, log_scale is 0."""
    def keep(a: NDArray, log_a: float) -> tuple[NDArray, float]:
        return _rescaled(a, log_a) if scaled else (a, log_a)
    out, log_out, log_m = None, 0.0, 0.0
    while True:
        if k & 1:
            out, log_out = (m, log_m) if out is None else keep(_times(m, out), log_m + log_out)
            if top is not None:
                np.maximum(top, np.abs(out).max(axis=(1, 2)), out=top)
        k >>= 1
        if not k:
            return out, log_out
        m, log_m = keep(_times(m, m), 2.0 * log_m)
        if top is not None:
            np.maximum(top, np.abs(m).max(axis=(1, 2)), out=top)


def _powered(count: int, n: int, p: int) -> bool:
    """Whether `chunk_maps` pushes a run of `count` events as one power of its map (fewer flops than the pushes)."""
    return count > 1 and count * p > 2 * n * math.log2(count)


def chunk_maps(runs: EventRuns, j0: int, j1: int, n: int, p: int,
               pattern_map: Callable[[int, slice], NDArray],
               stretch_max: float = math.inf, maps: dict[int, NDArray] | None = None,
               skip: Sequence[int] = ()) -> list[list[Item]]:
    """Per interval j0 <= j < j1, its runs in time order as `Item`s (empty: no event, the identity).
    `pattern_map(code, chunk)`: the event map of a pattern at each interval of the chunk, stacked. A run whose
    pushes cost more than squaring its map is one power of the map, shared by the chunk's intervals that have
    that run, unless an entry of the power passes `stretch_max`: then the events one by one. `maps`: the chunk's
    pattern maps by code, filled here; `skip`: intervals (local to the chunk) left empty."""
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
                    pw = power(maps[code], count)[0]
                powers[key] = (*_items(pw), np.abs(pw).max(axis=(1, 2)) <= stretch_max)
            pw, pcols, fine = powers[key]
            out[local].append(Item(pw[local], 1, pcols) if fine[local] else Item(m[local], count, cols))
        else:
            out[local].append(Item(m[local], count, cols))
    return out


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


def _push_cost(seq: Sequence[tuple[int, int]], n: int, p: int) -> float:
    """[flops] Pushing (n x p) perturbations through the runs `seq` as `chunk_maps` gives them."""
    return sum(1 if _powered(c, n, p) else c for _, c in seq) * (2.0 * n * n * p + rules.get("maps.call_cost"))


def _squarings(k: int) -> int:
    """Products in raising a map to the power k by squaring."""
    return max(k.bit_length() - 1, 0) + bin(k).count("1") - 1 if k > 0 else 0


def _compose_cost(seq: Sequence[tuple[int, int]], per: int, n: int, p: int, group: int) -> float:
    """[flops per interval] `interval_maps`' way for `group` intervals (stacked) with the runs `seq` of period `per`:
    the powers of the period's runs, the period's products, its power and the rest, then one push."""
    call = rules.get("maps.call_cost")
    block, k, rest = seq[:per], len(seq) // per, len(seq) % per
    products = sum(_squarings(c) for c in {c for _, c in block}) + (per - 1) + _squarings(k) + (1 if rest else 0)
    return products * (2.0 * n ** 3 + call / group) + 2.0 * n * n * p + call


def interval_maps(runs: EventRuns, j0: int, j1: int, n: int, p: int,
                  pattern_map: Callable[[int, slice], NDArray],
                  stretch_max: float = math.inf) -> list[list[Item]]:
    """`chunk_maps`' runs with an interval composed into one map where that is cheaper (module docstring): per
    interval j0 <= j < j1, [Item(its map, 1)], or its runs as `chunk_maps` gives them where composing costs more
    or where an entry of any product formed on the way passes `stretch_max` or is not finite."""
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
            powers[code, count] = power(maps[code][idx], count, top)[0] if count > 1 else maps[code][idx]
        m = powers[code, count]
        phi = m if phi is None else _times(m, phi)
        np.maximum(top, np.abs(phi).max(axis=(1, 2)), out=top)
        if i == rest - 1:
            partial = phi
    top_period = top.copy()
    whole = power(phi, k, top)[0] if k > 1 else phi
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


def iter_chunks(k: int, size: int | None = None) -> Iterator[tuple[int, int]]:
    """(j0, j1) over 0..k in chunks of `size` (default ``maps.chunk``)."""
    size = int(rules.get("maps.chunk")) if size is None else size
    for j0 in range(0, k, size):
        yield j0, min(k, j0 + size)


def hyperperiod_events(ticks: Sequence[int]) -> int:
    """Step events in one hyperperiod of instances stepping every `ticks[i]` base ticks (inclusion-exclusion over
    the instances' common multiples; counted, not enumerated)."""
    import itertools
    whole = math.lcm(*ticks)
    return sum((-1) ** (r + 1) * (whole // math.lcm(*combo))
               for r in range(1, len(ticks) + 1) for combo in itertools.combinations(ticks, r))


def hyperperiod(compiler: Compiler, ticks: Sequence[int]) -> tuple[NDArray, float]:
    """(Phi, log_scale): the map exp(log_scale) Phi of one hyperperiod of the master at a frozen point (the
    compiler's maps at one point), from tick 0 on, runs of one pattern as one power, rescaled on the way (`power`).
    Raises ValueError if the hyperperiod has more step events than ``maps.max_frozen_events``."""
    events = hyperperiod_events(ticks)
    if events > rules.get("maps.max_frozen_events"):
        raise ValueError(f"the steps {', '.join(map(str, ticks))} (base ticks) repeat only after {events} step "
                         f"events, more than the {rules.get('maps.max_frozen_events'):g} a frozen point composes")
    k_end = np.array([math.lcm(*ticks)], np.int64)
    runs = event_runs(np.zeros(1, np.int64), k_end, ticks)
    phi, log_scale = np.eye(compiler.layout.N)[None], 0.0
    maps: dict[int, NDArray] = {}
    for code, count in zip(runs.code.tolist(), runs.length.tolist()):
        if code not in maps:
            maps[code] = compiler.pattern_map(code, slice(0, 1))
        m, log_m = power(maps[code], count, scaled=True)
        phi, log_scale = _rescaled(_times(m, phi), log_scale + log_m)
    return phi[0], log_scale
