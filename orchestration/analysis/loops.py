"""The loops of a level (pose, velocity, torque, electrical; docs/analysis.md): loop transfer functions, margins,
bandwidth, closed-loop poles and their figures.

A loop is broken at its input one channel at a time with every other connection closed: the connection
source -> target is cut, `in:<target>` injected and `out:<source>` measured, L = -out/in. Margins are those
inside the grid `FREQUENCIES`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import control as ct
import numpy as np
import pandas as pd
from numpy.typing import NDArray

from . import systems as S
from .operating import OperatingPoint, linear_closed_loop, linear_components

__all__ = ["FREQUENCIES", "Loop", "LoopResult", "level_loops", "loop_transfer", "margins",
           "analyze_loops", "closed_loop_poles", "pole_table", "plot_bode", "plot_nyquist",
           "plot_poles"]

FREQUENCIES = np.logspace(-2, 6, 1601)
"""Frequency grid [rad/s] for Bode plots and margins: 0.01 to 1e6 rad/s, 200 per decade."""


@dataclass(frozen=True)
class Loop:
    """A loop of a level and its break points (one per channel)."""

    name: str
    description: str
    channels: tuple[tuple[str, str], ...]
    """(source, target) connections at which the loop is broken, one per channel."""
    members: tuple[str, ...]
    """Instance-state prefixes whose poles belong to this loop (for attributing poles)."""


def level_loops(connections) -> list[Loop]:
    """The loops present in a level, found from its connections."""
    pairs = S.connection_pairs(connections)
    by_target = {t: s for s, t in pairs}
    loops = []

    def chans(targets):
        return tuple((by_target[t], t) for t in targets if t in by_target)

    pose = chans(("plant.v", "plant.omega")) or chans(("dynamic.u_d1", "dynamic.u_d2"))
    if pose:
        loops.append(Loop("pose", "kinematic pose loop, broken at the velocity command", pose,
                          ("plant:X", "plant:Y", "plant:theta", "kinematic:psi", "reference:theta_r")))
    vel = chans(("motor.tau_d_L", "motor.tau_d_R"))
    if not vel:
        vel = tuple((s, t) for s, t in chans(("plant.tau_L", "plant.tau_R")) if s.startswith("dynamic."))
    if vel:
        loops.append(Loop("velocity", "velocity loop of the dynamic level, broken at the torque demand",
                          vel, ("plant:v_x", "plant:v_y", "plant:omega")))
    torque = chans(("drive.u_L", "drive.u_R"))
    if torque:
        loops.append(Loop("torque", "motor/torque loop (145), broken at the drive voltage", torque,
                          ("drive:i_L", "drive:i_R", "motor:x_f_L", "motor:x_f_R")))
    emf = []
    for side in ("L", "R"):
        src = by_target.get(f"drive.omega_{side}")
        if src is not None:
            targets = tuple(t for s, t in pairs if s == src)
            emf.append((src, targets))
    if emf:
        loops.append(Loop("electrical", "drive electrical dynamics: the back-EMF of (59) and its "
                          "compensation in (145), broken at the wheel speed (both inputs it feeds)",
                          tuple(emf), ("drive:i_L", "drive:i_R")))
    return loops


def channel_targets(channel) -> tuple[str, ...]:
    """Targets of a channel: (source, target) or (source, (target, ...)) (broken at a source feeding several)."""
    tgt = channel[1]
    return tuple(tgt) if isinstance(tgt, (tuple, list)) else (tgt,)


def channel_key(channel) -> str:
    """Name of a channel in tables: the target, or the source when it feeds several targets."""
    targets = channel_targets(channel)
    return targets[0] if len(targets) == 1 else channel[0]


def loop_transfer(op: OperatingPoint, channel, *, components=None) -> ct.StateSpace:
    """L(s) = -out/in with the connection(s) of `channel` cut, everything else closed (SISO; one injection
    drives every target)."""
    src = channel[0]
    targets = channel_targets(channel)
    broken = linear_closed_loop(op, open_at=[(src, t) for t in targets], components=components)
    sys_ = ct.ss(broken.A, broken.B, broken.C, broken.D)
    cols = [list(broken.input_labels).index(f"in:{S.label(t)}") for t in targets]
    o = list(broken.output_labels).index(f"out:{S.label(src)}")
    B = sys_.B[:, cols].sum(axis=1, keepdims=True)
    D = sys_.D[[o]][:, cols].sum(axis=1, keepdims=True)
    return -ct.ss(sys_.A, B, sys_.C[[o], :], D)


def _crossings(x: NDArray, level: float) -> list[int]:
    return [k for k in range(len(x) - 1) if (x[k] - level) * (x[k + 1] - level) <= 0 and x[k] != x[k + 1]]


def _interp_log(w: NDArray, y: NDArray, k: int, level: float) -> float:
    a = (level - y[k]) / (y[k + 1] - y[k])
    return float(np.exp(np.log(w[k]) + a * (np.log(w[k + 1]) - np.log(w[k]))))


def margins(resp: NDArray[np.complex128], omega: NDArray) -> dict[str, float]:
    """Margins of a loop from its frequency response on `omega` (`ct.stability_margins` on an FRD): gm_db, w_pc,
    pm_deg, w_gc, sm (min |1 + L|), w_sm, bandwidth (where |1/(1+L)| rises through 1/sqrt(2)), peak_S_db,
    dc_gain_db, phase0_deg. A gain margin at the lowest frequency is the static one (L(0) real negative)."""
    mag = np.abs(resp)
    phase = np.unwrap(np.angle(resp)) * 180 / np.pi
    gm, pm, sm, wpc, wgc, wsm = ct.stability_margins(ct.frd(resp, omega, smooth=True), returnall=True)
    out: dict[str, float] = {}
    gm, wpc = np.atleast_1d(gm), np.atleast_1d(wpc)
    pm, wgc = np.atleast_1d(pm), np.atleast_1d(wgc)
    if gm.size:
        k = int(np.argmin(np.abs(np.log(gm))))
        out["gm_db"], out["w_pc"] = float(20 * np.log10(gm[k])), float(wpc[k])
    elif np.real(resp[0]) < 0 and abs(np.imag(resp[0])) < 1e-3 * mag[0]:
        out["gm_db"], out["w_pc"] = float(-20 * np.log10(mag[0])), float(omega[0])
    else:
        out["gm_db"], out["w_pc"] = math.inf, math.nan
    if pm.size:
        k = int(np.argmin(np.abs(pm)))
        out["pm_deg"], out["w_gc"] = float(pm[k]), float(wgc[k])
    else:
        out["pm_deg"], out["w_gc"] = math.inf, math.nan
    dist = np.abs(1.0 + resp)
    k = int(np.argmin(dist))
    out["sm"], out["w_sm"] = float(dist[k]), float(omega[k])
    s_mag = 1.0 / np.maximum(dist, 1e-300)
    cross = _crossings(s_mag, 1.0 / math.sqrt(2.0))
    out["bandwidth"] = _interp_log(omega, s_mag, cross[0], 1 / math.sqrt(2)) if cross else math.nan
    out["peak_S_db"] = float(20 * np.log10(np.max(s_mag)))
    out["dc_gain_db"] = float(20 * np.log10(max(mag[0], 1e-300)))
    out["phase0_deg"] = float(phase[0])
    return out


def closed_loop_poles(sys_: ct.StateSpace) -> pd.DataFrame:
    """Poles of a closed loop with natural frequency, damping and the dominant state (largest participation
    factor |w_ik v_ki|)."""
    A = np.asarray(sys_.A)
    if A.size == 0:
        return pd.DataFrame(columns=["real", "imag", "wn", "zeta", "dominant", "participation"])
    lam, V = np.linalg.eig(A)
    W = np.linalg.inv(V)
    P = np.abs(W * V.T)          # P[i, k] = |W[i, k] V[k, i]|
    labels = list(sys_.state_labels)
    rows = []
    for i, s in enumerate(lam):
        k = int(np.argmax(P[i]))
        wn = abs(s)
        rows.append({"real": s.real, "imag": s.imag, "wn": wn,
                     "zeta": (-s.real / wn) if wn > 0 else 1.0,
                     "dominant": labels[k], "participation": float(P[i, k] / max(P[i].sum(), 1e-300))})
    df = pd.DataFrame(rows).sort_values(["wn", "imag"]).reset_index(drop=True)
    return df


def pole_table(op: OperatingPoint) -> pd.DataFrame:
    """Closed-loop poles of the level at the point (see `closed_loop_poles`)."""
    return closed_loop_poles(linear_closed_loop(op))


@dataclass
class LoopResult:
    """Margins of each channel of a loop at an operating point, and its frequency responses."""

    loop: Loop
    margins: dict[str, dict[str, float]]
    responses: dict[str, NDArray[np.complex128]]
    systems: dict[str, ct.StateSpace] = field(default_factory=dict)
    poles: pd.DataFrame | None = None


def analyze_loops(op: OperatingPoint, omega: NDArray = FREQUENCIES,
                  loops: Sequence[Loop] | None = None) -> tuple[list[LoopResult], pd.DataFrame]:
    """Margins, crossover, bandwidth of every loop of the point, and the closed-loop poles."""
    comps = linear_components(op)
    poles = closed_loop_poles(linear_closed_loop(op, components=comps))
    results = []
    for loop in loops if loops is not None else level_loops(op.connections):
        res = LoopResult(loop, {}, {})
        for ch in loop.channels:
            L = loop_transfer(op, ch, components=comps)
            resp = np.asarray(ct.frequency_response(L, omega).complex).reshape(-1)
            key = channel_key(ch)
            res.margins[key] = margins(resp, omega)
            lp = np.linalg.eigvals(np.asarray(L.A)) if L.nstates else np.zeros(0)
            res.margins[key]["open_loop_rhp"] = int(np.sum(lp.real > 1e-9 * np.maximum(1.0, np.abs(lp))))
            res.responses[key] = resp
            res.systems[key] = L
        mine = poles["dominant"].map(lambda d: any(d.startswith(p) for p in loop.members))
        res.poles = poles[mine].reset_index(drop=True)
        results.append(res)
    return results, poles


def _db(resp) -> NDArray:
    """20 log10 |resp|, nan where it is exactly 0 (a sampled loop's zero on the unit circle: no point to draw)."""
    mag = np.abs(np.asarray(resp))
    return 20 * np.log10(np.where(mag > 0, mag, np.nan))


def plot_bode(result: LoopResult, omega: NDArray = FREQUENCIES, sampled: Mapping[str, tuple] | None = None,
              measured: Mapping[str, tuple] | None = None, title: str = ""):
    """Bode plot of each channel's L: continuous, optionally sampled (omega, resp) and measured."""
    from ..plots import new_figure
    fig, (ax1, ax2) = new_figure(2, 1, size=(8, 6), layout=None, squeeze=True, sharex=True)
    for key, resp in result.responses.items():
        line, = ax1.semilogx(omega, _db(resp), label=f"{key} (continuous)")
        ax2.semilogx(omega, np.unwrap(np.angle(resp)) * 180 / np.pi, color=line.get_color())
        if sampled and key in sampled:
            w, r = sampled[key]
            ax1.semilogx(w, _db(r), "--", color=line.get_color(), label=f"{key} (sampled)")
            ax2.semilogx(w, np.unwrap(np.angle(r)) * 180 / np.pi, "--", color=line.get_color())
        if measured and key in measured:
            w, r = measured[key]
            ax1.semilogx(w, _db(r), "o", color=line.get_color(), label=f"{key} (FMUs)")
            ax2.semilogx(w, np.angle(r) * 180 / np.pi, "o", color=line.get_color())
        m = result.margins[key]
        if math.isfinite(m.get("w_gc", math.nan)):
            ax1.axvline(m["w_gc"], color=line.get_color(), lw=0.5)
    ax1.axhline(0, color="k", lw=0.5)
    ax2.axhline(-180, color="k", lw=0.5)
    ax1.set_ylabel("|L| [dB]")
    ax2.set_ylabel("phase L [deg]")
    ax2.set_xlabel("omega [rad/s]")
    ax1.legend(fontsize=7)
    ax1.set_title(title or f"{result.loop.name} loop")
    ax1.grid(True, which="both", lw=0.3)
    ax2.grid(True, which="both", lw=0.3)
    fig.tight_layout()
    return fig


def plot_nyquist(result: LoopResult, title: str = ""):
    """Nyquist curves of each channel's L (positive and negative frequencies), -1 marked."""
    from ..plots import new_figure
    fig, ax = new_figure(size=(6, 6), layout=None, squeeze=True)
    for key, resp in result.responses.items():
        line, = ax.plot(resp.real, resp.imag, label=key)
        ax.plot(resp.real, -resp.imag, "--", color=line.get_color(), lw=0.7)
    ax.plot([-1], [0], "r+", ms=12)
    lim = 3.0
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_aspect("equal")
    ax.grid(True, lw=0.3)
    ax.set_xlabel("Re L")
    ax.set_ylabel("Im L")
    ax.legend(fontsize=7)
    ax.set_title(title or f"{result.loop.name} loop (zoomed to |L| < 3)")
    fig.tight_layout()
    return fig


def plot_poles(poles: pd.DataFrame, discrete: Sequence[complex] | None = None, h: float | None = None,
               title: str = ""):
    """Pole map of the closed loop: the s-plane (symlog) and the z-plane with exp(s h) and the `discrete` poles."""
    from ..plots import new_figure
    fig, (ax1, ax2) = new_figure(1, 2, size=(11, 5), layout=None, squeeze=True)
    s = poles["real"].to_numpy() + 1j * poles["imag"].to_numpy()
    ax1.scatter(s.real, s.imag, marker="x", label="continuous")
    ax1.set_xscale("symlog", linthresh=1.0)
    ax1.set_yscale("symlog", linthresh=1.0)
    ax1.axvline(0, color="k", lw=0.5)
    ax1.set_xlabel("Re s [1/s]")
    ax1.set_ylabel("Im s [rad/s]")
    ax1.grid(True, lw=0.3)
    ax1.set_title(title or "closed-loop poles")
    th = np.linspace(0, 2 * np.pi, 400)
    ax2.plot(np.cos(th), np.sin(th), "k", lw=0.5)
    if h:
        ax2.scatter(np.exp(s * h).real, np.exp(s * h).imag, marker="x", label="exp(s h), continuous")
    if discrete is not None:
        z = np.asarray(discrete)
        ax2.scatter(z.real, z.imag, marker="o", facecolors="none", edgecolors="r", label="sampled")
    ax2.set_aspect("equal")
    ax2.set_xlabel("Re z")
    ax2.set_ylabel("Im z")
    ax2.grid(True, lw=0.3)
    ax2.legend(fontsize=7)
    ax2.set_title("z-plane (one hyperperiod)")
    fig.tight_layout()
    return fig
