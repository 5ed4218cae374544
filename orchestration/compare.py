"""Compare simulation results stored as CSV: csv-compare tube and FMI cross-check band.

Both methods take a reference and an actual result, each a table with a ``time`` column
and one column per signal (our own results: ``time``, then ``<instance>.<variable>``;
fmpy's ``write_csv`` output: a quoted ``"time"`` first column).

Tube (Modelica csv-compare, the default)
    With ``dx = tol * (t_end - t_start)`` of the reference and
    ``dy = tol * max(max(y_ref) - min(y_ref), |min(y_ref)|, nominal)``, ``nominal = 1e-3``,
    a rectangle of half-width ``dx`` and half-height ``dy`` is swept along the reference
    (linear between samples, as csv-compare's rectangle algorithm joins the corners). The
    tube boundaries at time ``t`` are ``min``/``max`` of the reference over
    ``[t - dx, t + dx]`` minus/plus ``dy``. Every sample of the actual signal must lie inside.
Band (FMI cross-check)
    The reference, resampled onto the actual time grid, is widened by a moving min/max
    over ``[t - w, t + w]`` with ``w = tol * (t_end - t_start)`` (the tube half-width; fmpy
    uses a 21-sample filter on 1000 points, ``w`` about 1 % of the range, that is
    ``tol = 0.01``) and by ``0.1 * (max(y_ref) - min(y_ref))`` (``0.1 * |y_ref|`` for a
    constant, ``0.5`` for zero). A signal fails if more than 10 % of its samples lie outside.

In both methods the actual result must cover the reference's time span to within the
half-width ``dx`` (or ``w``); otherwise every signal fails. Equal consecutive time stamps
(events) are kept as left and right limits.
"""

from __future__ import annotations

import csv
import logging
import math
import sys
import warnings
import zlib
from collections.abc import Sequence
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from typing import Literal

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from orchestration.engine.errors import EXIT_FAILED, EXIT_OK, EXIT_USAGE, ConfigError

__all__ = [
    "BAND_FRACTION",
    "BAND_HEIGHT",
    "DEFAULT_NOMINAL",
    "DEFAULT_TOL",
    "CompareError",
    "ComparisonReport",
    "SignalComparison",
    "band_bounds",
    "compare_files",
    "compare_frames",
    "plot_difference",
    "read_csv_result",
    "run_compare_command",
    "tube_bounds",
    "tube_size",
]

logger = logging.getLogger(__name__)

Method = Literal["tube", "band"]
METHODS: tuple[str, ...] = ("tube", "band")

DEFAULT_TOL = 0.002
"""Relative tube size, csv-compare's default ``--tolerance``."""
DEFAULT_NOMINAL = 1e-3
"""Smallest base of the tube height, csv-compare's default nominal value."""
BAND_HEIGHT = 0.1
"""Half-height of the FMI cross-check band, relative to the reference range."""
BAND_FRACTION = 0.1
"""Largest fraction of samples allowed outside the FMI cross-check band."""

_MAX_PLOTTED = 8


class CompareError(ConfigError):
    """Invalid comparison input: unreadable or malformed CSV, or mismatched signals."""


@dataclass(frozen=True)
class SignalComparison:
    """Result of comparing one signal.

    Attributes
    ----------
    name : str
        Signal (column) name.
    passed : bool
        True if the signal lies within tolerance.
    max_deviation : float
        Largest distance of a sample outside the tube or band, 0 if all samples are inside.
    time_of_max : float
        Time of the worst sample: the one farthest outside, or, if all are inside, the one
        closest to the boundary.
    fraction_outside : float
        Fraction of the compared samples outside the tube or band, in [0, 1].
    reason : str
        Why the signal failed, or a remark on a pass; empty if there is nothing to say.
    """

    name: str
    passed: bool
    max_deviation: float
    time_of_max: float
    fraction_outside: float
    reason: str = ""


