"""The rate check's growth on the master's step events (orchestration.check.growth), against hand-derived poles
and a direct simulation of the sampled-data recurrence, at rates on and off the integer grid; and its findings on
held-out runs of the model math."""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from orchestration.check import Case, rules, slowest_rate, verdict
from orchestration.check.growth import growth, least_damped
from orchestration.check.linearization import Linear, Part
from orchestration.check.trajectory import Points, compute_points


def _loops(gains, h_ctrl: float, h_plant: float, stop: float, dt: float = 0.01) -> Points:
    """Static controllers u = -k e (direct feedthrough) around integrators x' = u, y = x, one loop per gain in
    `gains` (a number, or a function of the points' times giving k at each), as linearizations at points every
    `dt`; loop i is ctrl<i> and plant<i>."""
    t = dt * np.arange(1, int(round(stop / dt)) + 1)
    K, z = t.size, np.zeros
    parts, lin, instances, connections = [], {}, [], []
    for i, k in enumerate(gains):
        c, p = f"ctrl{i}", f"plant{i}"
        parts += [Part(c, "Ctrl", 0, (0,), (0,), frozenset({"e"}), ("e",), ("u",)),
                  Part(p, "Int", 1, (0,), (0,), frozenset(), ("u",), ("y",))]
        gain = np.asarray(k(t) if callable(k) else np.full(K, float(k)), float)
        lin[c] = Linear(z((K, 0, 0)), z((K, 0, 1)), z((K, 1, 0)), -gain.reshape(K, 1, 1))
        lin[p] = Linear(z((K, 1, 1)), np.ones((K, 1, 1)), np.ones((K, 1, 1)), z((K, 1, 1)))
        instances += [SimpleNamespace(name=c, step=h_ctrl), SimpleNamespace(name=p, step=h_plant)]
        connections += [SimpleNamespace(source=f"{p}.y", target=f"{c}.e"),
                        SimpleNamespace(source=f"{c}.u", target=f"{p}.u")]
    system = SimpleNamespace(instances=instances, connections=connections, start_time=0.0, stop_time=stop,
                             scheme="gauss_seidel")
    return Points(SimpleNamespace(system=system), t, parts, lin, {}, 0.0)


def _loop(k: float, h_ctrl: float, h_plant: float, stop: float, dt: float = 0.01) -> Points:
    """One such loop."""
    return _loops([k], h_ctrl, h_plant, stop, dt)


@pytest.mark.parametrize("scheme, pole", [
    ("gauss_seidel", lambda kh: abs(1.0 - kh)),                                        # z = 1 - kh
    ("jacobi", lambda kh: max(abs(np.roots([1.0, -1.0, kh])))),                        # z^2 - z + kh = 0
])
def test_single_rate_growth_is_the_hand_derived_pole(scheme, pole):
    """One rate: the loop is z = 1 - kh (Gauss-Seidel: the controller sees the newest plant output)
    or z^2 - z + kh = 0 (Jacobi: one step of delay); the growth over the run is its ln|z| per step
    (the continuous loop, -k, decays: nothing subtracted)."""
    h, stop = 1e-3, 1.0
    for kh in (2.5, 1.2):
        g = growth(_loop(kh / h, h, h, stop), {}, scheme)
        expect = stop / h * math.log(pole(kh))
        if expect > 0:
            assert g.growth == pytest.approx(expect, rel=0.01), (kh, g.growth, expect)
        else:
            assert g.growth < 1.0


def _event_times(h_ctrl: float, h_plant: float, stop: float):
    """The steps as fractions and the times in [0, stop) where either instance steps (coinciding ones once)."""
    from fractions import Fraction
    hc, hp = Fraction(h_ctrl).limit_denominator(10**7), Fraction(h_plant).limit_denominator(10**7)
    return hc, hp, sorted({hc * i for i in range(int(stop / h_ctrl) + 2) if hc * i < stop}
                          | {hp * i for i in range(int(stop / h_plant) + 2) if hp * i < stop})


def _direct(k: float, h_ctrl: float, h_plant: float, stop: float) -> float:
    """ln |x(stop) / x(0)| of the sampled-data recurrence written out by hand, Gauss-Seidel as the master
    runs it (orchestration/engine/schedule.py): at each event in time order, a due plant's output is read into the
    table (y = x), then a due controller computes u = -k y from the table, then a due plant integrates
    x += h_plant u with u held. Between the plant's events the table keeps its last read: with a base tick
    shorter than the plant's step, a controller due alone sees the output read before the plant's last step."""
    hc, hp, events = _event_times(h_ctrl, h_plant, stop)
    x, y, u, log_scale = 1.0, 1.0, 0.0, 0.0
    for ev in events:
        plant_due = ev % hp == 0
        if plant_due:
            y = x
        if ev % hc == 0:
            u = -k * y
        if plant_due:
            x += float(hp) * u
        big = max(abs(x), abs(y))
        if big > 1e100:
            log_scale += math.log(big)
            x, y, u = x / big, y / big, u / big
    return log_scale + math.log(max(abs(x), abs(y)))


