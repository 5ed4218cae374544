"""The rate check judged against runs: the studies that validate it, apart from the user's sweep.

`outcome` classes how a run ended (diverged / chatter-locked / settled), `ratecheck` is the one door to the
rate check (the verdict of a resolved run, the slowest stable rates, the quasi-steady test), `rate_grid`
writes the grid study around the predicted boundaries, `holdout_draw` draws a held-out study from a seed,
`predictions` writes the verdicts of a study down before its runs, and `confusion` judges a finished study
(the matrix of verdicts against outcomes, the misses). The studies and their records (predictions written
before the runs, the outcomes they were judged against) are data of the repository, ``results/validation/``
(`VALIDATION_DIR`), not of the installed package; they run as any study: ``ssmr-cosim sweep
results/validation/<name>.toml``.

`METRICS` are the two metrics this package adds to a sweep, by name: ``outcome`` (on the worker, from the run)
and ``verdict`` (on the client, from the resolved run); ``ssmr-cosim sweep`` hooks them in
(`orchestration.sweep.metrics.Metric`).
"""
from __future__ import annotations

from pathlib import Path

from ..components import PROJECT_ROOT, SOURCE_CHECKOUT
from ..engine.errors import ConfigError
from ..sweep.metrics import Metric
from . import outcome, ratecheck

__all__ = ["VALIDATION_DIR", "METRICS", "study_path", "list_studies"]

VALIDATION_DIR = (PROJECT_ROOT if SOURCE_CHECKOUT else Path.cwd()) / "results" / "validation"
"""The validation studies and their records: ``results/validation/`` of the checkout (of the current folder
for an installed copy, which ships none)."""
METRICS: dict[str, Metric] = {"outcome": outcome.METRIC, "verdict": ratecheck.METRIC}
"""The sweep metrics of the validation, by the name a study's ``[metrics] names`` gives them."""


def list_studies() -> list[str]:
    """Names of the validation studies in `VALIDATION_DIR`."""
    return sorted(p.stem for p in VALIDATION_DIR.glob("*.toml"))


def study_path(study: str | Path) -> Path:
    """A study file: `study` if it is one, else ``VALIDATION_DIR/<study>.toml``.

    Raises
    ------
    ConfigError
        If neither exists (naming the validation studies there are).
    """
    path = Path(study)
    if path.is_file():
        return path
    named = VALIDATION_DIR / f"{study}.toml"
    if named.is_file():
        return named
    raise ConfigError(f"no study {str(study)!r}: neither a file nor one of the validation studies in "
                      f"{VALIDATION_DIR} ({', '.join(list_studies()) or 'none'})")
