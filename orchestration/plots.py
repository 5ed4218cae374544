"""Figures like the paper's (Figs. 12-15) from a result frame (columns `time`, `<instance>.<variable>`)."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

__all__ = ["plot_result", "check_plottable", "new_figure", "save_figure", "FIGURES", "KNOWN_SIGNALS"]

FIGURES = ("path", "errors", "overview", "velocities", "actuation", "z", "friction")
"""The figures `plot_result` can write (``<name>_<figure>.png``)."""
KNOWN_SIGNALS = frozenset({
    "plant.X", "plant.Y", "plant.theta", "reference.X_r", "reference.Y_r", "kinematic.X_err", "kinematic.Y_err",
    "kinematic.theta_err", "plant.v_x", "plant.omega", "kinematic.v_d", "kinematic.omega_d", "reference.v_r",
    "reference.omega_r", "drive.tau_L", "drive.tau_R", "dynamic.tau_L", "dynamic.tau_R", "motor.u_L",
    "motor.u_R", "drive.i_L", "drive.i_R", "kinematic.z1", "kinematic.z2", "kinematic.z_d1", "kinematic.z_d2",
    "plant.mu_l_now", "plant.mu_s_now"})
"""The columns the figures use."""


def check_plottable(frame: pd.DataFrame, source: Path | str) -> None:
    """Refuse a frame `plot_result` cannot draw, naming the cause.

    Raises
    ------
    ConfigError
        If it has no rows, no known signal (`KNOWN_SIGNALS`), or a non-numeric cell in the time column or a
        known signal (the message names the column, the data row and the value).
    """
    from .engine.errors import ConfigError
    if len(frame) == 0:
        raise ConfigError(f"{source} has no data rows: nothing to plot")
    known = [c for c in frame.columns if c in KNOWN_SIGNALS]
    if not known:
        shown = ", ".join(map(str, list(frame.columns)[1:8])) + (" ..." if len(frame.columns) > 8 else "")
        raise ConfigError(f"{source} has no signal the figures know (e.g. plant.X, plant.Y, kinematic.X_err, "
                          f"motor.u_L); its columns: {shown or 'only time'}")
    for column in ["time", *known]:
        values = pd.to_numeric(frame[column], errors="coerce")
        bad = values.isna() & frame[column].notna()
        if bad.any():
            k = int(bad.to_numpy().argmax())
            raise ConfigError(f"{source}: column {column!r} has the non-numeric value {frame[column].iloc[k]!r} "
                              f"at data row {k + 1}; expected numbers")


def new_figure(nrows: int = 1, ncols: int = 1, size: tuple[float, float] = (7.0, 4.5), *,
               layout: str | None = "constrained", squeeze: bool = False, **subplots: Any):
    """A `matplotlib.figure.Figure` and its axes: the one figure idiom of this project.

    The figure is made without pyplot, so no global backend is chosen or switched (``matplotlib.use`` is never
    called) and nothing is left open; `save_figure` writes it. `subplots` go to `Figure.subplots` (``sharex``,
    ...); with ``squeeze=False`` (the default) the axes are always a 2-D array.
    """
    from matplotlib.figure import Figure
    fig = Figure(figsize=size, layout=layout)
    return fig, fig.subplots(nrows, ncols, squeeze=squeeze, **subplots)


def save_figure(fig: Any, path: str | Path, dpi: int = 120, **savefig: Any) -> Path:
    """Write a `new_figure` as a PNG at `path`, atomically (`orchestration.files.atomic_write`)."""
    from .files import atomic_write
    return atomic_write(path, lambda f: fig.savefig(f, dpi=dpi, format="png", **savefig), binary=True)


def _col(frame: pd.DataFrame, *names: str):
    for n in names:
        if n in frame.columns:
            return frame[n].to_numpy()
    return None


def _robot_outline(X: float, Y: float, th: float, length: float = 0.078, width: float = 0.068):
    """Body rectangle (wheelbase a + b by track 2c of Table 1) with a nose mark, in world coordinates."""
    hl, hw = length / 2, width / 2
    pts = np.array([[-hl, -hw], [hl, -hw], [hl * 1.4, 0.0], [hl, hw], [-hl, hw], [-hl, -hw]])
    c, s = math.cos(th), math.sin(th)
    return X + c * pts[:, 0] - s * pts[:, 1], Y + s * pts[:, 0] + c * pts[:, 1]


def _draw_path(a: Any, frame: pd.DataFrame, **legend: Any) -> None:
    """The robot's path (its COM), its posture every 1 s and the reference path, on axes `a` (Fig. 12a)."""
    t = frame["time"].to_numpy()
    X, Y, th = _col(frame, "plant.X"), _col(frame, "plant.Y"), _col(frame, "plant.theta")
    Xr, Yr = _col(frame, "reference.X_r"), _col(frame, "reference.Y_r")
    if Xr is not None and np.ptp(Xr) + np.ptp(Yr) > 0:
        a.plot(Xr, Yr, "--", color="0.5", lw=1, label="reference")
    a.plot(X, Y, color="C0", lw=1.2, label="robot (COM)")
    if th is not None:
        dt = np.median(np.diff(t)) if len(t) > 1 else 1.0
        every = max(1, int(round(1.0 / dt)))
        for i in range(0, len(t), every):
            ox, oy = _robot_outline(X[i], Y[i], th[i])
            a.plot(ox, oy, color="C1", lw=0.7)
    a.plot(X[0], Y[0], "o", color="C2", label="start")
    if Xr is not None:
        a.plot(Xr[-1], Yr[-1], "x", color="k", label="reference at stop")
    a.set_aspect("equal", adjustable="datalim")
    a.set_xlabel("X [m]")
    a.set_ylabel("Y [m]")
    a.legend(**{"fontsize": 8, **legend})


