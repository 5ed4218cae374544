"""The sweep engine: resolve every run on the client, run them on Dask workers, write one row per run.

Each run of a study is resolved here, on the client, by `orchestration.runspec.resolve_run` (the same
resolution as ``ssmr-cosim run``; missing or stale FMUs are built then, in a fresh interpreter, before anything
is submitted). The resolved `System` is shipped to a worker, which runs it with
`orchestration.engine.master.run_system` and returns the metrics, a short trace for the figures and, with
``keep_runs``, the whole `CosimResult`; the client writes every file.

Cluster. By default a `dask.distributed.LocalCluster` of process workers with one thread each (pythonfmu
FMUs serialize on the interpreter lock, so a second thread in a worker only adds hand-offs); with a scheduler
address an existing cluster is used instead. The project's FMUs go to the workers as bytes in a worker plugin
(`FmuPlugin`, registered once; a restarted worker gets it again), written into the worker's local folder, so a
worker on another machine needs the installed package but neither the client's files nor a build.

Isolation. A run that fails (discard, error, fatal, NaN) or raises is a row with its status. A run whose FMU
crashes the master's process (a signal, an exit) or does not return from a call within the system's
``call_timeout`` is a row with status ``crashed`` or ``timed_out``, final like any failure: the master runs in a
process of its own (`orchestration.engine.run_system`), so the worker lives on. A worker process that dies all
the same loses only its run, which the scheduler retries on another worker (``allowed-failures``: 1 on the
local cluster, the cluster's own setting on an existing one), and then it is a row with status ``worker_lost``,
which ``resume`` runs again.
The local scheduler gives each worker one run at a time (``worker-saturation`` 1.0), so a dying worker takes
no queued run with it (an existing cluster should be started with the same two settings, see docs/sweep.md).
Ctrl-C cancels what is queued and keeps the finished rows. ``resume`` skips the runs already in ``runs.csv``,
identified by `run_hash` of the resolved run.

Worker processes end as any Python process does: the FMU loader of the project's FMUs (components/fmuloader.py)
keeps a process that hosts pythonfmu libraries from aborting at interpreter finalization (PythonFMU #228).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import os
import signal
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from distributed import WorkerPlugin

from ..compiled import mode as model_math, use_model_math
from ..engine.errors import ConfigError
from ..engine.system import System
from ..files import atomic_write
from ..fmus import fmu_stamp
from ..runspec import ResolvedRun, resolve_run
from .figures import plot_study
from .metrics import (Metric, MetricSettings, TORQUE, VOLTAGE, client_columns, compute_metrics, metric_columns,
                      reachable_bounds)
from .runs import RUNS_CSV, read_runs, write_runs
from .study import Study, StudyRun, expand_study

__all__ = ["SweepTask", "RunOutcome", "SweepSummary", "FmuPlugin", "run_hash", "run_task", "run_sweep",
           "SIDECAR", "RERUN_STATUSES", "TRACE_COLUMNS"]

logger = logging.getLogger(__name__)

SIDECAR = "runs.json"
RERUN_STATUSES = ("worker_lost", "interrupted", "cancelled")
"""Rows that ``resume`` runs again (the others are final: a failing run fails again, a crashing FMU crashes again)."""
TRACE_COLUMNS = ("time", "plant.X", "plant.Y", "plant.theta", "kinematic.delta_d") + tuple(
    c for group in TORQUE + VOLTAGE for c in group)
"""Signals kept per run (``traces/<run_id>.npz``) for the figures, when the level records them."""
_FIXED_COLUMNS = ("status", "message")
_TAIL_COLUMNS = ("wall_s", "worker", "run_id")
_WORKER_FMUS: dict[str, Path] = {}
"""In a worker process: FMU content digest -> local file (written by `FmuPlugin.setup`)."""


# ----------------------------------------------------------------------------------------------------------------
# identity of a run

def _fmu_identity(path: Path) -> str:
    """The FMU source stamp of a project FMU, else the file's sha256 (a foreign FMU)."""
    stamp = fmu_stamp(path)
    return f"stamp:{stamp}" if stamp is not None else f"sha256:{_file_digest(path)}"


