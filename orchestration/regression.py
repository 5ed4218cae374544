"""Reference results of the shipped scenarios at every level, and their regeneration.

`ssmr-cosim reference` runs every shipped scenario at every level and writes, per run, only the
compared signals at 0.1 s into results/reference/<scenario>-<level>.csv.gz (plus a JSON sidecar);
tests/test_regression.py reruns them and compares with `compare.compare_frames` (tube, tol `REFERENCE_TOL`).
"""
from __future__ import annotations

import gzip
import shutil
from pathlib import Path

from .files import atomic_write
from .components import PROJECT_ROOT, SOURCE_CHECKOUT

__all__ = ["REFERENCE_DIR", "REFERENCE_SIGNALS", "REFERENCE_INTERVAL", "REFERENCE_TOL", "reference_path",
           "write_references"]

REFERENCE_DIR = (PROJECT_ROOT if SOURCE_CHECKOUT else Path.cwd()) / "results" / "reference"
REFERENCE_INTERVAL = 0.1
REFERENCE_TOL = 0.002
"""Half-width of the csv-compare tube around each reference signal (tests/test_regression.py)."""
REFERENCE_SIGNALS = ("plant.X", "plant.Y", "plant.theta", "kinematic.X_err", "kinematic.Y_err",
                     "kinematic.theta_err", "kinematic.z_d1", "kinematic.z_d2")


def reference_path(scenario: str, level: str, folder: Path | None = None) -> Path:
    """Where the reference of `scenario` at `level` lives."""
    return (folder or REFERENCE_DIR) / f"{scenario}-{level}.csv.gz"


def _gzip_into(plain: Path, target: Path, file) -> None:
    """Gzip `plain` into the open binary `file`, with `target`'s name in the gzip header (as gzip.open(target))."""
    with open(plain, "rb") as src, gzip.GzipFile(filename=str(target), mode="wb", compresslevel=9, fileobj=file) as dst:
        shutil.copyfileobj(src, dst)


def write_references(folder: Path | None = None, scenarios=None, levels=None, fmu_dir=None) -> list[Path]:
    """Run the scenarios at the levels and write the gzipped reference CSVs; return their paths."""
    from .engine.master import run_system
    from .results import write_result
    from .runspec import RunOptions, resolve_run
    from .scenarios import LEVELS, list_scenarios
    folder = Path(folder or REFERENCE_DIR)
    written = []
    for name in scenarios or list_scenarios():
        for level in levels or LEVELS:
            resolved = resolve_run(name, RunOptions(level=level, output_interval=REFERENCE_INTERVAL,
                                                    outputs=REFERENCE_SIGNALS, fmu_dir=fmu_dir))
            info = resolved.info
            result = run_system(resolved.system).check()
            plain = folder / f"{name}-{level}.csv"
            info["command"] = "ssmr-cosim reference"
            write_result(result, plain, info)
            target = reference_path(name, level, folder)
            atomic_write(target, lambda f: _gzip_into(plain, target, f), binary=True)
            plain.unlink()
            written.append(target)
    return written
