"""How a run ended: ``diverged``, ``chatter-locked`` or ``settled`` (the classes of the rate-check validation study).

Pure functions of a result frame (as `orchestration.sweep.metrics`), plus `actuation_limits`, which reads the
actuator limits of a resolved system from its FMUs' parameter start values and overrides. `METRIC` is the
sweep's ``outcome`` metric (computed on the worker from the run; it needs the study's bounds).

=================  ================================================================================================
class              rule (first that applies)
=================  ================================================================================================
``diverged``       the run failed (any status but ``ok``: an FMU error, a discard, a NaN), a recorded X~, Y~ or
                   theta~ is not finite, or the largest |X~|, |Y~| or |theta~| after the settle time is over
                   ``factor`` (10) times the scenario's paper bound; the same paper bounds at every level
``chatter-locked`` finite, but in the last ``tail`` seconds (5 s) the actuation still chatters: at the motor and the
                   dynamic level the applied voltage (``drive.u_*_applied``) or torque (``dynamic.tau_*``) has an RMS
                   of at least ``rms_share`` (50 %) of its limit (u_max, tau_max) and changes sign at least
                   ``min_sign_hz`` (50) times per second (means of the two wheels);
                   at the kinematic level, which has no actuation limit, the commands v_d, omega_d alternate:
                   their increments change sign in at least ``alternation_share`` (25 %, an oscillation of a
                   period of 8 steps or less; 100 % is step-to-step alternation) of the row steps whose
                   increment exceeds ``alternation_band`` (1e-3 m/s, rad/s)
``settled``        the rest
=================  ================================================================================================

The thresholds separate what the runs show (docs/validation.md): a run locked into chatter at
the motor level (paper-tracking-1, every instance at 800 Hz) has the voltage at 12 V in 100 % of its last 5 s
with 450 sign changes per second on 1.25 ms rows; the standstill limit cycle of docs/analysis.md 2.4
(paper-regulation-2 at 1 kHz) oscillates at 5.1 Hz with at most 0.54 V (4.5 % of the limit, RMS 3 %): no row
at the limit, 10 sign changes per second. A first rule (50 % of the rows at the limit instead of the RMS) called
settled the dynamic level's paper-tracking-1 at 625 Hz (every instance), whose torque changes sign at every
row for the whole run at an RMS of 80 % of tau_max, 35 % of the rows at it; it was replaced before any verdict
of that level was known (``late_limit_share`` is still recorded). At the kinematic level a smooth command has almost no reversal of its
increments beyond the band (0 in paper-tracking-2 at 100 Hz and paper-regulation-2 at 25-40 Hz, every instance
at that rate); paper-tracking-1 with Jacobi coupling at 30 Hz ends with v_d, omega_d oscillating with a period
of 6 steps (+-0.1 m/s steps, 31 % reversals) while its errors stay inside the bounds: chatter-locked; runs
that go to NaN alternate with 39-63 %. The rows must resolve the actuation's steps (the study records a row every
step of the instance that computes it, or every few steps when that is faster than 1 kHz).
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from ..sweep.metrics import ERRORS, Metric, RunView

__all__ = ["OUTCOMES", "OUTCOME_COLUMNS", "OutcomeSettings", "LIMITED", "COMMANDS", "POSE", "METRIC", "late_ratio",
           "limit_chatter", "alternation_share", "classify_outcome", "decide", "is_locked", "reclassify",
           "actuation_limits", "outcome_of_run"]

OUTCOMES = ("diverged", "chatter-locked", "settled")
"""The classes, in the order of the rules."""
OUTCOME_COLUMNS = ("outcome", "late_bound_ratio", "late_limit_share", "late_rms_ratio", "late_sign_hz",
                   "late_alternation")
"""The ``runs.csv`` columns of the ``outcome`` metric (`classify_outcome`)."""
LIMITED = ((("drive.u_L_applied", "drive.u_R_applied"), "drive", "u_max"),
           (("dynamic.tau_L", "dynamic.tau_R"), "dynamic", "tau_max"))
"""Limited actuation, first found: the voltage the drive applies (motor level), else the dynamic controller's
torque (dynamic level); each with the instance and parameter of its limit."""
COMMANDS = ("kinematic.v_d", "kinematic.omega_d")
"""The kinematic level's commands (no actuation limit): checked for step-to-step alternation."""
POSE = ("plant.X", "plant.Y", "plant.theta")
"""The plant's outputs the kinematic commands are computed from (`alternation_share`'s ``fed_back``)."""


