"""Runs survive the failures that end or freeze the master's process: an FMU that segfaults, aborts, calls
``_exit`` or never returns from doStep (tests/fmu_sources/tfmu_crasher.c). Each ends `ssmr-cosim run` with one
line naming the instance, the FMI call, the time and the cause, a CSV of the rows computed before it, a sidecar
with its status, and no traceback; a stop signal ends a run stuck in an FMU call within 2 s."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from orchestration.engine.errors import ConfigError
from orchestration.engine.master import run_system
from orchestration.engine.system import Connection, Instance, System, system_toml

pytestmark = pytest.mark.fmu

ROOT = Path(__file__).resolve().parents[1]
SEGFAULT, ABORT, EXIT, LOOP, SEGFAULT_AT_INIT = 1, 2, 3, 4, 5
"""The crasher's modes (tests/fmu_sources/tfmu_crasher.c)."""


def crash_system(crasher, mode: int, touch: str = "", **extra) -> System:
    """A clock (the crasher in mode 0) and `plant`, the crasher in `mode` at t = 0.1 s; rows every 10 ms to 0.3 s."""
    plant = {"mode": mode, "crash_time": 0.1, **({"touch": touch} if touch else {})}
    return System(instances=(Instance("clock", crasher, 0.01), Instance("plant", crasher, 0.01, plant)),
                  stop_time=0.3, output_interval=0.01, **extra)


def _env(tmp_path: Path) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), str(ROOT / "components"), env.get("PYTHONPATH", "")])
    return env


def _command(tmp_path: Path, system: System, *extra: str) -> list[str]:
    (tmp_path / "s.toml").write_text(system_toml(system))
    return [sys.executable, "-m", "orchestration.cli", "run", "s.toml", "--out", "r.csv", "--no-plot", *extra]


def _run(tmp_path: Path, system: System, *extra: str) -> tuple[int, str]:
    proc = subprocess.run(_command(tmp_path, system, *extra), cwd=tmp_path, env=_env(tmp_path), capture_output=True,
                          text=True, timeout=300)
    return proc.returncode, proc.stdout + proc.stderr


def _assert_rows_before(tmp_path: Path, n: int) -> dict:
    """The CSV holds the rows t = 0, 0.01, ... (n of them), each with both clocks' y = t; the sidecar says so."""
    frame = pd.read_csv(tmp_path / "r.csv")
    assert list(frame.columns) == ["time", "clock.y", "clock.u_seen", "plant.y", "plant.u_seen"]
    np.testing.assert_allclose(frame["time"], np.arange(n) * 0.01, rtol=0, atol=1e-12)
    np.testing.assert_allclose(frame["plant.y"], frame["time"], rtol=0, atol=1e-12)   # y: the end of its last step
    np.testing.assert_allclose(frame["clock.y"], frame["time"], rtol=0, atol=1e-12)
    side = json.loads((tmp_path / "r.json").read_text())
    assert side["rows"] == n
    return side


@pytest.mark.parametrize("mode, cause", [(SEGFAULT, "SIGSEGV"), (ABORT, "abort"), (EXIT, "exit 7")])
def test_an_fmu_that_kills_the_process_ends_the_run_with_its_rows_and_its_name(tfmu_crasher, tmp_path, mode, cause):
    code, text = _run(tmp_path, crash_system(tfmu_crasher, mode))
    assert code == 1, text
    assert "Traceback" not in text and "Fatal Python error" not in text, text
    assert (f"run failed (crashed): instance plant died in fmi2DoStep at t=0.1 ({cause}); "
            f"the 11 rows computed before it are kept") in text, text
    side = _assert_rows_before(tmp_path, 11)   # t = 0 ... 0.1: the row at 0.1 is recorded before its steps
    assert side["status"] == "crashed"
    assert side["failure"] == {"instance": "plant", "call": "fmi2DoStep", "time": 0.1, "cause": cause}


