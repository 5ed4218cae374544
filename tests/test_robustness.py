"""Robustness suite: bad input and faults across the command line, data-driven.

Every case asserts the exit code (orchestration.engine.errors: 0, 1, 2, 130), that the message names the cause, that
no Python traceback reaches the terminal, and that nothing was lost: the files present before the command
(inputs, an earlier result) are byte-identical afterwards, and a run that stops early keeps its rows. The CLI
runs in-process (`orchestration.cli.main`) except for signals, SIGKILL and crashes (subprocesses).
"""
from __future__ import annotations

import gzip
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest

from orchestration import results as results_module
from orchestration.cli import main
from orchestration.engine.system import system_toml

pytestmark = pytest.mark.fmu

ROOT = Path(__file__).resolve().parents[1]
KIN = ["--level", "kinematic", "--stop-time", "0.05", "--no-plot", "--quiet"]
"""A short kinematic run (50 ticks)."""
EARLIER = b"time,plant.X\n0,1\n"
"""An earlier result at the output path: it must survive every refused or failed command."""


# ------------------------------------------------------------------------------------------------------------
# harness


def snapshot(folder: Path) -> dict[Path, bytes]:
    return {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def assert_kept(before: dict[Path, bytes], changed: tuple[str, ...] = ()) -> None:
    """Every file present before is still there, byte-identical (except the names in `changed`)."""
    for path, data in before.items():
        if path.name in changed:
            continue
        assert path.is_file(), f"{path} was lost"
        assert path.read_bytes() == data, f"{path} was changed"


def assert_clean(code: int, want: int, text: str, needles: tuple[str, ...]) -> None:
    assert code == want, f"exit code {code}, expected {want}; output:\n{text}"
    assert "Traceback" not in text, text
    for needle in needles:
        assert needle in text, f"{needle!r} not in the message:\n{text}"


@pytest.fixture()
def cli(tmp_path, monkeypatch, capsys, ssmr_fmu_dir):
    """cli(argv, want, *needles, changed=(), fmu_dir=True) in tmp_path; returns the output.

    Earlier files must survive; `fmu_dir` passes --fmu-dir (a system file refuses it)."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "earlier.csv").write_bytes(EARLIER)

    def run(argv, want, *needles, changed=(), fmu_dir=True):
        before = snapshot(tmp_path)
        capsys.readouterr()
        code = main(["--fmu-dir", str(ssmr_fmu_dir), *argv] if fmu_dir else list(argv))
        out = capsys.readouterr()
        text = out.out + out.err
        assert_clean(code, want, text, needles)
        assert_kept(before, changed)
        return text
    return run


@pytest.fixture(scope="module")
def system_file(tmp_path_factory, ssmr_fmu_dir) -> Path:
    """paper-regulation-1 at the kinematic level as a plain system file (absolute FMU paths)."""
    from orchestration.runspec import RunOptions, resolve_run
    resolved = resolve_run("paper-regulation-1", RunOptions(level="kinematic", stop_time=0.05, fmu_dir=ssmr_fmu_dir))
    path = tmp_path_factory.mktemp("system") / "kin.toml"
    path.write_text(system_toml(resolved.system))
    return path


@pytest.fixture(scope="module")
def result_csv(tmp_path_factory, ssmr_fmu_dir) -> Path:
    """A real kinematic result CSV (and its sidecar)."""
    folder = tmp_path_factory.mktemp("result")
    code = main(["--fmu-dir", str(ssmr_fmu_dir), "run", "paper-tracking-2", *KIN, "--out", str(folder / "r.csv")])
    assert code == 0
    return folder / "r.csv"


# ------------------------------------------------------------------------------------------------------------
# 1. scenario files: typed validation (file, key path, expected, found); unknown keys name the nearest


SCENARIO_CASES = [
    ('stop_time = "abc"\n', ("stop_time", "expected a time in seconds > 0", "'abc'")),
    ("stop_time = -1.0\n", ("stop_time", "> 0", "-1.0")),
    ("stop_time = 0\n", ("stop_time", "found 0")),
    ("stop_time = nan\n", ("stop_time", "nan")),
    ("stop_time = inf\n", ("stop_time", "inf")),
    ("stop_time = true\n", ("stop_time", "True")),
    ("stop_time = [1, 2]\n", ("stop_time", "an array")),
    ('output_interval = "0.01"\n', ("output_interval", "'0.01'")),
    ('x0 = "left"\n', ("x0", "expected a finite ICR coordinate", "'left'")),
    ("x0 = nan\n", ("x0", "nan")),
    ("q0 = [1, 2]\n", ("q0", "3 finite numbers", "[1, 2]")),
    ('q0 = [1, 2, "a"]\n', ("q0", "3 finite numbers")),
    ("q_tilde0 = 5\n", ("q_tilde0", "found 5")),
    ("q0 = [0, 0, 0]\nq_tilde0 = [0, 0, 0]\n", ("either q0 or q_tilde0",)),
    ('level = "kinematc"\n', ("level", "did you mean 'kinematic'")),
    ("level = 3\n", ("level", "found 3")),
    ('scheme = "jacobian"\n', ("scheme", "did you mean 'jacobi'")),
    ('[rates]\nplant = "fast"\n', ("rates.plant", "rate in Hz > 0", "'fast'")),
    ("[rates]\nplant = -5\n", ("rates.plant", "-5")),
    ("[rates]\nplnt = 100\n", ("rates", "unknown instance(s) 'plnt'", "did you mean 'plant'")),
    ("[parameters]\nkinematic = 5\n", ("parameters.kinematic", "expected a table", "found 5")),
    ("[parameters.kinmatic]\nk1 = 1\n", ("unknown instance(s) 'kinmatic'", "did you mean 'kinematic'")),
    ("[parameters.kinematic]\nk1 = nan\n", ("parameters.kinematic.k1", "finite number", "nan")),
    ("[parameters.kinematic]\nk1 = [1]\n", ("parameters.kinematic.k1", "an array")),
    ("stop_tme = 3\n", ("unknown key(s) 'stop_tme'", "did you mean 'stop_time'")),
    ("Stop_Time = 3\n", ("unknown key(s) 'Stop_Time'", "did you mean 'stop_time'")),
    ("paper = 3\n", ("paper", "expected a table", "found 3")),
    ('[paper]\nsettling_time = "soon"\n', ("paper.settling_time", "'soon'")),
    ("[paper]\nfigur = 'x'\n", ("paper", "did you mean 'figure'")),
    ("", ("the file is empty",)),
    ("# only a comment\n", ("the file is empty",)),
    ("stop_time = = 3\n", ("TOML syntax error",)),
    ('name = 5\n', ("name", "expected a string", "found 5")),
]


@pytest.mark.parametrize("text, needles", SCENARIO_CASES, ids=[f"scenario{i}" for i in range(len(SCENARIO_CASES))])
def test_bad_scenario_files_are_named(cli, tmp_path, text, needles):
    (tmp_path / "s.toml").write_text(text)
    msg = cli(["run", "s.toml", *KIN, "--out", "earlier.csv"], 2, "s.toml", *needles)
    assert msg.count("\n") <= 2   # one line (plus argparse-free output)


@pytest.mark.parametrize("argv, needles", [
    (["run", "paper-trackin-2"], ("unknown scenario", "did you mean 'paper-tracking-2'")),
    (["run", "missing.toml"], ("missing.toml", "does not exist")),
    (["run", "adir.toml"], ("adir.toml", "is not a file")),
    (["analyze", "no-such-scenario"], ("unknown scenario",)),
    (["export-ssp", "paper-tracking-3", "x.ssp"], ("unknown scenario", "did you mean")),
])
def test_unknown_scenarios_are_named(cli, tmp_path, argv, needles):
    (tmp_path / "adir.toml").mkdir()
    cli(argv, 2, *needles)


# ------------------------------------------------------------------------------------------------------------
# 2. system files


SYSTEM_CASES = [
    ("stop_time = 1.0\n[instances]\n", ("needs at least one [instances.<name>]",)),
    ("stop_time = 1.0\ninstances = 5\n", ("needs at least one [instances.<name>]",)),
    ('[instances.a]\nfmu = 5\nstep = 0.1\n', ("[instances.a] fmu", "found 5")),
    ('[instances.a]\nfmu = "{fmu}"\n', ("exactly one of step", "rate")),
    ('[instances.a]\nfmu = "{fmu}"\nstep = "abc"\n', ("[instances.a] step", "'abc'")),
    ('[instances.a]\nfmu = "{fmu}"\nstep = 0\n', ("[instances.a] step", "> 0")),
    ('[instances.a]\nfmu = "{fmu}"\nrate = -1\n', ("[instances.a] rate", "> 0")),
    ('[instances.a]\nfmu = "{fmu}"\nstpe = 0.1\nstep = 0.1\n', ("unknown key(s) 'stpe'", "did you mean 'step'")),
    ('stop_tme = 1\n[instances.a]\nfmu = "{fmu}"\nstep = 0.1\n', ("unknown key(s) 'stop_tme'", "'stop_time'")),
    ('stop_time = "x"\n[instances.a]\nfmu = "{fmu}"\nstep = 0.1\n', ("stop_time", "'x'")),
    ('stop_time = 1\nscheme = "jacoby"\n[instances.a]\nfmu = "{fmu}"\nstep = 0.1\n', ("scheme", "'jacoby'")),
    ('[instances.a]\nfmu = "{fmu}"\nstep = 0.1\nparameters = 3\n', ("[instances.a.parameters]", "found 3")),
    ('[instances.a]\nfmu = "{fmu}"\nstep = 0.1\n[instances.a.parameters]\nY0 = nan\n', ("a.Y0", "finite")),
    ('[instances.a]\nfmu = "{fmu}"\nstep = 0.1\n[instances.a.parameters]\nX00 = 1\n', ("a.X00", "did you mean 'X0'")),
    ('[instances.a]\nfmu = "missing.fmu"\nstep = 0.1\n', ("missing.fmu", "does not exist")),
    ('[instances.a]\nfmu = "{fmu}"\nstep = 0.1\n[[connections]]\nsource = "a.X"\n', ("needs both source and target",)),
    ('[instances.a]\nfmu = "{fmu}"\nstep = 0.1\n[[connections]]\nsource = "b.X"\ntarget = "a.v"\n',
     ("unknown instance 'b'",)),
    ('stop_time = 1.0\n[instances.a]\nfmu = "{fmu}"\nstep = 2e-9\n', ("--max-ticks", "master ticks")),
    ('stop_time = 1e-3\n[instances.a]\nfmu = "{fmu}"\nstep = 1e-15\n', ("no common tick", "1 ns")),
]


@pytest.mark.parametrize("text, needles", SYSTEM_CASES, ids=[f"system{i}" for i in range(len(SYSTEM_CASES))])
def test_bad_system_files_are_named(cli, tmp_path, ssmr_fmu_dir, text, needles):
    fmu = ssmr_fmu_dir / "KinematicPlant.fmu"
    (tmp_path / "sys.toml").write_text(text.replace("{fmu}", str(fmu)))
    cli(["run", "sys.toml", "--no-plot", "--quiet", "--out", "earlier.csv"], 2, *needles, fmu_dir=False)


def test_empty_system_like_file_is_an_error(cli, tmp_path):
    (tmp_path / "empty.toml").write_text("\n\n")
    cli(["run", "empty.toml", "--no-plot"], 2, "empty.toml", "the file is empty")


def test_mixed_fmu_sources_in_a_system_file_are_refused(cli, tmp_path, system_file):
    text = system_file.read_text()
    fmu = next(line.split('"')[1] for line in text.splitlines() if line.startswith("fmu") and "Reference" in line)
    altered = tmp_path / "Reference.fmu"
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(altered, "w") as dst:
        for item in src.infolist():
            data = src.read(item.filename)
            dst.writestr(item, b"another-source-version\n" if item.filename.endswith("ssmr_source_version.txt")
                         else data)
    (tmp_path / "mixed.toml").write_text(text.replace(fmu, str(altered)))
    cli(["run", "mixed.toml", "--no-plot", "--quiet"], 2, "different sources", fmu_dir=False)


# ------------------------------------------------------------------------------------------------------------
# 3. overrides (--set, --rate, --stop-time, ...), for scenarios and system files


OVERRIDE_CASES = [
    (["--set", "plant.Y0=nan"], ("plant.Y0", "nan", "finite")),
    (["--set", "plant.Y0=inf"], ("plant.Y0", "inf", "finite")),
    (["--set", "plant.Y0=-inf"], ("plant.Y0", "finite")),
    (["--set", "kinematic.k11=1"], ("k11", "did you mean 'k1'")),
    (["--set", "kinematic.k1=abc"], ("kinematic.k1", "Real", "'abc'")),
    (["--set", "nosuch.k1=1"], ("no instance 'nosuch'",)),
    (["--set", "kinematic.k1"], ("expected instance.parameter=value",)),
    (["--set", "k1=2"], ("expected instance.parameter=value",)),
    (["--rate", "plant=fast"], ("--rate", "HZ > 0")),
    (["--rate", "plant=0"], ("--rate", "HZ > 0")),
    (["--rate", "plant=-10"], ("--rate", "HZ > 0")),
    (["--rate", "plant=nan"], ("--rate",)),
    (["--rate", "nosuch=100"], ("no instance 'nosuch'",)),
    (["--rate", "plant=1e12"], ("step of instance 'plant' 1e-12", "no common tick of at least 1e-09 s")),
    (["--rate", "plant=1e9", "--stop-time", "1"], ("master ticks", "--max-ticks")),
    (["--set", "plant.h_max=1e-12", "--level", "motor"], ()),
    (["--stop-time", "-1"], ("--stop-time", "> 0")),
    (["--stop-time", "nan"], ("--stop-time",)),
    (["--output-interval", "0"], ("--output-interval", "> 0")),
    (["--output-interval", "0.0007"], ("output_interval", "incommensurate")),
    (["--max-ticks", "10"], ("above the limit of 10", "--max-ticks")),
]


@pytest.mark.parametrize("extra, needles", OVERRIDE_CASES, ids=[f"override{i}" for i in range(len(OVERRIDE_CASES))])
def test_bad_overrides_are_named(cli, extra, needles):
    argv = ["run", "paper-tracking-2", *KIN, "--out", "earlier.csv", *extra]
    if "h_max" in " ".join(extra):   # the FMU-internal work: 40 s of motor level at h_max = 1e-12
        argv = ["run", "paper-tracking-2", "--level", "motor", "--no-plot", "--quiet", *extra]
        needles = ("internal steps of plant", "h_max", "--max-ticks")
    cli(argv, 2, *needles)


@pytest.mark.parametrize("argv, needles", [
    (["--max-ticks", "-1"], ("--max-ticks", "whole number > 0")),
    (["--max-ticks", "abc"], ("--max-ticks",)),
    (["--stop-time", "abc"], ("--stop-time",)),
    (["--level", "kinematc"], ("--level", "invalid choice")),
])
def test_bad_flags_are_usage_errors(cli, argv, needles):
    cli(["run", "paper-tracking-2", *argv], 2, *needles)


@pytest.mark.parametrize("extra, needles", [
    (["--set", "plant.Y0=0.5"], ()),
    (["--set", "plant.Y0=nan"], ("plant.Y0", "finite")),
    (["--set", "plant.nosuch=1"], ("has no variable 'nosuch'",)),
    (["--set", "other.x=1"], ("no instance 'other'",)),
    (["--rate", "other=10"], ("no instance 'other'",)),
    (["--level", "motor"], ("a system file has no levels",)),
    (["--rate", "plant=1e12"], ("no common tick of at least 1e-09 s",)),
    (["--rate", "plant=1e9", "--stop-time", "1"], ("master ticks", "--max-ticks")),
])
def test_overrides_of_a_system_file_apply_or_are_refused(cli, system_file, extra, needles):
    want = 0 if not needles else 2
    text = cli(["run", str(system_file), "--no-plot", "--quiet", "--out", "sys.csv", *extra], want, *needles,
               fmu_dir=False)
    if want == 0:   # --set is not ignored on a system file
        side = json.loads(Path("sys.json").read_text())
        assert side["parameters"]["plant"]["Y0"] == 0.5 and "CSV: sys.csv" in text


def test_work_limit_can_be_lifted(cli):
    cli(["run", "paper-tracking-2", *KIN, "--max-ticks", "50", "--out", "lifted.csv"], 0, "CSV: lifted.csv")
    cli(["run", "paper-tracking-2", *KIN, "--max-ticks", "49", "--out", "lifted.csv"], 2, "limit of 49")


# ------------------------------------------------------------------------------------------------------------
# 4. output safety: checked before the run; a write that fails after it goes to a fallback file


OUTPUT_CASES = [
    (["run", "paper-tracking-2", *KIN, "--out", "afolder"], ("afolder is a folder",)),
    (["run", "paper-tracking-2", *KIN, "--out", "afile.txt/x.csv"], ("afile.txt is a file, not a folder",)),
    (["run", "paper-tracking-2", *KIN, "--out", "r/x.json"], ("sidecar", "same file as the CSV")),
    (["run", "s.toml", *KIN, "--out", "s.toml"], ("is an input of this command",)),
    (["run", "s.toml", *KIN, "--out", "s.csv"], ()),   # the sidecar s.json is fine, s.toml is untouched
    (["run", "paper-tracking-2", *KIN, "--out", "/proc/ssmr-cosim/x.csv"], ("not writable",)),
    (["plot", "earlier.csv", "--out-dir", "afile.txt"], ("afile.txt is a file",)),
    (["plot", "earlier.csv", "--out-dir", "/proc/ssmr-cosim"], ("not writable",)),
    (["compare", "earlier.csv", "earlier2.csv", "--plot", "earlier2.csv"], ("is an input of this command",)),
    (["compare", "earlier.csv", "earlier2.csv", "--plot", "afolder"], ("afolder is a folder",)),
    (["compare", "earlier.csv", "earlier2.csv", "--plot", "afile.txt/d.png"], ("afile.txt is a file",)),
    (["export-ssp", "s.toml", "s.toml", "--level", "kinematic"], ("is an input of this command",)),
    (["export-ssp", "paper-tracking-2", "afolder", "--level", "kinematic"], ("afolder is a folder",)),
    (["export-ssp", "paper-tracking-2", "afile.txt/x.ssp", "--level", "kinematic"], ("afile.txt is a file",)),
    (["analyze", "paper-tracking-2", "--level", "kinematic", "--out-dir", "afile.txt"], ("afile.txt is a file",)),
    (["paper", "--out-dir", "afile.txt", "--stop-time", "0.05"], ("afile.txt is a file",)),
]


@pytest.mark.parametrize("argv, needles", OUTPUT_CASES, ids=[f"output{i}" for i in range(len(OUTPUT_CASES))])
def test_output_paths_are_checked_before_the_run(cli, tmp_path, argv, needles):
    (tmp_path / "afolder").mkdir()
    (tmp_path / "afile.txt").write_text("a file\n")
    (tmp_path / "earlier2.csv").write_bytes(EARLIER)
    (tmp_path / "s.toml").write_text('name = "s"\nlevel = "kinematic"\n')
    cli(argv, 2 if needles else 0, *needles)


def test_result_files_follow_the_umask(cli):
    old = os.umask(0o027)
    try:
        cli(["run", "paper-tracking-2", *KIN, "--out", "u/x.csv"], 0)
    finally:
        os.umask(old)
    for name in ("u/x.csv", "u/x.json"):
        assert Path(name).stat().st_mode & 0o777 == 0o640
    os.umask(0o022)
    try:
        cli(["run", "paper-tracking-2", *KIN, "--out", "u/x.csv"], 0, changed=("x.csv", "x.json"))
    finally:
        os.umask(old)
    assert Path("u/x.csv").stat().st_mode & 0o777 == 0o644


def test_a_write_that_fails_after_the_run_goes_to_a_fallback_file(cli, monkeypatch, tmp_path):
    real = results_module._write_pair
    calls = []

    def failing(result, csv_path, json_path, text):
        calls.append(csv_path)
        if len(calls) == 1:
            raise OSError(28, "No space left on device")
        return real(result, csv_path, json_path, text)

    monkeypatch.setattr(results_module, "_write_pair", failing)
    monkeypatch.setenv("TMPDIR", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    import tempfile
    monkeypatch.setattr(tempfile, "tempdir", None)
    text = cli(["run", "paper-tracking-2", *KIN, "--out", "earlier.csv"], 0,
               "could not write earlier.csv", "No space left on device", "was written to")
    rescued = calls[1]
    assert rescued.is_file() and str(rescued) in text and rescued.parent.parent == tmp_path / "tmp"
    side = json.loads(rescued.with_suffix(".json").read_text())
    assert len(rescued.read_text().splitlines()) == side["rows"] + 1 == 7    # t = 0 ... 0.05: nothing lost
    assert side["write_error"].startswith("earlier.csv") and side["status"] == "ok"
    assert Path("earlier.csv").read_bytes() == EARLIER


def test_stale_temporaries_of_a_dead_writer_are_cleaned_and_a_live_ones_kept(cli, tmp_path):
    folder = tmp_path / "st"
    folder.mkdir()
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    stale = folder / f".x.csv.{int(dead.stdout)}.abc123.tmp"
    live = folder / f".x.csv.{os.getppid()}.def456.tmp"
    stale.write_text("half a result")
    live.write_text("being written")
    cli(["run", "paper-tracking-2", *KIN, "--out", "st/x.csv"], 0, changed=(stale.name,))
    assert not stale.exists() and live.exists()
    assert sorted(p.name for p in folder.iterdir()) == sorted([live.name, "x.csv", "x.json"])


# ------------------------------------------------------------------------------------------------------------
# 5. plot, compare, analyze: inputs they cannot use


def _gzip(path: Path, data: bytes, truncate: int | None = None) -> Path:
    blob = gzip.compress(data)
    path.write_bytes(blob[:truncate] if truncate else blob)
    return path


@pytest.fixture()
def bad_inputs(tmp_path, result_csv):
    data = result_csv.read_bytes()
    _gzip(tmp_path / "ok.csv.gz", data)
    _gzip(tmp_path / "trunc.csv.gz", data, truncate=len(gzip.compress(data)) // 2)
    (tmp_path / "corrupt.csv.gz").write_bytes(b"\x1f\x8bthis is not gzip at all" * 50)
    (tmp_path / "notgz.csv.gz").write_bytes(data)
    lines = data.decode().splitlines()
    lines[5] = lines[5].replace(lines[5].split(",")[2], "oops", 1)
    (tmp_path / "cell.csv").write_text("\n".join(lines) + "\n")
    (tmp_path / "unknown.csv").write_text("time,foo.bar\n0,1\n1,2\n")
    (tmp_path / "notime.csv").write_text("t,plant.X\n0,1\n")
    (tmp_path / "empty.csv").write_text("")
    (tmp_path / "header.csv").write_text("time,plant.X\n")
    (tmp_path / "binary.csv").write_bytes(bytes(range(256)) * 4)
    shutil.copy(result_csv, tmp_path / "good.csv")
    return tmp_path


PLOT_CASES = [
    ("cell.csv", ("cell.csv", "non-numeric value 'oops'", "data row 5")),
    ("unknown.csv", ("unknown.csv", "no signal the figures know", "foo.bar")),
    ("notime.csv", ("no leading 'time' column",)),
    ("empty.csv", ("cannot read result",)),
    ("header.csv", ("no data rows",)),
    ("binary.csv", ("binary.csv",)),
    ("missing.csv", ("missing.csv",)),
]


@pytest.mark.parametrize("name, needles", PLOT_CASES, ids=[c[0] for c in PLOT_CASES])
def test_plot_refuses_what_it_cannot_use(cli, bad_inputs, name, needles):
    cli(["plot", name], 2, *needles)


def test_plot_of_a_good_result(cli, bad_inputs):
    text = cli(["plot", "good.csv", "--out-dir", "figs"], 0, "good_path.png")
    assert all(Path(line).is_file() for line in text.split())


COMPARE_CASES = [
    ("corrupt.csv.gz", ("corrupt.csv.gz",)),
    ("trunc.csv.gz", ("trunc.csv.gz", "corrupt or truncated")),
    ("notgz.csv.gz", ("notgz.csv.gz",)),
    ("cell.csv", ("non-numeric value 'oops'",)),
    ("empty.csv", ("empty",)),
    ("binary.csv", ("binary.csv",)),
    ("missing.csv", ("cannot read missing.csv",)),
    ("notime.csv", ("no 'time' column",)),
]


@pytest.mark.parametrize("name, needles", COMPARE_CASES, ids=[c[0] for c in COMPARE_CASES])
def test_compare_refuses_what_it_cannot_use(cli, bad_inputs, name, needles):
    cli(["compare", "good.csv", name], 2, *needles)
    cli(["compare", name, "good.csv"], 2, *needles)


def test_compare_of_a_good_gzip_passes(cli, bad_inputs):
    cli(["compare", "good.csv", "ok.csv.gz", "--plot", "diff.png"], 0, "plot written to diff.png")
    assert Path("diff.png").is_file()


AT_CASES = [
    ("straight:50", ("straight:50", "V drive", "choose |V| <=")),
    ("straight:-50", ("V drive",)),
    ("turn:0.2,20", ("turn:0.2,20", "V drive")),
    ("turn:0", ("turn:0", "must exceed |x0|")),
    ("turn:0.001", ("turn:0.001", "must exceed |x0|")),
    ("turn:-0.01", ("must exceed |x0|",)),
    ("straight:nan", ("straight:nan", "finite number")),
    ("straight:inf", ("finite number",)),
    ("turn:nan", ("finite number",)),
    ("standstill@-5", ("standstill@-5", "negative")),
    ("standstill@nan", ("finite",)),
    ("reference:-1", ("negative",)),
    ("straight:0.2@-1", ("negative",)),
    ("straight:fast", ("'fast' is not a number",)),
    ("turn", ("expected turn:R",)),
    ("bogus:1", ("unknown operating point",)),
    ("csv:missing.csv@1", ("missing.csv", "does not exist")),
    ("csv:cell.csv@1", ("non-numeric",)),
    ("csv:good.csv@-2", ("negative",)),
    ("csv:good.csv", ("expected csv:FILE@T",)),
]


@pytest.mark.parametrize("point, needles", AT_CASES, ids=[c[0] for c in AT_CASES])
def test_analyze_refuses_points_outside_the_domain(cli, bad_inputs, point, needles):
    cli(["analyze", "paper-tracking-2", "--level", "motor", "--at", point, "--no-plot", "--no-rates",
         "--no-horizon", "--quiet"], 2, *needles)


# ------------------------------------------------------------------------------------------------------------
# 6. causes in the one-line message: FMU archives, log tagging, the FMU's last error


def _rewrite(src: Path, dest: Path, drop=(), replace=None) -> Path:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dest, "w") as zout:
        for item in zin.infolist():
            if any(item.filename.startswith(d) for d in drop):
                continue
            data = zin.read(item.filename)
            if replace and item.filename in replace:
                data = replace[item.filename]
            zout.writestr(item, data)
    return dest


ARCHIVE_CASES = [
    ({"drop": ("modelDescription.xml",)}, ("cannot read the model description",)),
    ({"replace": {"modelDescription.xml": b"<fmiModelDescription"}}, ("cannot read the model description",)),
    ({"drop": ("binaries/linux64/",)}, ("no binary for this platform", "binaries for: win64")),
    ({"drop": ("binaries/",)}, ("no binary for this platform", "binaries for: none")),
    ({"drop": ("resources/slavemodule.txt",)}, ("without resources/slavemodule.txt",)),
    ({"drop": ("resources/ssmr_kinematic_plant.py",)}, ("resources/ssmr_kinematic_plant.py", "is missing")),
    ({"replace": {"resources/slavemodule.txt": b"nosuchmodule"}}, ("resources/nosuchmodule.py", "is missing")),
    ({"raw": b"not a zip file"}, ("KinematicPlant.fmu",)),
]


@pytest.mark.parametrize("change, needles", ARCHIVE_CASES, ids=[f"archive{i}" for i in range(len(ARCHIVE_CASES))])
def test_a_broken_fmu_archive_is_named_before_loading(cli, tmp_path, system_file, change, needles):
    text = system_file.read_text()
    fmu = next(line.split('"')[1] for line in text.splitlines() if line.startswith("fmu") and "KinematicPlant" in line)
    broken = tmp_path / "broken" / "KinematicPlant.fmu"
    broken.parent.mkdir()
    if "raw" in change:
        broken.write_bytes(change["raw"])
    else:
        _rewrite(Path(fmu), broken, change.get("drop", ()), change.get("replace"))
    (tmp_path / "broken.toml").write_text(text.replace(fmu, str(broken)))
    cli(["run", "broken.toml", "--no-plot", "--quiet"], 2, "instance 'plant'", *needles, fmu_dir=False)


def _two_failers(tfmu, first_mode: int, second_mode: int = 0, **first):
    from orchestration.engine.system import Instance, System
    return System(instances=(Instance("f1", tfmu["failer"], 0.01, {"mode": first_mode, "fail_time": 0.05, **first}),
                             Instance("f2", tfmu["failer"], 0.01, {"mode": second_mode})), stop_time=0.1)


def test_fmu_messages_are_tagged_with_their_instance(tfmu):
    """fmpy's logger proxy keeps one global callback: the message of f1 must not be tagged f2."""
    from orchestration.engine.master import run_system
    received = []
    result = run_system(_two_failers(tfmu, 1), on_message=lambda *m: received.append(m))
    assert received == [("f1", "error", "giving up at t=0.05")]
    assert result.status == "discard" and result.message.startswith("instance f1 at t=0.05")
    assert "giving up at t=0.05" in result.message


def test_initialization_failure_names_the_parameter_and_the_sidecar_keeps_it(tfmu, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    system = _two_failers(tfmu, 0, min_level=-1.0)
    (tmp_path / "f.toml").write_text(system_toml(system))
    code = main(["run", "f.toml", "--no-plot", "--quiet", "--out", "f.csv"])
    err = capsys.readouterr().err
    assert_clean(code, 1, err, ("instance f1", "exitInitializationMode", "min_level must be >= 0, got -1"))
    side = json.loads(Path("f.json").read_text())
    assert side["status"] in ("error", "fatal") and "min_level must be >= 0" in side["message"]
    assert ["f1", "error", "min_level must be >= 0, got -1.0"] in side["messages"]


@pytest.mark.parametrize("mode, status, needles", [
    (1, "discard", ("doStep", "returned discard", "giving up at t=0.05")),
    (2, "fatal", ("doStep", "boom at t=0.05")),
    (3, "nan", ("output y is nan",)),
])   # the NaN is seen when f1's output is read at the next tick, t = 0.06
def test_a_failing_run_keeps_its_rows_and_names_the_cause(tfmu, tmp_path, monkeypatch, capsys, mode, status, needles):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "f.toml").write_text(system_toml(_two_failers(tfmu, mode)))
    code = main(["run", "f.toml", "--no-plot", "--quiet", "--out", "f.csv"])
    err = capsys.readouterr().err
    at = "t=0.06" if status == "nan" else "t=0.05"
    assert_clean(code, 1, err, (f"run failed ({status})", f"instance f1 at {at}", *needles, "rows computed"))
    rows = Path("f.csv").read_text().splitlines()
    assert rows[0] == "time,f1.y,f2.y" and len(rows) == 7     # t = 0 ... 0.05: the rows before the failure
    assert rows[-1].startswith("0.05")
    assert json.loads(Path("f.json").read_text())["status"] == status


# ------------------------------------------------------------------------------------------------------------
# 7. signals, SIGKILL while writing, crashes (subprocesses)


def _env(tmp_path: Path) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), str(ROOT / "components"), env.get("PYTHONPATH", "")])
    env["TMPDIR"] = str(tmp_path / "tmp")
    (tmp_path / "tmp").mkdir(exist_ok=True)
    return env


