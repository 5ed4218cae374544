"""Every shipped scenario at every level against its reviewed reference in results/reference/.

References are regenerated with `ssmr-cosim reference` (see results/reference/README.md for how
they were made and reviewed). Comparison: the csv-compare tube, tol REFERENCE_TOL (0.002), on the reference's
signals (pose, errors, oscillator) at its 0.1 s grid.
"""
from __future__ import annotations

import pytest

from orchestration.compare import compare_frames, read_csv_result
from orchestration.regression import REFERENCE_SIGNALS, REFERENCE_TOL, reference_path
from orchestration.scenarios import LEVELS, list_scenarios

pytestmark = [pytest.mark.fmu, pytest.mark.slow]


@pytest.mark.parametrize("level", LEVELS)
@pytest.mark.parametrize("name", list_scenarios())
def test_matches_reference(scenario_run, name, level):
    path = reference_path(name, level)
    assert path.exists(), f"no reference {path}: run `ssmr-cosim reference`"
    reference = read_csv_result(path)
    _, result = scenario_run(name, level)
    assert result.success, result.message
    # compare on the reference's own grid (its 0.1 s samples are rows of the 0.01 s run): a tube built
    # by linear interpolation of 0.1 s samples would not contain the fast early oscillator otherwise
    frame = result.frame[["time", *REFERENCE_SIGNALS]]
    on_grid = frame.set_index(frame["time"].round(9)).reindex(reference["time"].round(9).to_numpy())
    assert not on_grid.isna().any().any(), "reference times are not on the run's output grid"
    report = compare_frames(reference, on_grid.reset_index(drop=True), method="tube",
                            signals=list(REFERENCE_SIGNALS), tol=REFERENCE_TOL)
    assert report.passed, report.to_text()