@dataclass(frozen=True)
class OutcomeSettings:
    """Thresholds of `classify_outcome` (see the module docstring)."""

    factor: float = 10.0
    tail: float = 5.0
    at_limit: float = 0.98
    rms_share: float = 0.5
    min_sign_hz: float = 50.0
    alternation_share: float = 0.25
    alternation_band: float = 1e-3


def late_ratio(frame: pd.DataFrame, settle_time: float, bounds: Mapping[str, float]) -> float:
    """The largest of max |X~| / X_err, max |Y~| / Y_err, max |theta~| / theta_err after `settle_time`.

    Returns
    -------
    float
        inf if a recorded error is not finite (anywhere in the run) or no row is after `settle_time`; NaN if
        the frame records none of the errors.
    """
    present = [(key, col) for key, col in ERRORS if col in frame.columns and key in bounds]
    if not present:
        return math.nan
    late = frame["time"].to_numpy() > settle_time
    worst = 0.0
    for key, col in present:
        values = frame[col].to_numpy(dtype=float)
        if not np.all(np.isfinite(values)) or not late.any():
            return math.inf
        worst = max(worst, float(np.max(np.abs(values[late]))) / bounds[key])
    return worst


def _tail(frame: pd.DataFrame, tail: float) -> pd.DataFrame:
    t = frame["time"].to_numpy()
    return frame[t >= t[-1] - tail] if len(t) else frame


def limit_chatter(frame: pd.DataFrame, columns: tuple[str, ...], limit: float, tail: float,
                  at_limit: float) -> tuple[float, float, float]:
    """Share of the last `tail` seconds' rows at the limit, the RMS there over the limit, and sign changes per
    second there (wheel means).

    Parameters
    ----------
    frame : DataFrame
    columns : tuple of str
        The two wheels' signals (e.g. ``drive.u_L_applied``, ``drive.u_R_applied``).
    limit : float
        The actuator limit (u_max [V] or tau_max [N m]); a row is at it where |signal| >= `at_limit` * limit.
    tail : float
        [s] the window at the end of the run.
    at_limit : float
        Fraction of the limit that counts as at it.

    Returns
    -------
    (float, float, float)
        (share of rows in [0, 1], RMS / limit, sign changes per second); NaNs for fewer than two rows in the
        window.
    """
    late = _tail(frame, tail)
    if len(late) < 2:
        return math.nan, math.nan, math.nan
    span = float(late["time"].iloc[-1] - late["time"].iloc[0])
    shares, rms, rates = [], [], []
    for col in columns:
        x = late[col].to_numpy(dtype=float)
        shares.append(float(np.mean(np.abs(x) >= at_limit * limit)))
        rms.append(float(np.sqrt(np.mean(x ** 2))) / limit)
        s = np.sign(x)
        s = s[s != 0]
        rates.append((np.count_nonzero(s[1:] != s[:-1]) if s.size > 1 else 0) / span)
    return float(np.mean(shares)), float(np.mean(rms)), float(np.mean(rates))