LONG = ["--level", "kinematic", "--stop-time", "30", "--rate", "reference=20000", "--rate", "kinematic=20000",
        "--rate", "plant=20000", "--output-interval", "0.01", "--no-plot"]
"""A kinematic run of some seconds of wall time."""


def _start(tmp_path, fmu_dir, argv, prelude=""):
    code = f"{prelude}\nimport sys\nfrom orchestration.cli import main\nsys.exit(main(sys.argv[1:]))\n"
    return subprocess.Popen([sys.executable, "-c", code, "--fmu-dir", str(fmu_dir), *argv], cwd=tmp_path,
                            env=_env(tmp_path), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for(proc, path: Path, timeout: float = 60.0) -> None:
    end = time.monotonic() + timeout
    while not path.exists():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < end, "timed out"
        time.sleep(0.05)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT])
def test_a_signal_mid_run_keeps_the_rows_and_the_sidecar(tmp_path, ssmr_fmu_dir, sig):
    proc = _start(tmp_path, ssmr_fmu_dir, ["run", "paper-tracking-2", *LONG, "--out", "sig.csv"])
    seen = []
    while not seen or not seen[-1].startswith("running "):   # the main run starts after this line
        seen.append(proc.stderr.readline())
        assert seen[-1] or proc.poll() is None, "".join(seen)
    time.sleep(1.0)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=120)
    err = "".join(seen) + err
    assert_clean(proc.returncode, 130, out + err, ("run stopped (interrupted)", "rows computed"))
    side = json.loads((tmp_path / "sig.json").read_text())
    assert side["status"] == "interrupted" and side["rows"] > 10
    assert (signal.Signals(sig).name if sig != signal.SIGINT else "the user") in side["message"]
    assert len((tmp_path / "sig.csv").read_text().splitlines()) == side["rows"] + 1
    assert not list((tmp_path / "tmp").glob("orchestration-*")), "unzipped FMU folders left behind"


