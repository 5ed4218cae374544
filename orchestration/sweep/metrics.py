"""The metrics of a sweep run: the built-ins, pure functions of a result frame (no FMUs, no files), and the
`Metric` hook through which a client adds its own.

Each built-in reads the signals it needs by their recorded names (``kinematic.X_err``, ``drive.i_L``, ...);
a signal the run's level does not record gives NaN. The ``[metrics]`` table of a study chooses them:

===================  ============================================================================  ===========
metric (``names``)   columns of ``runs.csv``                                                      unit
===================  ============================================================================  ===========
``late_error``       ``late_X_err``, ``late_Y_err``, ``late_theta_err``: max |X~|, |Y~|, |theta~|   m, m, rad
                     after ``settle_time``; with ``bounds`` also ``meets_bounds``
``failure_time``     ``t_fail``: time of an FMU failure / NaN, else of divergence (||(X~, Y~)||     s
                     first above ``divergence``), else empty
``peaks``            ``peak_tau``, ``peak_u``, ``peak_i``: max |tau|, |u|, |i| over both wheels    N m, V, A
``reversals``        ``reversals``: direction reversals of the linear velocity (the paper's          count
                     "changes in the direction of movement"; a dead band of ``reversal_band``)
``chatter``          ``chatter_hz``: sign changes per second of the voltage (motor level) or         1/s
                     torque (dynamic level), mean of the two wheels, on the recorded rows
``energy``           ``energy_J``: electrical energy sum over both motors of the integral of u i dt   J
===================  ============================================================================  ===========

A client adds metrics by name: `load_study(path, metrics={"name": Metric(...)})`; a study then asks for them
in ``names`` as for a built-in (never by default). A `Metric` is computed either on the worker from the run
(``of_run``, given a `RunView`) or on the client from the resolved run alone (``of_resolved``: in study order
while the runs run, never from their results; a kept row that lacks it gets it on ``--resume``). The sweep
knows no metric beyond the built-ins: ``ssmr-cosim sweep`` hooks in ``outcome`` and ``verdict``
(`orchestration.validation.METRICS`).

``[metrics]`` keys: ``names`` (default: the built-ins), ``settle_time`` (default: the scenario's paper settling
time, else half the stop time), ``bounds`` (``"paper"``: the scenario's ``[paper]`` X_err, Y_err, theta_err;
``"reachable"``: those with X_err and theta_err raised to delta_d(settle time), `reachable_bounds`; or a
table of them; default none), ``divergence`` (m, default 5), ``reversal_band`` (m/s, default 1e-3).
The signals are the recorded rows (``output_interval``), so chatter faster than half the output rate and the
energy between rows are seen only as far as the rows show them.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from ..engine.errors import ConfigError

__all__ = ["METRICS", "ERRORS", "Metric", "RunView", "MetricSettings", "metric_settings", "metric_columns",
           "client_columns", "late_errors", "failure_time", "peak_abs", "direction_reversals",
           "sign_changes_per_second", "electrical_energy", "reachable_bounds", "compute_metrics", "TORQUE",
           "VOLTAGE", "CURRENT", "VELOCITY"]

METRICS = ("late_error", "failure_time", "peaks", "reversals", "chatter", "energy")
"""The built-in metrics (the default set), in column order."""
ERRORS = (("X_err", "kinematic.X_err"), ("Y_err", "kinematic.Y_err"), ("theta_err", "kinematic.theta_err"))
"""The tracking errors X~, Y~, theta~ of (63): (bound key, column)."""
TORQUE = (("drive.tau_L", "drive.tau_R"), ("dynamic.tau_L", "dynamic.tau_R"))
"""Applied wheel torques: the drive's at the motor level, else the dynamic controller's (first found)."""
VOLTAGE = (("drive.u_L_applied", "drive.u_R_applied"), ("motor.u_L", "motor.u_R"))
"""Armature voltages: the one the drive applies, else the motor controller's command (first found)."""
CURRENT = (("drive.i_L", "drive.i_R"),)
VELOCITY = ("plant.v_x", "kinematic.v_d")
"""Linear velocity: the plant's, else (kinematic level) the commanded one the kinematic plant follows."""
_BOUND_KEYS = tuple(key for key, _ in ERRORS)
_COLUMNS = {"late_error": ("late_X_err", "late_Y_err", "late_theta_err"), "failure_time": ("t_fail",),
            "peaks": ("peak_tau", "peak_u", "peak_i"), "reversals": ("reversals",), "chatter": ("chatter_hz",),
            "energy": ("energy_J",)}


