"""Write down the rate check's verdict of every run of a study before any run is looked at.

``python -m orchestration.validation.predictions STUDY [--out FILE.csv]``

One row per run of the study in its order: the run's hash (`orchestration.sweep.engine.run_hash`, the key
``runs.csv`` has too), its scenario, level, coupling and label, and the whole-horizon verdict of the resolved run
(`ratecheck.predict`: predicted, growth, first time, reason), with the commit of the
check and the time written. The runs themselves are not started: the verdict depends on the resolved run only
(the co-simulated start of a limited level is the check's own short co-simulation). `confusion --predictions`
joins the file to a sweep's ``runs.csv`` by hash.
"""
from __future__ import annotations

import argparse
import csv
import subprocess
import sys
import time
from pathlib import Path
from typing import Sequence

from ..engine.errors import ConfigError
from ..sweep.engine import run_hash
from ..sweep.study import expand_study, load_study
from . import METRICS, ratecheck, study_path

__all__ = ["COLUMNS", "write_predictions", "main"]

COLUMNS = ("run_hash", "index", "scenario", "level", "coupling", "label", "predicted", "growth", "first_time",
           "kinds", "reason", "seconds", "check_commit", "written")


def _commit(own: Path | None = None) -> str:
    """The checkout's short commit, "+dirty" when orchestration/ or components/ differ from it (the file `own`,
    the predictions being written, aside: a resumed call would otherwise flag its own output)."""
    root = Path(__file__).resolve().parents[2]
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=10,
                             cwd=root)
        aside = [f":(exclude){own.resolve()}"] if own is not None and own.resolve().is_relative_to(root) else []
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "orchestration", "components", *aside],
                               capture_output=True, text=True, timeout=10, cwd=root).stdout.strip()
        return out.stdout.strip() + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def write_predictions(study: str | Path, out: str | Path, progress: bool = True) -> int:
    """The predictions file of a study (see the module docstring); returns the number of rows. Rows already in
    `out` (by hash) are kept, so an interrupted call goes on where it stopped."""
    from ..runspec import resolve_run

    runs = expand_study(load_study(study, METRICS))
    out = Path(out)
    done: dict[str, dict] = {}
    if out.exists():
        with out.open(newline="") as fh:
            done = {r["run_hash"]: r for r in csv.DictReader(fh)}
    commit = _commit(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    new = not out.exists()
    with out.open("a", newline="") as fh:
        w = csv.DictWriter(fh, COLUMNS)
        if new:
            w.writeheader()
        for n, run in enumerate(runs):
            resolved = resolve_run(run.source, run.options)
            key = run_hash(resolved.system)
            if key in done:
                continue
            t0 = time.perf_counter()
            v = ratecheck.predict(resolved)
            row = dict(run_hash=key, index=run.index, scenario=run.values.get("scenario", resolved.name),
                       level=resolved.level, coupling=run.values.get("coupling", resolved.system.scheme),
                       label=run.values.get("label", ""), predicted=v.predicted, growth=f"{v.growth:.6g}",
                       first_time=f"{v.first_time:.6g}", kinds=" ".join(v.kinds), reason=v.reason,
                       seconds=f"{time.perf_counter() - t0:.2f}", check_commit=commit,
                       written=time.strftime("%Y-%m-%dT%H:%M:%S"))
            w.writerow(row)
            fh.flush()
            if progress:
                print(f"[{n + 1}/{len(runs)}] {row['level']} {row['scenario']} {row['coupling']}: {v.status.value} "
                      f"(growth {v.growth:.3g}, {row['seconds']} s)", file=sys.stderr, flush=True)
    return len(runs)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m orchestration.validation.predictions STUDY``: write the verdicts; returns the exit code (2 for
    a bad study or file, named in one line; 130 when interrupted, the rows written kept)."""
    parser = argparse.ArgumentParser(prog="python -m orchestration.validation.predictions",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("study", help="a study file, or the name of a validation study (results/validation/)")
    parser.add_argument("--out", type=Path, default=None, help="the CSV (default: STUDY.predictions.csv beside it)")
    args = parser.parse_args(argv)
    try:
        from ..compiled import use_model_math
        use_model_math("auto")       # the check runs the model math: compiled if built
        path = study_path(args.study)
        n = write_predictions(path, args.out or path.with_suffix(".predictions.csv"))
    except (ConfigError, OSError) as exc:
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    print(f"{n} verdicts written")
    return 0


if __name__ == "__main__":
    sys.exit(main())
