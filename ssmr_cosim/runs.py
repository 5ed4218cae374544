"""Resolve and run one co-simulation: a shipped scenario, a scenario file or a plain system file."""
from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from orchestration.engine.errors import ConfigError
from orchestration.engine.master import DEFAULT_MAX_TICKS, CosimResult
from orchestration.runspec import ResolvedRun, resolve_run

from . import ratecheck
from .options import Assignments, Rates, run_options
from .ratecheck import Message, Verdict

__all__ = ["RESULTS", "RunResult", "InterruptedAfterWriting", "resolve", "run", "results_path", "inputs"]

RESULTS = Path("results")
"""Where results go by default (relative to the working folder)."""

logger = logging.getLogger("ssmr_cosim")


class InterruptedAfterWriting(KeyboardInterrupt):
    """A stop signal (Ctrl-C, SIGTERM, SIGHUP) arrived while the result was written: `csv` and `sidecar` are
    complete; the signal's name is the message."""

    def __init__(self, signal_name: str, csv: Path, sidecar: Path) -> None:
        super().__init__(signal_name)
        self.csv, self.sidecar = csv, sidecar


@dataclass(frozen=True)
class RunResult:
    """One co-simulation: its signals, how it ended, the rate check's verdict and the run as resolved.

    Attributes
    ----------
    resolved : orchestration.runspec.ResolvedRun
        The run as resolved: ``resolved.system`` (instances, rates, parameters, coupling) and ``resolved.info``
        (what the sidecar records).
    cosim : orchestration.engine.CosimResult
        The master's result (steps per instance, wall and FMU seconds, the FMU log).
    verdict : ratecheck.Verdict
        The rate check's verdict on the run's rates (``verdict.status``).
    csv, sidecar : pathlib.Path or None
        The files written (None without ``out``).
    figures : tuple of pathlib.Path
    messages : tuple of ratecheck.Message
        What the run said before and after it stepped (the rate check's warnings and notes).
    """

    resolved: ResolvedRun
    cosim: CosimResult
    verdict: Verdict
    csv: Path | None = None
    sidecar: Path | None = None
    figures: tuple[Path, ...] = ()
    messages: tuple[Message, ...] = ()

    @property
    def frame(self) -> pd.DataFrame:
        """The recorded signals: ``time``, then ``<instance>.<variable>`` (every row up to a failure)."""
        return self.cosim.frame

    @property
    def status(self) -> str:
        """``"ok"``, ``"ended_by_fmu"`` (a success), or why the run stopped (``"error"``, ``"interrupted"``, ...)."""
        return self.cosim.status

    @property
    def success(self) -> bool:
        return self.cosim.success

    @property
    def message(self) -> str:
        """One line: why the run stopped early ("" for a run to its stop time)."""
        return self.cosim.message


def resolve(source: str | Path | ResolvedRun = "paper-regulation-1", *, level: str | None = None,
            set: Assignments = None, rates: Rates = None, stop_time: float | None = None,
            output_interval: float | None = None, scheme: str | None = None, fmu_dir: str | Path | None = None,
            build: bool = True, max_ticks: int | None = DEFAULT_MAX_TICKS) -> ResolvedRun:
    """Resolve a scenario or system file with overrides, as every command does (nothing runs).

    Parameters
    ----------
    source : str, path-like or ResolvedRun
        A shipped scenario name (``"paper-tracking-2"``), a scenario ``.toml`` or a system ``.toml``; a run
        already resolved is returned as it is (it takes no overrides).
    level, set, rates, stop_time, output_interval, scheme, fmu_dir, build, max_ticks
        The overrides (`options.run_options`): ``level="kinematic"``, ``set={"kinematic.k1": 0.5}``,
        ``rates={"kinematic": 200}``, ``stop_time=10``, ``scheme="jacobi"``.

    Returns
    -------
    orchestration.runspec.ResolvedRun

    Raises
    ------
    ConfigError
        For an unknown scenario, level, instance or parameter, an override that does not apply (naming it and
        what would be right), FMUs built from other sources with ``build=False``, or a run above `max_ticks`.
    """
    given = {k: v for k, v in dict(level=level, set=set, rates=rates, stop_time=stop_time,
                                   output_interval=output_interval, scheme=scheme, fmu_dir=fmu_dir).items()
             if v is not None}
    if isinstance(source, ResolvedRun):
        if given or not build:
            raise ConfigError(f"a resolved run takes no overrides ({', '.join(given) or 'build'}): resolve its "
                              "scenario or system file again with them")
        return source
    return resolve_run(source, run_options(**given, build=build, max_ticks=max_ticks))


