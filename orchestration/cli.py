"""The `ssmr-cosim` command line: build, list, run, plot, paper, analyze, compare, reference, bench, export-ssp."""
from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from pathlib import Path

from .errors import CosimError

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
    return 0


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
    return 0


def _out_paths(args, scenario_name: str, level: str) -> Path:
    if args.out:
        return Path(args.out)
    return RESULTS / f"{scenario_name}-{level}" / f"{scenario_name}-{level}.csv"


def _run_one(name_or_file: str, args, level: str | None = None, out: Path | None = None,
             plot: bool = True):
    """Run a scenario (or a plain system file) and write CSV, sidecar and figures."""
    import tomllib
    from .master import run_system
    from .results import write_result
    from .scenarios import build_system, load_scenario, parse_assignment, parse_rate
    from .system import load_system
    path = Path(name_or_file)
    plain = False
    if path.suffix == ".toml" and path.exists():
        with open(path, "rb") as fh:
            try:
                plain = "instances" in tomllib.load(fh)
            except tomllib.TOMLDecodeError:
                plain = False
    if plain:
        system = load_system(path)
        info = {"system_file": str(path)}
        name, lv, paper = path.stem, "system", {}
    else:
        sc = load_scenario(name_or_file)
        sets = [parse_assignment(s) for s in args.set or []]
        rates = dict(parse_rate(r) for r in args.rate or [])
        system, info = build_system(sc, level=level or args.level, sets=sets, rates=rates,
                                    stop_time=args.stop_time, output_interval=args.output_interval,
                                    scheme="jacobi" if args.jacobi else None, fmu_dir=args.fmu_dir,
                                    build=not args.no_build)
        name, lv, paper = sc.name, info["level"], sc.paper
        if not args.quiet:
            from .analysis import predict_unstable
            for msg in predict_unstable(system, info):
                print(msg if msg.startswith("note: ") else f"warning: {msg}", file=sys.stderr)
    out = out or _out_paths(args, name, lv)
    if not args.quiet:
        print(f"running {name} at level {lv}: stop {system.stop_time:g} s, rates "
              + ", ".join(f"{i.name} {1 / i.step:g} Hz" for i in system.instances), file=sys.stderr)
    result = run_system(system, progress=not args.quiet and sys.stderr.isatty(),
                        on_message=_print_message)
    info["command"] = " ".join(sys.argv)
    info["scheme"] = system.scheme
    csv, sidecar = write_result(result, out, info)
    figures = []
    if plot and len(result.frame) > 1:
        from .plots import plot_result
        figures = plot_result(result.frame, out.parent, out.stem, paper.get("settling_time"),
                              f"{name} ({lv}): ")
    return result, csv, sidecar, figures, info


def _report(result, csv, sidecar, figures) -> int:
    if result.success:
        print(f"ok: {result.steps and sum(result.steps.values())} FMU steps in {result.wall_seconds:.1f} s "
              f"(FMU calls {result.fmu_seconds:.1f} s)")
    else:
        print(f"run failed ({result.status}): {result.message}", file=sys.stderr)
        print(f"the {len(result.frame)} rows computed before the failure are kept", file=sys.stderr)
    print(f"CSV: {csv}\nsidecar: {sidecar}")
    if figures:
        print("figures: " + ", ".join(str(f) for f in figures))
    return 0 if result.success else 1


def cmd_run(args) -> int:
    result, csv, sidecar, figures, _ = _run_one(args.scenario, args, plot=not args.no_plot)
    return _report(result, csv, sidecar, figures)


def cmd_plot(args) -> int:
    from .plots import plot_result
    from .results import read_result
    csv = Path(args.result)
    frame = read_result(csv)
    settling = None
    side = csv.with_suffix(".json")
    if side.exists():
        settling = json.loads(side.read_text()).get("paper", {}).get("settling_time")
    out = Path(args.out_dir) if args.out_dir else csv.parent
    for f in plot_result(frame, out, csv.stem, settling, f"{csv.stem}: "):
        print(f)
    return 0


def cmd_paper(args) -> int:
    from .paper import PAPER_SCENARIOS, measure, table_markdown
    out_dir = Path(args.out_dir)
    checks, code = [], 0
    for name in PAPER_SCENARIOS:
        result, csv, sidecar, figures, info = _run_one(name, args, level=args.level,
                                                       out=out_dir / f"{name}.csv")
        code |= _report(result, csv, sidecar, figures)
        from .scenarios import load_scenario
        sc = load_scenario(name)
        checks.append(measure(result.frame, sc.paper, name, info["level"], result.frame["time"].iloc[-1]
                              if not result.success else sc.stop_time))
    table = table_markdown(checks)
    analysis = Path(__file__).resolve().parent / "scenarios" / "paper_analysis.md"
    text = "# Section 4 of the paper: measured against its bounds\n\n" + table
    if analysis.exists():
        text += "\n" + analysis.read_text()
    path = out_dir / "paper_table.md"
    tmp = path.with_suffix(".md.tmp")
    tmp.write_text(text)
    tmp.replace(path)
    print(table)
    print(f"table: {path}")
    return code


