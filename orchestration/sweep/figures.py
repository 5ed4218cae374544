"""Figures of a sweep: paths overlaid (the paper's Fig. 11(a), (b)), a signal against time (Fig. 11(c), (d))
and a metric against one or two axes, drawn from ``runs.csv`` and the per-run traces (``traces/<run_id>.npz``).

The study's ``[figures]`` table chooses them (`orchestration.sweep.study.FigureSpec`); without it: the
paths of all runs, coloured by the first axis, and each of ``late_X_err``, ``peak_tau``, ``chatter_hz``
recorded against the first axis (one line per value of the second). PNGs go to ``<out>/figures/``.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from ..plots import new_figure, save_figure
from .metrics import TORQUE, VOLTAGE
from .runs import RUNS_CSV, read_runs
from .study import FigureSpec, Study

__all__ = ["plot_study", "read_trace"]

_DEFAULT_METRICS = ("late_X_err", "peak_tau", "chatter_hz")
_SCALE = {"late_X_err": (1e3, "mm"), "late_Y_err": (1e3, "mm"), "late_theta_err": (1.0, "rad"),
          "peak_tau": (1.0, "N m"), "peak_u": (1.0, "V"), "peak_i": (1.0, "A"), "chatter_hz": (1.0, "1/s"),
          "energy_J": (1.0, "J"), "t_fail": (1.0, "s"), "reversals": (1.0, ""), "wall_s": (1.0, "s")}


def read_trace(path: Path) -> dict[str, np.ndarray]:
    """A run's trace as {signal: values} (``traces/<run_id>.npz``)."""
    with np.load(path) as data:
        return {k.replace("__", "."): data[k] for k in data.files}


def _number(text: str) -> Any:
    try:
        return float(text)
    except ValueError:
        return text


def _matches(row: dict[str, str], where: dict[str, Any]) -> bool:
    for key, want in where.items():
        have = _number(row.get(key, ""))
        if isinstance(have, float) and isinstance(want, (int, float)) and not isinstance(want, bool):
            if not math.isclose(have, float(want), rel_tol=1e-9, abs_tol=1e-12):
                return False
        elif str(have) != str(want):
            return False
    return True


def _label(name: str, value: str) -> str:
    v = _number(value)
    return f"{name} = {v:.4g}" if isinstance(v, float) else f"{name} = {v}"


def _traces(out_dir: Path, rows: list[dict[str, str]]) -> list[tuple[dict[str, str], dict[str, np.ndarray]]]:
    found = []
    for row in rows:
        path = out_dir / "traces" / f"{row['run_id']}.npz"
        if path.exists():
            found.append((row, read_trace(path)))
    return found


def _reference_kind(scenario: str) -> int | None:
    """The reference kind of a row's scenario (0: a set point at the origin), None if it cannot be read."""
    from ..scenarios import load_scenario
    try:
        return int(load_scenario(scenario).parameters.get("reference", {}).get("kind", 0))
    except Exception:            # a figure never fails a sweep: no reference drawn
        return None


def _reference(ax: Any, traces) -> None:
    """What the runs aim at: the goal q_r = 0 of a regulation scenario, the reference path X_r(t), Y_r(t)
    (`modelmath.reference.path`, eq. (153)-(154) and Fig. 14's spiral) of a tracking one over the runs' time."""
    from modelmath.reference import path
    kinds = {}
    for row, tr in traces:
        if row.get("scenario") and "time" in tr and len(tr["time"]):
            end = float(np.nanmax(tr["time"]))
            kinds[row["scenario"]] = max(kinds.get(row["scenario"], 0.0), end)
    goal = False
    for scenario, end in kinds.items():
        kind = _reference_kind(scenario)
        if kind == 0:
            goal = True
        elif kind is not None:
            t = np.linspace(0.0, end, 801)
            xy = np.array([path(kind, float(x))[:2] for x in t])
            ax.plot(xy[:, 0], xy[:, 1], "k--", lw=0.8, label=f"reference path ({scenario})")
    if goal or not kinds:
        ax.plot([0.0], [0.0], "k+", ms=12, label="goal q_r")


