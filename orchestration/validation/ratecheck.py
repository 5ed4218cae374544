"""The validation's one door to the rate check: every call the validation tooling makes into the check is here.

`predict` (the verdict of a resolved run, as a `Prediction`: what the predictions files and the sweep's
``verdict`` columns hold), `slowest_stable_rate` (the whole-horizon boundary of ``rate_grid --method
horizon``), `quasi_steady_test` and `slowest_passing` (the quasi-steady part of the check that places the grid
of ``rate_grid --method quasi-steady``). The check is imported when first called, so a sweep that asks for no
verdict never loads it (nor python-control). `METRIC` is the sweep's ``verdict`` metric.
"""
from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from ..sweep.metrics import Metric

__all__ = ["Prediction", "VERDICT_COLUMNS", "METRIC", "predict", "verdict_columns", "slowest_stable_rate",
           "quasi_steady_test", "slowest_passing"]

logger = logging.getLogger(__name__)

VERDICT_COLUMNS = ("predicted", "predicted_reason", "predicted_first_time", "predicted_mode")
"""The ``runs.csv`` columns of the ``verdict`` metric (`Prediction` fields)."""


@dataclass(frozen=True)
class Prediction:
    """The rate check's verdict of one run, as the validation records it.

    Parameters
    ----------
    predicted : {"stable", "unstable"}
    growth : float
        Excess growth [e-folds].
    first_time : float
        First time [s] the loop is predicted to lose stability (nan if never).
    kinds : tuple of str
        The kinds of the findings that make it unstable.
    reason : str
        One line: why.
    mode : str
        Where the growth is ("" if stable).
    """

    predicted: str
    growth: float
    first_time: float
    kinds: tuple[str, ...]
    reason: str
    mode: str


def predict(resolved: Any) -> Prediction:
    """The whole-horizon verdict of a resolved run (`orchestration.runspec.ResolvedRun`) at its rates: a
    function of the resolved run only, never of a run's result."""
    from ..check import Case, verdict
    v = verdict(Case.from_run(resolved))
    return Prediction(v.status.value, float(v.growth), float(v.first_time), tuple(v.kinds),
                      " ".join(str(v.message).split()), str(v.mode))


def verdict_columns(resolved: Any) -> dict[str, Any]:
    """The ``verdict`` metric's cells (`VERDICT_COLUMNS`) of a resolved run; a check that raises gives an empty
    ``predicted`` and the error as the reason (the check never stops a sweep)."""
    try:
        p = predict(resolved)
    except Exception as exc:    # the row says why it has no verdict
        logger.warning("rate check of %s failed: %s: %s", resolved.name, type(exc).__name__, exc)
        return dict(zip(VERDICT_COLUMNS, ("", f"check failed: {type(exc).__name__}: {exc}", math.nan, "")))
    return dict(zip(VERDICT_COLUMNS, (p.predicted, p.reason, p.first_time, p.mode)))


METRIC = Metric(VERDICT_COLUMNS, of_resolved=verdict_columns)
"""The sweep's ``verdict`` metric: computed on the client, in study order, while the runs run."""


def slowest_stable_rate(system: Any, info: Any, names: Sequence[str] | None, lo: float, hi: float) -> float:
    """The slowest rate [Hz] of `names` (None: every instance) the whole-horizon check calls stable, the others
    at the system's rates; nan if none up to `hi`, `lo` if `lo` is."""
    from ..check import Case, slowest_rate
    return float(slowest_rate(_case(system, info), names, lo=lo, hi=hi))


def quasi_steady_test(system: Any, info: Any) -> Callable[[Mapping[str, float]], bool]:
    """``passes(rates)``: whether no quasi-steady point of the run is destabilized by sampling at `rates` [Hz by
    instance] (the frozen-point check of its default points, no margin); the points are linearized once."""
    from ..analysis import frozen
    ops = frozen.default_points(_case(system, info))
    conts = [frozen.continuous_poles(op) for op in ops]

    def passes(rates: Mapping[str, float]) -> bool:
        return all(frozen.check(op, rates, system.scheme, continuous=sc, margin=1.0).stable
                   for op, sc in zip(ops, conts))
    return passes


def slowest_passing(passes: Callable[[float], bool], lo: float, hi: float, rtol: float = 0.01) -> float:
    """The slowest rate in [lo, hi] for which `passes(rate)` holds, by bisection on log(rate) to `rtol`
    (assuming it holds from some rate up): nan if `hi` fails, `lo` if `lo` passes."""
    from ..check.search import slowest_passing as bisect
    return float(bisect(passes, lo, hi, rtol=rtol))


def _case(system: Any, info: Mapping[str, Any]):
    """The check's `Case` of a system and its resolved info."""
    from ..check import Case
    return Case.of(system, info.get("models"), info.get("paper"), info.get("scenario") or "",
                   info.get("level") or "")