@pytest.mark.parametrize("rate", [80.0, 79.0, 81.0, 1000.0 / 12.0, 76.92])
def test_off_grid_rates_are_composed_event_by_event(rate):
    """The controller at 76.9-83.3 Hz beside a 1 kHz plant (79 Hz: the steps repeat only every 79000
    ticks of 1/79000 s, more than the hyperperiod lift took): the growth is the hand-written recurrence's
    within 1 % (the norm of the first perturbation), unstable at k = 250; at k = 170 the recurrence decays
    at 79 and 81 Hz and the check finds no growth."""
    stop = 4.0
    g = growth(_loop(250.0, 1.0 / rate, 1e-3, stop), {}, "gauss_seidel")
    truth = _direct(250.0, 1.0 / rate, 1e-3, stop)
    assert truth > 100.0
    assert g.growth == pytest.approx(truth, rel=0.01), (rate, g.growth, truth)
    assert g.events == len(_event_times(1.0 / rate, 1e-3, stop)[2])
    if rate in (79.0, 81.0):
        assert _direct(170.0, 1.0 / rate, 1e-3, stop) < -10.0
        assert growth(_loop(170.0, 1.0 / rate, 1e-3, stop), {}, "gauss_seidel").growth < 1.0


def test_first_time_and_the_interval_of_a_growth_that_starts_late():
    """The gain makes the loop unstable only from 2 s on: the growth is counted from there (decay
    before it is not credited), and the first time past a threshold is where the sum passes it."""
    h, stop = 1e-3, 3.0
    pts = _loop(500.0, h, h, stop)
    late = pts.t > 2.0 + 1e-9
    pts.lin["ctrl0"].D[late] = -2500.0             # z = -1.5 from 2 s on, z = 0.5 before
    g = growth(pts, {}, "gauss_seidel", thresholds=(10.0,))
    assert g.t_from == pytest.approx(2.0, abs=0.011)
    per_step = math.log(1.5)
    assert g.first_time(10.0) == pytest.approx(2.0 + math.ceil(10.0 / per_step / 10) * 0.01, abs=0.011)
    assert g.growth == pytest.approx(1000 * per_step, rel=0.01)


def test_the_motor_gain_is_the_step_the_fmu_takes(ssmr_fmu_dir):
    """`--set motor.step_hint=1e-4` beside a 1 kHz motor controller: the FMU computes its ZOH gain from
    step_hint until its first step, then from the step it takes (ssmr_motor_controller.advance), so the
    check must not change. The hyperperiod lift used step_hint (a different loop was judged); both now
    take the step."""
    from orchestration.analysis import frozen, operating
    from orchestration.runspec import RunOptions, resolve_run
    cases = [Case.from_run(resolve_run("paper-tracking-2", RunOptions(level="motor", fmu_dir=ssmr_fmu_dir,
                                                                      stop_time=9.0, sets=sets)))
             for sets in ((), (("motor", "step_hint", 1e-4),))]
    assert [i.parameters.get("step_hint") for i in cases[1].system.instances if i.name == "motor"] == [1e-4]
    g = [growth(compute_points(c, after=8.0), {}, "gauss_seidel") for c in cases]
    assert g[0].t.size == 20 and g[0].growth == g[1].growth
    assert np.array_equal(g[0].sampled_rate, g[1].sampled_rate)
    z = [np.sort_complex(frozen.lift(operating.reference_point(c, 8.5), cases[0].rates).poles()) for c in cases]
    assert np.allclose(z[0], z[1], rtol=0, atol=1e-12)


