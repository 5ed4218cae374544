"""The `ssmr-cosim` command line: build, list, run, plot, paper, analyze, compare, reference, bench, sweep, cache,
export-ssp, export-fmu.

All argument parsing of the project is here, and only that: each command parses its arguments, calls the Python
API (`ssmr_cosim`: `run`, `resolve`, `analyze`, `compare`, `sweep`) or a library function with typed arguments,
prints what it returned and gives the exit code. A run (`run`, `paper`, `analyze`, `export-ssp`, `export-fmu`,
`bench`, `reference`) is resolved by `runspec.resolve_run` through `ssmr_cosim.resolve`, for a scenario and for a
plain system file alike. Exit codes follow `orchestration.engine.errors`: 0 success, 1 the work ran and failed,
2 bad input or usage, 130 interrupted.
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
# its default threads on a loaded 2-core machine). Set before numpy loads; a
# user's own setting wins.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from .compiled import use_model_math
from .engine.errors import (EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE, ConfigError, CosimError, Interrupted,
                     exit_code)
from .engine.master import DEFAULT_MAX_TICKS
from .engine.schedule import SCHEMES
from .runspec import ResolvedRun, RunOptions
from .scenarios import LEVELS

import ssmr_cosim
from ssmr_cosim.extras import EXTRAS, require_extra   # EXTRAS: the modules each extra stands for
from ssmr_cosim.runs import RESULTS, InterruptedAfterWriting, inputs

__all__ = ["main"]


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
    scheme = getattr(args, "scheme", None)
    if args.jacobi and scheme not in (None, "jacobi"):
        raise ConfigError(f"--jacobi and --scheme {scheme} name two couplings; give one")
    return "jacobi" if args.jacobi else scheme


def _run_kwargs(args: argparse.Namespace) -> dict:
    """The parsed run options (`_run_parent`) as the API's keyword arguments (`ssmr_cosim.resolve`)."""
    return dict(level=args.level, set=args.set or [], rates=args.rate or [], stop_time=args.stop_time,
                output_interval=args.output_interval, scheme=_scheme(args), fmu_dir=args.fmu_dir,
                build=not args.no_build, max_ticks=args.max_ticks)


def _run_options(args: argparse.Namespace) -> RunOptions:
    """The typed `RunOptions` of the parsed run options."""
    from ssmr_cosim.options import run_options
    return run_options(**_run_kwargs(args))


def _check_outputs(outputs, inputs=()) -> None:
    """Check every output path of a command before it starts (`results.check_outputs`)."""
    from .results import check_outputs
    check_outputs(outputs, inputs)


def _folder_outputs(folder: Path, role: str, names) -> list[tuple[str, Path]]:
    """(role, path) of the files a command writes into `folder` (checked like any output)."""
    return [(role, Path(folder) / name) for name in names]


def _printer(quiet: bool):
    """Print a run's messages on stderr: warnings always, notes and the running line unless `quiet`."""
    def say(message) -> None:
        if message.kind == "warning" or not quiet:
            print(message, file=sys.stderr)
    return say


def _run_one(resolved: ResolvedRun, out: Path, args: argparse.Namespace) -> ssmr_cosim.RunResult:
    """`ssmr_cosim.run` of a resolved run as the command line runs it (messages on stderr, files at `out`)."""
    try:
        return ssmr_cosim.run(resolved, max_ticks=args.max_ticks, out=out, plot=not args.no_plot,
                              progress=not args.quiet and sys.stderr.isatty(), on_message=_printer(args.quiet),
                              on_fmu_message=_print_message, command=" ".join(sys.argv),
                              call_timeout=getattr(args, "call_timeout", None))
    except InterruptedAfterWriting as exc:   # written first, then interrupted
        print(f"CSV: {exc.csv}\nsidecar: {exc.sidecar}")
        raise


