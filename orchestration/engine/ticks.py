"""The base tick of a multi-rate system: one rule for the master and the analysis (pure, no FMI).

The master counts time in integer ticks, ``t_k = start_time + k * h``, and instance ``i`` steps every ``n_i``
ticks. `base_tick` finds ``h`` and the ``n_i`` from the instances' steps:

1. If every step is a whole multiple of the smallest one (to a relative 1e-9, so that ``3 * 0.1`` counts as
   three steps of 0.1), the smallest step is the tick, as given (the rule of every run before rates could be
   any commensurate set: those runs keep their float grid bit for bit).
2. Otherwise the tick is the greatest common divisor of the steps, computed exactly in rationals
   (`fractions.Fraction`). A float step ``x`` stands for the fraction ``p/q`` nearest to it with
   ``q <= MAX_DENOMINATOR`` (`Fraction.limit_denominator`) when ``float(p/q)`` is within `ULPS` units in the
   last place of ``x``, else for the exact binary value of ``x``: ``1 / 300`` is read as 1/300 s and
   ``0.0125`` as 1/80 s. ``h = float(gcd)``; ``n_i = step_i / gcd`` exactly. 80 Hz beside 1 kHz gives
   ``h = 1/2000 s`` (25 and 2 ticks), 300 Hz beside 1 kHz ``h = 1/3000 s`` (10 and 3 ticks).

A set whose tick is below `MIN_TICK` (1 ns) is refused, as is (for the analysis, which composes one map per
tick) a hyperperiod (lcm of the ``n_i``) above a given bound. An explicit base step must divide every step
(relative 1e-9). The length of a whole run is bounded elsewhere: `master.check_work` (``--max-ticks``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction
from typing import Sequence

from .errors import ConfigError

__all__ = ["RELATIVE_TOLERANCE", "MIN_TICK", "MAX_DENOMINATOR", "ULPS", "MAX_PERIOD", "Ticks", "as_fraction",
           "base_tick", "tick_count", "check_time"]

RELATIVE_TOLERANCE = 1e-9
"""Relative tolerance of the "whole multiple of the base tick" checks of floats."""
MIN_TICK = Fraction(1, 10**9)
"""The shortest base tick [s]: 1 ns."""
MAX_DENOMINATOR = 10**9
"""Largest denominator of the fraction a float step is read as (`as_fraction`)."""
ULPS = 4
"""How many units in the last place the float of that fraction may differ from the step."""
MAX_PERIOD = 1 << 16
"""Largest hyperperiod [ticks] the master tabulates its plans for and the analysis lifts."""


def check_time(value, what: str, positive: bool = False, example: str | None = None) -> float:
    """Return `value` as a float, checking that it is a finite number (and > 0 if `positive`).

    Parameters
    ----------
    value : object
        The time [s] as given.
    what : str
        Its name for the message, e.g. ``"step of instance 'plant'"`` or ``"--stop-time"``.
    positive : bool
        Whether it must be > 0.
    example : str, optional
        An example of a valid value for the message, e.g. ``"--stop-time 2"``.

    Raises
    ------
    ConfigError
        One line naming `what`, the value and what is expected.
    """
    hint = f", e.g. {example}" if example else ""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{what} must be a finite number{' > 0' if positive else ''}, got {value!r}{hint}")
    if positive and value <= 0:
        raise ConfigError(f"{what} must be > 0, got {value!r}{hint}")
    return float(value)


def as_fraction(x: float) -> Fraction:
    """The rational a float time stands for (see the module docstring: nearest fraction with a denominator up
    to `MAX_DENOMINATOR` if it round-trips to within `ULPS` ulp, else the float's exact value)."""
    exact = Fraction(x)
    near = exact.limit_denominator(MAX_DENOMINATOR)
    if near > 0 and abs(float(near) - x) <= ULPS * math.ulp(x):
        return near
    return exact


def tick_count(value: float, base_step: float, what: str) -> int:
    """Return ``value / base_step`` as an integer, checking that it is one.

    Parameters
    ----------
    value : float
        A duration [s] that must be a whole multiple of `base_step`.
    base_step : float
        The base tick [s].
    what : str
        Name of the duration for the error message.

    Returns
    -------
    int
        The number of base ticks in `value` (>= 1).

    Raises
    ------
    ConfigError
        If `value` is not an integer multiple of `base_step` within a relative `RELATIVE_TOLERANCE`.
    """
    n = round(value / base_step)
    if n < 1 or abs(value - n * base_step) > RELATIVE_TOLERANCE * abs(value):
        raise ConfigError(
            f"{what} {value!r} is incommensurate with the base step {base_step!r}: "
            f"it must be an integer multiple of it (ratio {value / base_step!r})"
        )
    return n


@dataclass(frozen=True)
class Ticks:
    """The base tick of a set of steps and each step's whole number of ticks (from `base_tick`).

    Attributes
    ----------
    h : float
        The base tick [s], the float the master's times ``t_k = t0 + k * h`` use.
    exact : fraction.Fraction
        The base tick as a rational [s].
    counts : tuple of int
        Ticks per step, in the order of the steps.
    """

    h: float
    exact: Fraction
    counts: tuple[int, ...]

    @property
    def period(self) -> int:
        """The hyperperiod [ticks]: lcm of `counts`, after which the pattern of due instances repeats."""
        return math.lcm(*self.counts)


def _listing(labels: Sequence[str], steps: Sequence[float]) -> str:
    return ", ".join(f"{what} {s!r}" for what, s in zip(labels, steps))


def base_tick(steps: Sequence[float], base_step: float | None = None, names: Sequence[str] | None = None,
              max_period: int | None = None) -> Ticks:
    """The base tick of `steps` and each one's tick count (the rule is in the module docstring).

    Parameters
    ----------
    steps : sequence of float
        Communication steps [s] (> 0, finite), e.g. ``[1 / 80, 1 / 1000]``.
    base_step : float, optional
        An explicit base tick [s]; it must divide every step. None: found from the steps.
    names : sequence of str, optional
        Instance names for the messages (default ``step 1``, ``step 2``, ...).
    max_period : int, optional
        Refuse a hyperperiod longer than this many ticks (the analysis passes `MAX_PERIOD`); None: no bound.

    Returns
    -------
    Ticks

    Raises
    ------
    ConfigError
        If a step is not a finite number > 0; if the steps have no common tick of at least `MIN_TICK`; if
        `base_step` does not divide a step or is below `MIN_TICK`; if the hyperperiod exceeds `max_period`.
        Each message names the steps and what would be right.
    """
    steps = list(steps)
    if not steps:
        raise ConfigError("no steps to find a base tick of: give at least one instance step")
    labels = ([f"step of instance {n!r}" for n in names] if names is not None
              else [f"step {i + 1}" for i in range(len(steps))])
    steps = [check_time(s, what, positive=True) for what, s in zip(labels, steps)]
    if base_step is not None:
        h = check_time(base_step, "base_step", positive=True)
        if as_fraction(h) < MIN_TICK:
            raise ConfigError(f"base_step {h!r} is below {float(MIN_TICK):g} s, the shortest base tick; "
                              "give a longer one, or none to use the steps' greatest common divisor")
        try:
            counts = tuple(tick_count(s, h, what) for what, s in zip(labels, steps))
        except ConfigError as exc:
            try:
                gcd = _gcd_ticks(steps, labels).h
                hint = f"; or drop base_step to tick at the steps' greatest common divisor, {gcd!r} s"
            except ConfigError:
                hint = ""
            raise ConfigError(f"{exc}{hint}") from None
        ticks = Ticks(h, as_fraction(h), counts)
    else:
        ticks = _gcd_ticks(steps, labels)
    if max_period is not None and ticks.period > max_period:
        raise ConfigError(
            f"the steps ({_listing(labels, steps)}) repeat only every {ticks.period} base ticks of {ticks.h:.6g} s "
            f"({ticks.period * ticks.h:g} s), above the {max_period} ticks the analysis lifts; give rates whose "
            "steps have a longer common tick (e.g. one rate a whole multiple of the others)")
    return ticks


def _gcd_ticks(steps: list[float], labels: list[str]) -> Ticks:
    smallest = min(steps)
    ratios = [s / smallest for s in steps]
    fracs = [as_fraction(s) for s in steps]
    if all(abs(r - round(r)) <= RELATIVE_TOLERANCE * r for r in ratios):
        gcd = as_fraction(smallest)
        ticks = Ticks(smallest, gcd, tuple(round(r) for r in ratios))
    else:
        common = math.lcm(*(f.denominator for f in fracs))
        gcd = Fraction(math.gcd(*(f.numerator * (common // f.denominator) for f in fracs)), common)
        ticks = Ticks(float(gcd), gcd, tuple(int(f / gcd) for f in fracs))
    if gcd < MIN_TICK:
        read = ", ".join(str(f) for f in fracs)
        read = f" of {read} s" if len(read) < 60 else ""
        raise ConfigError(
            f"the steps ({_listing(labels, steps)}) have no common tick of at least {float(MIN_TICK):g} s (the "
            f"greatest common divisor{read} is {float(gcd):.3g} s); give steps that are whole multiples of a "
            "common tick of 1 ns or more, e.g. rates in whole Hz")
    return ticks