@dataclass(frozen=True)
class RunView:
    """What a worker-side metric (`Metric.of_run`) sees of one finished run.

    Parameters
    ----------
    frame : DataFrame
        The recorded rows (those before a failure for a failed run).
    system : System
        The resolved run, with the FMU paths of the worker.
    completed : bool
        Whether the run reached its stop time.
    settle_time : float
        The settle time resolved for this run [s].
    bounds : mapping, optional
        The resolved bounds (X_err, Y_err, theta_err).
    """

    frame: pd.DataFrame
    system: Any
    completed: bool
    settle_time: float
    bounds: Mapping[str, float] | None = None


@dataclass(frozen=True)
class Metric:
    """A metric a client adds to a sweep under a name (`metric_settings`, `load_study`).

    Parameters
    ----------
    columns : tuple of str
        The ``runs.csv`` columns it fills, in order (an absent key is an empty cell).
    of_run : callable, optional
        ``(RunView) -> mapping``: computed on the worker after the run. A module-level function (it is
        pickled to the workers by reference).
    of_resolved : callable, optional
        ``(ResolvedRun) -> mapping``: computed on the client from the resolved run alone. Exactly one of
        `of_run` and `of_resolved`.
    needs_bounds : bool
        A study that asks for it must give ``bounds``.
    """

    columns: tuple[str, ...]
    of_run: Callable[[RunView], Mapping[str, Any]] | None = None
    of_resolved: Callable[[Any], Mapping[str, Any]] | None = None
    needs_bounds: bool = False

    def __post_init__(self) -> None:
        if (self.of_run is None) == (self.of_resolved is None):
            raise ValueError("a Metric is computed either on the worker (of_run) or on the client (of_resolved)")


@dataclass(frozen=True)
class MetricSettings:
    """The ``[metrics]`` table of a study (see the module docstring)."""

    names: tuple[str, ...] = METRICS
    settle_time: float | None = None
    bounds: str | Mapping[str, float] | None = None
    divergence: float = 5.0
    reversal_band: float = 1e-3
    raw: Mapping[str, Any] = field(default_factory=dict)
    added: Mapping[str, Metric] = field(default_factory=dict)
    """The client's metrics the study asks for, by name (`Metric`)."""


def _positive(table: Mapping[str, Any], key: str, where: str, default: float | None) -> float | None:
    if key not in table:
        return default
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
        raise ConfigError(f"{where} [metrics]: {key} must be a number >= 0, got {value!r}")
    return float(value)


def metric_settings(table: Mapping[str, Any], where: str = "study",
                    metrics: Mapping[str, Metric] | None = None) -> MetricSettings:
    """Validate a ``[metrics]`` table; `metrics`: the client's metrics the study may ask for by name.

    Raises
    ------
    ConfigError
        For an unknown key or metric name, a negative or non-numeric setting, or bad bounds.
    """
    metrics = dict(metrics or {})
    allowed = ("names", "settle_time", "bounds", "divergence", "reversal_band")
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise ConfigError(f"{where} [metrics]: unknown key(s) {', '.join(unknown)}; valid: {', '.join(allowed)}")
    names = table.get("names", list(METRICS))
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise ConfigError(f"{where} [metrics]: names must be a non-empty list of metric names, got {names!r}")
    known = METRICS + tuple(m for m in metrics if m not in METRICS)
    bad = [n for n in names if n not in known]
    if bad:
        raise ConfigError(f"{where} [metrics]: unknown metric(s) {', '.join(bad)}; known here: {', '.join(known)}")
    bounds = table.get("bounds")
    if isinstance(bounds, Mapping):
        wrong = sorted(set(bounds) - set(_BOUND_KEYS))
        if wrong or not bounds:
            raise ConfigError(f"{where} [metrics]: bounds takes {', '.join(_BOUND_KEYS)} (m, m, rad), got "
                              f"{', '.join(sorted(bounds)) or 'none'}")
        bounds = {k: _positive(bounds, k, where, None) for k in bounds}
    elif bounds is not None and bounds not in ("paper", "reachable"):
        raise ConfigError(f"{where} [metrics]: bounds must be \"paper\" (the scenario's [paper] bounds), "
                          f"\"reachable\" (those, X~ and theta~ raised to delta_d at the settle time) or a "
                          f"table {{X_err = 1e-3, Y_err = 0.5e-3, theta_err = 0.01}}, got {bounds!r}")
    needy = [n for n in names if n in metrics and metrics[n].needs_bounds]
    if needy and bounds is None:
        raise ConfigError(f"{where} [metrics]: the {', '.join(needy)} metric needs bounds (\"paper\", "
                          "\"reachable\" or a table)")
    return MetricSettings(names=tuple(n for n in known if n in names),
                          settle_time=_positive(table, "settle_time", where, None), bounds=bounds,
                          divergence=_positive(table, "divergence", where, 5.0),
                          reversal_band=_positive(table, "reversal_band", where, 1e-3), raw=dict(table),
                          added={n: metrics[n] for n in known if n in names and n in metrics})


