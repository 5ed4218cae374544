"""A stop signal during the rate check of a first `ssmr-cosim run` stops the command.

The check co-simulates the start of the run (`orchestration.check.start`) before the real run; a signal
inside that co-simulation used to stop only it, and the run then started and completed with exit code 0."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = [pytest.mark.fmu, pytest.mark.slow]


def _signal_once_cosimulating(argv, cwd: Path, env, tmp: Path, sig):
    """Start the console script ``ssmr-cosim ARGV``, send `sig` once a co-simulation has extracted its FMUs into
    `tmp`; (process, stdout, stderr, seconds from the signal to the exit). The console script, not ``python -m
    orchestration.cli``: under ``-m`` CPython ends a process by SIGINT, whatever its exit code, once a
    KeyboardInterrupt has passed through code run from a string (`run_eval_code_obj`), which a stop signal during
    the rate check can do (a shell still sees 130)."""
    script = Path(sys.executable).with_name("ssmr-cosim")
    proc = subprocess.Popen([str(script) if script.exists() else "ssmr-cosim", *argv], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 300
        while not any(p.name.startswith("ssmr-cosim-fmus-") for p in tmp.iterdir()):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the check's co-simulation did not start"
            time.sleep(0.05)
        sent = time.monotonic()
        proc.send_signal(sig)
        stdout, stderr = proc.communicate(timeout=30)
        return proc, stdout, stderr, time.monotonic() - sent
    finally:
        if proc.poll() is None:
            proc.kill()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_during_the_checks_cosimulation_stops_the_command(ssmr_fmu_dir: Path, tmp_path: Path, sig) -> None:
    tmp = tmp_path / "tmp"        # the master extracts the FMUs here when the check's co-simulation starts
    tmp.mkdir()
    out = tmp_path / "r.csv"
    env = {**os.environ, "TMPDIR": str(tmp)}
    env.pop("SSMR_COSIM_HORIZON", None)
    proc, stdout, stderr, waited = _signal_once_cosimulating(
        ["--fmu-dir", str(ssmr_fmu_dir), "run", "paper-regulation-1", "--level", "motor", "--stop-time", "2",
         "--no-plot", "--out", str(out)], tmp_path, env, tmp, sig)
    assert proc.returncode == 130, stderr
    assert waited < 2.0, f"exit {waited:.2f} s after the signal"
    assert stderr.strip().splitlines()[-1].startswith("interrupted"), stderr
    assert "co-simulated" in stderr and "running paper-regulation-1" not in stderr   # the run never started
    assert not out.exists() and "CSV" not in stdout


def test_a_signal_during_analyzes_cosimulated_start_stops_the_command(ssmr_fmu_dir: Path, tmp_path: Path) -> None:
    """`ssmr-cosim analyze` at the motor level co-simulates starts (the verdict, the slowest-rate searches): a
    SIGTERM inside one stops the command with 130 (it used to stop that start only, which counted as a failed
    start, an unstable candidate, and the search went on with the next)."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = {**os.environ, "TMPDIR": str(tmp)}
    proc, stdout, stderr, waited = _signal_once_cosimulating(
        ["--fmu-dir", str(ssmr_fmu_dir), "analyze", "paper-regulation-1", "--level", "motor", "--stop-time", "10",
         "--no-plot", "--out-dir", str(tmp_path / "an")], tmp_path, env, tmp, signal.SIGTERM)
    assert proc.returncode == 130, stderr
    assert waited < 5.0, f"exit {waited:.2f} s after the signal"
    assert stderr.strip().splitlines()[-1].startswith("interrupted"), stderr
    assert "Traceback" not in stderr and not (tmp_path / "an" / "motor_report.md").exists()
