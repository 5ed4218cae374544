"""The analysis of one scenario at one level (`analyze_scenario`, an `Analysis`), rendered as tables and markdown;
nothing here writes files (cli.py does)."""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np
import pandas as pd

from ..check import Case, Verdict, profile, rules, slowest_rate, verdict
from . import frozen, loops
from .operating import OperatingPoint, operating_point

__all__ = ["PointAnalysis", "Analysis", "analyze_scenario", "margins_frame", "poles_frame",
           "rates_frame", "horizon_frame", "markdown", "summary_lines", "slug"]


def slug(text: str) -> str:
    """File-name friendly form of an operating point name."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_")


@dataclass
class PointAnalysis:
    """Everything computed at one operating point."""

    op: OperatingPoint
    loops: list[loops.LoopResult]
    poles: pd.DataFrame
    sampled: frozen.SampledCheck
    sampled_responses: dict[str, dict[str, tuple]] = field(default_factory=dict)
    """loop -> channel -> (omega, L(e^{j omega h})) of the sampled loop (single rate only)."""


@dataclass
class Analysis:
    """The analysis of a scenario at a level."""

    scenario: str
    level: str
    rates: dict[str, float]
    scheme: str
    points: list[PointAnalysis]
    parameters: dict[str, dict[str, Any]]
    horizon: Verdict | None = None
    """The rate check's verdict at the scenario's rates (or None): the one `ssmr-cosim run` gives."""
    horizon_profile: Any = None
    """The check's growth over the whole horizon at the scenario's rates (for the figure and the table)."""
    horizon_slowest: dict = field(default_factory=dict)
    """Slowest rate stable over the whole horizon: "(all)" for the common rate, then per instance."""

    @property
    def verdict(self) -> str:
        """The rate check's verdict at the scenario's rates ("not checked" without it)."""
        return self.horizon.status.value if self.horizon is not None else "not checked"

    @property
    def slowest_safe_hz(self) -> float:
        """Slowest common rate stable over the whole horizon (nan if not searched or none up to 100 kHz)."""
        return float(self.horizon_slowest.get("(all)", math.nan))


def analyze_scenario(case: Case, at: Sequence[str] = ("auto",), *, rate_limits: bool = True,
                     per_instance: bool = False, responses: bool = True, horizon: bool = True) -> Analysis:
    """Analyze a case (`orchestration.check.Case`): at each operating point of `at` (`operating.parse_at`) its
    loops, margins, poles and frozen-point sampled check (`frozen.check`), with `responses` the sampled loop
    responses (single rate only); with `horizon` the rate check's verdict and profile, with `rate_limits` the
    slowest common rate it calls stable, with `per_instance` each instance's too."""
    rates = case.rates
    scheme = case.scheme
    points = []
    for text in at:
        op = operating_point(case, text)
        res, poles = loops.analyze_loops(op)
        pa = PointAnalysis(op, res, poles, frozen.check(op, rates, scheme))
        if responses and len(set(rates.values())) == 1:
            for r in res:
                pa.sampled_responses[r.loop.name] = {
                    loops.channel_key(ch): frozen.sampled_loop_response(op, ch, loops.FREQUENCIES, rates, scheme)
                    for ch in r.loop.channels}
        points.append(pa)
    params = {i.name: dict(i.parameters) for i in case.system.instances}
    an = Analysis(case.name, case.level, rates, scheme, points, params)
    if horizon:
        an.horizon = verdict(case)
        an.horizon_profile = profile(case)
        if rate_limits:
            an.horizon_slowest["(all)"] = slowest_rate(case)
            if per_instance:
                for name in case.instances:
                    an.horizon_slowest[name] = slowest_rate(case, [name])
    return an


def margins_frame(an: Analysis) -> pd.DataFrame:
    """One row per operating point, loop and channel: margins, crossover, bandwidth."""
    rows = []
    for pa in an.points:
        for r in pa.loops:
            for ch, m in r.margins.items():
                rows.append({"point": pa.op.name, "loop": r.loop.name, "channel": ch, **m})
    return pd.DataFrame(rows)


