"""The rate check against the runs: the confusion matrix of a study with the ``verdict`` and ``outcome`` metrics.

``python -m orchestration.validation.confusion DIR/runs.csv`` prints, per level and in total, the 2 x 3 matrix
of the verdict before the run (predicted ``stable`` / ``unstable``, the ``verdict`` metric or a predictions file)
against its outcome (``diverged`` / ``chatter-locked`` / ``settled``, `orchestration.validation.outcome`), the
list of misses (predicted stable and diverged or locked; predicted unstable and settled) and whether the study
meets the acceptance bounds: no run predicted stable diverges or locks into chatter, at most
`MAX_UNSTABLE_SETTLED` (10 %) of the runs predicted unstable settle. Rows without a verdict (the check failed)
or without an outcome (a run that crashed or was not run) are counted apart. Markdown on stdout.
"""
from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from ..files import atomic_write
from .outcome import OUTCOMES, reclassify

__all__ = ["PREDICTIONS", "MAX_UNSTABLE_SETTLED", "Confusion", "confusion", "misses", "report", "reclassified",
           "with_predictions", "main"]

PREDICTIONS = ("stable", "unstable")
MAX_UNSTABLE_SETTLED = 0.10
"""The acceptance bound: at most this share of the runs predicted unstable may settle (a run predicted stable
may never diverge or lock)."""
_MISS = (("stable", "diverged"), ("stable", "chatter-locked"), ("unstable", "settled"))
_RUN_COLUMNS = ("scenario", "level", "coupling", "label", "status", "outcome", "predicted", "predicted_first_time",
                "predicted_mode", "predicted_growth", "late_bound_ratio", "late_limit_share", "late_rms_ratio", "late_sign_hz",
                "late_alternation", "t_fail", "predicted_reason")


@dataclass(frozen=True)
class Confusion:
    """The matrices and counts of one study (see `confusion`)."""

    matrices: dict[str, pd.DataFrame]
    unchecked: int
    unfinished: int

    @property
    def total(self) -> pd.DataFrame:
        """The matrix over every level."""
        return self.matrices["total"]

    @property
    def stable_diverged(self) -> int:
        """Runs predicted stable that diverged (accepted: none)."""
        return int(self.total.loc["stable", "diverged"])

    @property
    def stable_locked(self) -> int:
        """Runs predicted stable that locked into chatter (accepted: none)."""
        return int(self.total.loc["stable", "chatter-locked"])

    @property
    def unstable_settled_share(self) -> float:
        """Share of the runs predicted unstable that settled (accepted: at most `MAX_UNSTABLE_SETTLED`); NaN if
        there are none."""
        n = int(self.total.loc["unstable"].sum())
        return float(self.total.loc["unstable", "settled"]) / n if n else float("nan")

    @property
    def done(self) -> bool:
        """Whether this study meets the acceptance bounds: no run predicted stable diverges or locks, at most
        MAX_UNSTABLE_SETTLED of the runs predicted unstable settle."""
        share = self.unstable_settled_share
        return self.stable_diverged == 0 and self.stable_locked == 0 and not share > MAX_UNSTABLE_SETTLED


def _read(source: str | Path | pd.DataFrame) -> pd.DataFrame:
    if isinstance(source, pd.DataFrame):
        return source
    return pd.read_csv(source, dtype=str, keep_default_na=False)


def _classed(df: pd.DataFrame) -> pd.DataFrame:
    return df[df["predicted"].isin(PREDICTIONS) & df["outcome"].isin(OUTCOMES)]


def confusion(source: str | Path | pd.DataFrame) -> Confusion:
    """The 2 x 3 matrix (predicted x outcome), per level and ``total``, of a study's ``runs.csv``.

    Parameters
    ----------
    source : path or DataFrame
        ``runs.csv`` (read as strings) with the ``level``, ``predicted`` and ``outcome`` columns.
    """
    df = _read(source)
    missing = [c for c in ("level", "predicted", "outcome") if c not in df.columns]
    if missing:
        raise ValueError(f"runs.csv has no {', '.join(missing)} column(s): a study with a level axis and the "
                         "metrics \"outcome\" and \"verdict\" is needed")
    classed = _classed(df)
    out = {}
    for level in sorted(set(classed["level"])) + ["total"]:
        part = classed if level == "total" else classed[classed["level"] == level]
        out[level] = pd.crosstab(part["predicted"], part["outcome"]).reindex(
            index=list(PREDICTIONS), columns=list(OUTCOMES), fill_value=0)
    unfinished = int((~df["outcome"].isin(OUTCOMES)).sum())
    unchecked = int((df["outcome"].isin(OUTCOMES) & ~df["predicted"].isin(PREDICTIONS)).sum())
    return Confusion(out, unchecked, unfinished)


