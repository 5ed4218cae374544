"""The findings of the rate check: one registry (`REGISTRY`), each kind declaring whether it co-simulates, whether
it depends on the rates and how it is evaluated (the table in docs/rate-check.md). A kind that co-simulates is
evaluated only while no finding before it is unstable.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

from . import rules

__all__ = ["Finding", "Kind", "Judging", "REGISTRY", "KINDS", "evaluate"]


@dataclass(frozen=True)
class Finding:
    """One finding at some rates: its kind, whether it makes the run unstable, the first time it does [s] (nan if
    not), and one line of why."""

    kind: str
    unstable: bool
    first_time: float
    text: str


@dataclass
class Judging:
    """What the findings are evaluated on: the case at the rates, its points, the growth there, the co-simulated
    start (a `start.StartInBackground`, or None) and where the growth is judged from."""

    case: Any
    points: Any
    growth: Any
    start: Any = None

    @property
    def where(self) -> str:
        return "after the start" if self.case.actuation is not None else "over the run"


def _growth(j: Judging) -> list[Finding]:
    g, limit = j.growth, rules.get("growth.max")
    if g.growth >= limit:
        least = "at least " if math.isfinite(g.stopped) else ""
        return [Finding("growth", True, g.first_time(limit),
                        f"{j.where} a perturbation grows {least}{g.growth:.3g} e-folds more than in the continuous "
                        f"loop from t = {g.t_from:.4g} s to {g.t_to:.4g} s (composed step event by step event, decay "
                        f"counted; >= {limit:g} from t = {g.first_time(limit):.4g} s)")]
    return [Finding("growth", False, math.nan, f"{j.where} a perturbation grows at most {g.growth:.3g} e-folds more "
                                               f"than in the continuous loop (< {limit:g})")]


def _damping(j: Judging) -> list[Finding]:
    g, limit = j.growth, rules.get("damping.max")
    if g.damping < limit:
        return []
    return [Finding("damping", True, g.damping_from,
                    f"{j.where} sampling leaves a direction almost undamped: from t = {g.damping_from:.4g} s to "
                    f"{g.damping_to:.4g} s it decays at {-g.damping:.3g} 1/s in the sampled loop against "
                    f"{-g.damping_continuous:.3g} 1/s in the continuous one (undamped from {-limit:g} 1/s: bursts "
                    "of oscillation)")]


def _trajectory(j: Judging) -> list[Finding]:
    pts, stop = j.points, float(j.case.system.stop_time)
    if pts.reached >= stop - rules.get("time.tol"):
        return []
    where = (f"the continuous closed loop slides along a limit from t = {pts.reached:.4g} s (its integration stopped "
             f"after {rules.get('points.max_evaluations'):g} evaluations)")
    after = rules.get("points.start_window") if j.case.actuation is not None else None
    if after is not None and pts.reached > after and pts.stop_share >= rules.get("trajectory.saturated"):
        return [Finding("trajectory", True, pts.reached,
                        f"{where} with its actuation at {100 * pts.stop_share:.0f}% of its limit after the start: the "
                        "loop itself saturates there, whatever the rates (no rate is stable; change the gains or the "
                        "limit)")]
    return [Finding("trajectory", False, math.nan, f"{where}: the growth after it is not judged")]


def _start(j: Judging) -> list[Finding]:
    if j.start is None:
        return []
    run = j.start.result()
    if run is None:
        return [Finding("start", False, math.nan, "start not co-simulated")]
    locked = run.outcome != "recovered"
    return [Finding("start", locked, float(j.case.system.start_time) if locked else math.nan,
                    ("the co-simulated start " if locked else "co-simulated, the start ") + run.summary())]


@dataclass(frozen=True)
class Kind:
    """One kind of finding: its name, whether it co-simulates, whether it depends on the rates, how it is
    evaluated (a list of findings, empty when it has nothing to say) and what it means."""

    name: str
    cosimulates: bool
    rate_dependent: bool
    evaluate: Callable[[Judging], list[Finding]]
    means: str


REGISTRY: tuple[Kind, ...] = (
    Kind("growth", False, True, _growth, "the excess growth of a perturbation composed at the master's step events"),
    Kind("damping", False, True, _damping, "a fast direction that sampling leaves almost undamped"),
    Kind("trajectory", False, False, _trajectory, "the continuous closed loop itself saturating after the start"),
    Kind("start", True, True, _start, "the co-simulated start: chatter that dies out or locks"),
)
KINDS = {k.name: k for k in REGISTRY}


def evaluate(j: Judging, cosimulate: bool = True) -> list[Finding]:
    """The findings of every kind in `REGISTRY` order; a kind that co-simulates only with `cosimulate` and while
    no finding before it is unstable."""
    out: list[Finding] = []
    for kind in REGISTRY:
        if kind.cosimulates and (not cosimulate or any(f.unstable for f in out)):
            continue
        out.extend(kind.evaluate(j))
    return out