def test_directions_past_the_first_keep_their_digits_through_a_burst(ssmr_fmu_dir):
    """paper-regulation-1 at the dynamic level, a held-out draw (k1 0.291, k2 1.941, alpha1 0.5707, k3 7.872, eps2
    1.899, m 0.9359, every instance at 1657 Hz, Gauss-Seidel; 12 s): right after the start window the sampled loop
    grows e^150 per 50 ms interval where the continuous loop itself is unstable (not judged). Orthonormalized only
    once per interval, the second direction had lost its digits to the first and the growth of the intervals after
    it came out at 5.66 e-folds (4.49 with the products in another order: the held-out study's verdict); once an
    entry passes ``growth.stretch_max`` the directions are orthonormalized again within the interval, and the
    growth (0.354) no longer depends on how often (1e4 against 1e2)."""
    from orchestration.runspec import RunOptions, resolve_run
    sets = (("kinematic", "k1", 0.291), ("kinematic", "k2", 1.941), ("kinematic", "alpha1", 0.5707),
            ("dynamic", "k3", 7.872), ("dynamic", "eps2", 1.899), ("plant", "m", 0.9359))
    r = resolve_run("paper-regulation-1", RunOptions(level="dynamic", sets=sets, stop_time=12.0,
                                                         fmu_dir=ssmr_fmu_dir))
    pts = compute_points(Case.from_run(r), rules.get("points.start_window"))
    rates = {i.name: 1657.0 for i in r.system.instances}
    grown = {}
    for stretch in (1e4, 1e2):
        with rules.override({"growth.stretch_max": stretch}):
            grown[stretch] = growth(pts, rates, "gauss_seidel").growth
    assert abs(grown[1e4] - grown[1e2]) <= 1e-3 * grown[1e2], grown
    assert grown[1e4] < 1.0, grown


def test_the_figures_curve_is_the_direction_whose_growth_decides():
    """Two loops that do not interact, both stable continuously: loop 0 grows (z = -1.5, kh = 2.5) over the first
    second and then decays (z = 0.1); loop 1 grows at z = -1.3 over both seconds. The leading direction is loop 0's
    (its excess peaks at 1000 ln 1.5 = 405 e-folds over the first second), the growth is the second direction's
    (2000 ln 1.3 = 525 e-folds over the run). `Growth.excess`, the horizon figure's curve, is the deciding
    direction's: its running sum, decay counted as the figure draws it, peaks at the growth."""
    h = 1e-3
    pts = _loops([lambda t: np.where(t <= 1.0 + 1e-9, 2.5, 0.9) / h, 2.3 / h], h, h, 2.0)
    g = growth(pts, {}, "gauss_seidel")
    assert g.directions == 2 and g.growth == pytest.approx(2000 * math.log(1.3), rel=0.01)
    run, peak = 0.0, 0.0
    for e in g.excess * g.dt:
        run = max(run, 0.0) + e
        peak = max(peak, run)
    assert peak == pytest.approx(g.growth, rel=1e-9)


def test_least_damped_is_the_windowed_mean_of_the_damped_directions():
    """`tangent._least_damped` on logs written by hand: 100 intervals of 50 ms; direction 1 decays at -100 1/s in
    the continuous loop and at -3 1/s sampled over intervals 40-79 (-100 elsewhere); direction 2 is not damped
    enough continuously (-10 1/s) to count although its sampled rate is 0; intervals 0-9 are not judged. The
    answer: -3 1/s over the 2 s window of intervals 40-79 (t = 2.0 to 4.0 s), continuous -100."""
    K, dt = 100, 0.05
    dts = np.full(K, dt)
    t_end = dt * np.arange(1, K + 1)
    lc = np.column_stack([np.full(K, -100.0 * dt), np.full(K, -10.0 * dt)])
    ls = lc.copy()
    ls[40:80, 0] = -3.0 * dt
    ls[:, 1] = 0.0
    judged = np.arange(K) >= 10
    rate, t0, t1, cont = least_damped(ls, lc, judged, t_end, dts, window=2.0, damped_min=50.0)
    assert rate == pytest.approx(-3.0) and cont == pytest.approx(-100.0)
    assert t0 == pytest.approx(2.0) and t1 == pytest.approx(4.0)
    assert least_damped(ls, lc, np.zeros(K, bool), t_end, dts)[0] == -math.inf


@pytest.mark.parametrize("kh", [1.99, 1.995, 0.5])
def test_the_least_damped_direction_is_the_hand_derived_pole(kh):
    """One rate, Gauss-Seidel: the sampled loop's pole z = 1 - kh decays at ln|1 - kh| / h per second, the
    continuous loop at -k: near kh = 2 sampling takes nearly all of the damping (kh = 1.995: -5.0 1/s against
    -1995 1/s) without any growth. `Growth.damping` is that rate, up to the first interval, where the
    perturbation starts in the state with the table and the input as the master initializes them (its norm
    changes once, by about an e-fold: 1.04 at kh = 0.5, 0.52 1/s over the 2 s window)."""
    h = 1e-3
    g = growth(_loop(kh / h, h, h, 3.0), {}, "gauss_seidel")
    window = rules.get("damping.window")
    assert g.damping == pytest.approx(math.log(abs(1.0 - kh)) / h, abs=1.2 / window)
    assert g.damping_continuous == pytest.approx(-kh / h, rel=1e-3)
    assert g.damping_to - g.damping_from >= window - 1e-9 and g.growth < 1.0