@dataclass(frozen=True)
class ComparisonReport:
    """Per-signal results of one comparison.

    Attributes
    ----------
    method : str
        ``"tube"`` or ``"band"``.
    tol : float
        Relative tolerance used.
    signals : tuple of SignalComparison
        One entry per compared signal, in reference column order.
    reference, actual : str
        Names of the compared results (file paths, or "reference" and "actual").
    """

    method: str
    tol: float
    signals: tuple[SignalComparison, ...]
    reference: str = "reference"
    actual: str = "actual"

    @property
    def passed(self) -> bool:
        """True if there is at least one signal and every signal passed."""
        return bool(self.signals) and all(s.passed for s in self.signals)

    @property
    def failed(self) -> tuple[SignalComparison, ...]:
        """The signals that did not pass."""
        return tuple(s for s in self.signals if not s.passed)

    def to_frame(self) -> pd.DataFrame:
        """Return the per-signal results as a table.

        Returns
        -------
        pandas.DataFrame
            Columns ``name, passed, max_deviation, time_of_max, fraction_outside, reason``.
        """
        columns = ["name", "passed", "max_deviation", "time_of_max", "fraction_outside", "reason"]
        rows = [
            (s.name, s.passed, s.max_deviation, s.time_of_max, s.fraction_outside, s.reason)
            for s in self.signals
        ]
        return pd.DataFrame(rows, columns=columns)

    def to_text(self) -> str:
        """Return a readable table of the results, with a summary line.

        Returns
        -------
        str
            Several lines, without a trailing newline.
        """
        title = {"tube": "tube (csv-compare)", "band": "band (FMI cross-check)"}
        header = ("signal", "result", "max deviation", "time of max", "outside", "note")
        rows = [
            (
                s.name,
                "pass" if s.passed else "FAIL",
                f"{s.max_deviation:.4g}",
                f"{s.time_of_max:.6g}",
                f"{100.0 * s.fraction_outside:.1f} %",
                s.reason,
            )
            for s in self.signals
        ]
        widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
        right = (False, False, True, True, True, False)

        def line(cells: Sequence[str]) -> str:
            parts = [c.rjust(w) if r else c.ljust(w) for c, w, r in zip(cells, widths, right)]
            return "  ".join(parts).rstrip()

        n_failed = len(self.failed)
        if self.passed:
            summary = f"PASSED: all {len(self.signals)} signals within tolerance"
        else:
            summary = f"FAILED: {n_failed} of {len(self.signals)} signals outside tolerance"
        lines = [
            f"{title.get(self.method, self.method)} comparison, tol = {self.tol:g}",
            f"  reference: {self.reference}",
            f"  actual:    {self.actual}",
            line(header),
            line(["-" * w for w in widths]),
            *(line(r) for r in rows),
            summary,
        ]
        return "\n".join(lines)


# --------------------------------------------------------------------------------------
# Reading and validation
# --------------------------------------------------------------------------------------

_TRUE_FALSE = {"true": 1.0, "false": 0.0}


def read_csv_result(path: str | PathLike[str]) -> pd.DataFrame:
    """Read and validate a result CSV file.

    Parameters
    ----------
    path : str or path-like
        CSV file (gzipped when the name ends in .gz) with a header line naming a ``time``
        column (any case, quoted or not) and one numeric column per signal.

    Returns
    -------
    pandas.DataFrame
        Float columns, ``time`` first; the other columns in file order.

    Raises
    ------
    CompareError
        If the file cannot be read, is empty, has no data rows, no or several ``time``
        columns, duplicate column names, non-numeric or non-finite values, or a
        decreasing time column.
    """
    source = str(path)
    try:
        with _open_text(path) as file:
            first = file.readline()
    except (OSError, EOFError, zlib.error) as exc:
        raise CompareError(f"cannot read {source}: {getattr(exc, 'strerror', None) or exc}") from exc
    except UnicodeDecodeError as exc:
        raise CompareError(f"{source} is not a UTF-8 text file: {exc.reason}") from exc
    if not first.strip():
        raise CompareError(
            f"{source} is empty: expected a header line with a 'time' column, then data rows"
        )
    names = [n.strip() for n in next(csv.reader([first], skipinitialspace=True))]
    if "" in names:
        raise CompareError(
            f"{source}: column {names.index('') + 1} of the header has no name; "
            "every column needs a name"
        )
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise CompareError(f"{source}: duplicate column names {_quote(duplicates)}; names must be unique")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", pd.errors.ParserWarning)  # ragged first row
            frame = pd.read_csv(path, encoding="utf-8-sig", skipinitialspace=True, header=0, index_col=False,
                                compression="infer")
    except pd.errors.EmptyDataError as exc:
        raise CompareError(f"{source} is empty: expected a header line and data rows") from exc
    except pd.errors.ParserWarning as exc:
        raise CompareError(f"{source}: {_ragged_row(path, len(names))}") from exc
    except (pd.errors.ParserError, ValueError) as exc:
        message = " ".join(str(exc).split())
        raise CompareError(f"{source} is not a well-formed CSV file: {message}") from exc
    except (EOFError, OSError, zlib.error) as exc:  # a truncated or corrupt .gz shows only past its header
        message = " ".join(str(exc).split())
        raise CompareError(f"cannot read {source}: corrupt or truncated file ({message})") from exc
    frame.columns = names
    return _validate_frame(frame, source)