def results_path(resolved: ResolvedRun) -> Path:
    """The CSV path a run writes by default: ``results/<name>-<level>/<name>-<level>.csv``."""
    stem = f"{resolved.name}-{resolved.level}"
    return RESULTS / stem / f"{stem}.csv"


def inputs(resolved: ResolvedRun) -> list[Path]:
    """The files a resolved run reads: its scenario or system file and its FMUs (never to be overwritten)."""
    files = [Path(resolved.info[key]) for key in ("scenario_file", "system_file") if resolved.info.get(key)]
    return files + [inst.fmu for inst in resolved.system.instances]


def _log(message: Message) -> None:
    logger.log(logging.WARNING if message.kind == "warning" else logging.INFO, "%s", message)


def with_call_timeout(resolved: ResolvedRun, seconds: float | None) -> ResolvedRun:
    """`resolved` with its system's call timeout `seconds` [s] (unchanged when None).

    Raises
    ------
    ConfigError
        If `seconds` is not a finite number > 0.
    """
    if seconds is None:
        return resolved
    import dataclasses
    from orchestration.engine.system import check_call_timeout
    seconds = check_call_timeout(seconds, "call_timeout")
    return dataclasses.replace(resolved, system=dataclasses.replace(resolved.system, call_timeout=seconds))


