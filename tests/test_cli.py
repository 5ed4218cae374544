"""The ssmr-cosim CLI: the main job, bad input with clear errors, partial results on failure."""
from __future__ import annotations

import importlib

import json
import subprocess
import sys

import pandas as pd
import pytest

from orchestration.cli import main
from orchestration.engine.errors import EXIT_FAILED, EXIT_OK, EXIT_USAGE
from test_runspec import kinematic_system_file, restamp, two_references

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
    (["run", "paper-regulation-1", "--rate", "plant=3141.5926535", "--stop-time", "1"], "no common tick"),
])
def test_bad_input_is_a_clear_error(ssmr_fmu_dir, tmp_path, capsys, argv, needle):
    code = _run([*argv, "--out", str(tmp_path / "x.csv"), "--quiet", "--no-plot"], ssmr_fmu_dir)
    err = capsys.readouterr().err
    assert code == EXIT_USAGE
    assert needle in err, err
    assert err.count("\n") == 1 and err.startswith("error: ") and "Traceback" not in err
    assert not (tmp_path / "x.csv").exists()


def test_unknown_parameter_lists_valid_names(ssmr_fmu_dir, tmp_path, capsys):
    _run(["run", "paper-regulation-1", "--set", "kinematic.k9=1", "--out", str(tmp_path / "x.csv"), "--quiet"],
         ssmr_fmu_dir)
    err = capsys.readouterr().err
    assert "k9" in err and "k1" in err and "alpha1" in err


def test_toml_syntax_error_names_file_and_line(ssmr_fmu_dir, tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\nlevel = "motor"\nstop_time = = 3\n')
    assert _run(["run", str(bad), "--quiet"], ssmr_fmu_dir) == EXIT_USAGE
    err = capsys.readouterr().err
    assert str(bad) in err and "line 3" in err


def test_failed_run_keeps_rows_and_records_status(ssmr_fmu_dir, tmp_path, capsys):
    """An invalid parameter is rejected by the FMU: the run stops at its first step with a one-line
    cause naming instance, time and parameter; the CSV keeps the rows computed; exit code 1."""
    out = tmp_path / "fail.csv"
    code = _run(["run", "paper-regulation-1", "--level", "kinematic", "--set", "kinematic.eps1=-1",
                 "--out", str(out), "--quiet", "--no-plot"], ssmr_fmu_dir)
    err = capsys.readouterr().err
    assert code == EXIT_FAILED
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


def test_usage_errors_exit_2(capsys):
    assert main(["run", "--no-such-flag"]) == EXIT_USAGE
    assert "unrecognized arguments: --no-such-flag" in capsys.readouterr().err
    assert main(["run", "--level", "quantum"]) == EXIT_USAGE
    assert main(["--help"]) == EXIT_OK


# ------------------------------------------------------------------ a plain system file, override by override


@pytest.fixture()
def system_file(tmp_path, ssmr_fmu_dir):
    return kinematic_system_file(tmp_path, ssmr_fmu_dir, stop_time=0.2)


def _run_system(system_file, tmp_path, *flags):
    out = tmp_path / "sys.csv"
    code = main(["run", str(system_file), *flags, "--out", str(out), "--quiet", "--no-plot"])
    return code, out


def _sidecar(out):
    return json.loads(out.with_suffix(".json").read_text())


def test_run_system_file_without_overrides(system_file, tmp_path):
    code, out = _run_system(system_file, tmp_path)
    assert code == EXIT_OK
    frame = pd.read_csv(out)
    assert frame["time"].iloc[-1] == 0.2 and len(frame) == 21
    side = _sidecar(out)
    assert side["level"] == "system" and side["scheme"] == "gauss_seidel" and side["rates_hz"]["plant"] == 1000.0


def test_run_system_file_stop_time(system_file, tmp_path):
    code, out = _run_system(system_file, tmp_path, "--stop-time", "0.1")
    assert code == EXIT_OK and pd.read_csv(out)["time"].iloc[-1] == 0.1


def test_run_system_file_output_interval(system_file, tmp_path):
    code, out = _run_system(system_file, tmp_path, "--output-interval", "0.05")
    assert code == EXIT_OK
    assert pd.read_csv(out)["time"].tolist() == [k * 0.05 for k in range(5)]   # the master: start + k * interval


def test_run_system_file_jacobi(system_file, tmp_path):
    code, out = _run_system(system_file, tmp_path, "--jacobi")
    assert code == EXIT_OK and _sidecar(out)["scheme"] == "jacobi"


def test_run_system_file_set(system_file, tmp_path):
    code, out = _run_system(system_file, tmp_path, "--set", "kinematic.k1=0.7")
    assert code == EXIT_OK and _sidecar(out)["parameters"]["kinematic"]["k1"] == 0.7


def test_run_system_file_rate(system_file, tmp_path):
    code, out = _run_system(system_file, tmp_path, "--rate", "kinematic=500")
    side = _sidecar(out)
    assert code == EXIT_OK and side["rates_hz"]["kinematic"] == 500.0 and side["steps"]["kinematic"] == 100


@pytest.mark.parametrize("flags,needle", [
    (["--level", "motor"], "--level motor: a system file has no levels"),
    (["--set", "ghost.k1=1"], "--set ghost.k1=1: no instance 'ghost'"),
    (["--set", "kinematic.k9=1"], "has no variable 'k9'; variables it can be given:"),
    (["--rate", "ghost=10"], "--rate ghost=10: no instance 'ghost'"),
    (["--stop-time", "-1"], "--stop-time must be > 0, got -1.0, e.g. --stop-time 2"),
])
def test_run_system_file_refuses_by_name(system_file, tmp_path, capsys, flags, needle):
    code, out = _run_system(system_file, tmp_path, *flags)
    err = capsys.readouterr().err
    assert code == EXIT_USAGE and needle in err and err.count("\n") == 1, err
    assert not out.exists()


def test_system_file_of_a_scenario_runs_to_the_same_csv(system_file, ssmr_fmu_dir, tmp_path):
    """The scenario and the system file it resolves to are one run: same CSV bytes."""
    code, out = _run_system(system_file, tmp_path)
    scen = tmp_path / "scen.csv"
    assert code == EXIT_OK and _run(["run", "paper-regulation-1", "--level", "kinematic", "--stop-time", "0.2",
                                     "--out", str(scen), "--quiet", "--no-plot"], ssmr_fmu_dir) == EXIT_OK
    assert out.read_bytes() == scen.read_bytes()


def test_run_refuses_mixed_source_stamps(tmp_path, ssmr_fmu_dir, capsys):
    import shutil
    a = shutil.copy(ssmr_fmu_dir / "Reference.fmu", tmp_path / "RefA.fmu")
    b = restamp(ssmr_fmu_dir / "Reference.fmu", tmp_path / "RefB.fmu", "9.9.9+other")
    path = two_references(tmp_path, a, b)
    assert main(["run", str(path), "--out", str(tmp_path / "x.csv"), "--quiet", "--no-plot"]) == EXIT_USAGE
    err = capsys.readouterr().err
    assert "different sources" in err and "ref_b (RefB.fmu) built from 9.9.9+other" in err and "RefA.fmu" in err
    assert not (tmp_path / "x.csv").exists()


# ------------------------------------------------------------------ export-ssp of a system file


SSD_NS = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
          "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
          "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations", "ssmr": "urn:ssmr-cosim:ssp"}