def _file_digest(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _exact(value: Any) -> Any:
    if isinstance(value, float):
        return float.hex(value)
    return value


def run_hash(system: System) -> str:
    """The identity of a resolved run: sha256 over FMU source stamps, parameters, rates, coupling, times.

    FMU files count by their source stamp (by content for FMUs without one), not by path, so the same run in
    another folder or on another machine has the same hash. Floats count exactly (``float.hex``).

    Returns
    -------
    str
        64 hex digits.
    """
    doc = {
        "instances": [[inst.name, _fmu_identity(inst.fmu), _exact(inst.step),
                       sorted([k, type(v).__name__, _exact(v)] for k, v in inst.parameters.items())]
                      for inst in system.instances],
        "connections": [[c.source, c.target] for c in system.connections],
        "times": [_exact(system.start_time), _exact(system.stop_time), _exact(system.output_interval),
                  _exact(system.base_step)],
        "scheme": system.scheme,
        "outputs": list(system.outputs) if system.outputs is not None else None,
    }
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


# ----------------------------------------------------------------------------------------------------------------
# the worker side

class FmuPlugin(WorkerPlugin):
    """Worker plugin: writes the sweep's FMUs into each worker's local folder.

    Parameters
    ----------
    blobs : mapping of str to (str, bytes)
        Content digest -> (file name, FMU bytes).
    model_math : {"compiled", "python"}
        The client's model math (`orchestration.compiled.mode`): a worker chooses pure Python if the client
        runs it, else the compiled modules if it has them.

    Notes
    -----
    Registered with `distributed.Client.register_plugin` (Dask calls `setup` on every worker, also on
    workers that join later, e.g. after a crash).
    """

    name = "ssmr-cosim-sweep-fmus"
    idempotent = False

    def __init__(self, blobs: Mapping[str, tuple[str, bytes]], model_math: str = "python") -> None:
        self.blobs = dict(blobs)
        self.model_math = model_math

    def setup(self, worker: Any) -> None:
        """Choose the worker's model math, write every FMU not yet present into
        ``<worker local directory>/ssmr-fmus/<digest>/``."""
        # a spawned worker starts with the client's sys.path, which holds the resources folder of every
        # pythonfmu FMU the client instantiated: its modelmath (compiled, bundled) must not be the worker's
        sys.path[:] = [p for p in sys.path if not _fmu_resources(p)]
        try:
            use_model_math("python" if self.model_math == "python" else "auto")
        except ConfigError as exc:      # a worker that imported modelmath already keeps it (the same numbers)
            logger.warning("worker model math: %s", exc)
        root = Path(worker.local_directory) / "ssmr-fmus"
        for digest, (name, data) in self.blobs.items():
            path = root / digest[:16] / name
            if not path.exists():
                atomic_write(path, lambda f, data=data: f.write(data), binary=True, mkdir=True)
            _WORKER_FMUS[digest] = path


def _fmu_resources(entry: str) -> bool:
    """Whether a sys.path entry is the ``resources`` folder of an unzipped FMU."""
    path = Path(entry) if entry else None
    return path is not None and path.name == "resources" and (path.parent / "modelDescription.xml").is_file()


@dataclass(frozen=True)
class SweepTask:
    """What a worker gets for one run.

    Parameters
    ----------
    index : int
        Run index in the study.
    run_id : str
        `run_hash` of the system.
    system : System
        The resolved run (FMU paths of the client).
    fmus : mapping of str to str
        Instance -> content digest of its FMU (the worker's copy, see `FmuPlugin`).
    metrics : MetricSettings
    settle_time : float
        Resolved settle time of this run [s].
    bounds : mapping, optional
        Resolved bounds for ``meets_bounds``.
    keep_result : bool
        Return the whole `CosimResult` (``--keep-runs``).
    """

    index: int
    run_id: str
    system: System
    fmus: Mapping[str, str]
    metrics: MetricSettings
    settle_time: float
    bounds: Mapping[str, float] | None
    keep_result: bool = False


@dataclass(frozen=True)
class RunOutcome:
    """What a worker returns for one run (or what the client records for a crashed one)."""

    index: int
    run_id: str
    status: str
    message: str
    metrics: Mapping[str, Any]
    wall_s: float
    worker: str
    trace: Mapping[str, np.ndarray] = field(default_factory=dict)
    result: Any = None


def _local_system(task: SweepTask) -> System:
    """The task's system with FMU paths of this worker's copies (the client's paths if there are none)."""
    instances = []
    for inst in task.system.instances:
        local = _WORKER_FMUS.get(task.fmus.get(inst.name, ""))
        instances.append(dataclasses.replace(inst, fmu=local) if local is not None else inst)
    return dataclasses.replace(task.system, instances=tuple(instances))


def _worker_address() -> str:
    try:
        from distributed import get_worker
        return get_worker().address
    except (ImportError, ValueError):
        return "local"


def _keep_quiet(instance: str, status: str, text: str) -> None:
    """FMU messages stay in the result (`CosimResult.messages`, the kept sidecars), not on the worker's stderr."""


def run_task(task: SweepTask) -> RunOutcome:
    """Run one sweep task (on a worker): `run_system`, then the metrics; never raises for a failing run.

    A run that fails gives its status (``discard``, ``error``, ``fatal``, ``nan``, ``interrupted``, ``crashed``,
    ``timed_out``: the master's process died or hung in an FMU call, the worker did not); an exception (e.g. a
    `ConfigError` of the master) gives ``exception`` with its type and message.
    """
    from ..engine.master import run_system
    address = _worker_address()
    started = time.perf_counter()
    try:
        result = run_system(_local_system(task), on_message=_keep_quiet, timing=False)
    except Exception as exc:
        return RunOutcome(task.index, task.run_id, "exception", f"{type(exc).__name__}: {exc}",
                          {}, time.perf_counter() - started, address)
    wall = time.perf_counter() - started
    failed_at = getattr(result.error, "time", None)
    metrics = compute_metrics(result.frame, task.metrics, settle_time=task.settle_time, completed=result.success,
                              failed_at=failed_at, bounds=task.bounds, system=_local_system(task))
    trace = {c: result.frame[c].to_numpy() for c in TRACE_COLUMNS if c in result.frame.columns}
    return RunOutcome(task.index, task.run_id, result.status, result.message, metrics, wall, address, trace,
                      result if task.keep_result else None)


def _client_values(metrics: list[Metric], resolved: ResolvedRun) -> dict[str, str]:
    """The cells of the client's metrics (`Metric.of_resolved`) of one run; a metric that raises leaves its
    cells empty and is logged (a client's metric never stops a sweep)."""
    out: dict[str, str] = {}
    for metric in metrics:
        try:
            out.update({k: _cell(v) for k, v in metric.of_resolved(resolved).items()})
        except Exception as exc:
            logger.warning("a metric of %s failed: %s: %s", resolved.name, type(exc).__name__, exc)
    return out


def _probe() -> dict[str, Any]:
    """What a worker runs before the sweep: its versions (the client records them and warns on a mismatch)."""
    from ..results import package_versions
    return {"versions": package_versions(), "orchestration": str(Path(__file__).resolve().parents[1])}


# ----------------------------------------------------------------------------------------------------------------
# the client side

@dataclass(frozen=True)
class SweepSummary:
    """What `run_sweep` did.

    Parameters
    ----------
    out_dir : pathlib.Path
    csv, sidecar : pathlib.Path
        ``runs.csv`` and ``runs.json``.
    figures : list of pathlib.Path
    n_runs : int
        Runs of the study.
    n_run : int
        Runs run now (the others were in ``runs.csv`` already, or interrupted).
    n_skipped : int
        Runs skipped by ``resume``.
    statuses : dict
        Status -> number of rows in ``runs.csv``.
    wall_seconds : float
        From the first submission to the last row [s].
    run_seconds : float
        Sum of the wall seconds of the runs run now [s] (what one worker would take back to back).
    workers : tuple of str
        Addresses of the workers that ran rows now.
    n_workers : int
        Workers of the cluster at the start.
    interrupted : bool
        Ctrl-C stopped the sweep.
    """

    out_dir: Path
    csv: Path
    sidecar: Path
    figures: list[Path]
    n_runs: int
    n_run: int
    n_skipped: int
    statuses: dict[str, int]
    wall_seconds: float
    run_seconds: float
    workers: tuple[str, ...]
    n_workers: int
    interrupted: bool


def _columns(study: Study) -> list[str]:
    return [ax.name for ax in study.axes] + list(_FIXED_COLUMNS) + list(metric_columns(study.metrics)) + list(
        _TAIL_COLUMNS)


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (float, np.floating)):
        return "" if math.isnan(value) else repr(float(value))
    if isinstance(value, (np.integer,)):
        return str(int(value))
    return str(value)


