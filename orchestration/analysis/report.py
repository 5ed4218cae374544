"""The analysis of one scenario at one level: computed once, rendered as tables and markdown.

`analyze_scenario` does the work (operating points, loops, sampled-data check, rate limits) and
returns an `Analysis`; `margins_frame`, `poles_frame`, `rates_frame` and `markdown` render it.
Nothing here writes files (cli.py does).
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np
import pandas as pd

from . import loops as Lp
from . import sampled as Sm
from .operating import OperatingPoint, linear_components, operating_point

__all__ = ["PointAnalysis", "Analysis", "analyze_scenario", "margins_frame", "poles_frame",
           "rates_frame", "start_frame", "markdown", "summary_lines", "slug"]


def slug(text: str) -> str:
    """File-name friendly form of an operating point name."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_")


@dataclass
class PointAnalysis:
    """Everything computed at one operating point."""

    op: OperatingPoint
    loops: list[Lp.LoopResult]
    poles: pd.DataFrame
    sampled: Sm.SampledCheck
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
    uniform_stable_hz: float
    uniform_ok_hz: float
    per_instance: pd.DataFrame
    rate_points: list[str]
    parameters: dict[str, dict[str, Any]]
    start: Any = None
    """transient.TransientCheck along the continuous-time start at the scenario's rates (or None)."""
    start_linear_hz: float = math.nan
    """Slowest common rate for which the start stays linear (transient.rate_limit)."""
    start_at_limit: Any = None
    """transient.TransientCheck at the next 50 Hz above start_linear_hz (for the figure)."""
    start_margin: Any = None
    """transient.TransientCheck with every rate divided by RATE_MARGIN (None if `start` fails)."""
    horizon: Any = None
    """horizon.HorizonVerdict at the scenario's rates (or None)."""
    horizon_profile: Any = None
    """transient.TransientCheck over the whole horizon at the scenario's rates (for the figure)."""
    horizon_slowest: dict = field(default_factory=dict)
    """Slowest rate stable over the whole horizon: "(all)" for the common rate, then per instance
    (the others at the scenario's rates)."""

    @property
    def verdict(self) -> str:
        """unstable / start not linear / stable (docs/analysis.md 3.2), at the scenario's rates."""
        checks = [pa.sampled for pa in self.points]
        if any(not c.stable for c in checks):
            return "unstable"
        if any(not c.ok for c in checks):
            return "stable without the rate margin"
        if self.start is not None and not self.start.linear:
            return "start not linear"
        if self.start_margin is not None and not self.start_margin.linear:
            return "start linear without the rate margin"
        return "stable"

    @property
    def slowest_safe_hz(self) -> float:
        """Slowest common rate with the quasi-steady margin and the start linear with it."""
        vals = [v for v in (self.uniform_ok_hz, Sm.RATE_MARGIN * self.start_linear_hz) if math.isfinite(v)]
        return max(vals) if vals else math.nan