def _export(system_file, tmp_path, *flags):
    import zipfile
    from lxml import etree
    out = tmp_path / "sys.ssp"
    code = main(["export-ssp", str(system_file), str(out), *flags])
    if code != EXIT_OK:
        return code, None
    with zipfile.ZipFile(out) as z:
        return code, etree.fromstring(z.read("SystemStructure.ssd"))


def test_export_system_file_set(system_file, tmp_path):
    code, root = _export(system_file, tmp_path, "--set", "kinematic.k1=0.7")
    assert code == EXIT_OK
    assert root.find(".//ssd:Component[@name='kinematic']//ssv:Parameter[@name='k1']/ssv:Real",
                     SSD_NS).get("value") == "0.7"


def test_export_system_file_rate(system_file, tmp_path):
    code, root = _export(system_file, tmp_path, "--rate", "plant=2000")
    hint = root.find(".//ssd:Component[@name='plant']//osp:StepSizeHint", SSD_NS)
    assert code == EXIT_OK and float(hint.get("value")) == 1 / 2000


def test_export_system_file_stop_time(system_file, tmp_path):
    code, root = _export(system_file, tmp_path, "--stop-time", "0.1")
    assert code == EXIT_OK and root.find("ssd:DefaultExperiment", SSD_NS).get("stopTime") == "0.1"


def test_export_system_file_output_interval(system_file, tmp_path):
    code, root = _export(system_file, tmp_path, "--output-interval", "0.05")
    assert code == EXIT_OK and root.find(".//ssmr:Experiment", SSD_NS).get("outputInterval") == "0.05"


