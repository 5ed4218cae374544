"""Section 4 of the paper as an acceptance test: measured steady-state errors next to its bounds."""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np
import pandas as pd

__all__ = ["PAPER_SCENARIOS", "BoundCheck", "measure", "table_markdown"]

PAPER_SCENARIOS = ("paper-regulation-1", "paper-regulation-2", "paper-tracking-1", "paper-tracking-2",
                   "paper-regulation-1-tuned")
"""The scenarios of `ssmr-cosim paper`: the four of section 4 and regulation-1 tuned by a sweep (docs/sweep.md)."""
_SIGNALS = (("X_err", "kinematic.X_err", 1e3, "mm"), ("Y_err", "kinematic.Y_err", 1e3, "mm"),
            ("theta_err", "kinematic.theta_err", 1.0, "rad"))


@dataclass(frozen=True)
class BoundCheck:
    """Max |error| after the paper's settling time, per coordinate, against the paper's bound."""

    scenario: str
    level: str
    settling_time: float
    measured: Mapping[str, float]     # SI units
    bounds: Mapping[str, float]
    z_norm_final: float               # ||z|| = sqrt(z1^2 + z2^2) at stop time; -> eps1 in theory
    completed: bool

    @property
    def passed(self) -> Mapping[str, bool]:
        return {k: self.completed and self.measured[k] < self.bounds[k] for k in self.bounds}

    @property
    def all_passed(self) -> bool:
        return all(self.passed.values())


def measure(frame: pd.DataFrame, paper: Mapping[str, float], scenario: str, level: str,
            stop_time: float) -> BoundCheck:
    """Measure max |X~|, |Y~|, |theta~| for t > settling_time in a result frame."""
    ts = float(paper["settling_time"])
    late = frame[frame["time"] > ts]
    measured = {k: float(late[col].abs().max()) if len(late) else math.nan for k, col, _, _ in _SIGNALS}
    last = frame.iloc[-1]
    z = math.hypot(last.get("kinematic.z1", math.nan), last.get("kinematic.z2", math.nan))
    completed = bool(len(frame)) and float(frame["time"].iloc[-1]) >= stop_time - 1e-9
    return BoundCheck(scenario, level, ts, measured, {k: float(paper[k]) for k, *_ in _SIGNALS}, z,
                      completed)


def table_markdown(checks: list[BoundCheck]) -> str:
    """The comparison table: measured next to the paper's bound, per scenario and coordinate."""
    lines = ["| scenario | level | after | max abs X~ [mm] (paper) | max abs Y~ [mm] (paper) | "
             "max abs theta~ [rad] (paper) | final norm z | within bounds |",
             "|---|---|---|---|---|---|---|---|"]
    for c in checks:
        cells = []
        for key, _, scale, _ in _SIGNALS:
            ok = "" if c.passed[key] else " **x**"
            fmt = "{:.3f}" if scale != 1.0 else "{:.4f}"
            cells.append(f"{fmt.format(c.measured[key] * scale)} ({fmt.format(c.bounds[key] * scale)}){ok}")
        verdict = "yes" if c.all_passed else ("no" if c.completed else "run failed")
        lines.append(f"| {c.scenario} | {c.level} | t > {c.settling_time:g} s | " + " | ".join(cells)
                     + f" | {c.z_norm_final:.4f} | {verdict} |")
    return "\n".join(lines) + "\n"
