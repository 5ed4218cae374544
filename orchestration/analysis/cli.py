"""``ssmr-cosim analyze``: the handler behind the command (its arguments are in orchestration/cli.py); writes
results/analysis/<scenario>/ (the report, tables and figures of docs/analysis.md) and prints a short summary.
"""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from ..files import atomic_write
from ..plots import save_figure

__all__ = ["run_analyze", "RESULTS_DIR"]

RESULTS_DIR = Path("results") / "analysis"


def _save(fig, path: Path) -> str:
    return save_figure(fig, path, dpi=110).name


def _write(path: Path, text: str) -> None:
    atomic_write(path, lambda f: f.write(text))


def run_analyze(resolved, *, at: Sequence[str] = ("auto",), out_dir: Path | None = None, plot: bool = True,
                rate_limits: bool = True, per_instance: bool = False, horizon: bool = True,
                quiet: bool = False) -> int:
    """Analyze a resolved run (`orchestration.runspec.ResolvedRun`) at the operating points `at`, write its report,
    tables and (with `plot`) figures to `out_dir` (default results/analysis/<name>), print a summary (with `quiet`
    only where they are) and return `errors.EXIT_OK`. `rate_limits`, `per_instance`, `horizon`: see
    `report.analyze_scenario`. Raises ConfigError if an operating point cannot be parsed or computed."""
    from ..check import Case
    from ..engine.errors import EXIT_OK, ConfigError
    from . import loops
    from .operating import check_at
    from .report import (analyze_scenario, horizon_frame, margins_frame, markdown, poles_frame, rates_frame, slug,
                         summary_lines)

    case, name = Case.from_run(resolved), resolved.name
    for point in list(at) or ["auto"]:
        try:
            check_at(point, case)
        except ValueError as exc:
            raise ConfigError(f"analyze: {exc}") from None
    try:
        an = analyze_scenario(case, list(at) or ["auto"], rate_limits=rate_limits, per_instance=per_instance,
                              horizon=horizon)
    except ValueError as exc:
        raise ConfigError(f"analyze: {exc}") from None
    out = Path(out_dir) if out_dir else RESULTS_DIR / name
    out.mkdir(parents=True, exist_ok=True)
    lv = an.level
    figures: dict[str, list[str]] = {}
    if plot:
        for pa in an.points:
            names = []
            base = f"{lv}_{slug(pa.op.name)}"
            for r in pa.loops:
                names.append(_save(loops.plot_bode(r, sampled=pa.sampled_responses.get(r.loop.name),
                                                title=f"{name} {lv} {pa.op.name}: {r.loop.name} loop"),
                                   out / f"{base}_{r.loop.name}_bode.png"))
                names.append(_save(loops.plot_nyquist(r, title=f"{pa.op.name}: {r.loop.name} loop (|L| < 3)"),
                                   out / f"{base}_{r.loop.name}_nyquist.png"))
            names.append(_save(loops.plot_poles(pa.poles, pa.sampled.poles["z_real"].to_numpy()
                                             + 1j * pa.sampled.poles["z_imag"].to_numpy(),
                                             pa.sampled.period, title=f"{pa.op.name}: closed-loop poles"),
                               out / f"{base}_poles.png"))
            figures[pa.op.name] = names
        if an.horizon_profile is not None:
            from .horizon_figure import plot_horizon
            figures["horizon"] = [_save(plot_horizon(an.horizon_profile, an.horizon,
                                                     f"{name} {lv}: sampled-data check over the whole horizon"),
                                        out / f"{lv}_horizon.png")]
    paths = []
    tables = [("margins", margins_frame(an)), ("poles", poles_frame(an)), ("rates", rates_frame(an))]
    if an.horizon_profile is not None:
        tables.append(("horizon", horizon_frame(an)))
    for name, frame in tables:
        path = out / f"{lv}_{name}.csv"
        atomic_write(path, lambda f, frame=frame: frame.to_csv(f, index=False))
        paths.append(path)
    report = out / f"{lv}_report.md"
    _write(report, markdown(an, figures))
    if not quiet:
        for line in summary_lines(an):
            print(line)
    print(f"report: {report}")
    print("tables: " + ", ".join(str(p) for p in paths))
    if figures:
        print(f"figures: {sum(len(v) for v in figures.values())} PNGs in {out}")
    return EXIT_OK