def _row(run: StudyRun, outcome: RunOutcome, columns: list[str]) -> dict[str, str]:
    row = {name: _cell(value) for name, value in run.values.items()}
    row.update(status=outcome.status, message=" ".join(outcome.message.split()), wall_s=_cell(outcome.wall_s),
               worker=outcome.worker, run_id=outcome.run_id)
    for col in columns:
        if col in outcome.metrics:
            row[col] = _cell(outcome.metrics[col])
    return row


def _resolve_all(study: Study, runs: list[StudyRun]) -> list[ResolvedRun]:
    resolved = []
    for run in runs:
        try:
            resolved.append(resolve_run(run.source, run.options))
        except ConfigError as exc:
            values = ", ".join(f"{k} = {v!r}" for k, v in run.values.items())
            raise ConfigError(f"{_where(study)}: run {run.index} ({values}): {exc}") from None
    return resolved


def _where(study: Study) -> str:
    return str(study.path) if study.path is not None else study.name


def _settle_and_bounds(study: Study, resolved: ResolvedRun) -> tuple[float, Mapping[str, float] | None]:
    settings = study.metrics
    settle = settings.settle_time
    if settle is None:
        settle = float(resolved.paper.get("settling_time", resolved.system.stop_time / 2))
    bounds = settings.bounds
    if bounds in ("paper", "reachable"):
        missing = [k for k in ("X_err", "Y_err", "theta_err") if k not in resolved.paper]
        if missing:
            raise ConfigError(f"{_where(study)} [metrics]: bounds = \"paper\", but {resolved.name} has no [paper] "
                              f"{', '.join(missing)}; give the bounds as a table instead")
        bounds = {k: float(resolved.paper[k]) for k in ("X_err", "Y_err", "theta_err")}
        if settings.settle_time is None and "settling_time" in resolved.paper:
            settle = float(resolved.paper["settling_time"])
        if settings.bounds == "reachable":
            bounds = reachable_bounds(bounds, _delta_d(resolved, settle))
    return settle, bounds