def _errors(frame: pd.DataFrame) -> list[tuple[np.ndarray, str]]:
    """The errors X~, Y~, theta~ of (63) with their axis labels, or [] when one is missing."""
    errs = [(_col(frame, f"kinematic.{c}"), lab) for c, lab in
            (("X_err", "X~ [m]"), ("Y_err", "Y~ [m]"), ("theta_err", "theta~ [rad]"))]
    return errs if all(e is not None for e, _ in errs) else []


def _overview(frame: pd.DataFrame, errs: list[tuple[np.ndarray, str]], path: Path, settling_time: float | None,
              title: str) -> Path:
    """One small figure of a run: the path with postures beside the reference (left), the errors (right)."""
    from matplotlib.gridspec import GridSpec
    from matplotlib.figure import Figure
    t = frame["time"].to_numpy()
    fig = Figure(figsize=(9.0, 4.2), layout="constrained")
    grid = GridSpec(3, 2, figure=fig, width_ratios=(1.0, 1.15))
    a = fig.add_subplot(grid[:, 0])
    _draw_path(a, frame, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=4, fontsize=7)   # below: the path
    a.set_title(f"{title}path, postures every 1 s", fontsize=10)                             # keeps the plot
    first = None
    for row, (e, lab) in enumerate(errs):
        ax = fig.add_subplot(grid[row, 1], sharex=first)
        first = first or ax
        ax.plot(t, e, lw=1)
        ax.axhline(0.0, color="k", lw=0.5)
        if settling_time is not None:
            ax.axvline(settling_time, color="0.5", ls=":", lw=0.9)
        ax.set_ylabel(lab, fontsize=9)
        ax.tick_params(labelsize=8)
        ax.grid(alpha=0.3)
        if row < 2:
            ax.tick_params(labelbottom=False)
    first.set_title("errors" + (f" (dotted: the settling time, {settling_time:g} s)" if settling_time is not None
                                else ""), fontsize=10)
    ax.set_xlabel("t [s]")
    return save_figure(fig, path, dpi=100)


