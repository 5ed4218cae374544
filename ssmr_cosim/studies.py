"""Studies of many runs (a grid of parameters, rates, couplings, levels, scenarios) on Dask workers."""
from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from .extras import require_extra
from .runs import RESULTS

__all__ = ["sweep", "study", "sweep_folder"]


def study(source: Any):
    """A study: a shipped study's name (``"paper-fig11"``), a study ``.toml``, a mapping with the file's keys,
    or a parsed study (returned as it is).

    Raises
    ------
    ConfigError
        Without the ``[sweep]`` extra, or for a study file or mapping the sweep refuses (naming the key).
    """
    require_extra("sweep", "sweep")
    from orchestration.sweep.study import Study, load_study, parse_study
    from orchestration.validation import METRICS      # the validation's outcome and verdict metrics
    if isinstance(source, Study):
        return source
    if isinstance(source, Mapping):
        return parse_study(source, metrics=METRICS)
    return load_study(source, METRICS)


def sweep_folder(parsed) -> Path:
    """Where a study writes by default: ``results/sweeps/<study name>``."""
    return RESULTS / "sweeps" / parsed.name


def sweep(source: Any, out: str | Path | None = None, *, workers: int | None = None, scheduler: str | None = None,
          resume: bool = False, keep_runs: bool = False, progress: bool = False, plot: bool = True,
          quiet: bool = False, fmu_dir: str | Path | None = None, build: bool = True):
    """Run a study on a local Dask cluster (process workers) or an existing one, as ``ssmr-cosim sweep`` does.

    Parameters
    ----------
    source
        The study (see `study`).
    out : path-like, optional
        Output folder (default `sweep_folder`): ``runs.csv`` (a row and the metrics per run), ``runs.json``,
        the figures, and with `keep_runs` each run's CSV and sidecar under ``runs/``.
    workers : int, optional
        Process workers of the local cluster (default: the cores), one thread each.
    scheduler : str, optional
        ``tcp://host:port`` of an existing Dask scheduler instead of a local cluster.
    resume : bool
        Run only the runs missing from ``out/runs.csv``.
    keep_runs, progress, plot, quiet, fmu_dir, build
        Keep each run's files; a progress bar on stderr; the figures; Dask's logs silenced; the FMUs' folder and
        whether stale ones may be built.

    Returns
    -------
    orchestration.sweep.engine.SweepSummary
        ``csv`` (``runs.csv``), ``statuses`` (status -> rows), ``wall_seconds``, ``figures``, ``interrupted``.

    Raises
    ------
    ConfigError
        For a study the sweep refuses, an existing ``runs.csv`` without `resume`, `workers` with `scheduler`.
    """
    parsed = study(source)
    from orchestration.sweep.engine import run_sweep
    return run_sweep(parsed, Path(out) if out is not None else sweep_folder(parsed), workers=workers,
                     scheduler=scheduler, resume=resume, keep_runs=keep_runs, progress=progress, plot=plot,
                     quiet=quiet, fmu_dir=Path(fmu_dir) if fmu_dir is not None else None, build=build)