def metric_columns(settings: MetricSettings) -> tuple[str, ...]:
    """The ``runs.csv`` columns of the chosen metrics, in order."""
    cols: list[str] = []
    for name in settings.names:
        cols.extend(settings.added[name].columns if name in settings.added else _COLUMNS[name])
        if name == "late_error" and settings.bounds is not None:
            cols.append("meets_bounds")
    return tuple(cols)


def client_columns(settings: MetricSettings) -> tuple[str, ...]:
    """The columns the client computes (`Metric.of_resolved`), in order."""
    return tuple(c for m in settings.added.values() if m.of_resolved is not None for c in m.columns)


def _first_present(frame: pd.DataFrame, candidates) -> tuple[str, ...] | None:
    for group in candidates:
        if all(c in frame.columns for c in group):
            return group
    return None


def late_errors(frame: pd.DataFrame, settle_time: float) -> dict[str, float]:
    """Max |X~|, |Y~|, |theta~| over the rows with t > `settle_time` (the paper's section 4 measure).

    Returns
    -------
    dict
        ``{"X_err": m, "Y_err": m, "theta_err": rad}``; NaN where the signal is not recorded or no row is late.
    """
    late = frame[frame["time"] > settle_time]
    return {key: float(late[col].abs().max()) if col in late.columns and len(late) else math.nan
            for key, col in ERRORS}


def failure_time(frame: pd.DataFrame, completed: bool, failed_at: float | None, divergence: float) -> float:
    """When the run failed or diverged [s]; NaN if it did neither.

    Parameters
    ----------
    frame : DataFrame
        The recorded rows.
    completed : bool
        Whether the run reached its stop time.
    failed_at : float, optional
        The time of the failing call (`StepFailed.time`); if None, a failed run's last recorded time.
    divergence : float
        ||(X~, Y~)|| [m] above which a run counts as diverged.
    """
    if not completed:
        if failed_at is not None and math.isfinite(failed_at):
            return float(failed_at)
        return float(frame["time"].iloc[-1]) if len(frame) else math.nan
    if "kinematic.X_err" in frame.columns and "kinematic.Y_err" in frame.columns:
        norm = np.hypot(frame["kinematic.X_err"].to_numpy(), frame["kinematic.Y_err"].to_numpy())
        above = np.flatnonzero(~(norm <= divergence))    # NaN counts as diverged
        if above.size:
            return float(frame["time"].iloc[above[0]])
    return math.nan


def peak_abs(frame: pd.DataFrame, candidates) -> float:
    """Max |signal| over the first group of `candidates` the frame records (e.g. `TORQUE`); NaN if none."""
    group = _first_present(frame, candidates)
    if group is None or not len(frame):
        return math.nan
    return float(np.nanmax(np.abs(frame[list(group)].to_numpy())))


def direction_reversals(velocity: np.ndarray, band: float) -> int:
    """Number of reversals of the direction of motion: sign changes of `velocity` outside a dead band.

    A reversal is counted when the velocity, having been above +`band`, next goes below -`band` (or the other
    way round); samples inside the band keep the last direction, so noise around standstill is not counted.
    """
    v = np.asarray(velocity, dtype=float)
    signs = np.where(v > band, 1, np.where(v < -band, -1, 0))
    signs = signs[signs != 0]
    return int(np.count_nonzero(signs[1:] != signs[:-1])) if signs.size > 1 else 0


def sign_changes_per_second(frame: pd.DataFrame, candidates) -> float:
    """Sign changes per second of the first recorded group of `candidates`, averaged over its signals.

    Exact zeros are skipped (a signal at 0 has no sign). The duration is the frame's time span.
    """
    group = _first_present(frame, candidates)
    if group is None or len(frame) < 2:
        return math.nan
    span = float(frame["time"].iloc[-1] - frame["time"].iloc[0])
    counts = []
    for col in group:
        s = np.sign(frame[col].to_numpy())
        s = s[s != 0]
        counts.append(np.count_nonzero(s[1:] != s[:-1]) if s.size > 1 else 0)
    return float(np.mean(counts)) / span