def _slow_extract(marker: Path) -> str:
    """Prelude: fmpy.extract touches `marker`, then takes 1.5 s (a window inside the FMU set-up)."""
    return ("import time, fmpy\n"
            "orig = fmpy.extract\n"
            f"def slow(*a, **k):\n    open({str(marker)!r}, 'w').close()\n    time.sleep(1.5)\n"
            "    return orig(*a, **k)\n"
            "fmpy.extract = slow\n")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_during_fmu_set_up_ends_cleanly_as_interrupted(tmp_path, ssmr_fmu_dir, sig):
    marker = tmp_path / "extracting"
    prelude = _slow_extract(marker)
    proc = _start(tmp_path, ssmr_fmu_dir, ["run", "paper-regulation-1", *KIN, "--out", "setup.csv"], prelude)
    _wait_for(proc, marker)
    time.sleep(0.3)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=120)
    assert_clean(proc.returncode, 130, out + err, ("interrupted", "at t=0"))
    side = json.loads((tmp_path / "setup.json").read_text())
    assert side["status"] == "interrupted" and side["rows"] == 0
    assert not list((tmp_path / "tmp").glob("orchestration-*"))


def test_resolving_a_tracking_run_loads_no_fmu(tmp_path, ssmr_fmu_dir):
    """paper-tracking-2 starts from the reference's pose at t = 0: it used to run the Reference FMU for it while
    the run was resolved (a signal there ended the command before the main run); it now comes from the model
    math (`scenarios._reference_start`), so the first FMU extracted is the main run's: a SIGTERM there ends that
    run at t = 0 with its sidecar written, as in a run whose set-up is interrupted."""
    marker = tmp_path / "extracting"
    prelude = _slow_extract(marker)
    proc = _start(tmp_path, ssmr_fmu_dir, ["run", "paper-tracking-2", *KIN, "--out", "early.csv"], prelude)
    _wait_for(proc, marker)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=120)
    assert_clean(proc.returncode, 130, out + err, ("interrupted", "SIGTERM"))
    side = json.loads((tmp_path / "early.json").read_text())
    assert side["status"] == "interrupted" and side["rows"] == 0
    assert not list((tmp_path / "tmp").glob("orchestration-*"))