def _paths(ax: Any, traces, axes: list[str]) -> None:
    import matplotlib
    cmap = matplotlib.colormaps["viridis"]
    n = max(len(traces) - 1, 1)
    for k, (row, tr) in enumerate(traces):
        if "plant.X" not in tr:
            continue
        style = "-" if row["status"] == "ok" else ":"
        tag = ", ".join(_label(a, row[a]) for a in axes if str(row.get(a, "")) not in ("", "None"))
        ax.plot(tr["plant.X"], tr["plant.Y"], style, color=cmap(k / n), lw=1.0,
                label=tag + ("" if row["status"] == "ok" else f" ({row['status']})"))
        ax.plot(tr["plant.X"][-1:], tr["plant.Y"][-1:], "o", color=cmap(k / n), ms=3)
    _reference(ax, traces)
    ax.set_xlabel("X [m]")
    ax.set_ylabel("Y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    done = [tr for row, tr in traces if row["status"] == "ok" and "plant.X" in tr]
    if done and len(done) < len(traces):          # the failed runs' paths to NaN would set the view
        xs = np.concatenate([tr["plant.X"] for tr in done] + [[0.0]])
        ys = np.concatenate([tr["plant.Y"] for tr in done] + [[0.0]])
        xs, ys = xs[np.isfinite(xs)], ys[np.isfinite(ys)]
        pad = 0.1 * max(float(np.ptp(xs)), float(np.ptp(ys)), 1e-3)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlim(float(xs.min()) - pad, float(xs.max()) + pad)
        ax.set_ylim(float(ys.min()) - pad, float(ys.max()) + pad)
        ax.text(0.01, 0.01, "view: the completed runs (failed ones, dotted, may leave it)", transform=ax.transAxes,
                fontsize=6, color="0.4")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)


def _signals(axs: Any, traces, signal: str, axes: list[str], where: dict[str, Any]) -> None:
    """One panel per wheel (left, right): the signal of each selected run against time."""
    groups = TORQUE if signal == "torque" else VOLTAGE
    unit = "N m" if signal == "torque" else "V"
    varying = [a for a in axes if a not in where]
    for row, tr in traces:
        group = next((g for g in groups if all(c in tr for c in g)), None)
        if group is None:
            continue
        tag = ", ".join(_label(a, row[a]) for a in varying)
        for ax, col in zip(axs, group):
            ax.plot(tr["time"], tr[col], lw=0.5, label=tag or None)
    for ax, wheel in zip(axs, ("left", "right")):
        ax.set_ylabel(f"{signal} {wheel} [{unit}]")
        ax.grid(True, alpha=0.3)
        if varying:
            ax.legend(fontsize=6, loc="best")
    axs[-1].set_xlabel("t [s]")


def _metric(ax: Any, rows: list[dict[str, str]], metric: str, axes: tuple[str, ...],
            bound: float | None = None) -> None:
    scale, unit = _SCALE.get(metric, (1.0, ""))
    first = axes[0]
    groups: dict[str, list[dict[str, str]]] = {}
    every: list[float] = []
    for row in rows:
        groups.setdefault(row[axes[1]] if len(axes) > 1 else "", []).append(row)
    for key, members in groups.items():
        pts = sorted((_number(r[first]), _number(r.get(metric, "")) if r.get(metric) else math.nan)
                     for r in members)
        x = [p[0] for p in pts]
        y = [p[1] * scale if isinstance(p[1], float) else math.nan for p in pts]
        ax.plot(x, y, "o-", ms=3, lw=1.0, label=_label(axes[1], key) if len(axes) > 1 else None)
        every.extend(v for v in y if math.isfinite(v))
    positive = [v for v in every if v > 0]
    if positive and len(positive) == len(every) and max(positive) > 100 * min(positive):
        ax.set_yscale("log")        # values over orders of magnitude (a run that misses the goal)
    if bound is not None:
        ax.axhline(bound * scale, color="k", ls="--", lw=0.8, label="bound")
    ax.set_xlabel(first)
    ax.set_ylabel(f"{metric} [{unit}]" if unit else metric)
    ax.grid(True, alpha=0.3)
    if len(axes) > 1 or bound is not None:
        ax.legend(fontsize=6, loc="best")