def _delta_d(resolved: ResolvedRun, t: float) -> float:
    """delta_d(t) (102) of the run's kinematic controller (its parameters, else the FMU defaults)."""
    from modelmath.interfaces import INTERFACES
    from modelmath.kinematic_law import delta_d
    inst = next((i for i in resolved.system.instances if i.name == "kinematic"), None)
    if inst is None:
        raise ConfigError(f"{resolved.name}: bounds = \"reachable\" needs the kinematic controller's delta_d, and "
                          "the run has no instance named kinematic; give bounds = \"paper\" or a table")
    return delta_d(t, INTERFACES["KinematicController"].params(dict(inst.parameters)))[0]


def _study_record(study: Study, runs: list[StudyRun], resolved: list[ResolvedRun], ids: list[str],
                  settles: list[float], bounds: list[Any]) -> dict[str, Any]:
    return {
        "name": study.name, "file": str(study.path) if study.path else None, "description": study.description,
        "study": study.raw,
        "axes": {ax.name: list(ax.values) for ax in study.axes},
        "zip_groups": [[ax.name for ax in factor] for factor in study.factors if len(factor) > 1],
        "metrics": {"names": list(study.metrics.names), "settle_time": study.metrics.settle_time,
                    "bounds": study.metrics.bounds, "divergence": study.metrics.divergence,
                    "reversal_band": study.metrics.reversal_band, "columns": list(metric_columns(study.metrics))},
        "runs": [{"index": run.index, "run_id": rid, "values": dict(run.values), "source": run.source,
                  "name": res.name, "level": res.level, "scheme": res.system.scheme,
                  "stop_time": res.system.stop_time, "output_interval": res.system.output_interval,
                  "rates_hz": res.info.get("rates_hz"), "parameters": res.info.get("parameters"),
                  "settle_time": settle, "bounds": bnd,
                  "fmus": {i.name: _fmu_identity(i.fmu) for i in res.system.instances}}
                 for run, res, rid, settle, bnd in zip(runs, resolved, ids, settles, bounds)],
    }


