"""The rate check on rates off the integer grid: paper-tracking-2 at the kinematic level, the kinematic
controller at 76.9 (13 ms), 79, 80, 81 and 83.3 Hz (12 ms) beside the reference and plant at 1 kHz, both couplings,
40 s. The hyperperiod lift called 80 Hz stable (a mode flipping sign every 12.5 ms, squared by the 25 ms
hyperperiod, passed for a slow one) and skipped 79 and 81 Hz (hyperperiods of 79000 and 81000 ticks). Here every
rate gets a verdict and no rate whose run diverges is predicted stable; each run is co-simulated to tell."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from orchestration.analysis import horizon as H
from orchestration.analysis import tangent as T
from orchestration.engine.master import run_system
from orchestration.scenarios import build_system, load_scenario

pytestmark = [pytest.mark.fmu, pytest.mark.slow]

RATES = (1000.0 / 13.0, 79.0, 80.0, 81.0, 1000.0 / 12.0, 250.0)
"""Five rates around the kinematic boundary, and 250 Hz, where the runs settle in both couplings and the check must say so
(at 200 Hz the Jacobi run settles too but grows 8.0 e-folds: unstable since GROWTH_MAX = 7.5, the safe side)."""


def _diverged(result, bounds) -> bool:
    """The run failed (a NaN) or its late errors (after 20 s) pass 10 times the paper's bounds."""
    if not result.success:
        return True
    late = result.frame[result.frame["time"] > 20.0]
    return any(float(late[f"kinematic.{k}"].abs().max()) > 10 * b for k, b in bounds.items())


@pytest.fixture(scope="module")
def level(ssmr_fmu_dir, tmp_path_factory):
    system, info = build_system(load_scenario("paper-tracking-2"), level="kinematic", fmu_dir=ssmr_fmu_dir)
    return system, info, tmp_path_factory.mktemp("events")


@pytest.mark.parametrize("scheme", ["gauss_seidel", "jacobi"])
def test_every_off_grid_rate_gets_a_verdict_and_no_divergence_is_called_stable(level, scheme):
    system, info, cache = level
    system = replace(system, scheme=scheme)
    bounds = {"X_err": 12e-3, "Y_err": 11e-3, "theta_err": 0.02}
    rows = []
    for rate in RATES:
        v = H.horizon_verdict(system, info, {"kinematic": rate}, cache_dir=cache)
        assert v.predicted in ("stable", "unstable") and not v.cached
        run = run_system(replace(system, output_interval=0.01, instances=tuple(
            replace(i, step=1.0 / rate) if i.name == "kinematic" else i for i in system.instances)))
        diverged = _diverged(run, bounds)
        rows.append((rate, v.predicted, round(v.growth, 1), diverged))
        assert not (diverged and v.stable), rows
    print(scheme, rows)
    called = {r: p for r, p, _, _ in rows}
    assert called[250.0] == "stable" and not rows[-1][3]
    if scheme == "gauss_seidel":
        assert called[80.0] == "unstable"


def test_the_growth_changes_continuously_off_the_grid(level):
    """Between neighbouring rates off the grid (78-84 Hz every 0.5 Hz, the exact 12.5 ms of 80 Hz and 12 ms left
    out) the growth changes by less than a factor 2: no rate is judged on a different footing. At the exact grid
    points the controller's sample coincides with the plant's and sees its newest output (the master's
    Gauss-Seidel schedule): a different loop, judged as such (80 Hz: 61 e-folds, 80.01 Hz: 13.5)."""
    system, info, cache = level
    pts = H.horizon_points(system, info, cache_dir=cache).points
    rates = [r for r in np.arange(78.0, 84.01, 0.5) if abs(1000.0 / r - round(1000.0 / r * 2) / 2) > 1e-9]
    g = [T.growth(pts, {"kinematic": float(r)}, "gauss_seidel").growth for r in rates]
    assert all(x > 1.0 for x in g)
    ratios = [max(a, b) / min(a, b) for a, b in zip(g, g[1:])]
    assert max(ratios) < 2.0, list(zip(rates, np.round(g, 1)))
    assert g[0] > 2 * g[-1]                 # slower is worse, over the range
    assert math.isfinite(sum(g))


def test_a_growth_stopped_early_is_the_whole_runs_up_to_its_stop(level):
    """`tangent.growth`'s stop_over (the slowest-rate search's first pass): composed up to where a running excess
    reaches it, the growth is at least stop_over, it passed GROWTH_MAX where the whole run's did, and it stopped no
    later than the whole run reaches stop_over; with stop_over above the whole run's growth nothing changes.
    The kinematic controller at 80 Hz (61 e-folds) and 79 Hz."""
    system, info, cache = level
    pts = H.horizon_points(system, info, cache_dir=cache).points
    for rate in (80.0, 79.0):
        rates = {"kinematic": rate}
        whole = T.growth(pts, rates, "gauss_seidel", thresholds=(H.GROWTH_MAX, 20.0))
        part = T.growth(pts, rates, "gauss_seidel", thresholds=(H.GROWTH_MAX,), stop_over=20.0)
        assert whole.growth > 20.0 and math.isnan(whole.stopped)
        assert 20.0 <= part.growth <= whole.growth and part.stopped <= whole.first_time(20.0) + 1e-9
        assert part.first_time(H.GROWTH_MAX) == whole.first_time(H.GROWTH_MAX)
        same = T.growth(pts, rates, "gauss_seidel", thresholds=(H.GROWTH_MAX,), stop_over=2 * whole.growth)
        assert math.isnan(same.stopped) and same.growth == whole.growth and same.damping == whole.damping
