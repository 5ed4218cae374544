"""A few runs of the rate-validation study (results/validation/rate-validation.toml), run again
through the sweep at their full stop time: each run's outcome class and the whole-horizon verdict must be what
the full study found for it (docs/validation.md, the grid studies). Three kinematic runs of one scenario and
one at the dynamic level (two trajectories for the check, computed afresh in a temporary cache)."""
from __future__ import annotations

import importlib

import tomllib

import pytest

from orchestration.sweep.engine import read_runs, run_sweep
from orchestration.sweep.study import parse_study
from orchestration.validation import METRICS, VALIDATION_DIR

pytestmark = [pytest.mark.fmu, pytest.mark.slow]

FOUND = {
    # (scenario, level, coupling, label): (outcome, predicted); the outcomes as the full study found them, the
    # verdicts of the check as it is
    ("paper-tracking-2", "kinematic", "gauss-seidel", "common x0.5 of 111.9 Hz"): ("diverged", "unstable"),
    # a miss of the study's first check (commit 15b3b75, docs/validation.md): at 100 Hz the frozen-time growth
    # near the curvature peaks (from 26 s) was called unstable, too brief to grow in the run, which settles; the
    # check counts the decay between the peaks (LATE_GROWTH_MAX) and calls it stable
    ("paper-tracking-2", "kinematic", "gauss-seidel", "common x0.8 of 111.9 Hz"): ("settled", "stable"),
    # the plant alone at 500 Hz beside the kinematic controller's 1 kHz: the commands are a sawtooth (the plant
    # held 2 steps) that the study's first outcome rule called chatter-locked (100 % reversals); counted where
    # the plant's pose changed (outcome.alternation_share) the run settles, as the check predicts
    ("paper-tracking-2", "kinematic", "jacobi", "plant x2 of 250.0 Hz"): ("settled", "stable"),
    # the dynamic level, every instance at 625 Hz with Jacobi coupling: the torque still chatters at 7-8 s and the
    # run settles (RMS 2 % of tau_max at the end); the check co-simulating 8 s called it unstable, over
    # the co-simulated start's 16 s (rule start.window) the start recovers and the verdict is stable
    ("paper-regulation-1", "dynamic", "jacobi", "common x0.5 of 1390.9 Hz"): ("settled", "stable"),
}


def test_study_subset_classes_and_verdicts(tmp_path, ssmr_fmu_dir, monkeypatch):
    monkeypatch.setenv("SSMR_COSIM_CACHE_DIR", str(tmp_path / "cache"))
    with open(VALIDATION_DIR / "rate-validation.toml", "rb") as fh:
        data = tomllib.load(fh)
    runs = [r for r in data["runs"] if (r["scenario"], r["level"], r["coupling"], r["label"]) in FOUND]
    assert len(runs) == len(FOUND)                   # the study still has these runs
    sub = {k: v for k, v in data.items() if k not in ("runs", "figures", "name")}
    study = parse_study(dict(sub, runs=runs, name="rate-validation-subset"), metrics=METRICS)
    summary = run_sweep(study, tmp_path / "out", workers=1, progress=False, plot=False, quiet=True,
                        fmu_dir=ssmr_fmu_dir)
    assert summary.n_run == len(FOUND)
    got = {(r["scenario"], r["level"], r["coupling"], r["label"]): (r["outcome"], r["predicted"])
           for r in read_runs(tmp_path / "out" / "runs.csv")}
    assert got == FOUND