def analyze_scenario(system, info: Mapping[str, Any], at: Sequence[str] = ("auto",), *,
                     rate_limits: bool = True, responses: bool = True, start: bool = True,
                     start_window: float | None = None, horizon: bool = True) -> Analysis:
    """Analyze a resolved scenario (`build_system`'s System and info).

    Parameters
    ----------
    at : sequence of str
        Operating points (`operating.parse_at`), each analysed in full.
    rate_limits : bool
        Also search the slowest rates (uniform and per instance) over `sampled.default_points`.
    responses : bool
        Compute the sampled loop responses for the Bode plots (single-rate systems only).
    start, start_window : bool, float
        Also check the continuous-time start (`transient`, over `start_window` seconds, default
        transient.DEFAULT_WINDOW) and, with `rate_limits`, the common rate from which it is linear.
    horizon : bool
        Also give the whole-horizon verdict (`horizon.horizon_verdict`) and its profile and, with
        `rate_limits`, the slowest rates stable over the whole horizon (common and per instance).
    """
    rates = Sm.rates_of(system)
    points = []
    for text in at:
        op = operating_point(system, info, text)
        comps = linear_components(op)
        res, poles = Lp.analyze_loops(op)
        chk = Sm.check(op, rates, system.scheme, components=comps)
        pa = PointAnalysis(op, res, poles, chk)
        if responses and len(set(rates.values())) == 1:
            for r in res:
                pa.sampled_responses[r.loop.name] = {
                    Lp.channel_key(ch): Sm.sampled_loop_response(op, ch, Lp.FREQUENCIES, rates, system.scheme,
                                                                 components=comps)
                    for ch in r.loop.channels}
        points.append(pa)
    uni_stable = uni_ok = math.nan
    per = pd.DataFrame()
    names: list[str] = []
    if rate_limits:
        ops = Sm.default_points(system, info)
        names = [op.name for op in ops]
        comps = [linear_components(op) for op in ops]
        uni_stable = Sm.uniform_rate_limit(ops, criterion="stable", components=comps, scheme=system.scheme)
        uni_ok = Sm.uniform_rate_limit(ops, criterion="ok", components=comps, scheme=system.scheme)
        per = Sm.slowest_rates(ops, rates, system.scheme, components=comps)
    params = {i.name: dict(i.parameters) for i in system.instances}
    an = Analysis(info.get("scenario", ""), info.get("level", ""), rates, system.scheme, points,
                  uni_stable, uni_ok, per, names, params)
    if start:
        from . import transient as Tr
        # through StartVerdicts, so that `ssmr-cosim run` later reads these verdicts from the cache
        verdicts = Tr.StartVerdicts(system, info, window=start_window or Tr.DEFAULT_WINDOW)
        prep = verdicts.prepared
        an.start = verdicts.store(Tr.check(prep, rates, system.scheme))   # with its profile, for the table
        if an.start.linear:
            an.start_margin = verdicts.verdict({k: v / Sm.RATE_MARGIN for k, v in rates.items()})
        if rate_limits:
            an.start_linear_hz = Tr.rate_limit(prep, scheme=system.scheme)
            if math.isfinite(an.start_linear_hz):
                f = 50.0 * math.ceil(an.start_linear_hz / 50.0)
                an.start_at_limit = Tr.check(prep, {k: f for k in rates}, system.scheme)
    if horizon:
        from . import horizon as H
        from .horizon_rates import slowest_cached
        from .horizon_report import horizon_profile
        an.horizon = H.horizon_verdict(system, info)
        an.horizon_profile = horizon_profile(system, info)
        if rate_limits:
            an.horizon_slowest["(all)"] = slowest_cached(system, info)
            for i in system.instances:
                an.horizon_slowest[i.name] = slowest_cached(system, info, [i.name])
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
    """Slowest rates: uniform, then per instance."""
    rows = [{"instance": "(all, same rate)", "rate_hz": float("nan"),
             "slowest_stable_hz": an.uniform_stable_hz, "slowest_ok_hz": an.uniform_ok_hz,
             "first_failing_hz": float("nan"), "why": f"rates / {Sm.RATE_MARGIN:g} must stay stable"}]
    if math.isfinite(an.start_linear_hz):
        rows.append({"instance": "(all, same rate: the start)", "rate_hz": float("nan"),
                     "slowest_stable_hz": an.start_linear_hz, "slowest_ok_hz": an.start_linear_hz,
                     "first_failing_hz": float("nan"),
                     "why": "frozen-time growth along the continuous-time start < 1 e-fold"})
    per = an.per_instance.to_dict("records") if len(an.per_instance) else []
    return pd.DataFrame(rows + per)


def start_frame(an: Analysis) -> pd.DataFrame:
    """Per point of the start: t, max|z| and excess growth per period at the scenario's rates
    (and at the slowest linear rate, rounded up to 50 Hz)."""
    if an.start is None:
        return pd.DataFrame()
    df = an.start.profile[["t", "rho", "excess", "growth_c"]].copy()
    if an.start_at_limit is not None:
        f = next(iter(an.start_at_limit.rates.values()))
        other = an.start_at_limit.profile.set_index("t")
        df[f"rho_at_{f:g}Hz"] = other["rho"].reindex(df["t"]).to_numpy()
    return df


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
    if math.isfinite(an.uniform_stable_hz) or math.isfinite(an.uniform_ok_hz):
        lines.append(f"  slowest common rate: stable from {_fmt(an.uniform_stable_hz, 4)} Hz, with the "
                     f"{Sm.RATE_MARGIN:g}x margin from {_fmt(an.uniform_ok_hz, 4)} Hz "
                     f"(points {', '.join(an.rate_points)})")
    for _, row in an.per_instance.iterrows():
        lines.append(f"  {row['instance']:10s} at {row['rate_hz']:g} Hz: slowest ok {_fmt(row['slowest_ok_hz'], 4)} Hz"
                     f" (others unchanged)")
    if an.start is not None:
        lines.append(f"  {an.start.summary()}"
                     + (f"; linear from {_fmt(an.start_linear_hz, 4)} Hz (common rate)"
                        if math.isfinite(an.start_linear_hz) else ""))
    if an.start_margin is not None:
        lines.append(f"  start with every rate / {Sm.RATE_MARGIN:g}: "
                     + ("linear" if an.start_margin.linear else "not linear"))
    lines.append(f"  quasi-steady points and frozen-time start at these rates: {an.verdict}"
                 + (f"; slowest safe common rate {_fmt(an.slowest_safe_hz, 4)} Hz"
                    if math.isfinite(an.slowest_safe_hz) else "")
                 + ("  (a partial grade: the whole-horizon verdict below is the one `ssmr-cosim run` gives)"
                    if an.horizon is not None else ""))
    if an.horizon is not None:
        lines.append(f"  whole horizon ({an.horizon.scheme}): {an.horizon.predicted}: {an.horizon.reason}")
    if an.horizon_slowest:
        lines.append("  slowest rates stable over the whole horizon: "
                     + ", ".join(f"{k} {_fmt(v, 4)} Hz" for k, v in an.horizon_slowest.items()))
    return lines


