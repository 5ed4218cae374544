"""The gain sweep of a saturating actuator (orchestration/analysis/saturation_gain.py) and its place in the
whole-horizon verdict."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from orchestration.analysis import horizon as H
from orchestration.analysis import operating as O
from orchestration.analysis import sampled as Sm
from orchestration.analysis import transient as Tr
from orchestration.analysis import saturation_gain as G
from orchestration.analysis.chatter import actuation
from orchestration.scenarios import build_system, load_scenario

pytestmark = pytest.mark.fmu


@pytest.fixture(scope="module")
def dynamic_points(ssmr_fmu_dir):
    """paper-tracking-2 at the dynamic level, Jacobi, the kinematic controller at 131.6 Hz (the study's
    conditionally stable run, docs/analysis.md 7): points on its reference path from 30 s to 38 s."""
    system, info = build_system(load_scenario("paper-tracking-2"), level="dynamic", fmu_dir=ssmr_fmu_dir)
    system = replace(system, scheme="jacobi")
    ops = [O.operating_point(system, info, f"reference:{t:g}") for t in np.arange(30.0, 38.01, 0.25)]
    return system, info, Tr.prepare(ops)


def test_unit_gain_is_the_unscaled_check(dynamic_points):
    """At k = 1 the sweep is the check without it: the same interval growth as `transient.check` summed by
    `horizon._worst_interval` over the same points (a second implementation of the sum)."""
    system, info, prep = dynamic_points
    rates = dict(Sm.rates_of(system), kinematic=131.578947368421)
    idx = list(range(1, len(prep.ops)))
    sweep = G.gain_sweep(prep, idx, rates, system.scheme, actuation(system, info)[0], gains=(1.0,), stride=1)
    period = H._period(prep, rates, system.scheme)
    growth, start, end, _ = H._worst_interval(Tr.check(prep, rates, system.scheme, order=idx), prep, period)
    assert growth > 0.1                                   # the points do grow somewhere: the sum is tested
    assert sweep.growth == pytest.approx(growth, rel=1e-9)
    assert (sweep.start, sweep.end) == (start, end)


def test_lower_gain_grows_where_unit_gain_does_not(dynamic_points):
    """The conditionally stable loop: on these points the sampling modes grow 0.35 e-folds at k = 1 and
    29 at k = 0.6 (max|z| 1.05 and 3.2; 2.5 e-folds at k = 0.8, 18 at 0.4, 6.3 at 0.2: the instability
    lies between, as the study's run showed along its own path, docs/analysis.md 7)."""
    system, info, prep = dynamic_points
    rates = dict(Sm.rates_of(system), kinematic=131.578947368421)
    idx = list(range(1, len(prep.ops)))
    act = actuation(system, info)[0]
    one = G.gain_sweep(prep, idx, rates, system.scheme, act, gains=(1.0,), stride=1)
    swept = G.gain_sweep(prep, idx, rates, system.scheme, act, stride=1)
    assert one.growth < 1.0 and swept.growth > H.LATE_GROWTH_MAX, (one, swept)
    assert 0.2 < swept.gain < 0.8 and swept.peak_rho > 2.0


def test_scaled_actuation_names_a_missing_input(dynamic_points):
    system, info, prep = dynamic_points
    op = prep.ops[0]
    comps = dict(prep.comps[0])
    plant = next(n for n, L in comps.items() if "tau_L" in L.input_labels)
    L = comps[plant]
    comps[plant] = type(L)(L.A, L.B[:, :0], L.C, L.D[:, :0])       # a plant without inputs
    with pytest.raises(ValueError, match=rf"{plant}.tau_L is not an input of the linearized {plant}"):
        G.scaled_actuation(op, comps, actuation(system, info)[0], 0.5)


@pytest.mark.slow
def test_verdict_calls_a_conditionally_stable_loop_unstable(dynamic_points, tmp_path, monkeypatch):
    """The verdict's rule, on a short dynamic run (12 s): a gain sweep growing past LATE_GROWTH_MAX is
    "unstable" with the gain named; below it the verdict stays stable and says what the sweep found."""
    system, info, _ = dynamic_points
    system = replace(system, stop_time=12.0, scheme="gauss_seidel")
    calls = []

    def fake(growth):
        def sweep(prep, index, rates, scheme, act):
            calls.append(sorted(act))
            return G.GainSweep(growth, 0.4, 9.0, 11.0, 1.7)
        return sweep

    monkeypatch.setattr(H, "start_run", lambda system, info, rates: None)
    monkeypatch.setattr(H, "gain_sweep", fake(H.LATE_GROWTH_MAX + 5.0))
    bad = H.horizon_verdict(system, info, cache_dir=tmp_path)
    assert bad.predicted == "unstable" and bad.first_time == 9.0 and bad.gain == 0.4, bad.reason
    assert bad.reason.startswith("conditionally stable: with the actuation's gain at k = 0.4")
    monkeypatch.setattr(H, "gain_sweep", fake(3.0))
    good = H.horizon_verdict(replace(system, scheme="jacobi"), info, cache_dir=tmp_path)
    assert good.predicted == "stable" and math.isnan(good.first_time), good.reason
    assert "3 with the actuation's gain scaled down" in good.reason
    assert calls == [sorted(actuation(system, info)[0])] * 2


def test_co_simulated_start_at_rates_off_the_run_s_grid(ssmr_fmu_dir):
    """A rate search tries any rate: every instance at 1234.567 Hz has no whole number of ticks in the run's
    40 s nor in the 1 s asked for. `start_run` co-simulates the largest whole number of ticks in it (1234
    ticks, 0.99954 s) instead of refusing the system (the slowest-rate search after an unstable verdict
    failed on this at the limited levels)."""
    from orchestration.analysis.chatter import start_run
    from orchestration.analysis.sampled import with_rates
    from orchestration.errors import ConfigError
    system, info = build_system(load_scenario("paper-regulation-1"), level="dynamic", fmu_dir=ssmr_fmu_dir)
    rates = {i.name: 1234.567 for i in system.instances}
    with pytest.raises(ConfigError, match="incommensurate"):
        with_rates(system, rates)                       # the run's own 40 s
    short = with_rates(system, rates, span=1.0)
    assert short.stop_time == pytest.approx(1234 / 1234.567, rel=1e-12)
    assert with_rates(system, {i.name: 1250.0 for i in system.instances}, span=1.0).stop_time == 1.0
    run = start_run(system, info, rates, window=1.0)
    assert run.outcome in ("recovered", "locked") and run.window == pytest.approx(1234 / 1234.567, rel=1e-12)


def test_quasi_steady_warning_names_an_unpaired_mode(dynamic_points):
    """The quasi-steady points' warning (`sampled.predict_unstable`, the fallback when the whole-horizon check
    is off): a sampling mode with no continuous pole to pair with (a Jacobi delay) is named so, not printed as
    "s = nan+0j"."""
    system, info, _ = dynamic_points
    system = replace(system, instances=tuple(replace(i, step=0.0076) if i.name == "kinematic" else i
                                             for i in system.instances))
    msgs = Sm.predict_unstable(system, info)
    assert any("predicted UNSTABLE" in m and "worst mode is unpaired (a delay of the coupling)" in m for m in msgs), msgs
    assert not any("nan" in m for m in msgs), msgs


@pytest.mark.slow
def test_rate_search_fails_a_candidate_on_the_gain_sweep(dynamic_points, tmp_path, monkeypatch):
    """The slowest-rate search's early-exit check (`horizon_rates._Quick`) applies the verdict's checks, the
    gain sweep among them: a candidate whose sweep passes LATE_GROWTH_MAX fails before its start is
    co-simulated (the search had left the sweep out, so it could return a rate the verdict calls unstable)."""
    from orchestration.analysis import horizon_rates as HR
    system, info, _ = dynamic_points
    system = replace(system, stop_time=12.0, scheme="gauss_seidel")
    hp = H.horizon_points(system, info, cache_dir=tmp_path)
    starts = []
    monkeypatch.setattr(HR, "start_run", lambda system, info, rates: starts.append(rates) or None)
    rates = Sm.rates_of(system)
    monkeypatch.setattr(HR, "gain_sweep", lambda *a: G.GainSweep(H.LATE_GROWTH_MAX + 1.0, 0.4, 9.0, 11.0, 1.7))
    assert HR._Quick(hp, system, info)(rates) is False and starts == []
    monkeypatch.setattr(HR, "gain_sweep", lambda *a: G.GainSweep(3.0, 0.4, 9.0, 11.0, 1.7))
    assert HR._Quick(hp, system, info)(rates) is True and starts == [rates]
