"""Analyze a run's loops before running it: margins, poles, Bode and Nyquist at operating points, the rate
check over the whole run and the slowest stable rates, written as a report with tables and figures."""
from __future__ import annotations

import contextlib
import io
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from orchestration.engine.errors import ConfigError
from orchestration.engine.master import DEFAULT_MAX_TICKS
from orchestration.runspec import ResolvedRun

from . import ratecheck
from .extras import require_extra
from .options import Assignments, Rates
from .ratecheck import Verdict
from .runs import inputs, resolve, with_call_timeout

__all__ = ["AnalysisResult", "analyze", "TABLES"]

TABLES = ("margins", "poles", "rates", "horizon")
"""The tables an analysis writes, ``<level>_<table>.csv`` (``horizon`` only with the whole-run check)."""


@dataclass(frozen=True)
class AnalysisResult:
    """Where an analysis was written, its tables and the rate check's verdict.

    Attributes
    ----------
    resolved : orchestration.runspec.ResolvedRun
    out_dir : pathlib.Path
    report : pathlib.Path
        ``<level>_report.md``: every table and figure with what it means.
    verdict : ratecheck.Verdict
        The whole-run verdict at the run's rates (the one `run` gives; `Status.NOT_CHECKED` with
        ``horizon=False`` when it was never computed).
    lines : tuple of str
        What ``ssmr-cosim analyze`` prints: the summary (with ``summary=True``), then where the files are.
    """

    resolved: ResolvedRun
    out_dir: Path
    report: Path
    verdict: Verdict
    lines: tuple[str, ...] = field(default=())

    def table(self, name: str) -> pd.DataFrame:
        """One of `TABLES` as written: ``margins`` (gain and phase margins, crossover and bandwidth per loop and
        point), ``poles`` (continuous and sampled closed-loop poles), ``rates`` (the slowest stable rates),
        ``horizon`` (the growth along the whole run)."""
        if name not in TABLES:
            raise ConfigError(f"table {name!r}: the tables are {', '.join(TABLES)}")
        path = self.out_dir / f"{self.resolved.level}_{name}.csv"
        if not path.is_file():
            raise ConfigError(f"table {name!r}: {path} was not written (the horizon table needs horizon=True)")
        return pd.read_csv(path)

    @property
    def figures(self) -> list[Path]:
        """The PNGs written (Bode, Nyquist, poles per point and loop; the whole-run growth)."""
        return sorted(self.out_dir.glob(f"{self.resolved.level}_*.png"))


def analyze(source: str | Path | ResolvedRun, *, at: Sequence[str] = ("auto",), out_dir: str | Path | None = None,
            plot: bool = True, rate_limits: bool = True, per_instance: bool = False, horizon: bool = True,
            summary: bool = True, level: str | None = None, set: Assignments = None, rates: Rates = None,
            stop_time: float | None = None, output_interval: float | None = None, scheme: str | None = None,
            fmu_dir: str | Path | None = None, build: bool = True,
            max_ticks: int | None = DEFAULT_MAX_TICKS, call_timeout: float | None = None) -> AnalysisResult:
    """Analyze a scenario (or a system file of the project's FMUs) as ``ssmr-cosim analyze`` does.

    Parameters
    ----------
    source, level, set, rates, stop_time, output_interval, scheme, fmu_dir, build, max_ticks
        What to analyze and its overrides, resolved as `run` resolves them.
    at : sequence of str
        Operating points: ``auto``, ``standstill[@T]``, ``straight:V[@T]``, ``turn:R[,V][@T]``,
        ``reference:T``, ``start``, ``csv:FILE@T``.
    out_dir : path-like, optional
        Output folder (default ``results/analysis/<name>``).
    call_timeout : float, optional
        Seconds one FMU call of the rate check's co-simulated starts may take (`run`'s `call_timeout`).
    plot : bool
        The Bode, Nyquist, pole-map and whole-run PNGs.
    rate_limits : bool
        Search the slowest common rate stable over the whole run.
    per_instance : bool
        Also each instance's slowest rate, the others at theirs (a search each).
    horizon : bool
        The whole-run rate check (the verdict `run` gives) and its slowest rates.
    summary : bool
        Put the summary lines (verdict, margins, slowest rates) into `AnalysisResult.lines`.

    Raises
    ------
    ConfigError
        Without the ``[analysis]`` extra; for anything `resolve` refuses, an operating point that cannot be
        parsed or computed, ``per_instance`` without ``horizon`` and ``rate_limits``, an output folder that
        cannot be written.
    """
    require_extra("analysis", "analyze")
    from orchestration.analysis import cli as acli
    from orchestration.engine.interrupts import stop_on_signal
    from orchestration.results import check_outputs
    resolved = resolve(source, level=level, set=set, rates=rates, stop_time=stop_time,
                       output_interval=output_interval, scheme=scheme, fmu_dir=fmu_dir, build=build,
                       max_ticks=max_ticks)
    resolved = with_call_timeout(resolved, call_timeout)      # for the rate check's co-simulated starts
    folder = Path(out_dir) if out_dir else acli.RESULTS_DIR / resolved.name
    check_outputs([("output", folder / f"{resolved.level}_report.md")], inputs(resolved))
    if per_instance and not (horizon and rate_limits):
        raise ConfigError("--per-instance searches the slowest rates over the whole horizon: drop "
                          + ("--no-horizon" if not horizon else "--no-rates") + ", or --per-instance")
    printed = io.StringIO()
    with stop_on_signal(), contextlib.redirect_stdout(printed):   # a signal inside a co-simulated start stops it all
        acli.run_analyze(resolved, at=list(at) or ["auto"], out_dir=Path(out_dir) if out_dir else None, plot=plot,
                         rate_limits=rate_limits, per_instance=per_instance, horizon=horizon, quiet=not summary)
    verdict = ratecheck.verdict_of(resolved) if horizon else ratecheck.not_checked("horizon=False")
    return AnalysisResult(resolved, folder, folder / f"{resolved.level}_report.md", verdict,
                          tuple(printed.getvalue().splitlines()))
