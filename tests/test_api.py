"""The Python API (`ssmr_cosim`): the same resolution, errors and results as the command line."""
from __future__ import annotations

import json

import pandas as pd
import pytest

import ssmr_cosim
from orchestration.cli import main
from orchestration.engine.errors import EXIT_OK
from ssmr_cosim.options import run_options

KIN = dict(level="kinematic", stop_time=0.5)


@pytest.fixture()
def cache(tmp_path, monkeypatch):
    """The rate check's cache in a fresh user cache (its kind ``check``)."""
    from orchestration.check import book
    monkeypatch.setenv("SSMR_COSIM_CACHE_DIR", str(tmp_path / "cache"))
    book.forget()
    yield tmp_path / "cache" / "check"
    book.forget()


def test_options_from_values_and_from_texts_are_one_resolution():
    values = run_options(level="motor", set={"kinematic.k1": 0.5, "plant.model": "1"}, rates={"kinematic": 200})
    texts = run_options(level="motor", set=["kinematic.k1=0.5", "plant.model=1"], rates=["kinematic=200"])
    assert (values.sets, values.rates, values.level) == (texts.sets, texts.rates, texts.level)
    assert values.texts == {"plant.model": "1"} and texts.texts == {"kinematic.k1": "0.5", "plant.model": "1"}
    assert values.sets == (("kinematic", "k1", 0.5), ("plant", "model", 1))
    assert dict(values.rates) == {"kinematic": 200.0}


@pytest.mark.parametrize("kwargs, needle", [
    (dict(set={"k1": 0.5}), "set 'k1': expected 'instance.parameter' keys"),
    (dict(set=["k1=0.5"]), "--set 'k1=0.5': expected instance.parameter=value"),
    (dict(rates=["kinematic=fast"]), "--rate 'kinematic=fast': expected instance=HZ with HZ > 0"),
    (dict(rates={"kinematic": -1}), "--rate kinematic=-1: expected a rate in Hz > 0"),
    (dict(level="kinematik"), "--level 'kinematik': unknown level"),
    (dict(stop_time=-1.0), "--stop-time"),
])
def test_bad_options_are_refused_naming_them(kwargs, needle):
    with pytest.raises(ssmr_cosim.ConfigError, match=None) as info:
        run_options(**kwargs)
    assert needle in str(info.value)


def test_a_resolved_run_takes_no_overrides(ssmr_fmu_dir):
    resolved = ssmr_cosim.resolve("paper-tracking-2", fmu_dir=ssmr_fmu_dir, **KIN)
    assert ssmr_cosim.resolve(resolved) is resolved
    with pytest.raises(ssmr_cosim.ConfigError, match="a resolved run takes no overrides \\(level\\)"):
        ssmr_cosim.resolve(resolved, level="motor")


def test_the_api_and_the_command_line_refuse_alike(ssmr_fmu_dir, capsys):
    with pytest.raises(ssmr_cosim.ConfigError) as info:
        ssmr_cosim.run("no-such-scenario", fmu_dir=ssmr_fmu_dir)
    assert main(["--fmu-dir", str(ssmr_fmu_dir), "run", "no-such-scenario"]) == 2
    assert capsys.readouterr().err.strip() == f"error: {' '.join(str(info.value).split())}"


def test_run_returns_the_frame_the_verdict_and_the_resolved_run(ssmr_fmu_dir, tmp_path, monkeypatch, cache):
    monkeypatch.chdir(tmp_path)
    said = []
    r = ssmr_cosim.run("paper-tracking-2", rates={"kinematic": 200}, fmu_dir=ssmr_fmu_dir, on_message=said.append,
                       **KIN)
    assert r.success and r.status == "ok" and r.csv is None and not list(tmp_path.glob("results/*-kinematic"))
    assert list(r.frame.columns[:1]) == ["time"] and r.frame["time"].iloc[-1] == pytest.approx(0.5)
    assert r.resolved.info["rates_hz"]["kinematic"] == 200 and r.resolved.level == "kinematic"
    assert tuple(said) == r.messages and said[-1].kind == "info" and said[-1].text.startswith("running")
    from orchestration.check import Case, verdict
    own = verdict(Case.from_run(r.resolved))      # read back from the cache the run filled
    assert own.cached and r.verdict.status == own.status.value and r.verdict.status in set(ssmr_cosim.Status)
    assert r.verdict.findings == tuple(own.kinds) and r.verdict.message == own.summary()


def test_the_verdict_says_when_nothing_was_checked(ssmr_fmu_dir, monkeypatch, cache):
    r = ssmr_cosim.run("paper-tracking-2", fmu_dir=ssmr_fmu_dir, check=False, **KIN)
    assert r.verdict.status == ssmr_cosim.Status.NOT_CHECKED and "check=False" in r.verdict.message
    monkeypatch.setenv("SSMR_COSIM_HORIZON", "off")
    r = ssmr_cosim.run("paper-tracking-2", fmu_dir=ssmr_fmu_dir, **KIN)
    assert r.verdict.status == "not checked" and "SSMR_COSIM_HORIZON=off" in r.verdict.message
    assert not cache.exists()


def test_run_writes_what_the_command_line_writes(ssmr_fmu_dir, tmp_path, cache):
    api = ssmr_cosim.run("paper-tracking-2", set={"kinematic.k1": 0.7}, fmu_dir=ssmr_fmu_dir, out=tmp_path / "a.csv",
                         plot=False, **KIN)
    assert main(["--fmu-dir", str(ssmr_fmu_dir), "run", "paper-tracking-2", "--level", "kinematic", "--stop-time",
                 "0.5", "--set", "kinematic.k1=0.7", "--no-plot", "--quiet", "--out", str(tmp_path / "b.csv")]) \
        == EXIT_OK
    assert api.csv.read_bytes() == (tmp_path / "b.csv").read_bytes()
    a, b = (json.loads((tmp_path / f"{n}.json").read_text()) for n in "ab")
    assert a["command"].startswith("ssmr_cosim.run('paper-tracking-2'") and "ssmr-cosim" not in a["command"]
    drop = ("command", "csv", "wall_seconds", "fmu_seconds", "setup_seconds", "overhead")
    assert {k: v for k, v in a.items() if k not in drop} == {k: v for k, v in b.items() if k not in drop}
    assert api.sidecar == tmp_path / "a.json" and api.figures == ()


def test_compare_takes_files_frames_and_runs(ssmr_fmu_dir, tmp_path, cache):
    one = ssmr_cosim.run("paper-tracking-2", fmu_dir=ssmr_fmu_dir, out=tmp_path / "one.csv", plot=False,
                         check=False, **KIN)
    other = ssmr_cosim.run("paper-tracking-2", rates={"kinematic": 100}, fmu_dir=ssmr_fmu_dir, check=False, **KIN)
    assert ssmr_cosim.compare(one.csv, one.frame).passed
    report = ssmr_cosim.compare(one, other, signals=["kinematic.v_d"], plot=tmp_path / "d.png")
    assert not report.passed and report.reference == str(one.csv) and report.actual == "actual"
    assert (tmp_path / "d.png").stat().st_size > 0
    table = report.to_frame()
    assert isinstance(table, pd.DataFrame) and list(table["name"]) == ["kinematic.v_d"]
    with pytest.raises(ssmr_cosim.ConfigError, match="method"):
        ssmr_cosim.compare(one, other, method="nearest")
    with pytest.raises(ssmr_cosim.ConfigError, match="--plot"):
        ssmr_cosim.compare(one.csv, other, plot=one.csv)        # would overwrite an input