def test_sigkill_while_writing_keeps_the_earlier_result_and_the_next_write_cleans_up(tmp_path, ssmr_fmu_dir):
    out = tmp_path / "k" / "x.csv"
    first = _start(tmp_path, ssmr_fmu_dir, ["run", "paper-tracking-2", *KIN, "--out", str(out)])
    assert first.wait(timeout=120) == 0
    earlier = {p.name: p.read_bytes() for p in out.parent.iterdir()}
    marker = tmp_path / "writing"
    prelude = ("import time, orchestration.results as r\n"
               "orig = r._write_frame\n"
               f"def slow(frame, f):\n    f.write('time,half')\n    f.flush()\n    open({str(marker)!r}, 'w').close()\n"
               "    time.sleep(60)\n"
               "r._write_frame = slow\n")
    proc = _start(tmp_path, ssmr_fmu_dir, ["run", "paper-tracking-2", *KIN, "--stop-time", "0.04", "--out", str(out)],
                  prelude)
    _wait_for(proc, marker)
    proc.kill()
    proc.communicate(timeout=30)
    assert {p.name: p.read_bytes() for p in out.parent.iterdir() if not p.name.endswith(".tmp")} == earlier
    assert len(list(out.parent.glob(".x.csv.*.tmp"))) == 1        # what the killed write left
    again = _start(tmp_path, ssmr_fmu_dir, ["run", "paper-tracking-2", *KIN, "--out", str(out)])
    assert again.wait(timeout=120) == 0
    assert sorted(p.name for p in out.parent.iterdir()) == ["x.csv", "x.json"]   # no stray temporary file
    assert out.read_bytes() == earlier["x.csv"]