def poles_frame(an: Analysis) -> pd.DataFrame:
    """Continuous closed-loop poles and the sampled ones, per operating point."""
    frames = []
    for pa in an.points:
        c = pa.poles.copy()
        c.insert(0, "kind", "continuous")
        c.insert(0, "point", pa.op.name)
        d = pa.sampled.poles.copy()
        d.insert(0, "kind", f"sampled (T = {pa.sampled.period * 1e3:.4g} ms)")
        d.insert(0, "point", pa.op.name)
        frames += [c, d]
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


def rates_frame(an: Analysis) -> pd.DataFrame:
    """The slowest rates stable over the whole horizon: the common rate, then per instance (the others at the
    scenario's rates), with each instance's rate in the scenario."""
    rows = []
    for k, v in an.horizon_slowest.items():
        rows.append({"instance": "(all, same rate)" if k == "(all)" else k,
                     "rate_hz": float("nan") if k == "(all)" else an.rates.get(k, float("nan")),
                     "slowest_stable_hz": float(v)})
    return pd.DataFrame(rows, columns=["instance", "rate_hz", "slowest_stable_hz"])


def horizon_frame(an: Analysis) -> pd.DataFrame:
    """Per interval of the whole-horizon check at the scenario's rates: its end t, the growth rates of the sampled
    and the continuous loop and the excess [1/s] (`orchestration.check.growth.Growth`)."""
    g = an.horizon_profile
    if g is None:
        return pd.DataFrame()
    return pd.DataFrame({"t": np.asarray(g.t, float), "sampled_rate": np.asarray(g.sampled_rate, float),
                         "continuous_rate": np.asarray(g.continuous_rate, float),
                         "excess_rate": np.asarray(g.excess, float)})


def _fmt(x: float, nd: int = 3) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "inf" if x == math.inf else "-"
    if abs(x) >= 1e4 or (abs(x) < 1e-3 and x != 0):
        return f"{x:.3g}"
    return f"{x:.{nd}g}"


def _table(df: pd.DataFrame, cols: Sequence[str], headers: Sequence[str] | None = None) -> str:
    headers = list(headers or cols)
    out = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    for _, row in df.iterrows():
        cells = []
        for c in cols:
            v = row[c]
            cells.append(_fmt(float(v)) if isinstance(v, (int, float, np.floating)) and not isinstance(v, bool)
                         else str(v))
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def summary_lines(an: Analysis) -> list[str]:
    """A few lines for the terminal."""
    lines = [f"{an.scenario} at level {an.level}, rates "
             + ", ".join(f"{k} {v:g} Hz" for k, v in an.rates.items()) + f", {an.scheme}"]
    for pa in an.points:
        lines.append(f"  {pa.op.name}: sampled {pa.sampled.summary()}")
        for r in pa.loops:
            for ch, m in r.margins.items():
                lines.append(f"    {r.loop.name:10s} {ch:16s} crossover {_fmt(m['w_gc'])} rad/s, "
                             f"PM {_fmt(m['pm_deg'])} deg, GM {_fmt(m['gm_db'])} dB, "
                             f"min|1+L| {_fmt(m['sm'])}, bandwidth {_fmt(m['bandwidth'])} rad/s")
    if an.horizon is not None:
        lines.append(f"  verdict, whole horizon ({an.horizon.scheme}): {an.horizon.status.value}: {an.horizon.message}")
    if an.horizon_slowest:
        lines.append("  slowest rates stable over the whole horizon: "
                     + ", ".join(f"{k} {_fmt(v, 4)} Hz" for k, v in an.horizon_slowest.items()))
    return lines