_TLS_HINT = ("; for a TLS scheduler give the client's certificate, key and authority in Dask's configuration "
             "(distributed.comm.tls.ca-file, distributed.comm.tls.client.cert and .key, e.g. as "
             "DASK_DISTRIBUTED__COMM__TLS__CA_FILE=...; docs/sweep.md)")


def _start_cluster(workers: int | None, scheduler: str | None, quiet: bool):
    """(client, cluster or None, number of workers)."""
    import dask
    from distributed import Client, LocalCluster
    if scheduler is not None:
        try:
            client = Client(scheduler, timeout=20)
        except (OSError, TimeoutError) as exc:
            raise ConfigError(f"--scheduler {scheduler}: cannot connect ({exc}); start one with "
                              "`dask scheduler` and `dask worker <address>`, or drop --scheduler"
                              + (_TLS_HINT if scheduler.startswith("tls://") else "")) from None
        except (TypeError, ValueError) as exc:    # tls:// without certificates: "TLS expects a `ssl_context` ..."
            raise ConfigError(f"--scheduler {scheduler}: cannot connect ({exc}){_TLS_HINT}") from None
        n = len(client.scheduler_info(n_workers=-1)["workers"])
        if n == 0:
            client.close()
            raise ConfigError(f"--scheduler {scheduler}: the cluster has no workers; start some with "
                              f"`dask worker {scheduler}`")
        return client, None, n
    n = workers if workers is not None else max(1, len(os.sched_getaffinity(0)))
    logging.getLogger("distributed").setLevel(logging.CRITICAL if quiet else logging.WARNING)
    with dask.config.set({"distributed.scheduler.allowed-failures": 1,
                          "distributed.scheduler.worker-saturation": 1.0,
                          "distributed.worker.daemon": False}):
        # the worker processes start with SIGINT ignored (the disposition survives their spawn): Ctrl-C in the
        # terminal reaches the whole process group, and the client alone stops the sweep and closes them
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if _main_thread() else None
        try:
            # the workers' own logs below CRITICAL are silenced: a run that fails is its row, and a worker
            # losing the scheduler while the sweep closes (after Ctrl-C, on a loaded machine) is no error
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                                   silence_logs=logging.CRITICAL)
        finally:
            if previous is not None:
                signal.signal(signal.SIGINT, previous)
        client = Client(cluster)
    return client, cluster, n


def _main_thread() -> bool:
    import threading
    return threading.current_thread() is threading.main_thread()


