"""The bench's monolithic simulation (`orchestration.bench.monolithic`) and its floor FMU."""

from __future__ import annotations

import numpy as np
import pytest

from orchestration.bench import floor_fmu, late_error_gap
from orchestration.bench.monolithic import compose, fastest_accurate, monolithic_run
from orchestration.engine.master import run_system
from orchestration.runspec import RunOptions, resolve_run
from orchestration.engine.system import Instance, System

pytestmark = pytest.mark.fmu


@pytest.fixture(scope="module")
def motor_system(ssmr_fmu_dir):
    return resolve_run("paper-tracking-2", RunOptions(level="motor", stop_time=2.0, fmu_dir=ssmr_fmu_dir)).system


def test_composition_starts_where_the_fmus_start(motor_system):
    """At t0 the composed outputs equal the co-simulation's first row (same math, same parameters)."""
    comp = compose(motor_system)
    signals = comp.signals(motor_system.start_time, comp.initial_state())
    row = run_system(motor_system.__class__(**{**motor_system.__dict__, "stop_time": 0.01})).check().frame.iloc[0]
    for name in ("plant.X", "plant.theta", "reference.X_r", "kinematic.X_err", "kinematic.u_d1", "dynamic.tau_d_L",
                 "drive.i_L"):
        assert signals[name] == pytest.approx(row[name], rel=1e-9, abs=1e-12), name
    assert signals["motor.tau_d_dot_L"] == 0.0     # the filter starts at its input


def test_monolithic_run_follows_the_cosimulation(motor_system):
    """The continuous closed loop and the 1 kHz co-simulation stay close over 2 s (errors of a few mm)."""
    mono = monolithic_run(motor_system)
    cosim = run_system(motor_system).check().frame
    assert mono.success and len(mono.frame) == len(cosim)
    np.testing.assert_allclose(mono.frame["time"], cosim["time"], atol=1e-12)
    for name in ("kinematic.X_err", "kinematic.Y_err", "kinematic.theta_err"):
        assert np.abs(mono.frame[name] - cosim[name]).max() < 0.02, name
    gap = late_error_gap(cosim, mono.frame, 1.0)
    assert set(gap) == {"kinematic.X_err", "kinematic.Y_err", "kinematic.theta_err"}
    assert all(d <= c + m for c, m, d in gap.values())


def test_fastest_accurate_stops_slower_runs_and_names_the_winner(motor_system):
    """The anchor: each method at its loosest accurate tolerance; a run slower than the best is stopped."""
    cosim = run_system(motor_system).check().frame
    best, attempts = fastest_accurate(motor_system, cosim, 1.0, 0.02, solvers=("LSODA", "RK45"),
                                      tolerances=(1e-4, 1e-6))
    assert best is not None and best.accurate and best.method in ("LSODA", "RK45")
    assert [a.method for a in attempts][0] == "LSODA" and attempts[0].rtol == 1e-4
    for a in attempts:
        assert a.result.over_budget or a.result.wall_seconds >= best.result.wall_seconds or a is best
        if a.result.over_budget:
            assert not a.accurate and a.gap is None
    none, _ = fastest_accurate(motor_system, cosim, 1.0, 1e-12, solvers=("LSODA",), tolerances=(1e-4,))
    assert none is None


def test_floor_fmu_is_built_once_and_rebuilt_when_it_is_not_the_shipped_script(tmp_path):
    fmu = floor_fmu(tmp_path)
    built = fmu.stat().st_mtime_ns
    assert floor_fmu(tmp_path) == fmu and fmu.stat().st_mtime_ns == built      # reused
    fmu.write_bytes(b"not a zip")
    assert floor_fmu(tmp_path) == fmu and fmu.stat().st_mtime_ns != built      # rebuilt
    result = run_system(System(instances=(Instance(name="f", fmu=fmu, step=0.01, parameters={"u0": 2.5, "u7": -1.0}),),
                               connections=(), stop_time=0.02)).check()
    assert result.frame["f.y0"].tolist() == [2.5, 2.5, 2.5] and result.frame["f.y7"].tolist() == [-1.0] * 3


def test_the_markdown_record_holds_every_number_the_bench_printed(ssmr_fmu_dir, capsys):
    """``bench --markdown``: the run's facts, a table with each printed number, and the printed lines themselves;
    the lines went to stderr while it ran, so stdout is the record alone."""
    import re
    from orchestration.cli import main
    code = main(["--fmu-dir", str(ssmr_fmu_dir), "bench", "--markdown", "--no-libcosim", "--no-monolithic",
                 "--no-check", "--steps", "50", "--stop-time", "0.2", "--levels", "kinematic,motor"])
    out, err = capsys.readouterr()
    assert code == 0 and out.startswith("# Measurements\n")
    for fact in ("| date | 20", "| commit | ", "| machine | ", "| model math | ", "| packages | fmpy "):
        assert fact in out, fact
    printed = out.split("```text\n", 1)[1].split("\n```", 1)[0]
    assert printed.strip() and printed.strip() in err           # the same lines, shown while it ran
    for level in ("kinematic", "motor"):                        # each level's number equals its printed line
        wall = float(re.search(rf"^{level}\s+([0-9.]+)", printed, re.M).group(1))
        cell = re.search(rf"\| {level}: wall seconds per simulated second \| ([0-9.e+-]+) s/s \|", out).group(1)
        assert float(cell) == pytest.approx(wall, rel=5e-3, abs=1e-3)
    floor = re.search(r"^\s+floor\s+([0-9.]+)us", printed, re.M).group(1)
    cell = re.search(r"\| floor: one step through fmpy's API \| ([0-9.]+) us \|", out).group(1)
    assert float(cell) == pytest.approx(float(floor), abs=0.051)   # the printed line rounds to 0.1 us
    assert main(["bench", "--markdown", "--sweep"]) == 2