def markdown(an: Analysis, figures: Mapping[str, Sequence[str]] | None = None) -> str:
    """The report: rates, per point the loops' margins, the poles and the sampled check."""
    figures = figures or {}
    md = [f"# Loop analysis: {an.scenario} at the {an.level} level", "",
          "Generated by `ssmr-cosim analyze` (orchestration/analysis; methods: docs/analysis.md, docs/rate-check.md).",
          "",
          "Rates: " + ", ".join(f"{k} {v:g} Hz" for k, v in an.rates.items()) + f"; coupling {an.scheme}.", ""]
    for pa in an.points:
        op = pa.op
        md += [f"## Operating point `{op.name}` (t frozen at {op.t:g} s)", ""]
        notes = ", ".join(f"{k} = {_fmt(v)}" for k, v in op.notes.items()
                          if isinstance(v, (int, float)) and not isinstance(v, bool))
        md += [f"Signals: {notes}.", ""]
        mf = pd.DataFrame([{"loop": r.loop.name, "channel": ch, **m} for r in pa.loops
                           for ch, m in r.margins.items()])
        if len(mf):
            md += ["Loops broken at their input, one channel at a time (L = -out/in):", "",
                   _table(mf, ["loop", "channel", "w_gc", "pm_deg", "gm_db", "w_pc", "sm", "w_sm", "bandwidth",
                               "peak_S_db", "open_loop_rhp"],
                          ["loop", "broken at", "crossover [rad/s]", "PM [deg]", "GM [dB]", "phase crossover [rad/s]",
                           "min abs(1+L)", "at [rad/s]", "bandwidth [rad/s]", "peak abs(S) [dB]",
                           "unstable open-loop poles"]), ""]
        md += ["Closed-loop poles (continuous time), with the state that participates most:", "",
               _table(pa.poles, ["real", "imag", "wn", "zeta", "dominant"],
                      ["Re s [1/s]", "Im s [rad/s]", "wn [rad/s]", "zeta", "dominant state"]), ""]
        sc = pa.sampled
        md += [f"Sampled-data check at the scenario's rates: **{sc.summary()}**.", "",
               "Discrete poles over one hyperperiod (largest first), their equivalent s = ln(z)/T and the "
               "continuous pole each pairs with:", "",
               _table(sc.poles.head(12), ["abs_z", "s_d_real", "s_d_imag", "zeta_d", "s_c_real", "s_c_imag",
                                          "zeta_c"],
                      ["abs(z)", "Re s_d", "Im s_d", "zeta_d", "Re s_c", "Im s_c", "zeta_c"]), ""]
        for f in figures.get(op.name, []):
            md.append(f"![{f}]({f})")
        md.append("")
    if an.horizon is not None:
        hv = an.horizon
        md += ["## The whole horizon", "",
               "The rate check (orchestration/check, docs/rate-check.md): the sampled-data loop's tangent map composed "
               "at the master's step events along the continuous closed loop from 0 to the stop time; at the levels "
               f"with an actuation limit the first {rules.get('start.window'):g} s co-simulated at the rates.", "",
               f"At the scenario's rates: **{hv.status.value}**: {hv.message}." + (f" Mode: {hv.mode}." if hv.mode else ""),
               ""]
        if an.horizon_slowest:
            md += ["Slowest rates stable over the whole horizon (per instance: the others at the scenario's "
                   "rates; any rate, to 4 significant digits):", "",
                   "| instance | slowest stable [Hz] |", "|---|---|"]
            md += [f"| {k} | {_fmt(v, 4)} |" for k, v in an.horizon_slowest.items()] + [""]
        for f in figures.get("horizon", []):
            md.append(f"![{f}]({f})")
        md.append("")
    md += ["## Verdict", ""]
    if an.horizon is not None:
        md += [f"Over the whole horizon at the scenario's rates (the verdict `ssmr-cosim run` gives): "
               f"**{an.horizon.status.value}**: {an.horizon.message}."
               + (f" The slowest common rate stable over the whole horizon: {_fmt(an.slowest_safe_hz, 4)} Hz."
                  if math.isfinite(an.slowest_safe_hz) else ""), ""]
    else:
        md += ["Not checked over the whole horizon (`--no-horizon`); the sampled-data checks at the operating "
               "points above are frozen-time information, not a verdict on the run.", ""]
    return "\n".join(md)