def _report(run: ssmr_cosim.RunResult, quiet: bool = False) -> int:
    result = run.cosim
    if result.success:
        if result.status == "ended_by_fmu":   # a success, said under --quiet too
            print(f"note: {result.message}; the {len(result.frame)} rows up to then are kept", file=sys.stderr)
        if not quiet:
            print(f"ok: {result.steps and sum(result.steps.values())} FMU steps in {result.wall_seconds:.1f} s "
                  f"(FMU calls {result.fmu_seconds:.1f} s)")
    else:
        print(f"run {'stopped' if result.status == 'interrupted' else 'failed'} ({result.status}): "
              f"{result.message}; the {len(result.frame)} rows computed before it are kept", file=sys.stderr)
    print(f"CSV: {run.csv}\nsidecar: {run.sidecar}")
    if run.figures:
        print("figures: " + ", ".join(str(f) for f in run.figures))
    if result.success:
        return EXIT_OK
    return exit_code(result.error) if result.error is not None else EXIT_FAILED   # Ctrl-C: 130


def cmd_run(args) -> int:
    resolved = ssmr_cosim.resolve(args.scenario, **_run_kwargs(args))
    out = Path(args.out) if args.out else ssmr_cosim.results_path(resolved)
    return _report(_run_one(resolved, out, args), args.quiet)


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
    options = _run_kwargs(args)
    names = [f"{n}.{ext}" for n in PAPER_SCENARIOS for ext in ("csv", "json")] + ["paper_table.md"]
    _check_outputs(_folder_outputs(out_dir, "output", names))
    checks, code = [], EXIT_OK
    for name in PAPER_SCENARIOS:
        resolved = ssmr_cosim.resolve(name, **options)
        run = _run_one(resolved, out_dir / f"{name}.csv", args)
        rc = _report(run, args.quiet)
        if rc == EXIT_INTERRUPTED:
            return rc
        code = max(code, rc)
        checks.append(measure(run.frame, resolved.paper, name, resolved.level, resolved.system.stop_time))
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
    report = ssmr_cosim.compare(args.reference, args.actual, method=args.method, signals=args.signals, tol=args.tol,
                                plot=args.plot)
    print(report.to_text())
    if args.plot is not None:
        print(f"plot written to {args.plot}")
    return EXIT_OK if report.passed else EXIT_FAILED


def cmd_reference(args) -> int:
    from .regression import write_references
    levels = args.levels.split(",") if args.levels else None
    scenarios = args.scenarios.split(",") if args.scenarios else None
    for path in write_references(args.out_dir, scenarios, levels, args.fmu_dir):
        print(path)
    return EXIT_OK


def cmd_export_ssp(args) -> int:
    from .export.ssp import export_ssp
    resolved = ssmr_cosim.resolve(args.scenario, **_run_kwargs(args))
    _check_outputs([("SSP package", args.out)], inputs(resolved))
    system = resolved.system
    out = export_ssp(system, args.out, resolved.info, worker_threads=args.worker_threads)
    print(f"SSP: {out} ({len(system.instances)} components, {len(system.connections)} connections, "
          f"stop time {system.stop_time:g} s)")
    return EXIT_OK


def cmd_export_fmu(args) -> int:
    from .export.container import export_container
    options = _run_options(args)
    if options.scheme in ("jacobi", "gauss_seidel"):
        flag = "--jacobi" if options.scheme == "jacobi" else "--scheme gauss_seidel"
        raise ConfigError(f"{flag}: the container FMU has one coupling of its own, the master's --scheme container "
                          "(docs/export.md, section 3); drop it")
    resolved = ssmr_cosim.resolve(args.scenario, **_run_kwargs(args))
    export = export_container(resolved.system, args.out, resolved.info, requested_rates=options.rates)
    for line in export.notes():
        print(f"note: {line}", file=sys.stderr)
    print(f"FMU: {export.path} (container of {len(resolved.system.instances)} FMUs: {export.n_parameters} "
          f"parameters, {export.n_inputs} inputs, {export.n_outputs} outputs; stop time "
          f"{resolved.system.stop_time:g} s; run it with: fmpy simulate {export.path})")
    return EXIT_OK