def run(source: str | Path | ResolvedRun = "paper-regulation-1", *, level: str | None = None,
        set: Assignments = None, rates: Rates = None, stop_time: float | None = None,
        output_interval: float | None = None, scheme: str | None = None, fmu_dir: str | Path | None = None,
        build: bool = True, max_ticks: int | None = DEFAULT_MAX_TICKS, out: str | Path | None = None,
        plot: bool = True, check: bool = True, progress: bool = False,
        on_message: Callable[[Message], None] | None = None,
        on_fmu_message: Callable[[str, str, str], None] | None = None, command: str | None = None,
        call_timeout: float | None = None) -> RunResult:
    """Check the rates, co-simulate, and (with `out`) write the CSV, its JSON sidecar and the figures.

    Parameters
    ----------
    source, level, set, rates, stop_time, output_interval, scheme, fmu_dir, build, max_ticks
        What to run and its overrides, resolved by `resolve` (as ``ssmr-cosim run`` resolves them).
    out : path-like, optional
        The CSV to write (its sidecar and figures beside it); `results_path` is what the command line writes.
        None writes nothing.
    plot : bool
        With `out`, the figures (path with postures, errors, velocities, torques, voltages, currents, z).
    check : bool
        The rate check before the run (its verdict is `RunResult.verdict`; False: `Status.NOT_CHECKED`).
    progress : bool
        A progress bar over simulated time on stderr.
    on_message : callable, optional
        Called with each `Message` as it comes (the rate check's warnings and notes first). By default
        warnings go to the ``ssmr_cosim`` logger at WARNING level, the rest at INFO.
    on_fmu_message : callable, optional
        ``(instance, status, text)`` for each FMU log message of status warning or worse (default: the
        ``orchestration.fmu`` logger).
    command : str, optional
        What the sidecar records as the command (default: this call).
    call_timeout : float, optional
        Seconds one FMU call may take before the run ends with status ``timed_out`` (the rows kept; the run is
        then supervised: docs/interop.md section 5); overrides a system file's ``call_timeout``. Default: none.

    Returns
    -------
    RunResult
        A run that fails (an FMU error, a NaN, Ctrl-C) does not raise: ``success`` is False, ``status`` and
        ``message`` say why, ``frame`` keeps the rows computed before it (and `out` has them).

    Raises
    ------
    ConfigError
        For anything `resolve` refuses, and an output path that cannot be written or would overwrite an input.
    InterruptedAfterWriting
        A stop signal while the result was written (the files are complete).
    KeyboardInterrupt
        A stop signal during the rate check.
    """
    from orchestration.engine.interrupts import stop_on_signal
    from orchestration.engine.master import run_system
    resolved = resolve(source, level=level, set=set, rates=rates, stop_time=stop_time,
                       output_interval=output_interval, scheme=scheme, fmu_dir=fmu_dir, build=build,
                       max_ticks=max_ticks)
    resolved = with_call_timeout(resolved, call_timeout)
    system, name, lv = resolved.system, resolved.name, resolved.level
    said: list[Message] = []

    def say(message: Message) -> None:
        said.append(message)
        (on_message or _log)(message)

    if out is not None:
        from orchestration.results import check_outputs, sidecar_path
        out = Path(out)
        check_outputs([("CSV", out), ("sidecar", sidecar_path(out))], inputs(resolved))
    if check:
        with stop_on_signal():   # a signal during the rate check (its co-simulated start included) stops the call
            verdict = ratecheck.pre_check(resolved, say)
    else:
        verdict = ratecheck.not_checked("the rate check was not asked for (check=False)")
    say(Message("info", f"running {name} at level {lv}: stop {system.stop_time:g} s, rates "
                + ", ".join(f"{i.name} {1 / i.step:g} Hz" for i in system.instances)))
    cosim = run_system(system, progress=progress, on_message=on_fmu_message, max_ticks=max_ticks)
    if out is None:
        return RunResult(resolved, cosim, verdict, messages=tuple(said))
    csv, sidecar = _write(resolved, cosim, out, say, command or _call_text(source, level, set, rates, stop_time,
                                                                           scheme))
    figures: list[Path] = []
    if plot and len(cosim.frame) > 1:
        from orchestration.plots import plot_result
        try:
            figures = plot_result(cosim.frame, csv.parent, csv.stem, resolved.paper.get("settling_time"),
                                  f"{name} ({lv}): ")
        except OSError as exc:  # the result is written: a figure that cannot be is a warning
            say(Message("warning", f"figures not written: {exc}"))
    return RunResult(resolved, cosim, verdict, csv, sidecar, tuple(figures), tuple(said))


def _write(resolved: ResolvedRun, cosim: CosimResult, out: Path, say, command: str) -> tuple[Path, Path]:
    """Write the CSV and sidecar; a signal meanwhile takes effect once both are written."""
    from orchestration.engine.interrupts import stop_flag
    from orchestration.results import write_result

    def rescued(requested: Path, reason: str, written: Path) -> None:
        say(Message("warning", f"could not write {requested} ({reason}); the result was written to {written} "
                    "instead"))

    info = dict(resolved.info)
    info["command"] = command
    info["scheme"] = resolved.system.scheme
    with stop_flag() as late:
        csv, sidecar = write_result(cosim, out, info, on_fallback=rescued)
    if late[0]:
        raise InterruptedAfterWriting(late[0], csv, sidecar)
    return csv, sidecar


def _call_text(source, level, set, rates, stop_time, scheme) -> str:
    """``ssmr_cosim.run('paper-tracking-2', level='kinematic', ...)``: the call, for the sidecar."""
    given = [f"{k}={v!r}" for k, v in dict(level=level, set=set, rates=rates, stop_time=stop_time,
                                             scheme=scheme).items() if v is not None]
    what = repr(str(source)) if not isinstance(source, ResolvedRun) else repr(source.name)
    return f"ssmr_cosim.run({', '.join([what, *given])})"