def _open_text(path: str | PathLike[str]):
    """Open a CSV as text; a name ending in .gz is read through gzip."""
    if str(path).endswith(".gz"):
        import gzip
        return gzip.open(path, "rt", encoding="utf-8-sig", newline="")
    return open(path, encoding="utf-8-sig", newline="")


def _ragged_row(path: str | PathLike[str], n_names: int) -> str:
    """Describe the first line whose field count differs from the header's."""
    with _open_text(path) as file:
        for number, row in enumerate(csv.reader(file), start=1):
            if row and len(row) != n_names:
                return f"line {number} has {len(row)} fields but the header names {n_names} columns"
    return f"the data rows do not match the {n_names} header columns"


def _validate_frame(frame: pd.DataFrame, source: str) -> pd.DataFrame:
    """Return a float copy of ``frame`` with ``time`` first, or raise CompareError."""
    if not isinstance(frame, pd.DataFrame):
        raise CompareError(f"{source}: expected a pandas DataFrame, got {type(frame).__name__}")
    names = [str(c).strip() for c in frame.columns]
    time_names = [n for n in names if n.lower() == "time"]
    if not time_names:
        shown = _quote(names[:5]) + (" ..." if len(names) > 5 else "")
        raise CompareError(
            f"{source} has no 'time' column (columns: {shown or 'none'}); "
            "the time column must be named 'time'"
        )
    if len(time_names) > 1:
        raise CompareError(f"{source} has several time columns {_quote(time_names)}; expected one 'time'")
    if len(frame) == 0:
        raise CompareError(f"{source} has no data rows: expected at least one row after the header")
    frame = frame.copy()
    frame.columns = ["time" if n == time_names[0] else n for n in names]
    columns = {name: _numeric_column(frame[name], name, source) for name in frame.columns}
    time = columns["time"]
    steps = np.diff(time)
    if np.any(steps < 0):
        k = int(np.argmax(steps < 0)) + 1
        raise CompareError(
            f"{source}: time decreases from {time[k - 1]:g} to {time[k]:g} at data row {k + 1}; "
            "time must be non-decreasing (equal consecutive times mark an event)"
        )
    ordered = ["time", *(n for n in frame.columns if n != "time")]
    return pd.DataFrame({n: columns[n] for n in ordered})


def _numeric_column(column: pd.Series, name: str, source: str) -> NDArray[np.float64]:
    """Convert one column to finite floats, naming the first bad row on failure."""
    if pd.api.types.is_bool_dtype(column.dtype):
        values = column.to_numpy(dtype=np.float64)
    elif pd.api.types.is_numeric_dtype(column.dtype):
        values = column.to_numpy(dtype=np.float64, na_value=np.nan)
    else:
        text = column.astype("string").str.strip()
        lowered = text.str.lower()
        converted = pd.to_numeric(text, errors="coerce")
        converted = converted.where(~lowered.isin(list(_TRUE_FALSE)), lowered.map(_TRUE_FALSE))
        spelled_nan = text.isna() | lowered.isin(["", "nan", "-nan", "+nan", "na", "n/a", "null"])
        bad = converted.isna() & ~spelled_nan
        if bad.any():
            k = int(np.argmax(bad.to_numpy()))
            raise CompareError(
                f"{source}: column '{name}' has non-numeric value {str(text.iloc[k])!r} "
                f"at data row {k + 1}; expected a number"
            )
        values = converted.to_numpy(dtype=np.float64, na_value=np.nan)
    finite = np.isfinite(values)
    if not finite.all():
        k = int(np.argmin(finite))
        kind = "NaN or missing value" if np.isnan(values[k]) else f"infinite value {values[k]}"
        raise CompareError(
            f"{source}: column '{name}' has a {kind} at data row {k + 1}; "
            "every value must be a finite number"
        )
    return values


def _quote(names: Sequence[str]) -> str:
    return ", ".join(f"'{n}'" for n in names)


# --------------------------------------------------------------------------------------
# Tube and band geometry
# --------------------------------------------------------------------------------------


