"""`ssmr-cosim sweep` end to end on Dask: the minimal study on a local cluster of 2 process workers and on an
external `dask scheduler` with two `dask worker` processes; a row equals `ssmr-cosim run` bit for bit; a
failing run and a worker killed mid-run are rows, not fatal; `--resume` runs only what is missing.
Runs are kinematic, 1-2 s."""
from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from conftest import build_fmu_fresh, dask_cluster
from test_sweep_study import MINIMAL
from orchestration.cli import main
from orchestration.engine.errors import EXIT_FAILED, EXIT_OK, ConfigError
from orchestration.sweep.engine import read_runs, run_sweep
from orchestration.sweep.study import load_study

pytestmark = pytest.mark.fmu

PROJECT = Path(__file__).resolve().parents[1]


def _write(folder: Path, text: str, name: str = "study.toml") -> Path:
    path = folder / name
    path.write_text(text)
    return path


def _rows(out: Path) -> list[dict[str, str]]:
    with open(out / "runs.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def test_minimal_study_on_two_local_workers(tmp_path, ssmr_fmu_dir, capsys):
    study = _write(tmp_path, MINIMAL)
    out = tmp_path / "out"
    code = main(["--fmu-dir", str(ssmr_fmu_dir), "sweep", str(study), "--workers", "2", "--out", str(out),
                 "--quiet"])
    printed = capsys.readouterr().out
    assert code == EXIT_OK, printed
    rows = _rows(out)
    assert list(rows[0])[:4] == ["kinematic.phi", "rate.kinematic", "status", "message"]
    assert list(rows[0])[-3:] == ["wall_s", "worker", "run_id"]
    assert [(r["kinematic.phi"], r["rate.kinematic"]) for r in rows] == [
        ("0.0", "500"), ("0.0", "1000"), ("1.0", "500"), ("1.0", "1000")]
    assert all(r["status"] == "ok" and r["message"] == "" and float(r["wall_s"]) > 0 for r in rows)
    assert all(r["worker"].startswith("tcp://127.0.0.1:") for r in rows)
    assert len({r["run_id"] for r in rows}) == 4
    assert "speed-up" in printed and "4 runs now" in printed
    side = json.loads((out / "runs.json").read_text())
    assert side["cluster"]["n_workers"] == 2 and side["summary"]["statuses"] == {"ok": 4}
    assert side["versions"]["distributed"] and side["runs"][3]["rates_hz"]["kinematic"] == 1000.0
    assert (out / "figures").is_dir() and list((out / "figures").glob("*.png"))
    # an existing runs.csv is not overwritten without --resume
    again = main(["--fmu-dir", str(ssmr_fmu_dir), "sweep", str(study), "--workers", "1", "--out", str(out),
                  "--quiet", "--no-plot"])
    assert again == 2 and "--resume" in capsys.readouterr().err


def test_rows_equal_ssmr_cosim_run_bit_for_bit(tmp_path, ssmr_fmu_dir):
    """The kept run CSVs of a sweep are byte-identical to `ssmr-cosim run` CSVs of the same settings."""
    study = _write(tmp_path, textwrap.dedent("""\
        scenario = "paper-regulation-1"
        level = "kinematic"
        stop_time = 1.0
        [axes]
        coupling = ["gauss-seidel", "jacobi"]
        "kinematic.phi" = [0.5]
        "rate.plant" = [2000]
        """))
    out = tmp_path / "out"
    summary = run_sweep(load_study(study), out, workers=2, keep_runs=True, progress=False, plot=False,
                        quiet=True, fmu_dir=ssmr_fmu_dir)
    assert summary.statuses == {"ok": 2}
    kept = sorted((out / "runs").glob("*.csv"))
    assert len(kept) == 2
    for csv_path, extra in zip(kept, ([], ["--jacobi"])):
        ref = tmp_path / f"run{len(extra)}.csv"
        assert main(["--fmu-dir", str(ssmr_fmu_dir), "run", "paper-regulation-1", "--level", "kinematic",
                     "--stop-time", "1", "--set", "kinematic.phi=0.5", "--rate", "plant=2000", *extra,
                     "--out", str(ref), "--quiet", "--no-plot"]) == EXIT_OK
        assert csv_path.read_bytes() == ref.read_bytes()
        side = json.loads(csv_path.with_suffix(".json").read_text())
        assert side["scheme"] == ("jacobi" if extra else "gauss_seidel")


def test_failing_run_is_a_row_and_resume_runs_only_what_is_missing(tmp_path, ssmr_fmu_dir):
    """kinematic.eps1 = -1 makes the FMU discard: a row with its status; then two rows are removed and
    --resume runs exactly those two, leaving the others as they were."""
    study_path = _write(tmp_path, textwrap.dedent("""\
        scenario = "paper-regulation-1"
        level = "kinematic"
        stop_time = 1.0
        [axes]
        "kinematic.eps1" = [0.01, -1.0]
        "kinematic.phi" = [0.0, 1.0]
        """))
    study = load_study(study_path)
    out = tmp_path / "out"
    summary = run_sweep(study, out, workers=2, progress=False, plot=False, quiet=True, fmu_dir=ssmr_fmu_dir)
    rows = _rows(out)
    assert summary.statuses == {"ok": 2, "discard": 2} and summary.n_run == 4
    bad = [r for r in rows if r["kinematic.eps1"] == "-1.0"]
    assert all(r["status"] == "discard" and r["message"].startswith("instance kinematic at t=0") for r in bad)
    assert all(float(r["t_fail"]) == 0.0 for r in bad)
    assert all(r["t_fail"] == "" for r in rows if r["status"] == "ok")
    # drop rows 1 and 2, resume
    with open(out / "runs.csv", newline="") as fh:
        reader = csv.DictReader(fh)
        fields, all_rows = reader.fieldnames, list(reader)
    with open(out / "runs.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        w.writerows([all_rows[0], all_rows[3]])
    seen = []
    summary = run_sweep(study, out, workers=1, resume=True, progress=False, plot=False, quiet=True,
                        fmu_dir=ssmr_fmu_dir, on_row=seen.append)
    assert summary.n_run == 2 and summary.n_skipped == 2
    assert sorted(r["run_id"] for r in seen) == sorted([all_rows[1]["run_id"], all_rows[2]["run_id"]])
    again = _rows(out)
    assert again[0] == all_rows[0] and again[3] == all_rows[3]
    skip = {"wall_s", "worker"}
    for i in (1, 2):
        assert {k: v for k, v in again[i].items() if k not in skip} == {
            k: v for k, v in all_rows[i].items() if k not in skip}
    # nothing left: resume runs nothing and starts no cluster
    summary = run_sweep(study, out, resume=True, progress=False, plot=False, quiet=True, fmu_dir=ssmr_fmu_dir)
    assert summary.n_run == 0 and summary.n_skipped == 4 and summary.n_workers == 0


def test_a_run_that_does_not_resolve_is_refused_before_any_run(tmp_path, ssmr_fmu_dir):
    study = load_study(_write(tmp_path, MINIMAL.replace('"rate.kinematic"', '"kinematic.no_such_gain"')))
    with pytest.raises(ConfigError, match=r"run 0 \(kinematic.phi = 0.0, kinematic.no_such_gain = 500\).*"
                                          r"has no variable 'no_such_gain'"):
        run_sweep(study, tmp_path / "out", workers=1, progress=False, plot=False, fmu_dir=ssmr_fmu_dir)
    assert not (tmp_path / "out").exists()


CRASHER = '''\
"""Test FMU: y = t; with crash = 1 it kills its own process (SIGKILL) at t >= 0.05 s, as a segfault would."""
import os
import signal

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real


class SweepCrasher(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.crash = 0
        self.y = 0.0
        self.register_variable(Integer("crash", causality=Fmi2Causality.parameter,
                                       variability=Fmi2Variability.fixed))
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        self.y = current_time + step_size
        if self.crash and current_time >= 0.05:
            os.kill(os.getpid(), signal.SIGKILL)
        return True
'''


@pytest.fixture(scope="module")
def crasher_system(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("crasher")
    script = folder / "sweep_crasher.py"
    script.write_text(CRASHER)
    fmu = build_fmu_fresh(script, folder)
    system = folder / "crasher-system.toml"
    system.write_text(f'stop_time = 0.2\noutput_interval = 0.1\n[instances.c]\nfmu = "{fmu}"\nstep = 0.01\n')
    return system


def test_killed_worker_loses_only_its_run(tmp_path, crasher_system):
    """The run whose pythonfmu FMU kills its worker process (a pythonfmu run is not supervised: nothing names the
    call) is retried once, then recorded as worker_lost; the other runs complete on the restarted workers."""
    study = load_study(_write(tmp_path, f'scenario = "{crasher_system}"\n'
                                        '[zip.z]\n"c.crash" = [0, 1, 0, 0]\n"rate.c" = [100, 100, 50, 20]\n'))
    out = tmp_path / "out"
    summary = run_sweep(study, out, workers=2, progress=False, plot=False, quiet=True)
    rows = _rows(out)
    assert [r["status"] for r in rows] == ["ok", "worker_lost", "ok", "ok"]
    assert "the worker process died running it (retried)" in rows[1]["message"]
    assert summary.statuses == {"ok": 3, "worker_lost": 1} and not summary.interrupted
    # a lost run is run again by --resume (it may have been a transient kill)
    summary = run_sweep(study, out, workers=1, resume=True, progress=False, plot=False, quiet=True)
    assert summary.n_run == 1 and summary.statuses == {"ok": 3, "worker_lost": 1}


@pytest.fixture(scope="module")
def external_cluster(tmp_path_factory):
    """A `dask scheduler` and two `dask worker` processes (one thread each) on 127.0.0.1."""
    env = dict(os.environ, DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES="1",
               DASK_DISTRIBUTED__SCHEDULER__WORKER_SATURATION="1.0",
               PYTHONPATH=os.pathsep.join([str(PROJECT), str(PROJECT / "components"),
                                           os.environ.get("PYTHONPATH", "")]))
    with dask_cluster(tmp_path_factory.mktemp("dask"), env) as address:
        yield address


def test_minimal_study_on_an_external_cluster(tmp_path, ssmr_fmu_dir, external_cluster, capsys):
    study = _write(tmp_path, MINIMAL)
    out = tmp_path / "out"
    code = main(["--fmu-dir", str(ssmr_fmu_dir), "sweep", str(study), "--scheduler", external_cluster,
                 "--out", str(out), "--quiet", "--no-plot"])
    assert code == EXIT_OK, capsys.readouterr()
    rows = _rows(out)
    assert [r["status"] for r in rows] == ["ok"] * 4
    assert len({r["worker"] for r in rows}) == 2     # runs from both external workers
    side = json.loads((out / "runs.json").read_text())
    assert side["cluster"]["scheduler"] == external_cluster and len(side["cluster"]["workers"]) == 2
    # the same study on the local cluster gives the same rows (but for wall time and worker)
    local = tmp_path / "local"
    run_sweep(load_study(study), local, workers=1, progress=False, plot=False, quiet=True, fmu_dir=ssmr_fmu_dir)
    skip = ("wall_s", "worker")
    assert [{k: v for k, v in r.items() if k not in skip} for r in _rows(local)] == [
        {k: v for k, v in r.items() if k not in skip} for r in rows]
    assert main(["sweep", str(study), "--scheduler", external_cluster, "--workers", "2", "--out",
                 str(tmp_path / "x"), "--quiet"]) == 2


def test_ctrl_c_keeps_finished_rows_and_resume_completes(tmp_path, ssmr_fmu_dir):
    """SIGINT to the whole process group (as Ctrl-C in a terminal) after two rows: exit 130, the finished rows
    are in runs.csv, no worker process is left; --resume then runs exactly the rest."""
    import signal
    study = _write(tmp_path, MINIMAL.replace("stop_time = 2.0", "stop_time = 20.0").replace(
        '"rate.kinematic" = [500, 1000]', '"kinematic.k1" = [0.5, 0.6, 0.7, 0.8]'))
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(PROJECT), str(PROJECT / "components"),
                                                       os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.Popen([sys.executable, "-m", "orchestration.cli", "--fmu-dir", str(ssmr_fmu_dir), "sweep",
                             str(study), "--workers", "2", "--out", str(out), "--no-plot"], env=env,
                            start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            # a terminal's foreground job: SIGINT at its default even when this suite runs as a
                            # background job (`cmd &` in a script ignores SIGINT, and the child inherits it)
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(read_runs(out / "runs.csv") if (out / "runs.csv").exists() else []) < 2:
        time.sleep(0.1)
    before = len(read_runs(out / "runs.csv"))
    os.killpg(proc.pid, signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, f"{before} of 8 rows when the signal was sent; {stderr}"
    assert "interrupted" in stderr and "Traceback" not in stderr
    done = read_runs(out / "runs.csv")
    assert 2 <= len(done) < 8 and all(r["status"] == "ok" for r in done)
    time.sleep(1.0)
    ps = subprocess.run(["ps", "-o", "pid=,stat=,args=", "-g", str(proc.pid)], capture_output=True, text=True)
    left = [line for line in ps.stdout.splitlines() if "Z" not in line.split()[1]]   # exited, not yet reaped
    assert left == []       # no process of the group is left running (the workers are gone too)
    summary = run_sweep(load_study(study), out, workers=2, resume=True, progress=False, plot=False, quiet=True,
                        fmu_dir=ssmr_fmu_dir)
    assert summary.n_skipped == len(done) and summary.n_run == 8 - len(done) and summary.statuses == {"ok": 8}


def test_run_list_with_worker_and_client_metrics(tmp_path, ssmr_fmu_dir):
    """A [[runs]] study with a client's metrics hooked in (`Metric`): the validation's outcome on the worker,
    and a stand-in for a verdict on the client, in study order, that records its calls (one raises: its cells
    stay empty, the sweep goes on); an axis a run leaves out is an empty cell; --resume computes the client's
    cells a kept row lacks, without a run."""
    from orchestration.sweep.metrics import Metric
    from orchestration.validation import outcome
    calls = []

    def verdict(resolved):
        calls.append(resolved.system.scheme)
        hz = {i.name: 1.0 / i.step for i in resolved.system.instances}
        if hz["plant"] == 500.0:
            raise RuntimeError("no trajectory")
        return {"guess": "unstable" if hz["kinematic"] < 100 else "stable", "why": f"made up at {hz['kinematic']:g} Hz"}

    metrics = {"outcome": outcome.METRIC, "guess": Metric(("guess", "why"), of_resolved=verdict)}
    study_path = _write(tmp_path, textwrap.dedent("""\
        stop_time = 2.0
        [metrics]
        names = ["late_error", "outcome", "guess"]
        bounds = "paper"
        [[runs]]
        scenario = "paper-regulation-2"
        level = "kinematic"
        label = "slow"
        "rate.kinematic" = 50.0
        output_interval = 0.02
        [[runs]]
        scenario = "paper-regulation-2"
        level = "kinematic"
        coupling = "jacobi"
        label = "plant"
        "rate.plant" = 500.0
        [[runs]]
        scenario = "paper-regulation-2"
        level = "kinematic"
        label = "defaults"
        """))
    with pytest.raises(ConfigError, match="unknown metric.s. guess"):
        load_study(study_path, {"outcome": outcome.METRIC})
    out = tmp_path / "out"
    summary = run_sweep(load_study(study_path, metrics), out, workers=1, progress=False, plot=False, quiet=True,
                        fmu_dir=ssmr_fmu_dir)
    assert summary.statuses == {"ok": 3} and calls == ["gauss_seidel", "jacobi", "gauss_seidel"]
    rows = _rows(out)
    assert list(rows[0])[-5:] == ["guess", "why", "wall_s", "worker", "run_id"]
    assert [r["label"] for r in rows] == ["slow", "plant", "defaults"]
    assert rows[0]["rate.plant"] == "" and rows[1]["rate.kinematic"] == "" and rows[2]["coupling"] == ""
    assert [r["guess"] for r in rows] == ["unstable", "", "stable"] and rows[0]["why"] == "made up at 50 Hz"
    assert rows[1]["why"] == ""
    # 2 s of regulation-2 from its start: the errors are far above 10 x the paper bounds (after 25 s: no row,
    # so the late ratio is infinite)
    assert all(r["outcome"] == "diverged" and r["late_bound_ratio"] == "inf" for r in rows)
    assert rows[0]["late_alternation"] != "" and rows[0]["late_limit_share"] == ""
    # a kept row without the client's cells (a sweep stopped before they were known) gets them on --resume
    with open(out / "runs.csv", newline="") as fh:
        reader = csv.DictReader(fh)
        fields, kept = reader.fieldnames, list(reader)
    kept[2].update(guess="", why="")
    with open(out / "runs.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        w.writerows(kept)
    calls.clear()
    summary = run_sweep(load_study(study_path, metrics), out, resume=True, progress=False, plot=False, quiet=True,
                        fmu_dir=ssmr_fmu_dir)
    assert summary.n_run == 0 and summary.n_workers == 0 and calls == ["jacobi", "gauss_seidel"]
    assert _rows(out)[2]["guess"] == "stable" and _rows(out)[:2] == rows[:2]


def test_the_verdict_metric_is_the_check_of_the_resolved_run(monkeypatch):
    """The validation's verdict metric maps the rate check's verdict of a resolved run to its columns (the
    reason on one line); a check that raises gives no verdict and says why."""
    import types
    from orchestration.validation import ratecheck

    def predict(resolved):
        if resolved.name == "broken":
            raise RuntimeError("no trajectory")
        return ratecheck.Prediction("unstable", 3.5, 1.5, ("growth",), "made up at 50 Hz", "psi")
    monkeypatch.setattr(ratecheck, "predict", predict)
    assert ratecheck.METRIC.of_resolved(types.SimpleNamespace(name="ok")) == {
        "predicted": "unstable", "predicted_reason": "made up at 50 Hz", "predicted_first_time": 1.5,
        "predicted_mode": "psi"}
    broken = ratecheck.METRIC.of_resolved(types.SimpleNamespace(name="broken"))
    assert broken["predicted"] == "" and broken["predicted_reason"] == "check failed: RuntimeError: no trajectory"


def _worker_model_math(view):
    from orchestration.compiled import mode
    return {"model_math": mode()}


def test_the_workers_run_the_clients_model_math(tmp_path, ssmr_fmu_dir):
    """The worker processes make the client's choice of model math (`FmuPlugin`): compiled when the client
    runs compiled (and the workers have the build), pure Python when it runs pure Python. Seen through a
    worker-side metric hook."""
    from orchestration.compiled import mode
    from orchestration.sweep.metrics import Metric
    study = load_study(_write(tmp_path, MINIMAL.replace("[0.0, 1.0]", "[0.0]").replace("[500, 1000]", "[1000]")
                              + '[metrics]\nnames = ["math"]\n'),
                       {"math": Metric(("model_math",), of_run=_worker_model_math)})
    run_sweep(study, tmp_path / "out", workers=1, progress=False, plot=False, quiet=True, fmu_dir=ssmr_fmu_dir)
    assert [r["model_math"] for r in _rows(tmp_path / "out")] == [mode()]