def test_a_crash_in_initialization_names_that_call(tfmu_crasher, tmp_path):
    code, text = _run(tmp_path, crash_system(tfmu_crasher, SEGFAULT_AT_INIT))
    assert code == 1 and "Traceback" not in text, text
    assert "instance plant died in fmi2ExitInitializationMode at t=0 (SIGSEGV)" in text, text
    side = json.loads((tmp_path / "r.json").read_text())
    assert side["status"] == "crashed" and side["rows"] == 0


@pytest.mark.parametrize("where", ["option", "system file"])
def test_a_call_that_does_not_return_ends_the_run_at_the_call_timeout(tfmu_crasher, tmp_path, where):
    system = crash_system(tfmu_crasher, LOOP, call_timeout=0.5 if where == "system file" else None)
    code, text = _run(tmp_path, system, *(["--call-timeout", "0.5"] if where == "option" else []))
    assert code == 1 and "Traceback" not in text, text
    assert ("run failed (timed_out): instance plant did not return from fmi2DoStep at t=0.1 within the call "
            "timeout of 0.5 s") in text, text
    side = _assert_rows_before(tmp_path, 11)
    assert side["status"] == "timed_out"
    assert side["failure"] == {"instance": "plant", "call": "fmi2DoStep", "time": 0.1, "cause": "call timeout"}


def test_the_api_takes_a_call_timeout(tfmu_crasher, tmp_path):
    """`ssmr_cosim.run(..., call_timeout=...)`: the same end as the option's, returned (not raised); a bad value
    is refused naming the argument."""
    import ssmr_cosim
    (tmp_path / "s.toml").write_text(system_toml(crash_system(tfmu_crasher, LOOP)))
    r = ssmr_cosim.run(tmp_path / "s.toml", call_timeout=0.5, check=False, out=tmp_path / "r.csv", plot=False)
    assert not r.success and r.status == "timed_out" and len(r.frame) == 11
    assert "instance plant did not return from fmi2DoStep at t=0.1 within the call timeout of 0.5 s" in r.message
    assert json.loads((tmp_path / "r.json").read_text())["status"] == "timed_out"
    with pytest.raises(ConfigError, match="call_timeout"):
        ssmr_cosim.run(tmp_path / "s.toml", call_timeout=-1.0, check=False)


def test_a_bad_call_timeout_is_a_usage_error(tfmu_crasher, tmp_path):
    code, text = _run(tmp_path, crash_system(tfmu_crasher, 0), "--call-timeout", "0")
    assert code == 2 and "Traceback" not in text, text
    assert "--call-timeout" in text and "expected a finite number of seconds > 0" in text and "'0'" in text