def _interp(
    t: NDArray[np.float64], y: NDArray[np.float64], x: NDArray[np.float64], side: str = "right"
) -> NDArray[np.float64]:
    """Interpolate the polyline (t, y) linearly at x, clamped to its ends.

    At a repeated time stamp ``side="right"`` gives the last sample there (right limit)
    and ``side="left"`` the first one (left limit), so events never divide by zero.
    """
    x = np.asarray(x, dtype=np.float64)
    n = t.size
    if n == 1:
        return np.full(x.shape, y[0])
    if side == "right":
        j = np.searchsorted(t, x, side="right") - 1  # last sample with t[j] <= x
        i = np.clip(j, 0, n - 2)  # segment i, i + 1 with t[i] < t[i + 1] unless clamped
    else:
        j = np.searchsorted(t, x, side="left")  # first sample with t[j] >= x
        i = np.clip(j - 1, 0, n - 2)
    t0, t1, y0, y1 = t[i], t[i + 1], y[i], y[i + 1]
    dt = np.where(t1 > t0, t1 - t0, 1.0)
    w = np.clip((x - t0) / dt, 0.0, 1.0)
    out = y0 + w * (y1 - y0)
    if side == "right":  # clamp; at a repeated end time take its last sample
        return np.where(x < t[0], y[0], np.where(x >= t[-1], y[-1], out))
    return np.where(x <= t[0], y[0], np.where(x > t[-1], y[-1], out))


