"""``ssmr-cosim analyze``: argument set-up and the handler (wired into orchestration/cli.py).

    ssmr-cosim analyze SCENARIO [--level L] [--at straight:0.2|turn:0.5|csv:FILE@T ...]
                                [--rate instance=HZ ...] [--set inst.param=value ...] [--jacobi]
                                [--out-dir DIR] [--no-plot] [--no-rates] [--no-start]
                                [--start-window S]

writes results/analysis/<scenario>/ (``<level>_report.md``, ``<level>_margins.csv``,
``<level>_poles.csv``, ``<level>_rates.csv``, ``<level>_start.csv`` and the Bode, Nyquist, pole-map
and start PNGs) and prints a short summary.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["add_analyze_arguments", "run_analyze_command", "RESULTS_DIR"]

RESULTS_DIR = Path("results") / "analysis"


def add_analyze_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the `analyze` arguments to a (sub)parser."""
    parser.add_argument("scenario", help="scenario name or scenario .toml file")
    parser.add_argument("--level", choices=("kinematic", "dynamic", "motor"),
                        help="modelling level (default: the scenario's)")
    parser.add_argument("--at", action="append", metavar="POINT",
                        help="operating point: auto (default), standstill[@T], straight:V[@T], "
                             "turn:R[,V][@T], reference:T, start, csv:FILE@T (repeatable)")
    parser.add_argument("--rate", action="append", metavar="INSTANCE=HZ",
                        help="communication rate of an instance (repeatable)")
    parser.add_argument("--set", action="append", metavar="INSTANCE.PARAM=VALUE",
                        help="override a parameter (repeatable)")
    parser.add_argument("--jacobi", action="store_true", help="analyse Jacobi coupling")
    parser.add_argument("--out-dir", type=Path, help="output folder (default results/analysis/<scenario>)")
    parser.add_argument("--no-plot", action="store_true", help="skip the figures")
    parser.add_argument("--no-rates", action="store_true", help="skip the slowest-rate search")
    parser.add_argument("--no-start", action="store_true",
                        help="skip the check along the continuous-time start (10-60 s at the motor level)")
    parser.add_argument("--start-window", type=float, metavar="S",
                        help="length of the start to check [s] (default 8, at most the stop time)")
    parser.add_argument("--no-build", action="store_true", help="refuse to (re)build missing or stale FMUs")


def _save(fig, path: Path) -> str:
    import matplotlib.pyplot as plt
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)
    return path.name


def _write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)


def run_analyze_command(args: argparse.Namespace) -> int:
    """Handle `ssmr-cosim analyze`; returns the exit code (0, or 1 on a configuration error)."""
    from ..errors import ConfigError
    from ..scenarios import build_system, load_scenario, parse_assignment, parse_rate
    from . import loops as Lp
    from .report import (analyze_scenario, margins_frame, markdown, poles_frame, rates_frame, slug, start_frame,
                         summary_lines)

    sc = load_scenario(args.scenario)
    sets = [parse_assignment(s) for s in args.set or []]
    rates = dict(parse_rate(r) for r in args.rate or [])
    system, info = build_system(sc, level=args.level, sets=sets, rates=rates,
                                scheme="jacobi" if args.jacobi else None,
                                fmu_dir=getattr(args, "fmu_dir", None), build=not args.no_build)
    try:
        an = analyze_scenario(system, info, args.at or ["auto"], rate_limits=not args.no_rates,
                              start=not args.no_start, start_window=args.start_window)
    except ValueError as exc:
        raise ConfigError(f"analyze: {exc}") from None
    out = Path(args.out_dir) if args.out_dir else RESULTS_DIR / sc.name
    out.mkdir(parents=True, exist_ok=True)
    lv = an.level
    figures: dict[str, list[str]] = {}
    if not args.no_plot:
        for pa in an.points:
            names = []
            base = f"{lv}_{slug(pa.op.name)}"
            for r in pa.loops:
                names.append(_save(Lp.plot_bode(r, sampled=pa.sampled_responses.get(r.loop.name),
                                                title=f"{sc.name} {lv} {pa.op.name}: {r.loop.name} loop"),
                                   out / f"{base}_{r.loop.name}_bode.png"))
                names.append(_save(Lp.plot_nyquist(r, title=f"{pa.op.name}: {r.loop.name} loop (|L| < 3)"),
                                   out / f"{base}_{r.loop.name}_nyquist.png"))
            names.append(_save(Lp.plot_poles(pa.poles, pa.sampled.poles["z_real"].to_numpy()
                                             + 1j * pa.sampled.poles["z_imag"].to_numpy(),
                                             pa.sampled.period, title=f"{pa.op.name}: closed-loop poles"),
                               out / f"{base}_poles.png"))
            figures[pa.op.name] = names
        if an.start is not None:
            from .transient import plot_start
            figures["start"] = [_save(plot_start(an.start, an.start_at_limit,
                                                 f"{sc.name} {lv}: sampled-data check along the start"),
                                      out / f"{lv}_start.png")]
    paths = []
    tables = [("margins", margins_frame(an)), ("poles", poles_frame(an)), ("rates", rates_frame(an))]
    if an.start is not None:
        tables.append(("start", start_frame(an)))
    for name, frame in tables:
        path = out / f"{lv}_{name}.csv"
        tmp = path.with_name(path.name + ".tmp")
        frame.to_csv(tmp, index=False)
        tmp.replace(path)
        paths.append(path)
    report = out / f"{lv}_report.md"
    _write(report, markdown(an, figures))
    for line in summary_lines(an):
        print(line)
    print(f"report: {report}")
    print("tables: " + ", ".join(str(p) for p in paths))
    if figures:
        print(f"figures: {sum(len(v) for v in figures.values())} PNGs in {out}")
    return 0


def main(argv: list[str] | None = None) -> int:  # pragma: no cover - convenience entry point
    """Run the analyze command standalone (`python -m orchestration.analysis.cli SCENARIO ...`)."""
    from ..errors import CosimError
    parser = argparse.ArgumentParser(prog="ssmr-cosim analyze", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--fmu-dir", type=Path, default=None, help="folder of the FMUs")
    add_analyze_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run_analyze_command(args)
    except CosimError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