def misses(source: str | Path | pd.DataFrame) -> pd.DataFrame:
    """The runs the check got wrong: predicted stable and diverged, predicted unstable and settled."""
    df = _classed(_read(source))
    wrong = pd.Series(False, index=df.index)
    for pred, outcome in _MISS:
        wrong |= (df["predicted"] == pred) & (df["outcome"] == outcome)
    rate_cols = [c for c in df.columns if c.startswith("rate.")]
    cols = [c for c in _RUN_COLUMNS if c in df.columns]
    cols[4:4] = rate_cols
    return df.loc[wrong, cols]


def _markdown(frame: pd.DataFrame) -> str:
    def cell(v) -> str:
        return str(v).replace("|", "\\|")      # "|z|" in a mode or reason is not a column break
    head = "| " + " | ".join(cell(c) for c in frame.columns) + " |"
    rule = "|" + "---|" * len(frame.columns)
    return "\n".join([head, rule] + ["| " + " | ".join(cell(v) for v in row) + " |" for row in frame.to_numpy()])


def report(source: str | Path | pd.DataFrame) -> str:
    """The matrices, the acceptance line and the misses as markdown."""
    df = _read(source)
    conf = confusion(df)
    lines = []
    for level, matrix in conf.matrices.items():
        table = matrix.copy()
        table.insert(0, "predicted", table.index)
        table["runs"] = matrix.sum(axis=1).to_numpy()
        lines += [f"**{level}** ({int(matrix.to_numpy().sum())} runs)", "", _markdown(table), ""]
    share = conf.unstable_settled_share
    lines.append(f"Predicted stable and diverged: {conf.stable_diverged} (accepted: 0); predicted stable and "
                 f"locked: {conf.stable_locked} (accepted: 0); predicted unstable and "
                 f"settled: {share:.1%} (accepted: at most {MAX_UNSTABLE_SETTLED:.0%}); accepted: "
                 f"{'yes' if conf.done else 'no'}. Rows without a verdict: {conf.unchecked}; without an outcome "
                 f"(not run, crashed): {conf.unfinished}.")
    wrong = misses(df)
    lines += ["", f"Misses ({len(wrong)}):", ""]
    if len(wrong):
        lines.append(_markdown(wrong))
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m orchestration.validation.confusion RUNS.csv``: print the report; 0 if the study meets the
    acceptance bounds, 1 if not, 2 for bad input (named in one line on stderr)."""
    parser = argparse.ArgumentParser(prog="python -m orchestration.validation.confusion",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("runs", type=Path, help="a study's runs.csv (or its folder)")
    parser.add_argument("--reclassify", action="store_true",
                        help="class the rows again with the bounds runs.json (beside runs.csv) records per run, as "
                             "the last --resume of the study wrote it (orchestration.validation.outcome.reclassify)")
    parser.add_argument("--write", action="store_true", help="with --reclassify: write the classes into runs.csv")
    parser.add_argument("--predictions", type=Path, default=None,
                        help="verdicts written down before the runs (orchestration.validation.predictions), joined to the "
                             "rows by run hash in place of a verdict column")
    args = parser.parse_args(argv)
    path = args.runs / "runs.csv" if args.runs.is_dir() else args.runs
    try:
        df = _read(path)
        if args.reclassify:
            df = reclassified(df, path.with_name("runs.json"))
            if args.write:
                atomic_write(path, lambda f: df.to_csv(f, index=False))
        if args.predictions is not None:
            df = with_predictions(df, args.predictions)
        text = report(df)
    except (OSError, ValueError, KeyError) as exc:
        print(f"error: {path}: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    print(text, end="")
    return 0 if confusion(df).done else 1


def with_predictions(df: pd.DataFrame, predictions: str | Path) -> pd.DataFrame:
    """The rows of a ``runs.csv`` with the ``predicted`` columns of a predictions file, joined by run hash; a row
    without a prediction gets none (counted as without a verdict).

    Raises
    ------
    ValueError
        If the runs have no ``run_id`` or the file no ``run_hash`` column.
    """
    pred = _read(predictions)
    if "run_id" not in df.columns or "run_hash" not in pred.columns:
        raise ValueError("joining predictions needs the runs' run_id and the predictions' run_hash columns")
    by = pred.set_index("run_hash")
    out = df.copy()
    out["predicted"] = out["run_id"].map(by["predicted"]).fillna("")
    out["predicted_reason"] = out["run_id"].map(by["reason"]).fillna("")
    out["predicted_first_time"] = out["run_id"].map(by["first_time"]).fillna("")
    out["predicted_growth"] = out["run_id"].map(by["growth"]).fillna("")
    return out


def reclassified(df: pd.DataFrame, sidecar: Path) -> pd.DataFrame:
    """`outcome.reclassify` of the rows with the per-run bounds of the study's sidecar (runs.json)."""
    import json
    record = json.loads(Path(sidecar).read_text())
    bounds = {r["run_id"]: r["bounds"] for r in record.get("runs", []) if r.get("bounds")}
    if not bounds:
        raise ValueError(f"{sidecar} records no bounds per run: a study with bounds is needed")
    return reclassify(df, bounds)


if __name__ == "__main__":
    raise SystemExit(main())