def _interrupt_when_stuck(proc: subprocess.Popen, touch: Path, sig: int) -> float:
    """Send `sig` to `proc` once its FMU is stuck in its endless loop (`touch` exists); the seconds until it
    ended."""
    end = time.monotonic() + 300
    while not touch.exists():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < end, "the FMU never got stuck"
        time.sleep(0.02)
    time.sleep(0.2)   # inside its endless loop
    sent = time.monotonic()
    proc.send_signal(sig)
    proc.wait(timeout=60)
    return time.monotonic() - sent


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_stops_a_run_stuck_in_an_fmu_within_two_seconds(tfmu_crasher, tmp_path, sig):
    touch = tmp_path / "stuck"
    proc = subprocess.Popen(_command(tmp_path, crash_system(tfmu_crasher, LOOP, str(touch))), cwd=tmp_path,
                            env=_env(tmp_path), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    took = _interrupt_when_stuck(proc, touch, sig)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "Traceback" not in out + err, out + err
    assert took < 2.0, f"the command ended {took:.2f} s after the signal"
    assert "run stopped (interrupted)" in err and "instance plant did not return from fmi2DoStep" in err, err
    assert "the 11 rows computed before it are kept" in err, err
    side = _assert_rows_before(tmp_path, 11)
    assert side["status"] == "interrupted"


def test_run_system_returns_the_crash_and_this_process_lives_on(tfmu_crasher):
    result = run_system(crash_system(tfmu_crasher, SEGFAULT))
    assert not result.success and result.status == "crashed"
    assert result.message == "instance plant died in fmi2DoStep at t=0.1 (SIGSEGV)"
    assert (result.error.instance, result.error.call, result.error.cause) == ("plant", "fmi2DoStep", "SIGSEGV")
    np.testing.assert_allclose(result.frame["plant.y"], np.arange(11) * 0.01, rtol=0, atol=1e-12)
    again = run_system(crash_system(tfmu_crasher, 0))   # and the next run in this process is whole
    assert again.success and len(again.frame) == 31 and again.steps == {"clock": 30, "plant": 30}


def test_a_call_timeout_needs_the_supervised_run(tfmu_crasher):
    with pytest.raises(ConfigError, match=r"call timeout \(1 s\) needs the supervised run"):
        run_system(crash_system(tfmu_crasher, 0), call_timeout=1.0, supervised=False)


def test_only_a_run_with_a_native_fmu_is_supervised_by_default(tfmu, tfmu_crasher, monkeypatch):
    """pythonfmu FMUs (Python code: their failures are error statuses) run in this process; a native FMU, or a
    call timeout, makes the run supervised."""
    import orchestration.engine.master as M
    from orchestration.engine.layout import compile_layout

    python_only = System(instances=(Instance("a", tfmu["integrator"], 0.01, {"u": 1.0}),), stop_time=0.1)
    assert M.native_instances(compile_layout(python_only)) == []
    assert M.native_instances(compile_layout(crash_system(tfmu_crasher, 0))) == ["clock", "plant"]
    forks = []
    real = M.supervise
    monkeypatch.setattr(M, "supervise", lambda *a, **k: forks.append(1) or real(*a, **k))
    assert run_system(python_only).success and forks == []
    assert run_system(crash_system(tfmu_crasher, 0)).success and forks == [1]
    assert run_system(python_only, call_timeout=5.0).success and forks == [1, 1]
    assert run_system(crash_system(tfmu_crasher, 0), supervised=False).success and forks == [1, 1]


def test_the_supervised_loop_and_the_plain_one_give_the_same_rows(tfmu):
    """The loop without call marks (compiled from the supervised loop's source, `engine.unmark`) and the marked
    one: the same frame bit for bit and the same steps, on a multi-rate Gauss-Seidel system with feedthrough."""
    system = System(instances=(Instance("a", tfmu["integrator"], 0.01, {"u": 1.0}),
                               Instance("g", tfmu["gain"], 0.02, {"k": 2.0}),
                               Instance("c", tfmu["counter"], 0.03)),
                    connections=(Connection("a.x", "g.u"), Connection("g.y", "c.u")), stop_time=0.6)
    plain, marked = run_system(system), run_system(system, supervised=True)
    assert plain.success and marked.success and plain.steps == marked.steps
    assert plain.frame.equals(marked.frame) and len(plain.frame) == 61


def test_the_plain_loop_has_no_mark_left():
    import orchestration.engine.master as M
    from orchestration.engine.unmark import without_marks

    plain, marked = M._Runner._tick_loop_plain.__code__, M._Runner._tick_loop.__code__
    assert "mark" in marked.co_varnames and "code" in marked.co_varnames
    assert "mark" not in plain.co_varnames and "code" not in plain.co_varnames
    assert "_call_all_plain" in plain.co_names and "_call_all" not in plain.co_names
    assert M._call_all_plain.__code__.co_argcount == 3 and M._call_all.__code__.co_argcount == 4
    assert plain.co_filename == marked.co_filename and plain.co_firstlineno == marked.co_firstlineno

    def uses_mark_otherwise(mark):
        return mark + 1
    with pytest.raises(ValueError, match="mark still used"):
        without_marks(uses_mark_otherwise)


def _sweep(tmp_path: Path, system: System, modes: list[int], *extra: str) -> tuple[int, str, list[dict]]:
    """`ssmr-cosim sweep` of `system` with the plant's mode per run (2 local Dask workers): exit code, output,
    the rows of runs.csv."""
    pytest.importorskip("distributed")
    import csv

    (tmp_path / "s.toml").write_text(system_toml(system))
    distinct = [float(i) for i in range(1, len(modes) + 1)]   # the clock never crashes: it makes each run distinct
    (tmp_path / "study.toml").write_text(f'scenario = "s.toml"\n[zip.z]\n"plant.mode" = {modes}\n'
                                         f'"clock.crash_time" = {distinct}\n')
    proc = subprocess.run([sys.executable, "-m", "orchestration.cli", "sweep", "study.toml", "--workers", "2",
                           "--out", "out", "--no-plot", *extra], cwd=tmp_path, env=_env(tmp_path),
                          capture_output=True, text=True, timeout=600)
    with open(tmp_path / "out" / "runs.csv", newline="") as fh:
        return proc.returncode, proc.stdout + proc.stderr, list(csv.DictReader(fh))


def test_a_sweep_names_each_crash_and_hang_keeps_its_rows_and_goes_on(tfmu_crasher, tmp_path):
    """The four failures in one sweep (call timeout 1 s in the system file): each a row with its status and the
    named line, printed at the end too; with --keep-runs its CSV holds the rows before it and its sidecar the
    status; the run after them, on the same workers, is whole."""
    modes = [SEGFAULT, ABORT, EXIT, LOOP, 0]
    code, text, rows = _sweep(tmp_path, crash_system(tfmu_crasher, 0, call_timeout=1.0), modes, "--keep-runs")
    assert code == 1 and "Traceback" not in text, text
    expected = [("crashed", "instance plant died in fmi2DoStep at t=0.1 (SIGSEGV)"),
                ("crashed", "instance plant died in fmi2DoStep at t=0.1 (abort)"),
                ("crashed", "instance plant died in fmi2DoStep at t=0.1 (exit 7)"),
                ("timed_out", "instance plant did not return from fmi2DoStep at t=0.1 within the call timeout of "
                              "1 s; the master's process was ended"),
                ("ok", "")]
    assert [(r["status"], r["message"]) for r in rows] == expected
    for i, (status, message) in enumerate(expected[:4]):
        assert f"run {i} {status}: {message}" in text, text
    kept = sorted((tmp_path / "out" / "runs").glob("*.csv"))
    assert len(kept) == 5
    for path, (status, _) in zip(kept, expected):
        frame = pd.read_csv(path)
        side = json.loads(path.with_suffix(".json").read_text())
        assert side["status"] == status
        n = 31 if status == "ok" else 11   # t = 0 ... 0.1: the row at 0.1 is recorded before its steps
        np.testing.assert_allclose(frame["time"], np.arange(n) * 0.01, rtol=0, atol=1e-12)
        np.testing.assert_allclose(frame["plant.y"], frame["time"], rtol=0, atol=1e-12)


def test_a_sweep_of_20_runs_with_one_crash_finishes_the_other_19(tfmu_crasher, tmp_path):
    modes = [0] * 20
    modes[7] = SEGFAULT
    code, text, rows = _sweep(tmp_path, crash_system(tfmu_crasher, 0), modes)
    assert code == 1 and "Traceback" not in text, text
    assert [r["status"] for r in rows] == ["ok"] * 7 + ["crashed"] + ["ok"] * 12
    assert rows[7]["message"] == "instance plant died in fmi2DoStep at t=0.1 (SIGSEGV)"
    assert "20 runs now, 0 kept from runs.csv (1 crashed, 19 ok)" in text, text
    assert "run 7 crashed: instance plant died in fmi2DoStep at t=0.1 (SIGSEGV)" in text, text


# The rate check's co-simulated start (`check.start.start_run`, in a forked process) with a native FMU: the
# project's Reference FMU wrapped in tests/fmu_sources/tfmu_wrap.c, which fails as TFMU_WRAP_CRASH says.

CHECKED_RUN = ["run", "paper-regulation-1", "--level", "motor", "--stop-time", "2", "--out", "r.csv", "--no-plot"]
WRAPPED_LINES = {
    "segv": ("crashed", "instance reference died in fmi2DoStep at t=0.1 (SIGSEGV)"),
    "abort": ("crashed", "instance reference died in fmi2DoStep at t=0.1 (abort)"),
    "exit": ("crashed", "instance reference died in fmi2DoStep at t=0.1 (exit 7)"),
    "hang": ("timed_out", "instance reference did not return from fmi2DoStep at t=0.1 within the call timeout of "
                          "1 s; the master's process was ended"),
}


@pytest.fixture(scope="module")
def tangent_cache(tmp_path_factory) -> Path:
    """One user cache for the runs below: the rate check's rate-independent points are computed once (its
    verdicts are not cached when the start fails)."""
    return tmp_path_factory.mktemp("tangent_cache")


def _checked_env(tmp_path: Path, tangent_cache: Path, crash: str, touch: Path | None = None) -> dict:
    env = _env(tmp_path)
    env.update(TFMU_WRAP_CRASH=crash, SSMR_COSIM_CACHE_DIR=str(tangent_cache))
    if touch is not None:
        env["TFMU_WRAP_TOUCH"] = str(touch)
    return env


@pytest.mark.parametrize("what", list(WRAPPED_LINES))
def test_a_crash_in_the_co_simulated_start_stops_the_check_and_the_run_keeps_its_rows(
        ssmr_fmu_dir_wrapped, tangent_cache, tmp_path, what):
    """`ssmr-cosim run` at the motor level: its rate check co-simulates the start at the candidate rates, where
    the wrapped Reference FMU fails at t = 0.1 s. The check stops there in one line naming the instance, call,
    time and cause, without a verdict (a crash says nothing of the rates); the run then fails the same way,
    its CSV holding the rows before it and its sidecar the status. Before supervised runs, the start's process
    died (the check said "the co-simulated start's process ended with code -11") and then the command itself
    died of the run's SIGSEGV, with no CSV."""
    status, line = WRAPPED_LINES[what]
    extra = ["--call-timeout", "1"] if what == "hang" else []
    proc = subprocess.run([sys.executable, "-m", "orchestration.cli", "--fmu-dir", str(ssmr_fmu_dir_wrapped),
                           *CHECKED_RUN, *extra], cwd=tmp_path, capture_output=True, text=True, timeout=600,
                          env=_checked_env(tmp_path, tangent_cache, f"{what}@0.1"))
    text = proc.stdout + proc.stderr
    assert proc.returncode == 1 and "Traceback" not in text, text
    assert (f"note: whole-horizon check stopped: the rate check's co-simulated start failed ({status}): {line}; "
            "these rates are not judged") in text, text
    assert "predicted" not in text, text
    assert f"run failed ({status}): {line}; the 11 rows computed before it are kept" in text, text
    frame = pd.read_csv(tmp_path / "r.csv")
    np.testing.assert_allclose(frame["time"], np.arange(11) * 0.01, rtol=0, atol=1e-12)   # rows every 10 ms
    side = json.loads((tmp_path / "r.json").read_text())
    assert side["status"] == status and side["rows"] == 11
    assert (side["failure"]["instance"], side["failure"]["call"], side["failure"]["time"]) == (
        "reference", "fmi2DoStep", 0.1)


def test_ctrl_c_while_the_co_simulated_start_hangs_stops_the_command_within_two_seconds(
        ssmr_fmu_dir_wrapped, tangent_cache, tmp_path):
    touch = tmp_path / "stuck"
    proc = subprocess.Popen([sys.executable, "-m", "orchestration.cli", "--fmu-dir", str(ssmr_fmu_dir_wrapped),
                             *CHECKED_RUN], cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=_checked_env(tmp_path, tangent_cache, "hang@0.1", touch))
    took = _interrupt_when_stuck(proc, touch, signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "Traceback" not in out + err, out + err
    assert took < 2.0, f"the command ended {took:.2f} s after the signal"
    assert "interrupted" in err and not (tmp_path / "r.csv").exists()   # stopped in the check, before the run