def cmd_analyze(args) -> int:
    analysis = ssmr_cosim.analyze(args.scenario, at=args.at or ["auto"], out_dir=args.out_dir, plot=not args.no_plot,
                                  rate_limits=not args.no_rates, per_instance=args.per_instance,
                                  horizon=not args.no_horizon, summary=not args.quiet,
                                  call_timeout=args.call_timeout, **_run_kwargs(args))
    for line in analysis.lines:
        print(line)
    return EXIT_OK


def cmd_bench(args) -> int:
    if args.sweep and args.markdown:
        raise ConfigError("--markdown records the bench's parts; --sweep is a study of its own: give one of them")
    if args.sweep:
        require_extra("sweep", "bench --sweep")
    elif not (args.no_check and (args.no_monolithic or args.check_only)):
        require_extra("analysis", "bench (without --no-check --no-monolithic)")
    from .bench import run_bench
    if args.sweep:
        from .bench import sweep_speedup
        sweep_speedup(args.scenario, args.stop_time, args.levels.split(",")[-1], fmu_dir=args.fmu_dir)
        return EXIT_OK

    def bench(record=None) -> int:
        code = EXIT_OK
        if not args.check_only:
            code = run_bench(args.scenario, args.stop_time, args.levels.split(","), libcosim=not args.no_libcosim,
                             monolithic=not args.no_monolithic, libcosim_stop_time=args.libcosim_stop_time,
                             full_stop_time=args.full_stop_time, n_steps=args.steps, fmu_dir=args.fmu_dir,
                             record=record)
        if not args.no_check:
            from .bench.check_cost import print_check_costs
            print_check_costs(levels=args.levels.split(","), fmu_dir=args.fmu_dir, record=record)
        return code

    if args.markdown:
        from .bench.record import run_markdown
        return run_markdown(bench)
    return bench()


def cmd_sweep(args) -> int:
    from ssmr_cosim.studies import study, sweep_folder
    parsed = study(args.study)
    out = Path(args.out) if args.out else sweep_folder(parsed)
    if not args.quiet:
        print(f"sweep {parsed.name}: {parsed.n_runs} runs -> {out}", file=sys.stderr)
    summary = ssmr_cosim.sweep(parsed, out, workers=args.workers, scheduler=args.scheduler, resume=args.resume,
                               keep_runs=args.keep_runs, progress=not args.quiet and sys.stderr.isatty(),
                               plot=not args.no_plot, quiet=args.quiet, fmu_dir=args.fmu_dir,
                               build=not args.no_build)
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
    p.add_argument("--no-build", action="store_true", help="refuse to (re)build missing or stale FMUs")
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
                   help="also the slowest rate of each instance, the others at theirs (a search each)")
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

    p = sub.add_parser("bench", help="the bench: wall time per level, each FMU's step against a trivial FMU, the "
                                     "ratios to libcosim and to a monolithic scipy run, the rate check's cost")
    p.add_argument("--scenario", default="paper-tracking-2",
                   help="scenario of the level table, the per-FMU table and the comparisons (default paper-tracking-2)")
    p.add_argument("--stop-time", type=float, default=2.0, help="simulated seconds per level (default 2)")
    p.add_argument("--levels", default="kinematic,dynamic,motor",
                   help="comma-separated levels of the level table and the check's cost (default all three)")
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
    p.add_argument("--markdown", action="store_true",
                   help="print the run as a dated Markdown record instead (date, commit, machine, every number; the "
                        "bench's lines go to stderr meanwhile): ssmr-cosim bench --markdown > docs/measurements.md")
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
            use_model_math("auto")      # compiled model math if built, else pure Python: chosen here, once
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