def markdown(an: Analysis, figures: Mapping[str, Sequence[str]] | None = None) -> str:
    """The report: rates, per point the loops' margins, the poles and the sampled check."""
    figures = figures or {}
    md = [f"# Loop analysis: {an.scenario} at the {an.level} level", "",
          "Generated by `ssmr-cosim analyze` (orchestration/analysis; method: docs/analysis.md).", "",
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
    if math.isfinite(an.uniform_stable_hz) or len(an.per_instance):
        md += ["## Slowest rates", "",
               f"Over the quasi-steady points {', '.join(f'`{n}`' for n in an.rate_points)} "
               f"(linearized without the limits). Margin: the loops must stay stable with every rate divided "
               f"by {Sm.RATE_MARGIN:g}.", "",
               _table(rates_frame(an), ["instance", "rate_hz", "slowest_stable_hz", "slowest_ok_hz",
                                        "first_failing_hz", "why"],
                      ["instance", "rate [Hz]", "slowest stable [Hz]", "slowest with margin [Hz]",
                       "next slower fails [Hz]", "why"]), "",
               "Per instance: the others at the scenario's rates; candidates are whole divisors of the "
               "fastest rate (the master's tick rule).", ""]
    if an.start is not None:
        st = an.start
        md += ["## The start", "",
               f"The sampled-data check along the continuous-time start (0-{st.window:g} s, the level's "
               "nonlinear closed loop with its limits, frozen-time points every "
               f"{(st.profile['t'].diff().median() if len(st.profile) > 1 else 0):.3g} s; module "
               "orchestration/analysis/transient.py): growth = sum of the excess ln max|z| per period "
               "weighted by the time each point stands for.", "",
               f"At the scenario's rates: **{st.summary()}**.", ""]
        if math.isfinite(an.start_linear_hz):
            md += [f"The start stays linear (growth < 1 e-fold) from **{_fmt(an.start_linear_hz, 4)} Hz** "
                   f"(all instances at one rate), with the {Sm.RATE_MARGIN:g}x margin from "
                   f"{_fmt(Sm.RATE_MARGIN * an.start_linear_hz, 4)} Hz.", ""]
        top = st.profile.sort_values("excess", ascending=False).head(8)
        top = top[top["excess"] > 0]
        if len(top):
            md += ["Points with the largest growth per period at the scenario's rates:", "",
                   _table(top, ["t", "rho", "excess"], ["t [s]", "max abs(z)", "excess ln max abs(z)"]), ""]
        for f in figures.get("start", []):
            md.append(f"![{f}]({f})")
        md.append("")
    if an.horizon is not None:
        hv = an.horizon
        md += ["## The whole horizon", "",
               "Frozen-time sampled-data checks along the continuous closed loop from 0 to the stop time "
               "(module orchestration/analysis/horizon.py, docs/analysis.md 3.4), the quasi-steady points, "
               "and a short co-simulation of a chattering start.", "",
               f"At the scenario's rates: **{hv.predicted}**: {hv.reason}." + (f" Mode: {hv.mode}." if hv.mode else ""),
               "", f"The start: {hv.start}.", ""]
        if an.horizon_slowest:
            md += ["Slowest rates stable over the whole horizon (per instance: the others at the scenario's "
                   "rates, candidates whole divisors of their fastest rate):", "",
                   "| instance | slowest stable [Hz] |", "|---|---|"]
            md += [f"| {k} | {_fmt(v, 4)} |" for k, v in an.horizon_slowest.items()] + [""]
        for f in figures.get("horizon", []):
            md.append(f"![{f}]({f})")
        md.append("")
    md += ["## Verdict", ""]
    if an.horizon is not None:
        md += [f"Over the whole horizon at the scenario's rates (the verdict `ssmr-cosim run` gives): "
               f"**{an.horizon.predicted}**: {an.horizon.reason}.", "",
               "The quasi-steady points and the frozen-time start alone (a partial grade, docs/analysis.md 3.2):", ""]
    md += [f"At the scenario's rates: **{an.verdict}**"
           + (f"; the slowest common rate with the quasi-steady margin and a linear start is "
              f"{_fmt(an.slowest_safe_hz, 4)} Hz." if math.isfinite(an.slowest_safe_hz) else "."), "",
           "unstable: a quasi-steady loop is destabilized (the run cannot settle); stable without the "
           "rate margin: the runs show the boundary within 5-30 % of the frozen-time one; start not "
           "linear: the voltage chatters step to step during the start and the run may recover or lock "
           "into it; start linear without the rate margin: as before, the frozen-time boundary is "
           f"optimistic; stable: both hold with every rate divided by {Sm.RATE_MARGIN:g} "
           "(docs/analysis.md 3.2).", ""]
    return "\n".join(md)