def alternation_share(frame: pd.DataFrame, columns: tuple[str, ...], tail: float, band: float,
                      fed_back: tuple[str, ...] = ()) -> float:
    """Share of row steps in the last `tail` seconds where a command's increment reverses (step-to-step
    alternation), among the steps whose increment exceeds `band`; the larger of the `columns`' shares.

    `fed_back`: the signals the commands are computed from (the plant's pose). Only the rows where one of
    them changed count: a plant held for k of the controller's steps makes the commands a sawtooth (they
    follow the controller's own time for k steps, then jump with the plant's new pose) that reverses in
    2 of every k steps without any feedback oscillation (docs/validation.md); sampled where the plant
    stepped, the commands are what the loop responds to. A plant as fast as the controller changes its
    pose at every row: the share is then the same as without `fed_back`.

    Returns
    -------
    float
        In [0, 1]; 0 if no increment exceeds the band (a smooth or constant command).
    """
    late = _tail(frame, tail)
    present = [c for c in fed_back if c in late.columns]
    if present and len(late) > 1:
        pose = late[present].to_numpy(dtype=float)
        moved = np.concatenate([[True], np.any(pose[1:] != pose[:-1], axis=1)])
        late = late[moved]
    best = 0.0
    for col in columns:
        d = np.diff(late[col].to_numpy(dtype=float))
        big = np.abs(d) > band
        pairs = big[1:] & big[:-1]
        if pairs.any():
            best = max(best, float(np.mean((d[1:] * d[:-1] < 0)[pairs])))
    return best


def classify_outcome(frame: pd.DataFrame, *, completed: bool, settle_time: float, bounds: Mapping[str, float],
                     limits: Mapping[str, float] | None = None,
                     settings: OutcomeSettings = OutcomeSettings()) -> dict[str, Any]:
    """Class one run (the module docstring's rules) and the numbers the class rests on.

    Parameters
    ----------
    frame : DataFrame
        The run's recorded rows.
    completed : bool
        Whether the run reached its stop time (status ``ok``).
    settle_time : float
        [s] the scenario's settling time.
    bounds : mapping
        The scenario's paper bounds ``X_err``, ``Y_err`` [m], ``theta_err`` [rad].
    limits : mapping, optional
        ``"instance.parameter"`` -> limit (`actuation_limits`), e.g. ``{"drive.u_max": 12.0}``.
    settings : OutcomeSettings

    Returns
    -------
    dict
        Keyed by `OUTCOME_COLUMNS`: ``outcome``, ``late_bound_ratio`` (`late_ratio`), ``late_limit_share``,
        ``late_rms_ratio`` and ``late_sign_hz`` (`limit_chatter`; NaN at the kinematic level), ``late_alternation``
        (`alternation_share`; NaN above the kinematic level); the chatter numbers are given for every class
        (for a failed run, over its last recorded seconds).
    """
    limits = limits or {}
    if not len(frame):
        return dict(outcome="diverged", late_bound_ratio=math.inf, late_limit_share=math.nan,
                    late_rms_ratio=math.nan, late_sign_hz=math.nan, late_alternation=math.nan)
    out: dict[str, Any] = dict(outcome="", late_bound_ratio=late_ratio(frame, settle_time, bounds),
                               late_limit_share=math.nan, late_rms_ratio=math.nan, late_sign_hz=math.nan,
                               late_alternation=math.nan)
    group = next(((cols, f"{inst}.{param}") for cols, inst, param in LIMITED if all(c in frame for c in cols)), None)
    if group is not None:
        cols, key = group
        if key in limits:
            share, rms, rate = limit_chatter(frame, cols, limits[key], settings.tail, settings.at_limit)
            out.update(late_limit_share=share, late_rms_ratio=rms, late_sign_hz=rate)
    elif all(c in frame for c in COMMANDS):
        alt = alternation_share(frame, COMMANDS, settings.tail, settings.alternation_band, POSE)
        out["late_alternation"] = alt
    locked = is_locked(out["late_rms_ratio"], out["late_sign_hz"], out["late_alternation"], settings)
    out["outcome"] = decide(completed, out["late_bound_ratio"], locked, settings)
    return out


def is_locked(rms_ratio: float, sign_hz: float, alternation: float,
              settings: OutcomeSettings = OutcomeSettings()) -> bool:
    """Whether the actuation is locked into chatter, from the numbers `classify_outcome` records: the commands'
    `alternation_share` where it is known (the kinematic level), else the limited actuation's RMS over its limit
    and sign changes per second (`limit_chatter`); NaN numbers (no limit known, too few rows) are not locked."""
    if math.isfinite(alternation):
        return alternation >= settings.alternation_share
    return rms_ratio >= settings.rms_share and sign_hz >= settings.min_sign_hz


