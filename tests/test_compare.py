"""Tests for orchestration.compare: csv-compare tube, FMI cross-check band, CSV validation, CLI."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from orchestration.cli import main
from orchestration.compare import (
    CompareError,
    ComparisonReport,
    SignalComparison,
    band_bounds,
    compare_files,
    compare_frames,
    read_csv_result,
    tube_bounds,
    tube_size,
)

METHODS = ("tube", "band")


def sine_frame(step: float, *, stop: float = 10.0, amplitude: float = 1.0, shift: float = 0.0) -> pd.DataFrame:
    """Result frame with two smooth signals on a uniform grid."""
    time = np.round(np.arange(0.0, stop + step / 2, step), 12)
    return pd.DataFrame(
        {
            "time": time,
            "plant.x": amplitude * np.sin(time - shift),
            "plant.v": 2.0 + amplitude * np.cos(0.5 * (time - shift)),
        }
    )


def write(path: Path, frame: pd.DataFrame) -> Path:
    frame.to_csv(path, index=False)
    return path


def write_text(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


def by_name(report: ComparisonReport) -> dict[str, SignalComparison]:
    return {s.name: s for s in report.signals}


# ---------------------------------------------------------------------------- tube size


def test_tube_size_follows_csv_compare_legacy_base() -> None:
    t = np.linspace(0.0, 10.0, 11)
    dx, dy = tube_size(t, np.linspace(-1.0, 1.0, 11), 0.002)
    assert_allclose([dx, dy], [0.02, 0.004], rtol=1e-12)
    # offset signal: |min| dominates the range
    _, dy = tube_size(t, np.linspace(100.0, 101.0, 11), 0.002)
    assert_allclose(dy, 0.2, rtol=1e-12)
    # zero signal: the nominal value 1e-3 keeps the tube open
    _, dy = tube_size(t, np.zeros(11), 0.002)
    assert_allclose(dy, 2e-6, rtol=1e-12)


def test_tube_bounds_are_moving_min_max_plus_height() -> None:
    t = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    y = np.array([0.0, 0.0, 1.0, 0.0, 0.0])
    tol = 0.1  # dx = 0.4, dy = 0.1
    lower, upper = tube_bounds(t, y, np.array([0.0, 1.0, 1.5, 2.0, 2.5, 4.0]), tol)
    # windows [-0.4, 0.4], [0.6, 1.4], [1.1, 1.9], [1.6, 2.4], [2.1, 2.9], [3.6, 4.4] (clipped)
    assert_allclose(upper, [0.1, 0.5, 1.0, 1.1, 1.0, 0.1], atol=1e-12)
    assert_allclose(lower, [-0.1, -0.1, 0.0, 0.5, 0.0, -0.1], atol=1e-12)


@pytest.mark.parametrize("seed", range(5))
def test_tube_bounds_match_dense_sampling_of_the_reference(seed: int) -> None:
    rng = np.random.default_rng(seed)
    t = np.sort(rng.choice(np.linspace(0.0, 10.0, 41), 30))  # with repeated times
    y = rng.normal(size=t.size)
    timepts = np.concatenate([rng.uniform(-0.5, 10.5, 40), t])
    tol = 0.05  # dx = 0.05 * span
    dx, dy = tube_size(t, y, tol)
    lower, upper = tube_bounds(t, y, timepts, tol)
    for k, x in enumerate(timepts):
        a, b = np.clip([x - dx, x + dx], t[0], t[-1])
        s = np.linspace(a, b, 801)
        dense = np.concatenate([np.interp(s, t, y), y[(t >= a) & (t <= b)]])
        dense = dense[np.isin(s, t, invert=True).tolist() + [True] * int(((t >= a) & (t <= b)).sum())]
        assert dense.max() + dy <= upper[k] + 1e-12
        assert dense.min() - dy >= lower[k] - 1e-12
        assert dense.max() + dy >= upper[k] - 0.02 * np.ptp(y)
        assert dense.min() - dy <= lower[k] + 0.02 * np.ptp(y)


def test_band_bounds_height_is_tenth_of_range() -> None:
    t = np.linspace(0.0, 1.0, 101)
    y = 4.0 * t
    lower, upper = band_bounds(t, y, t, 0.002)
    inner = slice(1, -1)
    assert_allclose(upper[inner] - y[inner], 0.4 + 4 * 0.002, rtol=1e-9)
    assert_allclose(y[inner] - lower[inner], 0.4 + 4 * 0.002, rtol=1e-9)


# ---------------------------------------------------------------------------- pass / fail


@pytest.mark.parametrize("method", METHODS)
def test_identical_files_pass(tmp_path: Path, method: str) -> None:
    path = write(tmp_path / "ref.csv", sine_frame(0.01))
    report = compare_files(path, path, method=method)
    assert report.passed
    assert [s.name for s in report.signals] == ["plant.x", "plant.v"]
    assert all(s.max_deviation == 0.0 and s.fraction_outside == 0.0 for s in report.signals)


def cosine_frame(shift: float) -> pd.DataFrame:
    time = np.round(np.arange(0.0, 9.425, 0.01), 12)  # to 3 pi, flat at both ends
    return pd.DataFrame({"time": time, "plant.x": np.cos(time - shift)})


def test_time_shift_inside_tube_width_passes_tube() -> None:
    # A cosine on [0, 3 pi] is flat at both ends: the shifted signal's first or last
    # samples, which come from outside the reference span, stay inside the end rectangles.
    # (A shifted sine leaves the tube at an end, as in csv-compare.)
    reference = cosine_frame(0.0)
    dx, _ = tube_size(reference["time"].to_numpy(), reference["plant.x"].to_numpy(), 0.002)
    assert dx == pytest.approx(0.002 * 9.42)
    for shift in (0.5 * dx, -0.5 * dx, 0.99 * dx):
        assert compare_frames(reference, cosine_frame(shift)).passed, shift
    far = by_name(compare_frames(reference, cosine_frame(3 * dx)))["plant.x"]
    assert not far.passed
    # the largest slope, hence the largest deviation, is where sin(t) = +-1
    assert np.min(np.abs(far.time_of_max - (np.pi / 2 + np.pi * np.arange(4)))) < 0.1


def test_one_percent_amplitude_error_fails_tube_and_names_signal_and_time() -> None:
    reference = sine_frame(0.01)
    actual = reference.copy()
    actual["plant.x"] *= 1.01
    report = compare_frames(reference, actual)
    assert not report.passed
    result = by_name(report)["plant.x"]
    assert not result.passed
    assert by_name(report)["plant.v"].passed
    # 1 % of amplitude 1 is 0.01; the tube half-height is 0.002 * range 2 = 0.004
    assert_allclose(result.max_deviation, 0.006, rtol=0.02)
    # the worst point is at a peak of the sine, and that sample is outside the tube
    assert np.min(np.abs(result.time_of_max - (np.pi / 2 + np.pi * np.arange(4)))) < 0.05
    t_ref, y_ref = reference["time"].to_numpy(), reference["plant.x"].to_numpy()
    lower, upper = tube_bounds(t_ref, y_ref, np.array([result.time_of_max]), 0.002)
    y_worst = 1.01 * np.sin(result.time_of_max)
    assert y_worst > upper[0] or y_worst < lower[0]
    text = report.to_text()
    assert "plant.x" in text and "FAIL" in text and f"{result.time_of_max:.6g}" in text
    # the band is much wider: the same error passes it
    assert compare_frames(reference, actual, method="band").passed


def test_band_passes_small_noise() -> None:
    reference = sine_frame(0.01)
    actual = reference.copy()
    actual["plant.x"] += np.random.default_rng(1).normal(0.0, 0.02, len(actual))
    assert compare_frames(reference, actual, method="band").passed
    assert not compare_frames(reference, actual, method="tube").passed


@pytest.mark.parametrize(("fraction", "passes"), [(0.05, True), (0.2, False)])
def test_band_fails_only_with_more_than_ten_percent_outside(fraction: float, passes: bool) -> None:
    reference = sine_frame(0.01)
    actual = reference.copy()
    n = int(fraction * len(actual))
    actual.loc[200 : 200 + n - 1, "plant.x"] += 1.0
    report = compare_frames(reference, actual, method="band")
    result = by_name(report)["plant.x"]
    assert result.passed is passes
    assert_allclose(result.fraction_outside, n / len(actual), rtol=0.1)
    assert result.max_deviation > 0.5
    assert 2.0 <= result.time_of_max <= 2.0 + n * 0.01
    assert not compare_frames(reference, actual, method="tube").passed


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize(("ref_step", "act_step"), [(0.01, 0.003), (0.003, 0.01)])
def test_different_time_grids_pass(method: str, ref_step: float, act_step: float) -> None:
    reference, actual = sine_frame(ref_step), sine_frame(act_step)
    actual = actual[actual["time"] <= 10.0]
    report = compare_frames(reference, actual, method=method)
    assert report.passed, report.to_text()


def step_frame(step: float, event: float, duplicate: bool = True) -> pd.DataFrame:
    """A unit step at `event` (left and right limit both stored when `duplicate`)."""
    time = np.round(np.arange(0.0, 10.0 + step / 2, step), 12)
    time = np.sort(np.concatenate([time, [event, event] if duplicate else []]))
    value = (time > event).astype(float)
    if duplicate:
        first = int(np.searchsorted(time, event, side="left"))
        value[first] = 0.0  # left limit
        value[first + 1 : np.searchsorted(time, event, side="right")] = 1.0  # right limit
    return pd.DataFrame({"time": time, "ctrl.u": value, "plant.x": np.sin(time)})


@pytest.mark.parametrize("method", METHODS)
def test_duplicate_time_stamps_at_event(tmp_path: Path, method: str) -> None:
    reference = write(tmp_path / "ref.csv", step_frame(0.01, 5.0))
    actual = write(tmp_path / "act.csv", step_frame(0.003, 5.0))
    frame = read_csv_result(reference)
    assert (np.diff(frame["time"]) == 0).sum() >= 1
    assert compare_files(reference, actual, method=method).passed
    assert compare_files(actual, reference, method=method).passed
    # an event late by less than the tube half-width (0.02) still passes the tube
    assert compare_files(reference, write(tmp_path / "late.csv", step_frame(0.003, 5.015)), method=method).passed


def test_late_event_fails_tube_at_event_time() -> None:
    report = compare_frames(step_frame(0.01, 5.0), step_frame(0.003, 5.2))
    result = by_name(report)["ctrl.u"]
    assert not result.passed
    assert 5.0 < result.time_of_max <= 5.2
    assert_allclose(result.max_deviation, 1.0 - 0.002, rtol=1e-9)
    assert by_name(report)["plant.x"].passed


def test_truncated_result_fails_every_signal() -> None:
    reference = sine_frame(0.01)
    actual = reference[reference["time"] <= 5.0]
    for method in METHODS:
        report = compare_frames(reference, actual, method=method)
        assert not report.passed
        assert all("ends at 5" in s.reason for s in report.signals)


def test_signals_selects_a_subset() -> None:
    reference = sine_frame(0.01)
    actual = reference.drop(columns=["plant.v"]).assign(extra=1.0)
    report = compare_frames(reference, actual, signals=["plant.x"])
    assert report.passed
    assert [s.name for s in report.signals] == ["plant.x"]


def test_fmpy_quoted_header(tmp_path: Path) -> None:
    text = '"time","plant.x","plant.v"\n0,0,1\n0.5,0.5,1\n1,1,1\n'
    frame = read_csv_result(write_text(tmp_path / "fmpy.csv", text))
    assert list(frame.columns) == ["time", "plant.x", "plant.v"]
    assert frame.dtypes.eq(np.float64).all()
    ours = write_text(tmp_path / "ours.csv", "time, plant.x, plant.v\n0, 0, 1\n1, 1, 1\n")
    assert compare_files(ours, tmp_path / "fmpy.csv").passed


def test_fmpy_write_csv_round_trip(tmp_path: Path) -> None:
    util = pytest.importorskip("fmpy.util")
    time = np.linspace(0.0, 1.0, 11)
    result = np.array(list(zip(time, np.sin(time))), dtype=[("time", float), ("plant.x", float)])
    util.write_csv(tmp_path / "fmpy.csv", result)
    frame = read_csv_result(tmp_path / "fmpy.csv")
    assert_allclose(frame["plant.x"], np.sin(time), rtol=1e-12)


def test_report_frame_and_text() -> None:
    report = compare_frames(sine_frame(0.01), sine_frame(0.01, amplitude=1.01))
    frame = report.to_frame()
    assert list(frame.columns) == ["name", "passed", "max_deviation", "time_of_max", "fraction_outside", "reason"]
    assert frame["name"].tolist() == ["plant.x", "plant.v"]
    assert "FAILED" in report.to_text()
    assert not ComparisonReport("tube", 0.002, ()).passed


# ---------------------------------------------------------------------------- bad input

GOOD = "time,plant.x\n0,0\n1,1\n2,0\n"


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("", r"bad\.csv is empty"),
        ("\n\n", r"bad\.csv is empty"),
        ("time,plant.x\n", r"bad\.csv has no data rows"),
        ("t,plant.x\n0,1\n", r"bad\.csv has no 'time' column.*'t', 'plant\.x'"),
        ("time,plant.x\n0,1\n2,1\n1,1\n", r"bad\.csv: time decreases from 2 to 1 at data row 3"),
        ("time,plant.x\n0,1\n1,abc\n", r"bad\.csv: column 'plant\.x' has non-numeric value 'abc' at data row 2"),
        ("time,plant.x\n0,1\n1,nan\n", r"bad\.csv: column 'plant\.x' has a NaN or missing value at data row 2"),
        ("time,plant.x\n0,1\n1,\n", r"column 'plant\.x' has a NaN or missing value at data row 2"),
        ("time,plant.x\n0,1\n1,inf\n", r"column 'plant\.x' has a infinite value"),
        ("time,plant.x,plant.x\n0,1,1\n", r"duplicate column names 'plant\.x'"),
        ("time,plant.x\n0,1,3,4\n1,2\n", r"bad\.csv: line 2 has 4 fields but the header names 2 columns"),
        ("time,plant.x\n0,1\n1,2,3\n", r"bad\.csv is not a well-formed CSV file.*line 3"),
    ],
)
def test_malformed_file_raises(tmp_path: Path, text: str, match: str) -> None:
    bad = write_text(tmp_path / "bad.csv", text)
    good = write_text(tmp_path / "good.csv", GOOD)
    with pytest.raises(CompareError, match=match):
        read_csv_result(bad)
    with pytest.raises(CompareError, match=match):
        compare_files(good, bad)


def test_missing_file_raises(tmp_path: Path) -> None:
    with pytest.raises(CompareError, match=r"cannot read .*nothing\.csv"):
        read_csv_result(tmp_path / "nothing.csv")


def test_requested_signal_missing_raises(tmp_path: Path) -> None:
    ref = write_text(tmp_path / "ref.csv", "time,a,b\n0,1,1\n1,1,1\n")
    act = write_text(tmp_path / "act.csv", "time,a\n0,1\n1,1\n")
    with pytest.raises(CompareError, match=r"'b' not in .*act\.csv"):
        compare_files(ref, act, signals=["a", "b"])
    with pytest.raises(CompareError, match=r"'c' not in .*ref\.csv.*'c' not in .*act\.csv"):
        compare_files(ref, act, signals=["c"])


def test_signals_in_one_file_only_raise_and_suggest_signals(tmp_path: Path) -> None:
    ref = write_text(tmp_path / "ref.csv", "time,a,b\n0,1,1\n1,1,1\n")
    act = write_text(tmp_path / "act.csv", "time,a,c\n0,1,1\n1,1,1\n")
    with pytest.raises(CompareError, match=r"only in .*ref\.csv: 'b'; only in .*act\.csv: 'c'.*--signals"):
        compare_files(ref, act)
    assert compare_files(ref, act, signals=["a"]).passed


def test_no_common_signal_raises(tmp_path: Path) -> None:
    ref = write_text(tmp_path / "ref.csv", "time,a\n0,1\n1,1\n")
    act = write_text(tmp_path / "act.csv", "time,b\n0,1\n1,1\n")
    with pytest.raises(CompareError, match="no common signal"):
        compare_files(ref, act)
    only_time = write_text(tmp_path / "time.csv", "time\n0\n1\n")
    with pytest.raises(CompareError, match="no common signal"):
        compare_files(only_time, only_time)


def test_disjoint_time_ranges_raise(tmp_path: Path) -> None:
    ref = write_text(tmp_path / "ref.csv", "time,a\n0,1\n1,1\n")
    act = write_text(tmp_path / "act.csv", "time,a\n2,1\n3,1\n")
    with pytest.raises(CompareError, match=r"time ranges do not overlap.*\[0, 1\].*\[2, 3\]"):
        compare_files(ref, act)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"method": "funnel"}, "method must be one of tube, band"), ({"tol": 0.0}, r"tol must be in \(0, 1\)"),
     ({"tol": float("nan")}, "tol must be"), ({"signals": ["time"]}, "independent variable")],
)
def test_bad_arguments_raise(kwargs: dict, match: str) -> None:
    frame = sine_frame(0.1)
    with pytest.raises(CompareError, match=match):
        compare_frames(frame, frame, **kwargs)


def test_frame_with_nan_names_column() -> None:
    frame = sine_frame(0.1)
    broken = frame.copy()
    broken.loc[3, "plant.v"] = np.nan
    with pytest.raises(CompareError, match=r"actual: column 'plant\.v' has a NaN .* data row 4"):
        compare_frames(frame, broken)


def test_compare_error_is_a_config_error() -> None:
    from orchestration.engine.errors import ConfigError, CosimError

    assert issubclass(CompareError, ConfigError)
    assert issubclass(CompareError, CosimError) and issubclass(CompareError, ValueError)


# ---------------------------------------------------------------------------- CLI and plot


def compare_cli(argv: list[str]) -> int:
    """`ssmr-cosim compare ARGV...`; returns the exit code."""
    return main(["compare", *argv])


def test_run_compare_command_exit_codes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    ref = write(tmp_path / "ref.csv", sine_frame(0.01))
    bad = write(tmp_path / "bad.csv", sine_frame(0.01, amplitude=1.01))
    assert compare_cli([str(ref), str(ref)]) == 0
    assert "PASSED" in capsys.readouterr().out

    plot = tmp_path / "out" / "diff.png"
    assert compare_cli([str(ref), str(bad), "--plot", str(plot), "--tol", "0.002"]) == 1
    out = capsys.readouterr().out
    assert "plant.x" in out and "FAIL" in out
    assert plot.stat().st_size > 1000
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    assert compare_cli([str(ref), str(bad), "--method", "band", "--signals", "plant.x"]) == 0
    capsys.readouterr()

    assert compare_cli([str(ref), str(tmp_path / "missing.csv")]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.startswith("error: cannot read") and captured.err.count("\n") == 1


def test_plot_all_signals_when_passing(tmp_path: Path) -> None:
    ref = write(tmp_path / "ref.csv", step_frame(0.01, 5.0))
    report = compare_files(ref, ref, method="band", plot=tmp_path / "pass.png")
    assert report.passed
    assert (tmp_path / "pass.png").stat().st_size > 1000


# ---------------------------------------------------------------------------- property

finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)


@st.composite
def signals(draw: st.DrawFn) -> pd.DataFrame:
    n = draw(st.integers(min_value=1, max_value=40))
    steps = draw(st.lists(st.sampled_from([0.0, 0.001, 0.1, 1.0, 7.5]), min_size=n - 1, max_size=n - 1))
    start = draw(st.floats(min_value=-100.0, max_value=100.0))
    time = start + np.concatenate([[0.0], np.cumsum(steps)])
    values = draw(st.lists(finite, min_size=n, max_size=n))
    return pd.DataFrame({"time": time, "s": values})


@settings(max_examples=60, deadline=None)
@given(frame=signals())
def test_any_signal_compared_with_itself_passes(frame: pd.DataFrame) -> None:
    for method in METHODS:
        report = compare_frames(frame, frame.copy(), method=method)
        assert report.passed, report.to_text()
        assert report.signals[0].max_deviation == 0.0