def test_export_system_file_jacobi(system_file, tmp_path):
    code, root = _export(system_file, tmp_path, "--jacobi")
    assert code == EXIT_OK and root.find(".//ssmr:Experiment", SSD_NS).get("scheme") == "jacobi"


@pytest.mark.parametrize("flags,needle", [
    (["--level", "kinematic"], "--level kinematic: a system file has no levels"),
    (["--set", "ghost.k1=1"], "--set ghost.k1=1: no instance 'ghost'"),
    (["--rate", "ghost=10"], "--rate ghost=10: no instance 'ghost'"),
])
def test_export_system_file_refuses_by_name(system_file, tmp_path, capsys, flags, needle):
    code, _ = _export(system_file, tmp_path, *flags)
    err = capsys.readouterr().err
    assert code == EXIT_USAGE and needle in err, err
    assert not (tmp_path / "sys.ssp").exists()


# ------------------------------------------------------------------ analyze of a system file


@pytest.fixture()
def analyzed(monkeypatch):
    """Replace the analysis behind `analyze` by a recorder of the resolved run it is given."""
    import orchestration.analysis.cli as acli
    seen = {}

    def record(resolved, **kwargs):
        seen["run"], seen["kwargs"] = resolved, kwargs
        return EXIT_OK
    monkeypatch.setattr(acli, "run_analyze", record)
    return seen


@pytest.mark.parametrize("flags,check", [
    (["--set", "kinematic.k1=0.7"], lambda s: s.instance("kinematic").parameters["k1"] == 0.7),
    (["--rate", "kinematic=500"], lambda s: s.instance("kinematic").step == 1 / 500),
    (["--jacobi"], lambda s: s.scheme == "jacobi"),
    (["--stop-time", "0.1"], lambda s: s.stop_time == 0.1),
    (["--output-interval", "0.05"], lambda s: s.output_interval == 0.05),
])
def test_analyze_system_file_applies(system_file, analyzed, flags, check):
    assert main(["analyze", str(system_file), *flags, "--no-plot"]) == EXIT_OK
    assert analyzed["run"].level == "system" and check(analyzed["run"].system)
    assert not analyzed["kwargs"]["plot"]


def test_analyze_system_file_refuses_level(system_file, analyzed, capsys):
    assert main(["analyze", str(system_file), "--level", "motor"]) == EXIT_USAGE
    assert "--level motor: a system file has no levels" in capsys.readouterr().err and not analyzed