def _check_workers(client: Any, scheduler: str | None) -> dict[str, Any]:
    """Every worker imports this package (else ConfigError); returns {address: versions}."""
    try:
        probes = client.run(_probe)
    except Exception as exc:   # a worker without the package fails to unpickle the probe
        raise ConfigError(f"the workers of {scheduler or 'the local cluster'} cannot run the sweep "
                          f"({type(exc).__name__}: {exc}); install ssmr-cosim where the workers run") from None
    from ..results import package_versions
    mine = package_versions()
    for address, probe in probes.items():
        if probe["versions"] != mine:
            logger.warning("worker %s has other versions than this client: %s (client: %s)", address,
                           probe["versions"], mine)
    return probes


def run_sweep(study: Study, out_dir: str | Path, *, workers: int | None = None, scheduler: str | None = None,
              resume: bool = False, keep_runs: bool = False, progress: bool = True, plot: bool = True,
              quiet: bool = False, fmu_dir: Path | None = None, build: bool = True,
              on_row: Callable[[dict[str, str]], None] | None = None) -> SweepSummary:
    """Run a study and write ``runs.csv``, ``runs.json``, ``traces/``, the figures and (``keep_runs``) ``runs/``.

    Parameters
    ----------
    study : Study
        The parsed study (`orchestration.sweep.study.load_study`), with the client's metrics it asks for
        (`orchestration.sweep.metrics.Metric`: those computed on the client run here, in study order, while
        the workers run the runs; a kept row without them gets them on `resume`).
    out_dir : path-like
        Output folder (created).
    workers : int, optional
        Process workers of the local cluster (default: the cores this process may use). Refused with
        `scheduler`.
    scheduler : str, optional
        Address of an existing Dask scheduler (``tcp://host:port``) to use instead of a local cluster.
    resume : bool
        Keep the rows of an existing ``runs.csv`` whose run is in the study (by `run_hash`) and whose status is
        final (not in `RERUN_STATUSES`); run the rest. Without it an existing ``runs.csv`` is refused.
    keep_runs : bool
        Write each run's CSV and JSON sidecar (`orchestration.results.write_result`) to ``runs/<index>-<id>.csv``.
    progress : bool
        A progress bar over runs with an ETA (on stderr).
    plot : bool
        Write the figures (`orchestration.sweep.figures`).
    quiet : bool
        Silence Dask's own logs below CRITICAL (the local cluster).
    fmu_dir, build
        Folder of the project FMUs and whether stale ones may be built (``--fmu-dir``, ``--no-build``).
    on_row : callable, optional
        Called with each finished row (after it is written), e.g. by tests.

    Returns
    -------
    SweepSummary

    Raises
    ------
    ConfigError
        For a run that does not resolve (naming its axis values), two runs that resolve to the same run, an
        existing ``runs.csv`` without `resume`, `workers` with `scheduler`, or a cluster that cannot be used.
    """
    from tqdm import tqdm
    if workers is not None and scheduler is not None:
        raise ConfigError("--workers is for the local cluster; an existing cluster (--scheduler) has its own "
                          "workers: give one of them")
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers {workers}: expected a number of worker processes >= 1")
    out_dir = Path(out_dir)
    csv_path, sidecar_path = out_dir / RUNS_CSV, out_dir / SIDECAR
    runs = expand_study(study, fmu_dir=fmu_dir, build=build)
    resolved = _resolve_all(study, runs)
    ids = [run_hash(r.system) for r in resolved]
    seen: dict[str, int] = {}
    for run, rid in zip(runs, ids):
        if rid in seen:
            raise ConfigError(f"{_where(study)}: runs {seen[rid]} ({dict(runs[seen[rid]].values)}) and {run.index} "
                              f"({dict(run.values)}) resolve to the same run; give each axis distinct values")
        seen[rid] = run.index
    settle_bounds = [_settle_and_bounds(study, r) for r in resolved]
    columns = _columns(study)

    existing = read_runs(csv_path)
    if existing and not resume:
        raise ConfigError(f"{csv_path} exists: give --resume to run only what is missing, or another --out")
    kept = {row["run_id"]: row for row in existing
            if row["run_id"] in seen and row.get("status") not in RERUN_STATUSES}
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "traces").mkdir(exist_ok=True)
    if keep_runs:
        (out_dir / "runs").mkdir(exist_ok=True)
    rows: dict[int, dict[str, str]] = {seen[rid]: {c: row.get(c, "") for c in columns} for rid, row in kept.items()}
    pending = [i for i, rid in enumerate(ids) if rid not in kept]
    record = _study_record(study, runs, resolved, ids, [s for s, _ in settle_bounds], [b for _, b in settle_bounds])

    digests: dict[Path, str] = {}
    for res in resolved:
        for inst in res.system.instances:
            if inst.fmu not in digests:
                digests[inst.fmu] = _file_digest(inst.fmu)
    blobs = {d: (p.name, p.read_bytes()) for p, d in digests.items()}

    def flush_rows() -> None:
        write_runs(csv_path, columns, [rows[i] for i in sorted(rows)])

    flush_rows()
    client = cluster = None
    interrupted = False
    used_workers: set[str] = set()
    run_seconds = 0.0
    started = time.perf_counter()
    n_workers = 0
    probes: dict[str, Any] = {}
    try:
        hooks = [m for m in study.metrics.added.values() if m.of_resolved is not None]
        on_worker = dataclasses.replace(study.metrics, added={n: m for n, m in study.metrics.added.items()
                                                              if m.of_run is not None})  # not shipped: the rest
        hooked = client_columns(study.metrics)
        todo = [i for i in range(len(runs)) if hooks and not any(rows.get(i, {}).get(c) for c in hooked)]
        if pending:
            client, cluster, n_workers = _start_cluster(workers, scheduler, quiet)
            probes = _check_workers(client, scheduler)
            client.register_plugin(FmuPlugin(blobs, model_math()), name=FmuPlugin.name)
            from distributed import as_completed
            started = time.perf_counter()
            futures = {}
            known: dict[int, dict[str, str]] = {}
            bar = tqdm(total=len(runs), initial=len(runs) - len(pending), unit="run", desc=study.name,
                       disable=not progress, file=sys.stderr, dynamic_ncols=True)
            failed = 0

            def finish(fut: Any) -> None:
                nonlocal run_seconds, failed
                i = futures.pop(fut)
                outcome = _outcome(fut, i, ids[i])
                rows[i] = _row(runs[i], outcome, columns)
                rows[i].update(known.get(i, {}))
                run_seconds += outcome.wall_s
                used_workers.add(outcome.worker)
                _save_outputs(out_dir, runs[i], resolved[i], outcome, keep_runs)
                flush_rows()
                if on_row is not None:
                    on_row(rows[i])
                failed += outcome.status != "ok"
                bar.set_postfix(failed=failed, refresh=False)
                bar.update(1)
                fut.release()

            try:
                done = as_completed()
                for i in pending:
                    settle, bounds = settle_bounds[i]
                    task = SweepTask(i, ids[i], resolved[i].system,
                                     {inst.name: digests[inst.fmu] for inst in resolved[i].system.instances},
                                     on_worker, settle, bounds, keep_runs)
                    fut = client.submit(run_task, task, key=f"ssmr-run-{i}-{ids[i][:16]}", pure=False)
                    futures[fut] = i
                    done.add(fut)
                # the client's metrics, in study order, while the workers run (they depend on the resolved run
                # only); a row is written when its run ends and again when they are known
                while futures or todo:
                    if todo and not done.has_ready():
                        i = todo.pop(0)
                        known[i] = _client_values(hooks, resolved[i])
                        if i in rows:
                            rows[i].update(known[i])
                            flush_rows()
                        continue
                    for ready in done.next_batch(block=not todo):
                        finish(ready)
            except KeyboardInterrupt:
                interrupted = True
                client.cancel(list(futures))
            finally:
                bar.close()
        while todo and not interrupted:          # kept rows of an earlier sweep without the client's metrics
            i = todo.pop(0)
            rows[i].update(_client_values(hooks, resolved[i]))
            flush_rows()
    except KeyboardInterrupt:
        interrupted = True
    finally:
        wall = time.perf_counter() - started
        flush_rows()
        _close(client, cluster)
    statuses: dict[str, int] = {}
    for row in rows.values():
        statuses[row["status"]] = statuses.get(row["status"], 0) + 1
    record.update(cluster={"scheduler": scheduler or "local", "n_workers": n_workers,
                           "threads_per_worker": 1 if scheduler is None else None,
                           "workers": probes and {a: p["versions"] for a, p in probes.items()}},
                  summary={"n_runs": len(runs), "n_run": len(pending) if not interrupted else None,
                           "n_skipped": len(kept), "statuses": statuses, "wall_seconds": wall,
                           "run_seconds": run_seconds, "interrupted": interrupted})
    from ..results import package_versions
    record["versions"] = dict(package_versions(), **_dask_versions())
    atomic_write(sidecar_path, lambda f: f.write(json.dumps(record, indent=2, default=str) + "\n"))
    figures: list[Path] = []
    if plot and not interrupted:
        figures = plot_study(study, out_dir)
    n_done = sum(1 for i in pending if i in rows)
    return SweepSummary(out_dir, csv_path, sidecar_path, figures, len(runs), n_done, len(kept), statuses, wall,
                        run_seconds, tuple(sorted(used_workers)), n_workers, interrupted)