def _defaults(study: Study, rows: list[dict[str, str]]) -> list[FigureSpec]:
    names = [ax.name for ax in study.axes]
    specs = [FigureSpec("paths", (names[0],), {})]
    numeric = [n for n in names if all(isinstance(_number(r[n]), float) for r in rows)]
    if numeric:
        zipped = next(tuple(ax.name for ax in f) for f in study.factors if numeric[0] in (ax.name for ax in f))
        others = [n for n in numeric if n not in zipped][:1]      # from another factor than the first
        for metric in _DEFAULT_METRICS:
            if any(r.get(metric) for r in rows):
                specs.append(FigureSpec("metric", (numeric[0], *others), {}, metric=metric))
    return specs


def _bounds(out_dir: Path) -> dict[str, float]:
    """The bounds of the study's first run (runs.json), if it has any: drawn on the late-error figures."""
    import json
    try:
        runs = json.loads((out_dir / "runs.json").read_text())["runs"]
    except (OSError, ValueError, KeyError):
        return {}
    return dict(runs[0].get("bounds") or {}) if runs else {}


def _slug(text: str) -> str:
    out = "".join(c if c.isalnum() or c in "-." else "_" for c in text.replace("kinematic.", ""))
    return "_".join(part for part in out.split("_") if part)


def plot_study(study: Study, out_dir: str | Path) -> list[Path]:
    """Draw the study's figures from ``<out_dir>/runs.csv`` and ``traces/``; return the PNG paths.

    Parameters
    ----------
    study : Study
        The study (its ``[figures]``, or the defaults of the module docstring).
    out_dir : path-like
        The sweep's output folder.
    """
    out_dir = Path(out_dir)
    rows = read_runs(out_dir / RUNS_CSV)
    if not rows:
        return []
    specs = list(study.figures) or _defaults(study, rows)
    axes_names = [ax.name for ax in study.axes]
    bounds = _bounds(out_dir)
    fig_dir = out_dir / "figures"
    fig_dir.mkdir(exist_ok=True)
    written = []
    for n, spec in enumerate(specs):
        selected = [r for r in rows if _matches(r, spec.where)]
        where = ", ".join(f"{k} = {v}" for k, v in spec.where.items())
        if spec.kind == "signals":
            fig, axs = new_figure(2, 1, size=(7.0, 5.0), layout=None, squeeze=True, sharex=True)
            ax = axs[0]
        else:
            fig, ax = new_figure(size=(11.0, 5.0) if spec.kind == "paths" else (7.0, 5.0), layout=None, squeeze=True)
        if spec.kind == "paths":
            varying = [spec.axes[0]] + [a for a in axes_names if a != spec.axes[0] and a not in spec.where]
            _paths(ax, _traces(out_dir, selected), varying)
            title, stem = f"paths against {spec.axes[0]}", f"paths-{_slug(spec.axes[0])}"
        elif spec.kind == "signals":
            _signals(axs, _traces(out_dir, selected), spec.signal, axes_names, spec.where)
            title, stem = f"{spec.signal} against time", f"{spec.signal}"
        else:
            key = spec.metric[len("late_"):] if spec.metric.startswith("late_") else None
            _metric(ax, selected, spec.metric, spec.axes, bounds.get(key) if key else None)
            title, stem = f"{spec.metric} against {' and '.join(spec.axes)}", f"{spec.metric}-{_slug(spec.axes[0])}"
        ax.set_title(f"{study.name}: {title}" + (f"\n({where})" if where else ""), fontsize=9)
        path = fig_dir / f"{n:02d}-{stem}{'-' + _slug(where) if where else ''}.png"
        fig.tight_layout()
        written.append(save_figure(fig, path, dpi=110, bbox_inches="tight"))
    return written