def test_analyze_system_file_end_to_end(system_file, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("SSMR_COSIM_CACHE_DIR", str(tmp_path / "cache"))
    out = tmp_path / "an"
    assert main(["analyze", str(system_file), "--rate", "kinematic=500", "--at", "standstill", "--no-rates",
                 "--no-horizon", "--no-plot", "--out-dir", str(out)]) == EXIT_OK
    report = (out / "system_report.md").read_text()
    assert "kinematic 500 Hz" in report or "kinematic 500" in report, report[:400]


# ------------------------------------------------------------------ --quiet changes output only


def test_unknown_horizon_mode_is_refused_before_the_run(ssmr_fmu_dir, tmp_path, capsys, monkeypatch):
    """SSMR_COSIM_HORIZON takes on, cached or off: another value stops the run before it starts, in one line
    naming the variable and the values (it was taken as "on" with a note, which a typo like "of" would hide)."""
    monkeypatch.setenv("SSMR_COSIM_HORIZON", "of")
    out = tmp_path / "r.csv"
    code = _run(["run", "paper-regulation-1", "--level", "kinematic", "--stop-time", "0.05", "--no-plot",
                 "--out", str(out)], ssmr_fmu_dir)
    err = capsys.readouterr().err
    assert code == EXIT_USAGE, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "SSMR_COSIM_HORIZON='of'" in lines[0] and "on, cached, off" in lines[0], err
    assert "Traceback" not in err and not out.exists()


def test_quiet_changes_output_only(ssmr_fmu_dir, tmp_path, capsys, monkeypatch):
    """Same CSV bytes with and without --quiet; the pre-check's warnings are printed either way (the kinematic
    controller at 2 Hz steps once in the 0.2 s run), its notes (the rate check off) only without it."""
    monkeypatch.setenv("SSMR_COSIM_HORIZON", "off")
    argv = ["run", "paper-regulation-1", "--level", "kinematic", "--rate", "kinematic=2", "--stop-time", "0.2",
            "--no-plot"]
    assert _run([*argv, "--out", str(tmp_path / "loud.csv")], ssmr_fmu_dir) == EXIT_OK
    loud = capsys.readouterr()
    assert _run([*argv, "--out", str(tmp_path / "quiet.csv"), "--quiet"], ssmr_fmu_dir) == EXIT_OK
    quiet = capsys.readouterr()
    assert (tmp_path / "loud.csv").read_bytes() == (tmp_path / "quiet.csv").read_bytes()
    for err in (loud.err, quiet.err):
        assert "warning: paper-regulation-1 at level kinematic: kinematic steps every 0.5 s" in err, err
    assert "note: no rate check (SSMR_COSIM_HORIZON=off)" in loud.err and "note:" not in quiet.err
    assert "running paper-regulation-1" in loud.err and "running" not in quiet.err
    assert "ok:" in loud.out and "ok:" not in quiet.out
    assert all(line.startswith("warning: ") for line in quiet.err.splitlines()), quiet.err   # no notes, no bar


def test_quiet_paper_still_warns_of_every_unstable_scenario(ssmr_fmu_dir, tmp_path, capsys, monkeypatch):
    """`paper --quiet` runs each scenario through the same pre-check: its warnings reach stderr, nothing else
    does (the kinematic controller at 2 Hz steps once in each 0.2 s run; the rate check is off)."""
    monkeypatch.setenv("SSMR_COSIM_HORIZON", "off")
    from orchestration.paper import PAPER_SCENARIOS
    code = _run(["paper", "--level", "kinematic", "--rate", "kinematic=2", "--stop-time", "0.2", "--quiet",
                 "--no-plot", "--out-dir", str(tmp_path / "paper")], ssmr_fmu_dir)
    assert code == EXIT_FAILED            # 0.2 s is short of every settling time: the bounds are missed
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert lines and all(line.startswith("warning: paper-") for line in lines), err
    warned = {line.split()[1] for line in lines if "longer than the run" in line}
    assert warned == set(PAPER_SCENARIOS) and len(PAPER_SCENARIOS) >= 4, err


@pytest.mark.parametrize("rate, tick, steps", [(80, 0.0005, 40), (300, 1 / 3000, 150)])
def test_rate_beside_1_khz_that_is_no_divisor_runs(ssmr_fmu_dir, tmp_path, capsys, rate, tick, steps):
    """--rate kinematic=80 (12.5 ms beside 1 ms) and =300 run: the base tick is their common divisor."""
    out = tmp_path / "k.csv"
    assert _run(["run", "paper-tracking-2", "--level", "kinematic", "--rate", f"kinematic={rate}", "--stop-time",
                 "0.5", "--out", str(out), "--quiet", "--no-plot"], ssmr_fmu_dir) == EXIT_OK
    side = json.loads(out.with_suffix(".json").read_text())
    assert side["base_step"] == tick and side["steps"] == {"reference": 500, "kinematic": steps, "plant": 500}
    frame = pd.read_csv(out)
    assert len(frame) == 51 and frame["time"].iloc[-1] == 0.5      # rows every 10 ms, as at 1 kHz


def test_a_rate_slower_than_the_run_is_named(ssmr_fmu_dir, tmp_path, capsys):
    """--rate kinematic=0.01 over a 1 s run: the controller steps once, at the start, and holds its command; the
    rate check sees no growth (an open loop does not grow exponentially) and calls it stable, so the pre-check
    says what the rate does, in one line, and the run still runs."""
    out = tmp_path / "k.csv"
    assert _run(["run", "paper-tracking-2", "--level", "kinematic", "--rate", "kinematic=0.01", "--stop-time", "1",
                 "--out", str(out), "--quiet", "--no-plot"], ssmr_fmu_dir) == EXIT_OK
    err = capsys.readouterr().err
    line = next(x for x in err.splitlines() if "longer than the run" in x)
    assert line.startswith("warning: paper-tracking-2 at level kinematic: kinematic steps every 100 s") and \
        "above 1 Hz" in line, err
    assert out.is_file()


# ----------------------------------------------------------------------------------------------------------------
# bench (numbers are printed, not checked: the machines are noisy; the report's parts are checked)


def test_bench_prints_every_part_from_one_run(ssmr_fmu_dir, capsys, monkeypatch):
    from orchestration.bench import sidebyside
    monkeypatch.setattr(sidebyside, "libcosim_missing", lambda: "libcosimpy is not installed (test)")
    code = _run(["bench", "--stop-time", "0.05", "--levels", "kinematic,motor", "--steps", "20",
                 "--full-stop-time", "0.3", "--no-check"], ssmr_fmu_dir)
    out = capsys.readouterr().out
    assert code == EXIT_OK, out
    assert "kinematic" in out and "motor" in out and "master" in out
    lines = out.splitlines()
    floor = next(line for line in lines if line.strip().startswith("floor"))
    assert floor.split()[2] == "1.00x" and floor.split()[5] == "1.00x"   # fmpy, ctypes (then each x I/O floor)
    assert len(floor.split()) == 7 and any(line.startswith("(x I/O: against the floor FMU") for line in lines)
    assert all(any(line.strip().startswith(name) for line in lines)
               for name in ("reference", "kinematic", "dynamic", "motor", "drive", "plant"))
    assert "skipped: libcosimpy is not installed (test)" in out
    assert "monolithic / co-simulation" in out
    late = [line for line in lines if line.strip().startswith("kinematic.") and "_err" in line]
    assert len(late) == 3 and (ssmr_fmu_dir / "BenchFloor.fmu").is_file()


def test_bench_times_the_rate_check_against_the_run(ssmr_fmu_dir):
    """The check's cost table (`bench.check_cost`): per level the run's wall time, the first-time verdict, the
    verdict read back (faster than computed) and, at rates predicted unstable, the verdict with the slowest safe
    rate (kinematic level, paper-tracking-2, 40 s: 80 Hz beside 1 kHz diverges; the search finds a faster rate)."""
    from orchestration.bench.check_cost import check_costs
    (c,) = check_costs("paper-tracking-2", ["kinematic"], fmu_dir=ssmr_fmu_dir)
    assert c.run_s > 0 and c.first_s > 0 and c.cached_s < c.first_s and c.verdict == "stable"
    assert c.unstable_s > 0 and 80.0 < c.slowest_hz < 1000.0
    assert float(f"{c.slowest_hz:.4g}") == c.slowest_hz      # a rate the master has a base tick for (141.42... had none)


def test_a_run_leaves_no_unzipped_fmus_in_tmpdir(ssmr_fmu_dir, tmp_path):
    """The folders the FMUs are extracted into were once left in TMPDIR by every run (317 of them in /tmp here:
    the console script left with os._exit, which runs no exit handler). The rate check's co-simulated start,
    forked, removes its own. A first run at the motor level (check included) and a check-less run leave TMPDIR
    as they found it."""
    import os
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    for extra in ({}, {"SSMR_COSIM_HORIZON": "off"}):
        env = {**os.environ, "TMPDIR": str(tmp), **extra}
        if not extra:
            env.pop("SSMR_COSIM_HORIZON", None)
        proc = subprocess.run([sys.executable, "-m", "orchestration.cli", "--fmu-dir", str(ssmr_fmu_dir), "run",
                               "paper-regulation-1", "--level", "motor", "--stop-time", "9", "--no-plot", "--out",
                               str(tmp_path / "r.csv")], cwd=tmp_path, env=env, capture_output=True, text=True,
                              timeout=600)
        assert proc.returncode == 0, proc.stderr
        assert not list(tmp.iterdir()), (extra, list(tmp.iterdir()))


@pytest.mark.parametrize("argv, extra", [(["analyze", "paper-regulation-1"], "analysis"),
                                         (["sweep", "paper-fig11"], "sweep"),
                                         (["bench", "--sweep"], "sweep")])
def test_a_command_without_its_extra_says_which_in_one_line(monkeypatch, capsys, argv, extra):
    import orchestration.cli as cli
    monkeypatch.setitem(cli.EXTRAS, extra, ("no_such_module_for_the_test",))
    assert main(argv) == EXIT_USAGE
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert f"needs the [{extra}] extra (no_such_module_for_the_test is not installed)" in err
    assert f"pip install 'ssmr-cosim[{extra}]'" in err


def test_run_without_the_analysis_extra_skips_the_rate_check(ssmr_fmu_dir, tmp_path, monkeypatch, capsys):
    import orchestration.cli as cli
    monkeypatch.setitem(cli.EXTRAS, "analysis", ("no_such_module_for_the_test",))
    out = tmp_path / "r.csv"
    assert main(["--fmu-dir", str(ssmr_fmu_dir), "run", "paper-regulation-1", "--level", "kinematic",
                 "--stop-time", "0.05", "--no-plot", "--out", str(out)]) == EXIT_OK
    assert "note: no rate check: it needs the [analysis] extra" in capsys.readouterr().err
    assert out.exists()