def _dask_versions() -> dict[str, str | None]:
    from importlib import metadata
    out = {}
    for name in ("dask", "distributed"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def _outcome(fut: Any, index: int, run_id: str) -> RunOutcome:
    """The outcome of a finished future; a worker that died (twice) or a task that raised becomes a row."""
    from distributed.scheduler import KilledWorker
    if fut.status == "finished":
        return fut.result()
    if fut.status == "cancelled":
        return RunOutcome(index, run_id, "cancelled", "cancelled", {}, math.nan, "")
    exc = fut.exception()
    if isinstance(exc, KilledWorker):
        return RunOutcome(index, run_id, "worker_lost", f"the worker process died running it (retried): {exc}", {},
                          math.nan, getattr(exc, "last_worker", None) and str(exc.last_worker.address) or "")
    return RunOutcome(index, run_id, "exception", f"{type(exc).__name__}: {exc}", {}, math.nan, "")


def _save_outputs(out_dir: Path, run: StudyRun, resolved: ResolvedRun, outcome: RunOutcome, keep: bool) -> None:
    stem = f"{run.index:04d}-{outcome.run_id[:12]}"
    if outcome.trace:
        arrays = {k.replace(".", "__"): v for k, v in outcome.trace.items()}
        atomic_write(out_dir / "traces" / f"{outcome.run_id}.npz", lambda f: np.savez_compressed(f, **arrays),
                     binary=True)
    if keep and outcome.result is not None:
        from ..results import write_result
        info = dict(resolved.info)
        info.update(scheme=resolved.system.scheme, sweep_run=run.index, run_id=outcome.run_id,
                    axes=dict(run.values), worker=outcome.worker)
        write_result(outcome.result, out_dir / "runs" / f"{stem}.csv", info)


def _close(client: Any, cluster: Any) -> None:
    logging.getLogger("distributed").setLevel(logging.CRITICAL)     # closing: the connections' ends are no news
    for thing in (client, cluster):
        if thing is None:
            continue
        try:
            thing.close()
        except Exception as exc:   # closing after Ctrl-C or a lost connection: nothing left to save
            logger.debug("closing %s: %s", type(thing).__name__, exc)

