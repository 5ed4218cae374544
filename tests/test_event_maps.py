"""The rate check's interval by_code (orchestration.check.by_code): an interval composed into one map (its
run list's period, powered by squaring) is the product of its events taken one by one, written out here; where a
product formed on the way passes the stretch bound the interval keeps runs whose every entry is within it."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, strategies as st

from orchestration.check import maps


def _brute_period(seq) -> int:
    return next(p for p in range(1, len(seq) + 1) if all(seq[i] == seq[i - p] for i in range(p, len(seq))))


@pytest.mark.parametrize("seq, p", [("abcabcab", 3), ("aaaa", 1), ("abcd", 4), ("abab", 2), ("aabaab", 3),
                                    ("abaab", 3), ("", 0)])
def test_period_of_hand_written_sequences(seq, p):
    assert maps.period(list(seq)) == p


@given(st.lists(st.integers(0, 2), max_size=40))
def test_period_is_the_smallest_shift_that_repeats(seq):
    assert maps.period(seq) == (_brute_period(seq) if seq else 0)


def _random_maps(n: int, k: int, codes, scale: float, seed: int = 0, dead: int = 0) -> dict[int, np.ndarray]:
    """Per pattern code, (k, n, n) by_code: scale times a random orthogonal matrix plus a random part of 1 % / n; with
    `dead`, that many random columns of each code's by_code zero (entries its events overwrite before using them)."""
    rng = np.random.default_rng(seed)
    out = {}
    for c in codes:
        q = np.linalg.qr(rng.standard_normal((k, n, n)))[0]
        out[c] = scale * q + 0.01 / n * rng.standard_normal((k, n, n))
        out[c][:, :, rng.choice(n, dead, replace=False)] = 0.0
    return out


def _case(counts, k_end, n, scale, seed=0, dead=0):
    k_end = np.asarray(k_end, np.int64)
    k_start = np.concatenate([[0], k_end[:-1]])
    runs = maps.event_runs(k_start, k_end, counts)
    by_code = _random_maps(n, k_end.size, sorted(set(runs.code.tolist())), scale, seed, dead)
    return runs, by_code, (lambda code, sl: by_code[code][sl].copy())


def _events_product(runs, by_code, j: int, n: int) -> np.ndarray:
    """The product of interval j's events in time order, one event at a time."""
    out = np.eye(n)
    for where, code, count in zip(runs.interval, runs.code, runs.length):
        if where == j:
            for _ in range(count):
                out = by_code[code][j] @ out
    return out


def _items_product(items, n: int) -> np.ndarray:
    out = np.eye(n)
    for item in items:
        for _ in range(item.count):
            out = item.full() @ out
    return out


@pytest.mark.parametrize("dead", [0, 8])
@pytest.mark.parametrize("counts, interval", [
    ((2, 5, 10), 500),     # 5 kHz, 2 kHz and 1 kHz in base ticks of 0.1 ms: six events a millisecond
    ((2, 5, 10), 505),     # the same with intervals that end within a period: the rest from its partial products
    ((2, 25), 100),        # 1 kHz beside 80 Hz in ticks of 0.5 ms: a 25 ms period, two per interval
    ((2, 25), 110),
    ((79, 1000), 3950),    # 1 kHz beside 79 Hz: no period within an interval
])
def test_composed_intervals_are_the_product_of_their_events(counts, interval, dead):
    """Every interval's items multiply out to its events' product (relative 1e-12); at the periodic rates the
    intervals are one map each (the cost model composes them), at 79 Hz they are composed or pushed by the
    same model, and either way the product is the same; with 8 of 12 columns zero in every map (`dead`) the items
    keep only the others (`live_columns`)."""
    n, p = 12, 3
    k_end = interval * np.arange(1, 9)
    runs, by_code, pattern_map = _case(counts, k_end, n, 1.0, dead=dead)
    out = maps.interval_maps(runs, 0, k_end.size, n, p, pattern_map, 1e4)
    for j, items in enumerate(out):
        want = _events_product(runs, by_code, j, n)
        got = _items_product(items, n)
        assert np.allclose(got, want, rtol=1e-12, atol=1e-12 * np.abs(want).max()), j
    if interval in (500, 100):
        assert all(len(items) == 1 and items[0].count == 1 for items in out)
    if dead:
        assert all(item.cols is not None and item.cols.size <= n - dead for items in out for item in items)


def test_a_product_past_the_stretch_bound_is_not_composed():
    """Maps that grow 1.6 times per event: over an interval of 300 events the product passes 1e4, so no interval is
    one map; each keeps items (the period's map repeated, or the runs) whose entries stay within the bound, and they
    still multiply out to the events' product."""
    n, p, stretch = 12, 3, 1e4
    k_end = 500 * np.arange(1, 5)
    runs, by_code, pattern_map = _case((2, 5, 10), k_end, n, 1.6)
    out = maps.interval_maps(runs, 0, k_end.size, n, p, pattern_map, stretch)
    for j, items in enumerate(out):
        assert len(items) > 1 or items[0].count > 1, j
        assert all(np.abs(item.map).max() <= stretch for item in items)
        want = _events_product(runs, by_code, j, n)
        got = _items_product(items, n)
        assert np.allclose(got, want, rtol=1e-9, atol=1e-9 * np.abs(want).max()), j


def test_one_common_rate_is_left_to_the_pushes():
    """Every instance due at every event: each interval is one run, whose power costs more (N^3 log count) than its
    pushes (N^2 P count) at these sizes, so the runs are `chunk_maps`' unchanged."""
    n, p = 60, 6
    k_end = 35 * np.arange(1, 5)
    runs, by_code, pattern_map = _case((1, 1), k_end, n, 1.0)
    out = maps.interval_maps(runs, 0, k_end.size, n, p, pattern_map, 1e4)
    ref = maps.chunk_maps(runs, 0, k_end.size, n, p, pattern_map, 1e4)
    for a, b in zip(out, ref):
        assert [i.count for i in a] == [i.count for i in b] == [35]
        assert np.array_equal(a[0].full(), b[0].full())
