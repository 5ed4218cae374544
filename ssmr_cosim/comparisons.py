"""Compare one result with another, signal by signal: a tube (csv-compare) or a band (FMI cross-check)."""
from __future__ import annotations

from collections.abc import Sequence
from os import PathLike
from pathlib import Path
from typing import Union

import pandas as pd

from orchestration.compare import (DEFAULT_TOL, ComparisonReport, compare_files, compare_frames, plot_difference,
                                   read_csv_result)
from orchestration.results import check_outputs

from .runs import RunResult

__all__ = ["compare", "ComparisonReport"]

Result = Union[str, PathLike, pd.DataFrame, RunResult]
"""A result CSV, a frame with a ``time`` column, or a `RunResult`."""


def _load(result: Result, name: str) -> tuple[pd.DataFrame, str]:
    """The frame of a result and the name the report gives it."""
    if isinstance(result, (str, PathLike)):
        return read_csv_result(result), str(result)
    if isinstance(result, RunResult):
        return result.frame, str(result.csv) if result.csv is not None else name
    return result, name


def compare(reference: Result, actual: Result, *, method: str = "tube", signals: Sequence[str] | None = None,
            tol: float = DEFAULT_TOL, plot: str | PathLike | None = None) -> ComparisonReport:
    """Compare `actual` with `reference`, per signal, as ``ssmr-cosim compare A B`` does.

    Parameters
    ----------
    reference, actual : path-like, pandas.DataFrame or RunResult
        Result CSVs (``time``, then one column per signal), frames of that shape, or runs.
    method : {"tube", "band"}
        ``tube``: csv-compare's tube around the reference, any sample outside fails; ``band``: the FMI
        cross-check band, more than 10 % of the samples outside fails.
    signals : sequence of str, optional
        The signals to compare (default: all, which must then match).
    tol : float
        Relative tolerance in (0, 1), of each reference signal's range.
    plot : path-like, optional
        A PNG of both curves, the tube or band and the differences.

    Returns
    -------
    orchestration.compare.ComparisonReport
        ``passed``, ``failed``, ``to_frame()`` (one row per signal), ``to_text()``.

    Raises
    ------
    orchestration.compare.CompareError
        A `ConfigError`: an unreadable or malformed result, signals that do not match, time ranges that do not
        overlap, a bad method or tolerance, a plot path that cannot be written or would overwrite an input.
    """
    files = [r for r in (reference, actual) if isinstance(r, (str, PathLike))]
    if plot is not None:
        check_outputs([("--plot", plot)], [Path(f) for f in files])
    if len(files) == 2:
        return compare_files(reference, actual, method=method, signals=signals, tol=tol, plot=plot)
    (ref, ref_name), (act, act_name) = _load(reference, "reference"), _load(actual, "actual")
    report = compare_frames(ref, act, method=method, signals=signals, tol=tol)
    report = ComparisonReport(report.method, report.tol, report.signals, ref_name, act_name)
    if plot is not None:
        plot_difference(ref, act, report, plot)
    return report
