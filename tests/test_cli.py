"""The ssmr-cosim CLI: the main job, bad input with clear errors, partial results on failure."""
from __future__ import annotations

import json
import subprocess
import sys

import pandas as pd
import pytest

from orchestration.cli import main

pytestmark = pytest.mark.fmu


def _run(argv, ssmr_fmu_dir):
    return main(["--fmu-dir", str(ssmr_fmu_dir), *argv])


def test_run_writes_csv_sidecar_and_figures(ssmr_fmu_dir, tmp_path, capsys):
    out = tmp_path / "r" / "reg1.csv"
    code = _run(["run", "paper-regulation-1", "--level", "kinematic", "--stop-time", "2", "--out", str(out),
                 "--quiet"], ssmr_fmu_dir)
    assert code == 0
    frame = pd.read_csv(out)
    assert list(frame.columns[:1]) == ["time"] and "plant.X" in frame and "kinematic.X_err" in frame
    assert frame["time"].iloc[-1] == 2.0 and len(frame) == 201
    side = json.loads(out.with_suffix(".json").read_text())
    assert side["status"] == "ok" and side["level"] == "kinematic" and side["rates_hz"]["plant"] == 1000.0
    pngs = sorted(p.name for p in out.parent.glob("*.png"))
    assert "reg1_path.png" in pngs and "reg1_errors.png" in pngs
    assert set(p.parent for p in out.parent.rglob("*")) == {out.parent}   # nothing outside the folder
    printed = capsys.readouterr().out
    assert str(out) in printed and "figures:" in printed


@pytest.mark.parametrize("argv,needle", [
    (["run", "no-such-scenario"], "unknown scenario 'no-such-scenario'; shipped scenarios: paper-regulation-1"),
    (["run", "paper-regulation-1", "--set", "ghost.k1=1"], "no instance 'ghost' at level motor; instances:"),
    (["run", "paper-regulation-1", "--set", "kinematic.k9=1"], "k9"),
    (["run", "paper-regulation-1", "--set", "kinematic.k1"], "expected instance.parameter=value"),
    (["run", "paper-regulation-1", "--rate", "plant=abc"], "expected instance=HZ"),
    (["run", "paper-regulation-1", "--rate", "ghost=100"], "no instance 'ghost'"),
    (["run", "paper-regulation-1", "--rate", "plant=700", "--stop-time", "1"], "plant"),
])
def test_bad_input_is_a_clear_error(ssmr_fmu_dir, tmp_path, capsys, argv, needle):
    code = _run([*argv, "--out", str(tmp_path / "x.csv"), "--quiet", "--no-plot"], ssmr_fmu_dir)
    err = capsys.readouterr().err
    assert code == 1
    assert needle in err, err
    assert not (tmp_path / "x.csv").exists()


def test_unknown_parameter_lists_valid_names(ssmr_fmu_dir, tmp_path, capsys):
    _run(["run", "paper-regulation-1", "--set", "kinematic.k9=1", "--out", str(tmp_path / "x.csv"), "--quiet"],
         ssmr_fmu_dir)
    err = capsys.readouterr().err
    assert "k9" in err and "k1" in err and "alpha1" in err


def test_toml_syntax_error_names_file_and_line(ssmr_fmu_dir, tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\nlevel = "motor"\nstop_time = = 3\n')
    assert _run(["run", str(bad), "--quiet"], ssmr_fmu_dir) == 1
    err = capsys.readouterr().err
    assert str(bad) in err and "line 3" in err


def test_failed_run_keeps_rows_and_records_status(ssmr_fmu_dir, tmp_path, capsys):
    """An invalid parameter is rejected by the FMU: the run stops at its first step with a one-line
    cause naming instance, time and parameter; the CSV keeps the rows computed; exit code 1."""
    out = tmp_path / "fail.csv"
    code = _run(["run", "paper-regulation-1", "--level", "kinematic", "--set", "kinematic.eps1=-1",
                 "--out", str(out), "--quiet", "--no-plot"], ssmr_fmu_dir)
    err = capsys.readouterr().err
    assert code == 1
    assert "kinematic" in err and "eps1" in err and "allowed" in err
    side = json.loads(out.with_suffix(".json").read_text())
    assert side["status"] == "discard" and not side["success"]
    assert len(pd.read_csv(out)) == side["rows"] >= 1


def test_main_job_in_a_subprocess(ssmr_fmu_dir, tmp_path):
    """The console script itself, as a user runs it (short stop time)."""
    out = tmp_path / "smoke.csv"
    proc = subprocess.run(["ssmr-cosim", "--fmu-dir", str(ssmr_fmu_dir), "run", "--stop-time", "0.5",
                           "--out", str(out), "--quiet"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "CSV:" in proc.stdout and out.exists() and (tmp_path / "smoke_path.png").exists()