def electrical_energy(frame: pd.DataFrame) -> float:
    """Electrical energy into both motors [J]: the trapezoidal integral of u_L i_L + u_R i_R over the rows.

    Uses the voltage the drive applies (`VOLTAGE`) and the armature currents (`CURRENT`); NaN below the motor
    level. The recorded rows are samples of held and continuous signals, so this is the energy of the rows.
    """
    volts, amps = _first_present(frame, VOLTAGE), _first_present(frame, CURRENT)
    if volts is None or amps is None or len(frame) < 2:
        return math.nan
    power = sum(frame[u].to_numpy() * frame[i].to_numpy() for u, i in zip(volts, amps))
    t = frame["time"].to_numpy()
    return float(np.sum(0.5 * (power[1:] + power[:-1]) * np.diff(t)))


def reachable_bounds(bounds: Mapping[str, float], delta_settle: float) -> dict[str, float]:
    """The paper's bounds raised to what the controller can reach (``bounds = "reachable"``): (105) ends the
    errors on the oscillator's circle ||(theta~, X~)|| = delta_d, so after the settle time |X~| and |theta~| can
    be as large as delta_d(settle time) (102) whatever the rate. paper-regulation-1 gives X_err = 1 mm with
    delta_d(25 s) = 11.1 mm: every run of it ends with X~ between 0.2 and 11.1 mm depending on the oscillator's
    phase (docs/paper-results.md). Y_err is kept as given.

    Parameters
    ----------
    bounds : mapping
        ``X_err``, ``Y_err`` [m], ``theta_err`` [rad].
    delta_settle : float
        delta_d at the settle time (``1`` in units of m for X~ and rad for theta~, as the paper's z).
    """
    out = dict(bounds)
    for key in ("X_err", "theta_err"):
        if key in out:
            out[key] = max(float(out[key]), float(delta_settle))
    return out


def compute_metrics(frame: pd.DataFrame, settings: MetricSettings, *, settle_time: float, completed: bool,
                    failed_at: float | None = None, bounds: Mapping[str, float] | None = None,
                    system: Any = None) -> dict[str, Any]:
    """The chosen metrics of one run computed on the worker, keyed by their ``runs.csv`` columns
    (`metric_columns`): the built-ins and the client's `Metric.of_run`.

    Parameters
    ----------
    frame : DataFrame
        The run's recorded rows (those before a failure for a failed run).
    settings : MetricSettings
    settle_time : float
        The settle time resolved for this run [s].
    completed : bool
        Whether the run reached its stop time (a run that did not never meets bounds).
    failed_at : float, optional
        The failure's time (`failure_time`).
    bounds : mapping, optional
        The resolved bounds (X_err, Y_err, theta_err), if the study asks for ``meets_bounds``.
    system : System, optional
        The resolved run, for the client's metrics (`RunView.system`).

    The client's `Metric.of_resolved` columns are not computed here (the engine computes them on the client).
    """
    out: dict[str, Any] = {}
    for name in settings.names:
        if name in settings.added:
            metric = settings.added[name]
            if metric.of_run is not None:
                out.update(metric.of_run(RunView(frame, system, completed, settle_time, bounds)))
        elif name == "late_error":
            late = late_errors(frame, settle_time)
            out.update({f"late_{k}": v for k, v in late.items()})
            if settings.bounds is not None:
                out["meets_bounds"] = bool(completed and bounds and all(
                    late[k] < b for k, b in bounds.items()))
        elif name == "failure_time":
            out["t_fail"] = failure_time(frame, completed, failed_at, settings.divergence)
        elif name == "peaks":
            out.update(peak_tau=peak_abs(frame, TORQUE), peak_u=peak_abs(frame, VOLTAGE),
                       peak_i=peak_abs(frame, CURRENT))
        elif name == "reversals":
            col = next((c for c in VELOCITY if c in frame.columns), None)
            out["reversals"] = direction_reversals(frame[col].to_numpy(), settings.reversal_band) if col else math.nan
        elif name == "chatter":
            out["chatter_hz"] = sign_changes_per_second(frame, VOLTAGE if _first_present(frame, VOLTAGE) else TORQUE)
        elif name == "energy":
            out["energy_J"] = electrical_energy(frame)
    return out