def test_a_direction_damped_less_than_the_damped_rule_continuously_is_not_counted():
    """The same loop at kh = 0.04 (k = 40 1/s): the continuous loop damps slower than ``damping.damped``, so no
    direction counts and the finding has nothing to say (-inf), whatever the sampled rate (-40.8 1/s)."""
    g = growth(_loop(40.0, 1e-3, 1e-3, 3.0), {}, "gauss_seidel")
    assert g.damping == -math.inf and math.isnan(g.damping_from)


def test_the_lock_the_growth_missed_is_predicted_by_the_damping(ssmr_fmu_dir):
    """The second held-out sample's predicted-stable lock (docs/validation.md): paper-tracking-2, kinematic
    level, Jacobi, the kinematic controller alone at 179.4 Hz with k1 0.6456, k2 1.505, alpha1 0.2094. The run
    ends with bursts of oscillation of its commands from 36.5 s; the growth is 3.9 e-folds (under GROWTH_MAX), the
    least damped direction decays at about 5.4 1/s from 35.7 s (the continuous loop at about 160 1/s): unstable by
    the damping finding. The same gains at the default 1 kHz: stable (nothing undamped)."""
    from orchestration.runspec import RunOptions, resolve_run
    sets = (("kinematic", "k1", 0.6456), ("kinematic", "k2", 1.505), ("kinematic", "alpha1", 0.2094))
    case = Case.from_run(resolve_run("paper-tracking-2", RunOptions(level="kinematic", sets=sets, scheme="jacobi",
                                                                    fmu_dir=ssmr_fmu_dir)))
    v = verdict(case, {"kinematic": 179.4}, cache=None)
    assert not v.stable and v.kinds == ["damping"] and v.growth < rules.get("growth.max"), v.message
    assert 34.0 < v.first_time < 36.5 and "almost undamped" in v.message
    fine = verdict(case, cache=None)
    assert fine.stable, fine.message


def test_a_continuous_loop_that_saturates_after_the_start_is_unstable_at_every_rate(ssmr_fmu_dir):
    """The third held-out sample's predicted-stable divergence at the dynamic level (docs/validation.md):
    paper-tracking-2, Gauss-Seidel, every instance at 1602 Hz, k1 0.6645, k2 0.5118, alpha1 0.509, k3 6.3,
    eps2 2.505 and the robot's mass 0.8377 (the controllers keep m0). Its continuous closed loop itself runs into
    the torque limit at about 14 s (demands a thousand times tau_max) and its integration stops there; the run
    diverges at this rate and at four times it. So the verdict is unstable by the trajectory finding, the same at
    any rate, and the slowest-rate search answers nan without judging a candidate. A run whose integration stops
    with the robot at rest (paper-regulation-2, motor level, actuation at 4 % of u_max, the run settles) keeps its
    growth verdict: stable, the intervals after the stop not judged."""
    from orchestration.check import messages
    from orchestration.runspec import RunOptions, resolve_run
    sets = (("kinematic", "k1", 0.6645), ("kinematic", "k2", 0.5118), ("kinematic", "alpha1", 0.509),
            ("dynamic", "k3", 6.3), ("dynamic", "eps2", 2.505), ("plant", "m", 0.8377))
    case = Case.from_run(resolve_run("paper-tracking-2", RunOptions(level="dynamic", sets=sets,
                                                                    fmu_dir=ssmr_fmu_dir)))
    rates = {name: 1602.0 for name in case.instances}
    v = verdict(case, rates, cache=None)
    assert not v.stable and v.kinds == ["trajectory"] and v.at_every_rate, v.message
    assert rules.get("points.start_window") < v.first_time < 16.0 and "saturates" in v.message
    fast = verdict(case, {k: 4 * f for k, f in rates.items()}, cache=None)
    assert fast.kinds == ["trajectory"] and fast.first_time == v.first_time
    assert math.isnan(slowest_rate(case, cache=None))
    at_rates = case.at({name: 1602.0 for name in case.instances})
    msg = list(messages(at_rates, cache=None))[-1]   # what `ssmr-cosim run` warns
    assert msg.level.value == "warning" and "predicted UNSTABLE" in msg.text and "whatever the rates" in msg.text
    assert "slowest" not in msg.text, msg.text
    sets = (("kinematic", "k1", 1.578), ("kinematic", "k2", 0.5323), ("kinematic", "alpha1", 0.3259),
            ("dynamic", "k3", 3.184), ("dynamic", "eps2", 3.047), ("motor", "k4", 2.595), ("plant", "m", 0.8355))
    case = Case.from_run(resolve_run("paper-regulation-2", RunOptions(level="motor", sets=sets, scheme="jacobi",
                                                                      fmu_dir=ssmr_fmu_dir)))
    rest = verdict(case, {name: 6746.0 for name in case.instances}, cache=None)
    assert rest.stable and "slides along a limit" in rest.message and "not judged" in rest.message
