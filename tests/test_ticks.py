"""Tests of the base tick rule (`orchestration.engine.ticks`): the exact GCD of the steps, and what it refuses."""
from __future__ import annotations

import math
from fractions import Fraction

import pytest

from orchestration.engine.errors import ConfigError
from orchestration.engine.ticks import MAX_PERIOD, as_fraction, base_tick


@pytest.mark.parametrize("x, fraction", [(1 / 300, Fraction(1, 300)), (0.0125, Fraction(1, 80)),
                                         (1 / 2100, Fraction(1, 2100)), (3 * 0.1, Fraction(3, 10)),
                                         (2.5, Fraction(5, 2)), (1e-9, Fraction(1, 10**9))])
def test_a_float_step_is_read_as_the_fraction_it_rounds_from(x, fraction):
    assert as_fraction(x) == fraction


def test_a_float_without_a_small_fraction_is_its_exact_value():
    assert as_fraction(1e-10) == Fraction(1e-10)          # denominator above 1e9: not 1/10**10


@pytest.mark.parametrize("steps, tick, counts", [
    ([1 / 80, 1 / 1000], Fraction(1, 2000), (25, 2)),
    ([1 / 300, 1 / 1000], Fraction(1, 3000), (10, 3)),
    ([1 / 300, 1 / 700], Fraction(1, 2100), (7, 3)),
    ([0.001, 0.0025], Fraction(1, 2000), (2, 5)),
])
def test_the_tick_is_the_greatest_common_divisor(steps, tick, counts):
    ticks = base_tick(steps)
    assert ticks.exact == tick and ticks.counts == counts
    assert ticks.h == float(tick)                          # 1/2000 -> 0.0005, the correctly rounded float
    assert ticks.period == math.lcm(*counts)


def test_whole_multiples_of_the_smallest_step_tick_at_it_as_given():
    """The rule every run before used: the float grid t_k = t0 + k h stays bit for bit."""
    ticks = base_tick([0.001, 3 * 0.1, 0.005])
    assert ticks.h == 0.001 and ticks.counts == (1, 300, 5)
    h = base_tick([1 / 5000, 1 / 1000]).h
    assert h == 1 / 5000 and [0.25 + k * h for k in (1, 7, 10**6)] == [0.25 + k * (1 / 5000) for k in (1, 7, 10**6)]
    # irrational, but whole multiples: still the smallest
    assert base_tick([math.pi / 1000, 2 * math.pi / 1000]).counts == (1, 2)


@pytest.mark.parametrize("steps, needle", [
    ([1.0, 1e-10], "no common tick of at least 1e-09 s"),
    ([math.pi / 1000, 1e-3], "no common tick of at least 1e-09 s"),
    ([math.e / 100, math.pi / 100], "no common tick"),
    ([1e-3, 0.0], r"step 2 must be > 0, got 0\.0"),
    ([1e-3, -1e-3], r"step 2 must be > 0, got -0\.001"),
    ([float("nan")], r"step 1 must be a finite number > 0, got nan"),
    ([float("inf"), 1e-3], r"step 1 must be a finite number > 0, got inf"),
    ([], "at least one instance step"),
])
def test_refused_step_sets(steps, needle):
    with pytest.raises(ConfigError, match=needle):
        base_tick(steps)


def test_refusal_names_the_instances_and_what_would_be_right():
    with pytest.raises(ConfigError, match=r"step of instance 'odd' 0\.00314.*, step of instance 'plant' 0\.001\) "
                                          r"have no common tick .*e\.g\. rates in whole Hz") as info:
        base_tick([math.pi / 1000, 1e-3], names=["odd", "plant"])
    assert "\n" not in str(info.value)


def test_explicit_base_step_must_divide_every_step():
    assert base_tick([1 / 80, 1 / 1000], base_step=1e-4).counts == (125, 10)
    with pytest.raises(ConfigError, match=r"step of instance 'kinematic' 0\.0125 is incommensurate with the base "
                                          r"step 0\.001"):
        base_tick([1 / 80, 1 / 1000], base_step=1e-3, names=["kinematic", "plant"])
    with pytest.raises(ConfigError, match=r"base_step 1e-10 is below 1e-09 s"):
        base_tick([1e-3], base_step=1e-10)


def test_the_analysis_bound_on_the_hyperperiod():
    """1 kHz beside 999 Hz tick at 1/999000 s and repeat after 999000 ticks: too long to lift."""
    assert base_tick([1 / 1000, 1 / 999]).period == 999000
    with pytest.raises(ConfigError, match=rf"repeat only every 999000 base ticks .* above the {MAX_PERIOD} ticks"):
        base_tick([1 / 1000, 1 / 999], max_period=MAX_PERIOD)
    assert base_tick([1 / 80, 1 / 1000], max_period=MAX_PERIOD).period == 50
