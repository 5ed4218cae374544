"""The `ssmr-cosim` command line: build, list, run, plot, paper, analyze, compare, reference, bench, sweep, export-ssp.

All argument parsing of the project is here; the library functions behind the commands take typed arguments
(`runspec.RunOptions` for the shared run options). A run (`run`, `paper`, `analyze`, `export-ssp`, `bench`,
`reference`) is resolved by `runspec.resolve_run`, for a scenario and for a plain system file alike.
Exit codes follow `orchestration.engine.errors`: 0 success, 1 the work ran and failed, 2 bad input or usage,
130 interrupted.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import sys
import time
from pathlib import Path

# One BLAS thread: the analysis multiplies matrices of at most a few hundred rows, where OpenBLAS's
# threads only compete with the run (a frozen-time point took 2.6 ms with one thread and 17-25 ms with
# its default threads on the loaded 2-core machine, docs/analysis.md 3.4). Set before numpy loads; a
# user's own setting wins.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from .engine.errors import (EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE, ConfigError, CosimError, Interrupted,
                     exit_code)
from .engine.master import DEFAULT_MAX_TICKS
from .engine.schedule import SCHEMES
from .runspec import ResolvedRun, RunOptions, resolve_run
from .scenarios import LEVELS

__all__ = ["main"]

RESULTS = Path("results")


def _print_message(instance: str, status: str, text: str) -> None:
    print(f"[{instance}] {status}: {text}", file=sys.stderr)


def cmd_build(args) -> int:
    from .fmus import build_fmus
    t0 = time.perf_counter()
    paths = build_fmus(args.fmu_dir)
    for p in paths:
        print(p)
    print(f"built {len(paths)} FMUs in {time.perf_counter() - t0:.1f} s")
    return EXIT_OK


def cmd_list(args) -> int:
    import fmpy
    from .fmus import ensure_fmus, MODELS
    from .scenarios import list_scenarios, load_scenario
    print("scenarios:")
    for name in list_scenarios():
        sc = load_scenario(name)
        print(f"  {name:22s} level {sc.level:9s} {sc.description}")
    paths = ensure_fmus(MODELS, args.fmu_dir, build=not args.no_build)
    print("FMUs:")
    for model, path in paths.items():
        md = fmpy.read_model_description(path)
        print(f"  {model} ({path}, version {md.version})")
        for v in md.modelVariables:
            print(f"    {v.causality:9s} {v.type:7s} {v.name:20s} {v.description or ''}")
    return EXIT_OK


def _scheme(args: argparse.Namespace) -> str | None:
    """The coupling of ``--scheme`` or ``--jacobi`` (None: the scenario's); both, disagreeing, are refused."""
    from .engine.errors import ConfigError
    scheme = getattr(args, "scheme", None)
    if args.jacobi and scheme not in (None, "jacobi"):
        raise ConfigError(f"--jacobi and --scheme {scheme} name two couplings; give one")
    return "jacobi" if args.jacobi else scheme


def _run_options(args: argparse.Namespace) -> RunOptions:
    """The typed `RunOptions` of the parsed run options (`_run_parent`)."""
    from .scenarios import parse_assignment, parse_rate
    sets = tuple(parse_assignment(s) for s in args.set or [])
    texts = {f"{i}.{p}": text.partition("=")[2].strip() for (i, p, _), text in zip(sets, args.set or [])}
    return RunOptions(level=args.level, sets=sets, texts=texts,
                      rates=dict(parse_rate(r) for r in args.rate or []), stop_time=args.stop_time,
                      output_interval=args.output_interval, scheme=_scheme(args),
                      fmu_dir=args.fmu_dir, build=not args.no_build, max_ticks=args.max_ticks)


def _inputs(resolved: ResolvedRun) -> list[Path]:
    """The files a resolved run reads: its scenario or system file and its FMUs (never to be overwritten)."""
    files = [Path(resolved.info[key]) for key in ("scenario_file", "system_file") if resolved.info.get(key)]
    return files + [inst.fmu for inst in resolved.system.instances]


def _check_outputs(outputs, inputs=()) -> None:
    """Check every output path of a command before it starts (`results.check_outputs`)."""
    from .results import check_outputs
    check_outputs(outputs, inputs)


def _folder_outputs(folder: Path, role: str, names) -> list[tuple[str, Path]]:
    """(role, path) of the files a command writes into `folder` (checked like any output)."""
    return [(role, Path(folder) / name) for name in names]


def _rescued(requested: Path, reason: str, written: Path) -> None:
    print(f"warning: could not write {requested} ({reason}); the result was written to {written} instead",
          file=sys.stderr)


def _default_out(resolved: ResolvedRun) -> Path:
    stem = f"{resolved.name}-{resolved.level}"
    return RESULTS / stem / f"{stem}.csv"


EXTRAS = {"analysis": ("control", "scipy", "threadpoolctl"), "sweep": ("distributed", "control", "scipy")}
"""The optional extras of pyproject.toml, by the modules a command needs from each."""


class MissingExtra(ConfigError):
    """A command needs an optional extra that is not installed."""


def missing_extra(extra: str) -> str | None:
    """The first module of `extra` (`EXTRAS`) that is not installed, or None."""
    import importlib.util
    return next((m for m in EXTRAS[extra] if importlib.util.find_spec(m) is None), None)


def require_extra(extra: str, command: str) -> None:
    """Refuse `command` in one line naming the extra when a module of `extra` is missing.

    Raises
    ------
    MissingExtra
        A `ConfigError` (exit code 2): ``ssmr-cosim <command> needs the [<extra>] extra ...``.
    """
    module = missing_extra(extra)
    if module is not None:
        raise MissingExtra(f"ssmr-cosim {command} needs the [{extra}] extra ({module} is not installed): "
                           f"pip install 'ssmr-cosim[{extra}]'")


def _precheck(resolved: ResolvedRun, quiet: bool) -> None:
    """The stability pre-check of a run: its warnings always go to stderr, its notes unless `quiet`.

    It runs for scenarios and for system files whose FMU models are those of a level topology (the analysis
    models closed loops of the project's FMUs only).
    """
    span = float(resolved.system.stop_time) - float(resolved.system.start_time)
    for inst in resolved.system.instances:   # what the rate check cannot call unstable: no feedback at all
        if inst.step > span:
            print(f"warning: {resolved.name} at level {resolved.level}: {inst.name} steps every {inst.step:.4g} s "
                  f"({1.0 / inst.step:.4g} Hz), longer than the run ({span:g} s): it steps only at the start and "
                  f"holds its outputs for the whole run; give it a rate above {1.0 / span:.4g} Hz", file=sys.stderr)
    from .scenarios import load_level
    if resolved.scenario is None:
        models = sorted(resolved.info.get("models", {}).get(i.name, "?") for i in resolved.system.instances)
        if all(models != sorted(m for m, _, _ in load_level(lv).instances.values()) for lv in LEVELS):
            if not quiet:
                print(f"note: no stability pre-check: the FMU models ({', '.join(models)}) are not those of "
                      f"a level ({', '.join(LEVELS)})", file=sys.stderr)
            return
    module = missing_extra("analysis")
    if module is not None:   # the engine runs without the analysis stack; only its rate check needs it
        if not quiet:
            print(f"note: no rate check: it needs the [analysis] extra ({module} is not installed): "
                  "pip install 'ssmr-cosim[analysis]'", file=sys.stderr)
        return
    from .analysis import precheck_messages
    for msg in precheck_messages(resolved.system, resolved.info):
        if msg.startswith("note: "):
            if not quiet:
                print(msg, file=sys.stderr)
        else:   # named: under --quiet (no "running" line) a warning of `paper` must say which run it is for
            print(f"warning: {resolved.name} at level {resolved.level}: {msg}", file=sys.stderr)


def _run_one(resolved: ResolvedRun, out: Path, *, quiet: bool, plot: bool, max_ticks: int | None = None,
             call_timeout: float | None = None):
    """Check the outputs, pre-check, run and write CSV, sidecar and figures of a resolved run."""
    from .engine.master import run_system
    from .results import sidecar_path, write_result
    resolved = _with_call_timeout(resolved, call_timeout)
    system, name, lv = resolved.system, resolved.name, resolved.level
    _check_outputs([("CSV", out), ("sidecar", sidecar_path(out))], _inputs(resolved))
    from .engine.interrupts import stop_on_signal
    with stop_on_signal():   # a signal during the rate check (its co-simulated start included) stops the command
        _precheck(resolved, quiet)
    if not quiet:
        print(f"running {name} at level {lv}: stop {system.stop_time:g} s, rates "
              + ", ".join(f"{i.name} {1 / i.step:g} Hz" for i in system.instances), file=sys.stderr)
    result = run_system(system, progress=not quiet and sys.stderr.isatty(), on_message=_print_message,
                        max_ticks=max_ticks)
    info = dict(resolved.info)
    info["command"] = " ".join(sys.argv)
    info["scheme"] = system.scheme
    from .engine.interrupts import stop_flag
    with stop_flag() as late:   # a signal while the result is written: written first, then interrupted
        csv, sidecar = write_result(result, out, info, on_fallback=_rescued)
    if late[0]:
        print(f"CSV: {csv}\nsidecar: {sidecar}")
        raise KeyboardInterrupt(late[0])
    figures = []
    if plot and len(result.frame) > 1:
        from .plots import plot_result
        try:
            figures = plot_result(result.frame, csv.parent, csv.stem, resolved.paper.get("settling_time"),
                                  f"{name} ({lv}): ")
        except OSError as exc:  # the result is written: a figure that cannot be is a warning
            print(f"warning: figures not written: {exc}", file=sys.stderr)
    return result, csv, sidecar, figures


def _report(result, csv, sidecar, figures, quiet: bool = False) -> int:
    if result.success:
        if result.status == "ended_by_fmu":   # a success, said under --quiet too
            print(f"note: {result.message}; the {len(result.frame)} rows up to then are kept", file=sys.stderr)
        if not quiet:
            print(f"ok: {result.steps and sum(result.steps.values())} FMU steps in {result.wall_seconds:.1f} s "
                  f"(FMU calls {result.fmu_seconds:.1f} s)")
    else:
        print(f"run {'stopped' if result.status == 'interrupted' else 'failed'} ({result.status}): "
              f"{result.message}; the {len(result.frame)} rows computed before it are kept", file=sys.stderr)
    print(f"CSV: {csv}\nsidecar: {sidecar}")
    if figures:
        print("figures: " + ", ".join(str(f) for f in figures))
    if result.success:
        return EXIT_OK
    return exit_code(result.error) if result.error is not None else EXIT_FAILED   # Ctrl-C: 130


def cmd_run(args) -> int:
    resolved = resolve_run(args.scenario, _run_options(args))
    out = Path(args.out) if args.out else _default_out(resolved)
    result, csv, sidecar, figures = _run_one(resolved, out, quiet=args.quiet, plot=not args.no_plot,
                                             max_ticks=args.max_ticks, call_timeout=args.call_timeout)
    return _report(result, csv, sidecar, figures, args.quiet)


def cmd_plot(args) -> int:
    from .plots import FIGURES, check_plottable, plot_result
    from .results import read_result
    csv = Path(args.result)
    out = Path(args.out_dir) if args.out_dir else csv.parent
    _check_outputs(_folder_outputs(out, "figure", [f"{csv.stem}_{f}.png" for f in FIGURES]), [csv])
    frame = read_result(csv)
    check_plottable(frame, csv)
    settling = None
    side = csv.with_suffix(".json")
    if side.is_file():
        try:
            settling = json.loads(side.read_text()).get("paper", {}).get("settling_time")
        except (OSError, ValueError, AttributeError) as exc:
            print(f"warning: sidecar {side} not used ({exc})", file=sys.stderr)
    for f in plot_result(frame, out, csv.stem, settling, f"{csv.stem}: "):
        print(f)
    return EXIT_OK


def cmd_paper(args) -> int:
    from .paper import PAPER_SCENARIOS, measure, table_markdown
    from .files import atomic_write
    out_dir = Path(args.out_dir)
    options = _run_options(args)
    names = [f"{n}.{ext}" for n in PAPER_SCENARIOS for ext in ("csv", "json")] + ["paper_table.md"]
    _check_outputs(_folder_outputs(out_dir, "output", names))
    checks, code = [], EXIT_OK
    for name in PAPER_SCENARIOS:
        resolved = resolve_run(name, options)
        result, csv, sidecar, figures = _run_one(resolved, out_dir / f"{name}.csv", quiet=args.quiet,
                                                 plot=not args.no_plot, max_ticks=args.max_ticks,
                                                 call_timeout=args.call_timeout)
        rc = _report(result, csv, sidecar, figures, args.quiet)
        if rc == EXIT_INTERRUPTED:
            return rc
        code = max(code, rc)
        checks.append(measure(result.frame, resolved.paper, name, resolved.level, resolved.system.stop_time))
    table = table_markdown(checks)
    analysis = Path(__file__).resolve().parent / "scenarios" / "paper_analysis.md"
    text = "# Section 4 of the paper: measured against its bounds\n\n" + table
    if analysis.exists():
        text += "\n" + analysis.read_text()
    path = atomic_write(out_dir / "paper_table.md", lambda f: f.write(text))
    print(table)
    print(f"table: {path}")
    if not all(c.all_passed for c in checks):   # a bound missed is a comparison that does not pass
        code = EXIT_FAILED
    return code


def cmd_compare(args) -> int:
    from .compare import run_compare_command
    if args.plot is not None:
        _check_outputs([("--plot", args.plot)], [args.reference, args.actual])
    return run_compare_command(args.reference, args.actual, method=args.method, signals=args.signals,
                               tol=args.tol, plot=args.plot)


def cmd_reference(args) -> int:
    from .regression import write_references
    levels = args.levels.split(",") if args.levels else None
    scenarios = args.scenarios.split(",") if args.scenarios else None
    for path in write_references(args.out_dir, scenarios, levels, args.fmu_dir):
        print(path)
    return EXIT_OK


def cmd_export_ssp(args) -> int:
    from .export.ssp import export_ssp
    resolved = resolve_run(args.scenario, _run_options(args))
    _check_outputs([("SSP package", args.out)], _inputs(resolved))
    system = resolved.system
    out = export_ssp(system, args.out, resolved.info, worker_threads=args.worker_threads)
    print(f"SSP: {out} ({len(system.instances)} components, {len(system.connections)} connections, "
          f"stop time {system.stop_time:g} s)")
    return EXIT_OK


def cmd_export_fmu(args) -> int:
    from .export.container import export_container
    from .engine.errors import ConfigError
    options = _run_options(args)
    if options.scheme in ("jacobi", "gauss_seidel"):
        flag = "--jacobi" if options.scheme == "jacobi" else "--scheme gauss_seidel"
        raise ConfigError(f"{flag}: the container FMU has one coupling of its own, the master's --scheme container "
                          "(docs/interop.md section 7); drop it")
    resolved = resolve_run(args.scenario, options)
    export = export_container(resolved.system, args.out, resolved.info, requested_rates=options.rates)
    for line in export.notes():
        print(f"note: {line}", file=sys.stderr)
    print(f"FMU: {export.path} (container of {len(resolved.system.instances)} FMUs: {export.n_parameters} "
          f"parameters, {export.n_inputs} inputs, {export.n_outputs} outputs; stop time "
          f"{resolved.system.stop_time:g} s; run it with: fmpy simulate {export.path})")
    return EXIT_OK


def cmd_analyze(args) -> int:
    require_extra("analysis", "analyze")
    from .analysis.cli import RESULTS_DIR, run_analyze
    resolved = resolve_run(args.scenario, _run_options(args))
    out_dir = args.out_dir or RESULTS_DIR / resolved.name
    _check_outputs(_folder_outputs(out_dir, "output", [f"{resolved.level}_report.md"]), _inputs(resolved))
    if args.per_instance and (args.no_horizon or args.no_rates):
        raise ConfigError("--per-instance searches the slowest rates over the whole horizon: drop "
                          + ("--no-horizon" if args.no_horizon else "--no-rates") + ", or --per-instance")
    resolved = _with_call_timeout(resolved, args.call_timeout)
    from .engine.interrupts import stop_on_signal
    with stop_on_signal():   # a signal inside the check's co-simulated starts stops the command, not only that run
        return run_analyze(resolved, at=args.at or ["auto"], out_dir=args.out_dir, plot=not args.no_plot,
                           rate_limits=not args.no_rates, per_instance=args.per_instance,
                           horizon=not args.no_horizon, quiet=args.quiet)


def cmd_bench(args) -> int:
    if args.sweep:
        require_extra("sweep", "bench --sweep")
    elif not (args.no_check and (args.no_monolithic or args.check_only)):
        require_extra("analysis", "bench (without --no-check --no-monolithic)")
    from .bench import run_bench
    if args.sweep:
        from .bench import sweep_speedup
        sweep_speedup(args.scenario, args.stop_time, args.levels.split(",")[-1], fmu_dir=args.fmu_dir)
        return EXIT_OK
    code = EXIT_OK
    if not args.check_only:
        code = run_bench(args.scenario, args.stop_time, args.levels.split(","), libcosim=not args.no_libcosim,
                         monolithic=not args.no_monolithic, libcosim_stop_time=args.libcosim_stop_time,
                         full_stop_time=args.full_stop_time, n_steps=args.steps, fmu_dir=args.fmu_dir)
    if not args.no_check:
        from .bench.check_cost import print_check_costs
        print_check_costs(levels=args.levels.split(","), fmu_dir=args.fmu_dir)
    return code


def cmd_sweep(args) -> int:
    require_extra("sweep", "sweep")
    from .sweep.engine import run_sweep
    from .sweep.study import load_study
    study = load_study(args.study)
    out = Path(args.out) if args.out else RESULTS / "sweeps" / study.name
    if not args.quiet:
        print(f"sweep {study.name}: {study.n_runs} runs -> {out}", file=sys.stderr)
    summary = run_sweep(study, out, workers=args.workers, scheduler=args.scheduler, resume=args.resume,
                        keep_runs=args.keep_runs, progress=not args.quiet and sys.stderr.isatty(),
                        plot=not args.no_plot, quiet=args.quiet, fmu_dir=args.fmu_dir, build=not args.no_build)
    counts = ", ".join(f"{n} {status}" for status, n in sorted(summary.statuses.items()))
    print(f"{summary.n_run} runs now, {summary.n_skipped} kept from runs.csv ({counts})")
    _print_failed_runs(summary.csv)
    if summary.n_run and summary.wall_seconds > 0:
        print(f"{summary.n_run} runs in {summary.wall_seconds:.1f} s on {summary.n_workers} workers; the runs took "
              f"{summary.run_seconds:.1f} s back to back: speed-up {summary.run_seconds / summary.wall_seconds:.2f} "
              f"against one worker running them in turn")
    print(f"runs: {summary.csv}\nsidecar: {summary.sidecar}")
    if summary.figures:
        print("figures: " + ", ".join(str(f) for f in summary.figures))
    if summary.interrupted:
        print("interrupted: the finished rows are kept; --resume runs the rest", file=sys.stderr)
        return EXIT_INTERRUPTED
    return EXIT_OK if all(s == "ok" for s in summary.statuses) else EXIT_FAILED


_FAILED_LINES = 20
"""Failed runs of a sweep named one line each at its end (the rest: a count; every one is in runs.csv)."""


def _print_failed_runs(csv: Path) -> None:
    """One line per failed run of a sweep's ``runs.csv`` (its row, status, message), at most `_FAILED_LINES`."""
    from .sweep.runs import read_runs
    failed = [(i, r) for i, r in enumerate(read_runs(csv)) if r.get("status") not in ("ok", "ended_by_fmu")]
    for i, row in failed[:_FAILED_LINES]:
        print(f"run {i} {row.get('status')}: {row.get('message', '')}", file=sys.stderr)
    if len(failed) > _FAILED_LINES:
        print(f"... and {len(failed) - _FAILED_LINES} more failed runs (runs.csv)", file=sys.stderr)


def cmd_cache(args) -> int:
    from . import usercache
    if args.clear is not None:
        kinds = tuple(args.clear) or usercache.KINDS
        n, size = usercache.clear(kinds)
        print(f"removed {n} entries ({size / 1e6:.1f} MB) of {', '.join(kinds)} from {usercache.home()}")
        return EXIT_OK
    try:
        limit = usercache.max_bytes()
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    use = usercache.usage()
    total = sum(size for _, size in use.values())
    print(f"cache: {usercache.home()} ({total / 1e6:.1f} MB of at most {limit / 1e6:.0f} MB; "
          f"${usercache.HOME_ENV} moves it, ${usercache.MAX_ENV} bounds it)")
    for kind, (n, size) in use.items():
        print(f"  {kind:9s} {n:5d} entries {size / 1e6:9.1f} MB")
    return EXIT_OK


def _run_parent() -> argparse.ArgumentParser:
    """The run options shared by run, paper, analyze and export-ssp (`RunOptions`).

    A new parser per subcommand: argparse's `parents=` shares the action objects, so one subcommand's
    `set_defaults` (paper's level) would otherwise change the others' defaults.
    """
    p = argparse.ArgumentParser(add_help=False)
    g = p.add_argument_group("run options (a system file refuses --level and --fmu-dir)")
    g.add_argument("--level", choices=LEVELS, help="modelling level (default: the scenario's)")
    g.add_argument("--set", action="append", metavar="INSTANCE.PARAM=VALUE", help="override a parameter (repeatable)")
    g.add_argument("--rate", action="append", metavar="INSTANCE=HZ",
                   help="communication rate of an instance (repeatable)")
    g.add_argument("--stop-time", type=float, help="stop time [s]")
    g.add_argument("--output-interval", type=float, help="output interval [s]")
    g.add_argument("--jacobi", action="store_true", help="Jacobi coupling instead of Gauss-Seidel")
    g.add_argument("--scheme", choices=SCHEMES, help="coupling scheme (default: the scenario's, gauss_seidel); "
                   "container: the coupling of the container FMU of export-fmu")
    g.add_argument("--no-build", action="store_true", help="refuse to (re)build missing or stale FMUs")
    g.add_argument("--max-ticks", type=_positive_int, default=DEFAULT_MAX_TICKS, metavar="N",
                   help=f"refuse a run estimated above N master ticks or FMU-internal steps "
                        f"(default {DEFAULT_MAX_TICKS:.0e})")
    return p


def _call_timeout_option(parser: argparse.ArgumentParser) -> None:
    """``--call-timeout SECONDS`` (the system file's ``call_timeout``; off by default)."""
    parser.add_argument("--call-timeout", type=_seconds, default=None, metavar="SECONDS",
                        help="end the run (status timed_out, the rows kept) when one FMU call has not returned after "
                             "SECONDS; overrides a system file's call_timeout (default: none)")


def _seconds(text: str) -> float:
    from .engine.system import check_call_timeout
    try:
        return check_call_timeout(float(text), "--call-timeout")
    except (ValueError, ConfigError) as exc:   # float('abc'), or not finite and > 0
        raise argparse.ArgumentTypeError(f"expected a finite number of seconds > 0 (for no limit, leave it out), "
                                         f"found {text!r}") from exc


def _with_call_timeout(resolved: ResolvedRun, seconds: float | None) -> ResolvedRun:
    """`resolved` with its system's call timeout `seconds` (unchanged when None)."""
    import dataclasses
    if seconds is None:
        return resolved
    return dataclasses.replace(resolved, system=dataclasses.replace(resolved.system, call_timeout=seconds))


def _positive_int(text: str) -> int:
    try:
        value = int(float(text))
    except (ValueError, OverflowError):
        raise argparse.ArgumentTypeError(f"expected a whole number > 0, found {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a whole number > 0, found {text!r}")
    return value


def _output_parent() -> argparse.ArgumentParser:
    """The output options shared by run, paper and analyze."""
    p = argparse.ArgumentParser(add_help=False)
    g = p.add_argument_group("output options")
    g.add_argument("--quiet", action="store_true",
                   help="output only: no progress bar or informational lines (the pre-check's warnings stay)")
    g.add_argument("--no-plot", action="store_true", help="skip the figures")
    return p


def _parser() -> argparse.ArgumentParser:
    from .compare import DEFAULT_TOL, METHODS
    from .usercache import KINDS
    parser = argparse.ArgumentParser(prog="ssmr-cosim", description=__doc__)
    parser.add_argument("--fmu-dir", type=Path, default=None, help="folder of the FMUs (default: $SSMR_COSIM_FMU_DIR, else <project>/fmus in a checkout, else the user cache; docs/install.md)")
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("build", help="build all FMUs from the current sources")
    p.set_defaults(func=cmd_build)

    p = sub.add_parser("list", help="list scenarios and FMUs with their variables")
    p.add_argument("--no-build", action="store_true")
    p.set_defaults(func=cmd_list)

    p = sub.add_parser("run", parents=[_run_parent(), _output_parent()],
                       help="run a scenario (default paper-regulation-1) or a system TOML file")
    p.add_argument("scenario", nargs="?", default="paper-regulation-1",
                   help="scenario name, scenario .toml or system .toml file")
    p.add_argument("--out", type=Path, help="CSV path (default results/<name>-<level>/<name>-<level>.csv)")
    _call_timeout_option(p)
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("plot", help="figures like the paper's from a result CSV")
    p.add_argument("result", help="result CSV")
    p.add_argument("--out-dir", help="folder for the PNGs (default: beside the CSV)")
    p.set_defaults(func=cmd_plot)

    p = sub.add_parser("paper", parents=[_run_parent(), _output_parent()],
                       help="run the paper scenarios (section 4, and regulation-1 tuned) and write results/paper/")
    p.add_argument("--out-dir", default="results/paper", help="output folder (default results/paper)")
    _call_timeout_option(p)
    p.set_defaults(level="motor", func=cmd_paper)

    p = sub.add_parser("analyze", parents=[_run_parent(), _output_parent()],
                       help="linearized loops: margins, poles, the sampled-data rate check")
    p.add_argument("scenario", help="scenario name, scenario .toml or system .toml file of project FMUs")
    p.add_argument("--at", action="append", metavar="POINT",
                   help="operating point: auto (default), standstill[@T], straight:V[@T], "
                        "turn:R[,V][@T], reference:T, start, csv:FILE@T (repeatable)")
    p.add_argument("--out-dir", type=Path, help="output folder (default results/analysis/<scenario>)")
    p.add_argument("--no-rates", action="store_true", help="skip the slowest-rate search")
    p.add_argument("--per-instance", action="store_true",
                   help="also the slowest rate of each instance, the others at theirs (a search each; about two "
                        "minutes at the motor level)")
    p.add_argument("--no-horizon", "--no-start", dest="no_horizon", action="store_true",
                   help="skip the whole-horizon rate check (the verdict `run` gives) and its slowest rates")
    _call_timeout_option(p)
    p.set_defaults(func=cmd_analyze)

    p = sub.add_parser("compare", help="compare two result CSVs (tube or band)")
    p.add_argument("reference", metavar="A", type=Path, help="reference result CSV")
    p.add_argument("actual", metavar="B", type=Path, help="result CSV to check against A")
    p.add_argument("--method", choices=METHODS, default="tube",
                   help="tube: csv-compare, any sample outside fails (default); band: FMI cross-check, "
                        ">10%% outside fails")
    p.add_argument("--signals", nargs="+", metavar="S", default=None,
                   help="signals to compare (default: all, which must match)")
    p.add_argument("--tol", type=float, default=DEFAULT_TOL, metavar="T",
                   help=f"relative tolerance (default {DEFAULT_TOL})")
    p.add_argument("--plot", type=Path, default=None, metavar="OUT.png", help="write a PNG of the differences")
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("reference", help="regenerate results/reference/ (shipped scenarios x levels)")
    p.add_argument("--out-dir", type=Path, default=None, help="folder (default <project>/results/reference)")
    p.add_argument("--scenarios", help="comma-separated scenario names (default: all shipped)")
    p.add_argument("--levels", help="comma-separated levels (default: all)")
    p.set_defaults(func=cmd_reference)

    p = sub.add_parser("bench", help="wall seconds per simulated second per level, and master overhead")
    p.add_argument("--scenario", default="paper-tracking-2")
    p.add_argument("--stop-time", type=float, default=2.0)
    p.add_argument("--levels", default="kinematic,dynamic,motor")
    p.add_argument("--libcosim", action="store_true", help=argparse.SUPPRESS)  # the default now; kept for old scripts
    p.add_argument("--no-libcosim", action="store_true", help="skip the side-by-side run in libcosim")
    p.add_argument("--libcosim-stop-time", type=float, default=10.0,
                   help="simulated seconds of the libcosim comparison (motor level, Jacobi; default 10)")
    p.add_argument("--no-monolithic", action="store_true",
                   help="skip the monolithic scipy simulation and the full-length co-simulation run")
    p.add_argument("--full-stop-time", type=float, default=None,
                   help="simulated seconds of the monolithic comparison (default: the scenario's stop time)")
    p.add_argument("--steps", type=int, default=5000, help="steps per FMU in the per-step table (default 5000)")
    p.add_argument("--sweep", action="store_true",
                   help="instead: a 16-run sweep study on 1 and 2 local Dask workers, and the speed-up "
                        "(at the last of --levels)")
    p.add_argument("--no-check", action="store_true",
                   help="skip the rate check's cost against the run, per level (paper-regulation-1, 40 s)")
    p.add_argument("--check-only", action="store_true", help="only the rate check's cost against the run")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("sweep", parents=[_output_parent()],
                       help="run a study (parameter, rate, coupling grid) on Dask workers and write runs.csv")
    p.add_argument("study", metavar="STUDY.toml", help="study file, or a shipped study name")
    p.add_argument("--workers", type=int, metavar="N",
                   help="process workers of the local cluster (default: the cores), one thread each")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="use the existing Dask cluster at tcp://host:port instead of a local one")
    p.add_argument("--out", type=Path, help="output folder (default results/sweeps/<study name>)")
    p.add_argument("--resume", action="store_true", help="run only the runs missing from DIR/runs.csv")
    p.add_argument("--keep-runs", action="store_true", help="write each run's CSV and sidecar to DIR/runs/")
    p.add_argument("--no-build", action="store_true", help="refuse to (re)build missing or stale FMUs")
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser("cache", help="where the user cache is and how big (rate-check verdicts, compiled model math, "
                                     "FMUs); --clear empties it")
    p.add_argument("--clear", nargs="*", metavar="KIND", choices=KINDS, default=None,
                   help="remove the entries of these kinds (default: all)")
    p.set_defaults(func=cmd_cache)

    p = sub.add_parser("export-ssp", parents=[_run_parent()],
                       help="write a scenario (or system file) as an SSP 1.0 package for other tools")
    p.add_argument("scenario", metavar="SCENARIO", help="scenario name, scenario .toml or system .toml file")
    p.add_argument("out", metavar="OUT.ssp", type=Path, help="SSP package to write")
    p.add_argument("--worker-threads", type=int, default=None, metavar="N",
                   help="numWorkerThreads of libcosim's algorithm (0: step in the calling thread)")
    p.set_defaults(func=cmd_export_ssp)

    p = sub.add_parser("export-fmu", parents=[_run_parent()],
                       help="write a scenario (or system file) as one FMI 2.0 container FMU (fmpy simulate runs it)")
    p.add_argument("scenario", metavar="SCENARIO", help="scenario name, scenario .toml or system .toml file")
    p.add_argument("out", metavar="OUT.fmu", type=Path, help="container FMU to write")
    p.set_defaults(func=cmd_export_fmu)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of `ssmr-cosim`; returns the exit code (orchestration.engine.errors: 0, 1, 2 or 130)."""
    parser = _parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:       # argparse: usage errors exit 2 (EXIT_USAGE), --help exits 0
        return exc.code if isinstance(exc.code, int) else EXIT_USAGE
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    with _signals_interrupt():
        try:
            return args.func(args)
        except (KeyboardInterrupt, Interrupted) as exc:
            print(f"interrupted{f' ({exc})' if str(exc) else ''}", file=sys.stderr)
            return EXIT_INTERRUPTED
        except CosimError as exc:
            print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
            return exit_code(exc)
        except Exception as exc:  # a bug: one line here, the traceback in a file
            return _internal_error(exc, argv)


@contextlib.contextmanager
def _signals_interrupt():
    """SIGTERM and SIGHUP raise KeyboardInterrupt, as Ctrl-C does, for the duration of a command.

    A run installs its own flag for all three (`interrupts.stop_flag`); elsewhere (resolving, writing,
    plotting) the command stops as on Ctrl-C: atomic writes leave the earlier files intact.
    """
    import signal
    import threading
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {}

    def handler(signum, frame):
        raise KeyboardInterrupt(signal.Signals(signum).name)

    for name in ("SIGTERM", "SIGHUP"):
        if hasattr(signal, name):
            sig = getattr(signal, name)
            previous[sig] = signal.signal(sig, handler)
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old if old is not None else signal.SIG_DFL)


def _internal_error(exc: BaseException, argv) -> int:
    """Write the traceback of an unexpected error to a file; print one line naming it and the file."""
    import tempfile
    import traceback
    text = "".join(traceback.format_exception(exc))
    command = " ".join(sys.argv[:1] + list(argv if argv is not None else sys.argv[1:]))
    where = None
    for folder in (RESULTS, Path(tempfile.gettempdir())):
        try:
            folder.mkdir(parents=True, exist_ok=True)
            fd, name = tempfile.mkstemp(dir=folder, prefix="ssmr-cosim-crash-", suffix=".txt")
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                fh.write(f"command: {command}\n\n{text}")
            where = name
            break
        except OSError:
            continue
    cause = " ".join(f"{type(exc).__name__}: {exc}".split())[:300]
    print(f"internal error: {cause}; " + (f"the full traceback is in {where}" if where else
                                          "the traceback could not be written") +
          " (please report it)", file=sys.stderr)
    return EXIT_FAILED


def console_main() -> None:
    """The console script: `main`, its code the exit status."""
    sys.exit(main())


if __name__ == "__main__":  # pragma: no cover
    console_main()