def plot_result(frame: pd.DataFrame, out_dir: Path | str, name: str = "run",
                settling_time: float | None = None, title: str = "") -> list[Path]:
    """Write the figures of one run into `out_dir`; return their paths.

    path (Fig. 12a: path, postures every 1 s, reference), errors (Fig. 12b), overview (the path beside the
    errors, one small figure), velocities (Fig. 14c),
    torques and voltages (Fig. 12d), z against z_d (Fig. 12c), friction coefficients (Fig. 14e).
    Figures whose signals are absent from the frame are skipped.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t = frame["time"].to_numpy()
    written = []
    if _col(frame, "plant.X") is not None and _col(frame, "plant.Y") is not None:
        fig, ax = new_figure(size=(6.5, 6.0))
        _draw_path(ax[0, 0], frame)
        ax[0, 0].set_title(f"{title}path, postures every 1 s")
        written.append(save_figure(fig, out_dir / f"{name}_path.png"))
    errs = _errors(frame)
    if errs:
        fig, ax = new_figure(3, 2, size=(10, 7), sharex="col")
        for row, (e, lab) in enumerate(errs):
            ax[row, 0].plot(t, e, lw=1)
            ax[row, 0].set_ylabel(lab)
            ax[row, 0].grid(alpha=0.3)
            ts = settling_time if settling_time is not None else t[-1] * 0.6
            m = t >= ts
            ax[row, 1].plot(t[m], e[m], lw=1)
            ax[row, 1].grid(alpha=0.3)
        ax[0, 0].set_title(f"{title}errors")
        ax[0, 1].set_title(f"errors for t >= {settling_time if settling_time is not None else '0.6 T'} s")
        ax[2, 0].set_xlabel("t [s]")
        ax[2, 1].set_xlabel("t [s]")
        written.append(save_figure(fig, out_dir / f"{name}_errors.png"))
        if _col(frame, "plant.X") is not None and _col(frame, "plant.Y") is not None:
            written.append(_overview(frame, errs, out_dir / f"{name}_overview.png", settling_time, title))
    v, w = _col(frame, "plant.v_x"), _col(frame, "plant.omega", "kinematic.omega_d")
    vd, wd = _col(frame, "kinematic.v_d"), _col(frame, "kinematic.omega_d")
    if vd is not None:
        fig, ax = new_figure(2, 1, size=(8, 5), sharex="col")
        if v is not None:
            ax[0, 0].plot(t, v, lw=1, label="v_x")
        ax[0, 0].plot(t, vd, "--", lw=1, label="v_d")
        if _col(frame, "plant.omega") is not None:
            ax[1, 0].plot(t, _col(frame, "plant.omega"), lw=1, label="omega")
        ax[1, 0].plot(t, wd, "--", lw=1, label="omega_d")
        vr, wr = _col(frame, "reference.v_r"), _col(frame, "reference.omega_r")
        if vr is not None and np.ptp(vr) > 0:
            ax[0, 0].plot(t, vr, ":", lw=1, label="v_r")
            ax[1, 0].plot(t, wr, ":", lw=1, label="omega_r")
        ax[0, 0].set_ylabel("[m/s]")
        ax[1, 0].set_ylabel("[rad/s]")
        ax[1, 0].set_xlabel("t [s]")
        for a in ax[:, 0]:
            a.legend(fontsize=8)
            a.grid(alpha=0.3)
        ax[0, 0].set_title(f"{title}linear and angular velocities")
        written.append(save_figure(fig, out_dir / f"{name}_velocities.png"))
    panels = []
    for inst in ("drive", "dynamic"):
        tl, tr_ = _col(frame, f"{inst}.tau_L"), _col(frame, f"{inst}.tau_R")
        if tl is not None:
            panels.append(("torque [N m]", ((tl, f"{inst}.tau_L"), (tr_, f"{inst}.tau_R"))))
            break
    ul, ur = _col(frame, "motor.u_L"), _col(frame, "motor.u_R")
    if ul is not None:
        panels.append(("voltage [V]", ((ul, "motor.u_L"), (ur, "motor.u_R"))))
    il = _col(frame, "drive.i_L")
    if il is not None:
        panels.append(("current [A]", ((il, "drive.i_L"), (_col(frame, "drive.i_R"), "drive.i_R"))))
    if panels:
        fig, ax = new_figure(len(panels), 1, size=(8, 2.4 * len(panels) + 0.6), sharex="col")
        for a, (lab, curves) in zip(ax[:, 0], panels):
            for y, l in curves:
                a.plot(t, y, lw=0.8, label=l)
            a.set_ylabel(lab)
            a.legend(fontsize=8)
            a.grid(alpha=0.3)
        ax[-1, 0].set_xlabel("t [s]")
        ax[0, 0].set_title(f"{title}actuation")
        written.append(save_figure(fig, out_dir / f"{name}_actuation.png"))
    z1, z2 = _col(frame, "kinematic.z1"), _col(frame, "kinematic.z2")
    zd1, zd2 = _col(frame, "kinematic.z_d1"), _col(frame, "kinematic.z_d2")
    if z1 is not None and zd1 is not None:
        fig, a = new_figure(size=(7, 5.5), squeeze=True, subplot_kw={"projection": "3d"})
        a.plot(t, z1, z2, lw=1, label="z")
        a.plot(t, zd1, zd2, "--", lw=1, label="z_d")
        a.set_xlabel("t [s]")
        a.set_ylabel("z1")
        a.set_zlabel("z2")
        a.set_title(f"{title}auxiliary error z and oscillator z_d")
        a.legend(fontsize=8)
        written.append(save_figure(fig, out_dir / f"{name}_z.png"))
    mul, mus = _col(frame, "plant.mu_l_now"), _col(frame, "plant.mu_s_now")
    if mul is not None:
        fig, ax = new_figure(size=(8, 3))
        ax[0, 0].plot(t, mul, lw=1, label="mu_l at the COM")
        ax[0, 0].plot(t, mus, lw=1, label="mu_s at the COM")
        ax[0, 0].set_xlabel("t [s]")
        ax[0, 0].legend(fontsize=8)
        ax[0, 0].grid(alpha=0.3)
        ax[0, 0].set_title(f"{title}friction coefficients")
        written.append(save_figure(fig, out_dir / f"{name}_friction.png"))
    return written