def cmd_compare(args) -> int:
    from .compare import run_compare_command
    return run_compare_command(args)


def cmd_reference(args) -> int:
    from .regression import write_references
    levels = args.levels.split(",") if args.levels else None
    scenarios = args.scenarios.split(",") if args.scenarios else None
    for path in write_references(args.out_dir, scenarios, levels, args.fmu_dir):
        print(path)
    return 0


def cmd_export_ssp(args) -> int:
    from .ssp import run_export_command
    return run_export_command(args)


def cmd_bench(args) -> int:
    from .bench import run_bench
    return run_bench(args)


def _add_run_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--level", choices=("kinematic", "dynamic", "motor"), help="modelling level (default: the scenario's)")
    p.add_argument("--set", action="append", metavar="INSTANCE.PARAM=VALUE", help="override a parameter (repeatable)")
    p.add_argument("--rate", action="append", metavar="INSTANCE=HZ", help="communication rate of an instance (repeatable)")
    p.add_argument("--stop-time", type=float, help="stop time [s]")
    p.add_argument("--output-interval", type=float, help="output interval [s]")
    p.add_argument("--jacobi", action="store_true", help="Jacobi coupling instead of Gauss-Seidel")
    p.add_argument("--quiet", action="store_true", help="no progress bar or run banner")
    p.add_argument("--no-build", action="store_true", help="refuse to (re)build missing or stale FMUs")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ssmr-cosim", description=__doc__)
    parser.add_argument("--fmu-dir", type=Path, default=None, help="folder of the FMUs (default: <project>/fmus)")
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("build", help="build all FMUs from the current sources")
    p.set_defaults(func=cmd_build)
    p = sub.add_parser("list", help="list scenarios and FMUs with their variables")
    p.add_argument("--no-build", action="store_true")
    p.set_defaults(func=cmd_list)
    p = sub.add_parser("run", help="run a scenario (default paper-regulation-1) or a system TOML file")
    p.add_argument("scenario", nargs="?", default="paper-regulation-1", help="scenario name or .toml file")
    _add_run_options(p)
    p.add_argument("--out", type=Path, help="CSV path (default results/<scenario>-<level>/<scenario>-<level>.csv)")
    p.add_argument("--no-plot", action="store_true", help="skip the figures")
    p.set_defaults(func=cmd_run)
    p = sub.add_parser("plot", help="figures like the paper's from a result CSV")
    p.add_argument("result", help="result CSV")
    p.add_argument("--out-dir", help="folder for the PNGs (default: beside the CSV)")
    p.set_defaults(func=cmd_plot)
    p = sub.add_parser("paper", help="run the four paper scenarios and write results/paper/")
    _add_run_options(p)
    p.set_defaults(level="motor", out=None)
    p.add_argument("--out-dir", default="results/paper", help="output folder (default results/paper)")
    p.set_defaults(func=cmd_paper)
    p = sub.add_parser("analyze", help="linearized loops: margins, poles, the sampled-data rate check")
    from .analysis.cli import add_analyze_arguments, run_analyze_command
    add_analyze_arguments(p)
    p.set_defaults(func=run_analyze_command)
    p = sub.add_parser("compare", help="compare two result CSVs (tube or band)")
    from .compare import add_compare_arguments
    add_compare_arguments(p)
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
    p.add_argument("--libcosim", action="store_true", help="also run the motor level in libcosim, side by side")
    p.set_defaults(func=cmd_bench)
    p = sub.add_parser("export-ssp", help="write a scenario (or system file) as an SSP 1.0 package for other tools")
    from .ssp import add_export_arguments
    add_export_arguments(p)
    p.set_defaults(func=cmd_export_ssp)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of `ssmr-cosim`; returns the exit code."""
    parser = _parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        return args.func(args)
    except CosimError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


def console_main() -> None:
    """The console script: `main`, then leave without interpreter finalization.

    pythonfmu 0.7's libraries can corrupt the heap when the interpreter that hosts them is finalized
    (glibc then aborts with "corrupted double-linked list" after the work is done; PythonFMU issue
    #228). Every result is written and flushed before this point, so the process exits directly.
    """
    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":  # pragma: no cover
    console_main()