def decide(completed: bool, ratio: float, locked: bool, settings: OutcomeSettings = OutcomeSettings()) -> str:
    """The class from what it rests on: the run completed, its `late_ratio`, whether the actuation is locked."""
    if not completed or not ratio <= settings.factor:
        return "diverged"          # a failed run, a non-finite error, or a late error > factor x bound
    return "chatter-locked" if locked else "settled"


def actuation_limits(system: Any) -> dict[str, float]:
    """The actuator limits of a resolved system: ``{"drive.u_max": V, "dynamic.tau_max": N m}`` for the
    instances present, from the parameter overrides, else the FMU's start value (`LIMITED`)."""
    import fmpy
    out: dict[str, float] = {}
    for _, inst_name, param in LIMITED:
        inst = next((i for i in system.instances if i.name == inst_name), None)
        if inst is None:
            continue
        if param in inst.parameters:
            out[f"{inst_name}.{param}"] = float(inst.parameters[param])
            continue
        md = fmpy.read_model_description(str(inst.fmu), validate=False)
        var = next((v for v in md.modelVariables if v.name == param), None)
        if var is not None and var.start is not None:
            out[f"{inst_name}.{param}"] = float(var.start)
    return out


def reclassify(rows: pd.DataFrame, bounds: Mapping[str, Mapping[str, float]],
               settings: OutcomeSettings = OutcomeSettings()) -> pd.DataFrame:
    """A study's ``runs.csv`` rows classed again with other bounds, from the numbers the rows keep (no rerun).

    ``late_bound_ratio`` is the largest of late_X_err / X_err, late_Y_err / Y_err, late_theta_err / theta_err
    (the maxima after the settle time the rows record, as `late_ratio`); whether the actuation is locked is read
    from ``late_rms_ratio`` and ``late_sign_hz`` (limited levels) or ``late_alternation`` (kinematic level) with
    `settings`, as `classify_outcome`; the class is `decide`'s. A change of how the chatter numbers themselves
    are computed needs the runs again.

    Parameters
    ----------
    rows : DataFrame
        ``runs.csv`` (strings or numbers) with ``run_id``, ``status``, the late errors and the outcome columns.
    bounds : mapping
        run_id -> ``{"X_err": m, "Y_err": m, "theta_err": rad}`` (the sidecar's per-run ``bounds``).

    Returns
    -------
    DataFrame
        A copy with ``late_bound_ratio`` and ``outcome`` replaced where the run's bounds are known.
    """
    out = rows.copy()

    def num(row, col) -> float:
        try:
            return float(row.get(col, math.nan))
        except (TypeError, ValueError):
            return math.nan

    for i, row in out.iterrows():
        b = bounds.get(str(row.get("run_id", "")))
        if not b or str(row.get("outcome", "")) not in OUTCOMES:
            continue
        ratios = [num(row, f"late_{key}") / float(b[key]) for key in ("X_err", "Y_err", "theta_err") if key in b]
        ratio = max(ratios) if ratios and all(math.isfinite(r) for r in ratios) else math.inf
        locked = is_locked(num(row, "late_rms_ratio"), num(row, "late_sign_hz"), num(row, "late_alternation"), settings)
        out.at[i, "late_bound_ratio"] = repr(ratio) if isinstance(rows.at[i, "late_bound_ratio"], str) else ratio
        out.at[i, "outcome"] = decide(str(row.get("status", "")) == "ok", ratio, locked, settings)
    return out


def outcome_of_run(view: RunView) -> dict[str, Any]:
    """The ``outcome`` metric of a finished run (`classify_outcome` with the system's `actuation_limits`)."""
    return classify_outcome(view.frame, completed=view.completed, settle_time=view.settle_time,
                            bounds=view.bounds or {}, limits=actuation_limits(view.system))


METRIC = Metric(OUTCOME_COLUMNS, of_run=outcome_of_run, needs_bounds=True)
"""The sweep's ``outcome`` metric: on the worker, from the run's frame and system; needs ``bounds``."""