def _window_extrema(
    y: NDArray[np.float64], lo: NDArray[np.intp], hi: NDArray[np.intp]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return min and max of ``y[lo:hi]`` per window (``+inf``/``-inf`` if empty).

    Uses a sparse table: O(n log L) for the largest window length L.
    """
    length = hi - lo
    wmin = np.full(lo.shape, np.inf)
    wmax = np.full(lo.shape, -np.inf)
    valid = length > 0
    if not valid.any():
        return wmin, wmax
    level = np.zeros(lo.shape, dtype=int)
    level[valid] = np.frexp(length[valid].astype(np.float64))[1] - 1  # floor(log2(length))
    mins, maxs = [y], [y]
    for k in range(1, int(level.max()) + 1):
        step = 1 << (k - 1)
        mins.append(np.minimum(mins[-1][:-step], mins[-1][step:]))
        maxs.append(np.maximum(maxs[-1][:-step], maxs[-1][step:]))
    for k in np.unique(level[valid]):
        sel = valid & (level == k)
        a, b = lo[sel], hi[sel] - (1 << int(k))
        wmin[sel] = np.minimum(mins[k][a], mins[k][b])
        wmax[sel] = np.maximum(maxs[k][a], maxs[k][b])
    return wmin, wmax


def _envelope(
    t_ref: NDArray[np.float64],
    y_ref: NDArray[np.float64],
    timepts: NDArray[np.float64],
    half_width: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Min and max of the reference polyline over ``[t - half_width, t + half_width]``.

    The window is clipped to the reference's time span. The extrema of a polyline over an
    interval are at its ends (interpolated) or at a sample inside, so this is exact.
    """
    a = np.clip(timepts - half_width, t_ref[0], t_ref[-1])
    b = np.clip(timepts + half_width, t_ref[0], t_ref[-1])
    ya, yb = _interp(t_ref, y_ref, a), _interp(t_ref, y_ref, b)
    lo = np.searchsorted(t_ref, a, side="left")
    hi = np.searchsorted(t_ref, b, side="right")
    wmin, wmax = _window_extrema(y_ref, lo, hi)
    return np.minimum(np.minimum(ya, yb), wmin), np.maximum(np.maximum(ya, yb), wmax)


def tube_size(
    t_ref: NDArray[np.float64], y_ref: NDArray[np.float64], tol: float, nominal: float = DEFAULT_NOMINAL
) -> tuple[float, float]:
    """Return the half-width and half-height of csv-compare's rectangles.

    Parameters
    ----------
    t_ref, y_ref : NDArray
        Reference time and values.
    tol : float
        Relative tolerance (csv-compare ``--tolerance``).
    nominal : float
        Smallest base of the height, so that a near-zero signal gets a non-zero tube.

    Returns
    -------
    tuple of float
        ``dx = tol * (t_end - t_start)`` and
        ``dy = tol * max(max(y_ref) - min(y_ref), |min(y_ref)|, nominal)``.
    """
    dx = tol * float(t_ref[-1] - t_ref[0])
    base_y = max(float(np.ptp(y_ref)), abs(float(np.min(y_ref))), nominal)
    return dx, tol * base_y


def tube_bounds(
    t_ref: NDArray[np.float64], y_ref: NDArray[np.float64], timepts: NDArray[np.float64], tol: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return the lower and upper csv-compare tube boundaries at ``timepts``.

    Parameters
    ----------
    t_ref, y_ref : NDArray
        Reference time (non-decreasing) and values.
    timepts : NDArray
        Times at which to evaluate the boundaries.
    tol : float
        Relative tolerance.

    Returns
    -------
    tuple of NDArray
        ``min(y_ref over [t - dx, t + dx]) - dy`` and ``max(...) + dy``, see `tube_size`.
    """
    dx, dy = tube_size(t_ref, y_ref, tol)
    lower, upper = _envelope(t_ref, y_ref, np.asarray(timepts, dtype=np.float64), dx)
    return lower - dy, upper + dy


def _band_size(t_ref: NDArray[np.float64], y_ref: NDArray[np.float64], tol: float) -> tuple[float, float]:
    """Half-width and half-height of the FMI cross-check band."""
    width = tol * float(t_ref[-1] - t_ref[0])
    spread = float(np.ptp(y_ref))
    if spread > 0:
        height = BAND_HEIGHT * spread
    else:
        height = 0.5 if y_ref[0] == 0 else BAND_HEIGHT * abs(float(y_ref[0]))
    return width, height


def band_bounds(
    t_ref: NDArray[np.float64], y_ref: NDArray[np.float64], timepts: NDArray[np.float64], tol: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return the lower and upper FMI cross-check band at ``timepts``.

    Parameters
    ----------
    t_ref, y_ref : NDArray
        Reference time (non-decreasing) and values.
    timepts : NDArray
        Times at which to evaluate the band (the actual result's grid).
    tol : float
        Relative half-width of the moving min/max window: ``w = tol * (t_end - t_start)``.

    Returns
    -------
    tuple of NDArray
        ``min(y_ref over [t - w, t + w]) - h`` and ``max(...) + h`` with
        ``h = 0.1 * (max(y_ref) - min(y_ref))`` (``0.1 * |y_ref|`` if constant, 0.5 if zero).
    """
    width, height = _band_size(t_ref, y_ref, tol)
    lower, upper = _envelope(t_ref, y_ref, np.asarray(timepts, dtype=np.float64), width)
    return lower - height, upper + height


# --------------------------------------------------------------------------------------
# Comparison
# --------------------------------------------------------------------------------------


def _select_signals(
    reference: pd.DataFrame,
    actual: pd.DataFrame,
    signals: Sequence[str] | None,
    ref_name: str,
    act_name: str,
) -> list[str]:
    ref_cols = [c for c in reference.columns if c != "time"]
    act_cols = [c for c in actual.columns if c != "time"]
    if signals is not None:
        if isinstance(signals, str) or not all(isinstance(s, str) for s in signals):
            raise CompareError(f"signals must be a sequence of column names, got {signals!r}")
        wanted = list(dict.fromkeys(s.strip() for s in signals))
        if not wanted:
            raise CompareError("signals is empty: name at least one signal, or pass None to compare all")
        if "time" in wanted:
            raise CompareError("'time' is the independent variable, not a signal: remove it from signals")
        problems = []
        for name, cols in ((ref_name, ref_cols), (act_name, act_cols)):
            missing = [s for s in wanted if s not in cols]
            if missing:
                problems.append(f"{_quote(missing)} not in {name}")
        if problems:
            available = _quote([c for c in ref_cols if c in act_cols][:10])
            raise CompareError(
                f"requested signals missing: {'; '.join(problems)} (signals in both: {available or 'none'})"
            )
        return wanted
    common = [c for c in ref_cols if c in act_cols]
    if not common:
        raise CompareError(
            f"no common signal: {ref_name} has {_quote(ref_cols) or 'only time'}, "
            f"{act_name} has {_quote(act_cols) or 'only time'}"
        )
    only_ref = [c for c in ref_cols if c not in act_cols]
    only_act = [c for c in act_cols if c not in ref_cols]
    if only_ref or only_act:
        parts = []
        if only_ref:
            parts.append(f"only in {ref_name}: {_quote(only_ref)}")
        if only_act:
            parts.append(f"only in {act_name}: {_quote(only_act)}")
        raise CompareError(
            f"signals differ between the files ({'; '.join(parts)}); "
            "pass --signals (signals=...) to compare a subset"
        )
    return common


def _check_time_ranges(t_ref: NDArray, t_act: NDArray, ref_name: str, act_name: str) -> None:
    start, stop = max(t_ref[0], t_act[0]), min(t_ref[-1], t_act[-1])
    spans = (t_ref[-1] - t_ref[0], t_act[-1] - t_act[0])
    if stop < start or (stop == start and max(spans) > 0):
        raise CompareError(
            f"time ranges do not overlap: {ref_name} covers [{t_ref[0]:g}, {t_ref[-1]:g}], "
            f"{act_name} covers [{t_act[0]:g}, {t_act[-1]:g}]; compare results of the same experiment"
        )


def _span_mismatch(t_ref: NDArray, t_act: NDArray, half_width: float, act_name: str) -> str:
    """Describe how the actual time span misses the reference's, or return ''."""
    slack = half_width + 1e-12 * max(abs(t_ref[0]), abs(t_ref[-1]), 1.0)
    problems = []
    if t_act[0] > t_ref[0] + slack:
        problems.append(f"starts at {t_act[0]:g}, after the reference start {t_ref[0]:g}")
    if t_act[0] < t_ref[0] - slack:
        problems.append(f"starts at {t_act[0]:g}, before the reference start {t_ref[0]:g}")
    if t_act[-1] < t_ref[-1] - slack:
        problems.append(f"ends at {t_act[-1]:g}, before the reference end {t_ref[-1]:g}")
    if t_act[-1] > t_ref[-1] + slack:
        problems.append(f"ends at {t_act[-1]:g}, after the reference end {t_ref[-1]:g}")
    if not problems:
        return ""
    return f"time span mismatch: {act_name} {' and '.join(problems)} (allowed ±{half_width:g})"


def _compare_signal(
    name: str,
    t_ref: NDArray[np.float64],
    y_ref: NDArray[np.float64],
    t_act: NDArray[np.float64],
    y_act: NDArray[np.float64],
    half_width: float,
    half_height: float,
    max_fraction: float,
    span_problem: str,
    shape: str,
) -> SignalComparison:
    """Check the actual samples against the envelope of the reference."""
    slack = 1e-12 * max(abs(t_ref[0]), abs(t_ref[-1]), 1.0)
    inside_span = (t_act >= t_ref[0] - half_width - slack) & (t_act <= t_ref[-1] + half_width + slack)
    t, y = t_act[inside_span], y_act[inside_span]
    if t.size == 0:
        reason = f"no sample inside the reference span; {span_problem}"
        return SignalComparison(name, False, math.nan, math.nan, 1.0, reason)
    lower, upper = _envelope(t_ref, y_ref, t, half_width)
    excess = np.maximum(y - (upper + half_height), (lower - half_height) - y)
    outside = excess > 0
    n_out = int(outside.sum())
    fraction = n_out / t.size
    worst = int(np.argmax(excess))
    passed = fraction <= max_fraction and not span_problem
    size = f"dx {half_width:.3g}, dy {half_height:.3g}"
    if span_problem:
        reason = span_problem
    elif n_out and not passed:
        reason = f"{n_out} of {t.size} samples outside the {shape} ({size})"
    elif n_out:
        reason = f"{n_out} of {t.size} samples outside the {shape}, at most {max_fraction:.0%} allowed"
    else:
        reason = ""
    return SignalComparison(
        name=name,
        passed=bool(passed),
        max_deviation=max(float(excess[worst]), 0.0),
        time_of_max=float(t[worst]),
        fraction_outside=float(fraction),
        reason=reason,
    )


def _validate_tol(tol: float) -> float:
    try:
        value = float(tol)
    except (TypeError, ValueError) as exc:
        raise CompareError(f"tol must be a number in (0, 1), got {tol!r}") from exc
    if not 0.0 < value < 1.0:
        raise CompareError(f"tol must be in (0, 1), got {tol!r} (csv-compare's default is {DEFAULT_TOL})")
    return value


def _compare(
    reference: pd.DataFrame,
    actual: pd.DataFrame,
    method: str,
    signals: Sequence[str] | None,
    tol: float,
    ref_name: str,
    act_name: str,
) -> ComparisonReport:
    if method not in METHODS:
        raise CompareError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    tol = _validate_tol(tol)
    reference = _validate_frame(reference, ref_name)
    actual = _validate_frame(actual, act_name)
    names = _select_signals(reference, actual, signals, ref_name, act_name)
    t_ref, t_act = reference["time"].to_numpy(), actual["time"].to_numpy()
    _check_time_ranges(t_ref, t_act, ref_name, act_name)
    results = []
    for name in names:
        y_ref, y_act = reference[name].to_numpy(), actual[name].to_numpy()
        if method == "tube":
            width, height = tube_size(t_ref, y_ref, tol)
            max_fraction, shape = 0.0, "tube"
        else:
            width, height = _band_size(t_ref, y_ref, tol)
            max_fraction, shape = BAND_FRACTION, "band"
        span_problem = _span_mismatch(t_ref, t_act, width, act_name)
        results.append(
            _compare_signal(name, t_ref, y_ref, t_act, y_act, width, height, max_fraction, span_problem, shape)
        )
    logger.debug("compared %d signals of %s with %s (%s)", len(results), act_name, ref_name, method)
    return ComparisonReport(method=method, tol=tol, signals=tuple(results), reference=ref_name, actual=act_name)


def compare_frames(
    reference: pd.DataFrame,
    actual: pd.DataFrame,
    *,
    method: Method = "tube",
    signals: Sequence[str] | None = None,
    tol: float = DEFAULT_TOL,
) -> ComparisonReport:
    """Compare an actual result with a reference result, signal by signal.

    Parameters
    ----------
    reference, actual : pandas.DataFrame
        Results with a ``time`` column (non-decreasing; equal times mark events) and one
        finite numeric column per signal. The time grids may differ.
    method : {"tube", "band"}
        ``"tube"``: csv-compare tube, any sample outside fails. ``"band"``: FMI
        cross-check band, more than 10 % of samples outside fails.
    signals : sequence of str, optional
        Signals to compare; each must be in both results. By default all signals, which
        must then be the same in both results.
    tol : float
        Relative tolerance in (0, 1): tube size, and band window half-width, as a fraction
        of the reference ranges.

    Returns
    -------
    ComparisonReport
        One `SignalComparison` per signal, in reference column order.

    Raises
    ------
    CompareError
        If a result is malformed, the signals do not match, the time ranges do not
        overlap, or `method` or `tol` is invalid.
    """
    return _compare(reference, actual, method, signals, tol, "reference", "actual")


def compare_files(
    reference_csv: str | PathLike[str],
    actual_csv: str | PathLike[str],
    *,
    method: Method = "tube",
    signals: Sequence[str] | None = None,
    tol: float = DEFAULT_TOL,
    plot: str | PathLike[str] | None = None,
) -> ComparisonReport:
    """Compare two result CSV files, optionally plotting the differences.

    Parameters
    ----------
    reference_csv, actual_csv : str or path-like
        Result files, see `read_csv_result`.
    method, signals, tol
        See `compare_frames`.
    plot : str or path-like, optional
        PNG file to write with `plot_difference`.

    Returns
    -------
    ComparisonReport
        Per-signal results; `reference` and `actual` hold the file paths.

    Raises
    ------
    CompareError
        If a file is unreadable or malformed, or the comparison input is invalid.
    """
    ref_name, act_name = str(reference_csv), str(actual_csv)
    reference = read_csv_result(reference_csv)
    actual = read_csv_result(actual_csv)
    report = _compare(reference, actual, method, signals, tol, ref_name, act_name)
    if plot is not None:
        plot_difference(reference, actual, report, plot)
    return report


# --------------------------------------------------------------------------------------
# Plot
# --------------------------------------------------------------------------------------


def plot_difference(
    reference: pd.DataFrame, actual: pd.DataFrame, report: ComparisonReport, path: str | PathLike[str]
) -> Path:
    """Plot reference, actual, tube or band, and the difference, for up to 8 signals.

    The failing signals are plotted, or all signals if none fails, at most 8. Each signal
    gets one row: left, both curves and the tube or band; right, actual minus reference
    (interpolated onto the actual grid) with the tube or band around the reference.

    Parameters
    ----------
    reference, actual : pandas.DataFrame
        The compared results.
    report : ComparisonReport
        The comparison's result (gives method, tol and signals).
    path : str or path-like
        PNG file to write; parent folders are created.

    Returns
    -------
    Path
        The written file.

    Raises
    ------
    CompareError
        If the results lack a reported signal or the file cannot be written.
    """
    from .plots import new_figure, save_figure

    path = Path(path)
    reference = _validate_frame(reference, report.reference)
    actual = _validate_frame(actual, report.actual)
    chosen = list(report.failed or report.signals)
    total = len(chosen)
    chosen = chosen[:_MAX_PLOTTED]
    if not chosen:
        raise CompareError("report has no signals to plot")
    bounds = tube_bounds if report.method == "tube" else band_bounds
    label = "tube" if report.method == "tube" else "band"
    t_ref, t_act = reference["time"].to_numpy(), actual["time"].to_numpy()
    fig, axes = new_figure(len(chosen), 2, size=(12, 2.8 * len(chosen) + 0.8))
    for row, result in zip(axes, chosen):
        name = result.name
        if name not in reference.columns or name not in actual.columns:
            raise CompareError(f"signal '{name}' of the report is missing in the results to plot")
        y_ref, y_act = reference[name].to_numpy(), actual[name].to_numpy()
        t_env = np.union1d(t_act, t_ref)
        lower, upper = bounds(t_ref, y_ref, t_env, report.tol)
        status = "pass" if result.passed else "FAIL"
        ax = row[0]
        ax.fill_between(t_env, lower, upper, color="tab:green", alpha=0.25, lw=0, label=label)
        ax.plot(t_ref, y_ref, color="tab:blue", lw=1.2, label="reference")
        ax.plot(t_act, y_act, color="tab:orange", lw=1.0, ls="--", label="actual")
        low_a, up_a = bounds(t_ref, y_ref, t_act, report.tol)
        out = (y_act < low_a) | (y_act > up_a)
        if out.any():
            ax.plot(t_act[out], y_act[out], ".", color="tab:red", ms=3, label=f"outside {label}")
        ax.set_title(f"{name}: {status}", loc="left", fontsize=10)
        ax.set_xlabel("time")
        ax.legend(fontsize=8, loc="best")
        ax.grid(alpha=0.3)
        first = np.concatenate(([True], np.diff(t_act) > 0))
        y_at = np.where(first, _interp(t_ref, y_ref, t_act, "left"), _interp(t_ref, y_ref, t_act, "right"))
        ax = row[1]
        ax.fill_between(
            t_act, low_a - y_at, up_a - y_at, color="tab:green", alpha=0.25, lw=0, label=f"{label} - reference"
        )
        ax.plot(t_act, y_act - y_at, color="tab:red", lw=1.0, label="actual - reference")
        if not result.passed and math.isfinite(result.time_of_max):
            k = int(np.argmin(np.abs(t_act - result.time_of_max)))
            ax.plot(t_act[k], y_act[k] - y_at[k], "kx", ms=8, label=f"worst, t = {result.time_of_max:.4g}")
        ax.set_title(
            f"difference: max outside {result.max_deviation:.3g}, {100 * result.fraction_outside:.1f} % outside",
            loc="left",
            fontsize=10,
        )
        ax.set_xlabel("time")
        ax.legend(fontsize=8, loc="best")
        ax.grid(alpha=0.3)
    what = "failing" if report.failed else "all"
    shown = f"{len(chosen)} of {total} {what} signals" if total > len(chosen) else f"{what} signals"
    title = f"{report.method} comparison, tol = {report.tol:g}: {report.actual} vs {report.reference} ({shown})"
    fig.suptitle(title, fontsize=11)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        save_figure(fig, path, dpi=100)
    except OSError as exc:
        raise CompareError(f"cannot write plot {path}: {exc.strerror or exc}") from exc
    return path


# --------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------


def run_compare_command(
    reference: str | PathLike[str],
    actual: str | PathLike[str],
    *,
    method: Method = "tube",
    signals: Sequence[str] | None = None,
    tol: float = DEFAULT_TOL,
    plot: str | PathLike[str] | None = None,
) -> int:
    """Compare two result files as ``ssmr-cosim compare`` does, print the report and return the exit code.

    Parameters
    ----------
    reference, actual, method, signals, tol, plot
        See `compare_files`.

    Returns
    -------
    int
        `errors.EXIT_OK` if every signal passes, `errors.EXIT_FAILED` if any fails, `errors.EXIT_USAGE` on
        invalid input (one line ``error: ...`` on stderr).
    """
    try:
        report = compare_files(reference, actual, method=method, signals=signals, tol=tol, plot=plot)
    except CompareError as exc:
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return EXIT_USAGE
    print(report.to_text())
    if plot is not None:
        print(f"plot written to {plot}")
    return EXIT_OK if report.passed else EXIT_FAILED