def test_a_signal_while_the_result_is_written_takes_effect_after_the_write(tmp_path, ssmr_fmu_dir):
    marker = tmp_path / "writing"
    prelude = ("import time, orchestration.results as r\n"
               "orig = r._write_frame\n"
               f"def slow(frame, f):\n    orig(frame, f)\n    open({str(marker)!r}, 'w').close()\n"
               "    time.sleep(1.5)\n"
               "r._write_frame = slow\n")
    proc = _start(tmp_path, ssmr_fmu_dir, ["run", "paper-tracking-2", *KIN, "--out", "w.csv"], prelude)
    _wait_for(proc, marker)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=120)
    assert_clean(proc.returncode, 130, out + err, ("interrupted (SIGTERM)", "CSV: w.csv"))
    side = json.loads((tmp_path / "w.json").read_text())
    assert side["status"] == "ok" and len((tmp_path / "w.csv").read_text().splitlines()) == side["rows"] + 1
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(("w.", ".w."))) == ["w.csv", "w.json"]


def test_an_internal_error_prints_one_line_and_where_the_traceback_is(tmp_path, ssmr_fmu_dir):
    prelude = ("import ssmr_cosim.ratecheck as c\n"
               "def boom(*a, **k):\n    raise ZeroDivisionError('deliberate bug')\n"
               "c.pre_check = boom\n")
    proc = _start(tmp_path, ssmr_fmu_dir, ["run", "paper-tracking-2", *KIN, "--out", "crash.csv"], prelude)
    out, err = proc.communicate(timeout=120)
    assert_clean(proc.returncode, 1, out + err, ("internal error: ZeroDivisionError: deliberate bug",
                                                 "the full traceback is in"))
    path = Path(err.split("the full traceback is in ")[1].split(" (please")[0])
    if not path.is_absolute():
        path = tmp_path / path
    assert "Traceback" in path.read_text() and "deliberate bug" in path.read_text()
    assert len(err.strip().splitlines()) == 1


def test_an_internal_error_in_process(cli, monkeypatch, tmp_path):
    import ssmr_cosim.ratecheck as c

    def boom(*a, **k):
        raise KeyError("no such thing")
    monkeypatch.setattr(c, "pre_check", boom)
    text = cli(["run", "paper-tracking-2", *KIN, "--out", "x.csv"], 1, "internal error: KeyError",
               "the full traceback is in")
    assert list((tmp_path / "results").glob("ssmr-cosim-crash-*.txt"))
    assert not Path("x.csv").exists() and "\n" not in text.strip()
