"""The analysis against co-simulations of the FMUs through the orchestrator (marker `fmu`).

- the python-control closed loop against an FMU run near an operating point;
- loop frequency responses measured on the FMUs (a multisine injected at the loop break by a
  test-only FMU built here) against the Bode prediction;
- the rate check at the motor level, in both directions, on real runs;
- the free body late in a tracking run: the ICR mismatch the analysis predicts, in the run.
"""
from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import control as ct
import numpy as np
import pytest

from orchestration.analysis import frozen as F
from orchestration.analysis import loops as Lp
from orchestration.analysis import operating as O
from orchestration.analysis import systems as S
from orchestration.check import Case, rules, verdict
from orchestration.check import book as Bk
from orchestration.check import maps as Mp
from orchestration.check import start as St
from orchestration.check.linearization import Linear, Part
from orchestration.engine.master import run_system
from orchestration.engine.system import Connection, Instance, System
from orchestration.engine.ticks import base_tick
from orchestration.scenarios import build_system, load_scenario

pytestmark = pytest.mark.fmu


def _case(system, info) -> Case:
    """The rate check's `Case` of `build_system`'s system and info."""
    return Case.of(system, info["models"], info["paper"], info["scenario"], info["level"])


def _built(name, level, fmu_dir, **options) -> Case:
    return _case(*build_system(load_scenario(name), level=level, fmu_dir=fmu_dir, **options))


def _nonlinear_loop(op):
    """The nonlinear closed loop of the point's instances (each `systems.component_system`, the continuous law)
    and the values of its inputs: the FMU start values of the unconnected inputs."""
    comps = [S.component_system(m.model, m.name, m.params, limits=m.limits) for m in op.models]
    loop = S.closed_loop(comps, op.connections)
    starts = {S.label(f"{m.name}.{i}"): v for m in op.models for i, v in S.interface(m.model).input_starts.items()}
    return loop, np.array([starts.get(label, 0.0) for label in loop.input_labels], float)


@pytest.fixture
def fresh_book(tmp_path, monkeypatch):
    """The check's book in an empty user cache of this test."""
    monkeypatch.setenv("SSMR_COSIM_CACHE_DIR", str(tmp_path / "cache"))
    Bk.forget()
    yield
    Bk.forget()

INJECTOR_SOURCE = '''"""Test-only FMU: y = u + a multisine, to measure a loop's frequency response at its break."""
import math

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class Injector(Fmi2Slave):
    """y = u + amp sum_i sin(h_i w0 (t - t_on) - pi i (i + 1) / 5) for t >= t_on (Schroeder phases)."""

    author = "ssmr-cosim tests"
    description = "multisine injector for loop-transfer measurements"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u = 0.0
        self.amp = 0.0
        self.w0 = 1.0
        self.t_on = 0.0
        self.h1, self.h2, self.h3, self.h4, self.h5 = 1.0, 2.0, 3.0, 4.0, 5.0
        self._t = 0.0
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("y", causality=Fmi2Causality.output, getter=self._y))
        for name in ("amp", "w0", "t_on", "h1", "h2", "h3", "h4", "h5"):
            self.register_variable(Real(name, causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.fixed))

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self._t = float(start_time)

    def _y(self):
        t = self._t - self.t_on
        if t < 0.0:
            return self.u
        hs = (self.h1, self.h2, self.h3, self.h4, self.h5)
        d = sum(math.sin(h * self.w0 * t - math.pi * i * (i + 1) / len(hs)) for i, h in enumerate(hs))
        return self.u + self.amp * d

    def do_step(self, current_time, step_size):
        self._t = current_time + step_size
        return True
'''


@pytest.fixture(scope="module")
def injector_fmu(tmp_path_factory) -> Path:
    """The injector FMU (y depends on u: the master treats it as feedthrough)."""
    from conftest import build_fmu_fresh
    src = tmp_path_factory.mktemp("injector_src") / "ssmr_test_injector.py"
    src.write_text(INJECTOR_SOURCE)
    return build_fmu_fresh(src, tmp_path_factory.mktemp("injector"))


def _errors_within(frame, paper, factor=1.0):
    late = frame[frame["time"] > paper["settling_time"]]
    return (np.abs(late["kinematic.X_err"]).max() < factor * paper["X_err"]
            and np.abs(late["kinematic.Y_err"]).max() < factor * paper["Y_err"]
            and np.abs(late["kinematic.theta_err"]).max() < factor * paper["theta_err"])


def test_closed_loop_matches_fmu_run_near_the_point(ssmr_fmu_dir):
    """paper-tracking-2, motor level, default rates: from the FMU state at t = 3 s (the
    csv-type operating point), the python-control closed loop (ct.input_output_response) and the
    co-simulation agree for 0.3 s within 0.5 % of each signal's largest value (pose errors, w,
    velocities, torques, voltage). The residual is the 1 kHz sampling."""
    t_star, span = 3.0, 0.3
    sc = load_scenario("paper-tracking-2")
    system, info = build_system(sc, level="motor", stop_time=t_star + span, output_interval=1e-3,
                                fmu_dir=ssmr_fmu_dir)
    result = run_system(system).check()
    frame = result.frame
    op = O.csv_point(_case(system, info), frame, t_star)
    loop, u = _nonlinear_loop(op)
    window = frame[frame["time"] >= op.t - 1e-9]
    timepts = window["time"].to_numpy()
    resp = ct.input_output_response(loop, timepts, np.tile(u[:, None], (1, timepts.size)), op.x,
                                    solve_ivp_method="LSODA",
                                    solve_ivp_kwargs={"rtol": 1e-8, "atol": 1e-10, "max_step": 1e-3})
    labels = list(loop.output_labels)
    for col in ("plant.v_x", "plant.omega", "kinematic.X_err", "kinematic.Y_err", "kinematic.theta_err",
                "kinematic.w", "drive.tau_L", "drive.tau_R", "dynamic.tau_d_L", "motor.u_L"):
        fmu = window[col].to_numpy()
        ours = resp.outputs[labels.index(S.label(col))]
        assert np.max(np.abs(ours - fmu)) <= 5e-3 * np.max(np.abs(fmu)), col


LOOPS = {  # loop: (break, multisine amplitude per sine)
    "torque": (("motor.u_L", "drive.u_L"), 0.05),
    "velocity": (("dynamic.tau_d_L", "motor.tau_d_L"), 2e-4),
    "pose": (("kinematic.u_d1", "dynamic.u_d1"), 2e-3),
}


def test_frequency_response_measured_through_the_master(ssmr_fmu_dir, injector_fmu):
    """A multisine (5 harmonics of 4 pi rad/s: 25 to 754 rad/s) injected at each loop's break by a
    feedthrough FMU; the loop's response measured on the FMUs through the orchestrator (baseline
    run subtracted, DFT over a 0.5 s window after 0.3 s of settling, from t = 3 s of
    paper-tracking-2 at the motor level, 1 kHz) agrees with the sampled-data Bode prediction at the
    operating point in the middle of the window within 1 dB and 5 degrees. The continuous-time
    prediction agrees too for the pose loop; the torque loop's (145) is a sampled design (the zoh
    gain), whose continuous equivalent holds only in closed loop (docs/analysis.md)."""
    t_on, settle, span, h = 3.0, 0.3, 0.5, 1e-3
    w0 = 2 * math.pi / span
    harmonics = (2, 5, 10, 25, 60)
    omega = np.array(harmonics) * w0
    sc = load_scenario("paper-tracking-2")
    base, info = build_system(sc, level="motor", stop_time=t_on + settle + span, output_interval=h,
                              fmu_dir=ssmr_fmu_dir)
    fb = run_system(base).check().frame
    op = O.csv_point(_case(base, info), fb, t_on + settle + span / 2)
    comps = O.linear_components(op)
    win = (fb["time"] >= t_on + settle - 1e-9) & (fb["time"] < t_on + settle + span - 1e-9)
    t = fb["time"][win].to_numpy()
    dft = np.exp(-1j * np.outer(omega, t - t_on))
    for name, ((src, tgt), amp) in LOOPS.items():
        inj = Instance("inject", injector_fmu, h, {"amp": amp, "w0": w0, "t_on": t_on,
                                                   **{f"h{i + 1}": float(k) for i, k in enumerate(harmonics)}})
        conns = tuple(c for c in base.connections if (c.source, c.target) != (src, tgt))
        conns += (Connection(src, "inject.u"), Connection("inject.y", tgt))
        f = run_system(replace(base, instances=base.instances + (inj,), connections=conns)).check().frame
        du = f[src][win].to_numpy() - fb[src][win].to_numpy()           # what comes back
        dy = f["inject.y"][win].to_numpy() - fb[src][win].to_numpy()    # what the target gets
        measured = -(dft @ du) / (dft @ dy)
        _, sampled = F.sampled_loop_response(op, (src, tgt), omega, _case(base, info).rates)
        db = 20 * np.log10(np.abs(measured / sampled))
        deg = np.degrees(np.angle(measured / sampled))
        assert np.all(np.abs(db) < 1.0) and np.all(np.abs(deg) < 5.0), (name, db, deg)
        if name == "pose":
            cont = np.asarray(ct.frequency_response(Lp.loop_transfer(op, (src, tgt), components=comps),
                                                    omega).complex).ravel()
            assert np.all(np.abs(20 * np.log10(np.abs(measured / cont))) < 1.5)


def _zigzags(frame, dv: float = 0.5) -> int:
    """Steps where a motor voltage reverses direction by more than `dv` volts on both sides:
    the step-to-step chatter of a sampling mode (the continuous-time loop has none)."""
    n = 0
    for col in ("motor.u_L", "motor.u_R"):
        d = np.diff(frame[col].to_numpy())
        n += int(np.sum((d[1:] * d[:-1] < 0) & (np.minimum(np.abs(d[1:]), np.abs(d[:-1])) > dv)))
    return n


def _rates(system, f):
    return {i.name: f for i in system.instances}


def test_quasi_steady_points_call_a_diverging_rate_unstable(ssmr_fmu_dir):
    """paper-tracking-2 at the motor level, all instances at one rate: the quasi-steady points
    (frozen.default_points) call 600 Hz unstable; the run hits the 12 V / 1.2 A limits most of the time and
    the errors leave the paper's bounds by far."""
    sc = load_scenario("paper-tracking-2")
    system, info = build_system(sc, level="motor", fmu_dir=ssmr_fmu_dir)
    ops = F.default_points(_case(system, info))
    f_stable = F.uniform_rate_limit(ops, criterion="stable")
    f_ok = F.uniform_rate_limit(ops, criterion="ok")
    assert 650 < f_stable < 800 and f_ok == pytest.approx(F.RATE_MARGIN * f_stable, rel=0.03)
    bad = 600.0
    assert not all(F.check(op, {m.name: bad for m in op.models}).stable for op in ops)
    slow, _ = build_system(sc, level="motor", rates=_rates(system, bad), stop_time=6.0,
                           output_interval=1 / bad * 6, fmu_dir=ssmr_fmu_dir)
    fr = run_system(slow).frame
    late = fr[fr["time"] > 2.0]
    assert (np.abs(late["motor.u_L"]) >= 11.999).mean() > 0.5
    assert np.abs(late["kinematic.X_err"]).max() > 10 * sc.paper["X_err"]


def test_the_verdict_sees_a_lock_the_quasi_steady_points_miss(ssmr_fmu_dir, fresh_book):
    """paper-tracking-1 at the motor level, all instances at 700 Hz: the quasi-steady points call it stable
    with the 1.25x margin, but the run locks into chattering between the 12 V limits for good (runs at 750
    and 800 Hz too; 850 Hz and faster converge). The whole-horizon verdict (the one `ssmr-cosim run` gives)
    calls it unstable, by its co-simulated start."""
    sc = load_scenario("paper-tracking-1")
    system, info = build_system(sc, level="motor", fmu_dir=ssmr_fmu_dir)
    ops = F.default_points(_case(system, info))
    f_ok = F.uniform_rate_limit(ops, criterion="ok")
    bad = 700.0
    assert f_ok < bad and all(F.check(op, {m.name: bad for m in op.models}).ok for op in ops)
    slow, slow_info = build_system(sc, level="motor", rates=_rates(system, bad), fmu_dir=ssmr_fmu_dir)
    v = verdict(_case(slow, slow_info))
    assert not v.stable and "start" in v.kinds, v
    short, _ = build_system(sc, level="motor", rates=_rates(system, bad), stop_time=6.0,
                            output_interval=6 / bad, fmu_dir=ssmr_fmu_dir)
    late = run_system(short).frame
    late = late[late["time"] > 3.0]
    assert ((np.abs(late["motor.u_L"]) >= 11.999) | (np.abs(late["motor.u_R"]) >= 11.999)).mean() > 0.9
    assert np.abs(late["kinematic.X_err"]).max() > 10 * sc.paper["X_err"]


def test_free_body_late_in_a_tracking_run(ssmr_fmu_dir):
    """paper-tracking-1 at the motor level with the free-body plant (model 1). At points taken
    from the run (10 s, 14 s) the analysis's ICR mismatch d = v_y + x0 omega and w are the run's,
    w sits at the -2 d / k1 the analysis estimates, and it predicts the time t_crit at which
    delta_d(t) falls below |d| / |eta_r| (no relative equilibrium after it: the oscillator cannot
    stop turning). The run breaks down right there: before t_crit the oscillator is still and the
    voltage never saturates; after t_crit + 1 s psi turns at tens of rad/s and the voltage is at
    its limit most of the time. The constrained plant tracks quietly over the same window."""
    sc = load_scenario("paper-tracking-1")
    stop = 22.0
    system, info = build_system(sc, level="motor", sets=[("plant", "model", 1)], stop_time=stop,
                                output_interval=1e-3, fmu_dir=ssmr_fmu_dir)
    frame = run_system(system).check().frame
    x0 = -0.015
    t_crit = []
    for t in (10.0, 14.0):
        op = O.csv_point(_case(system, info), frame, t)
        fx = O.icr_mismatch_effect(op)
        row = frame.iloc[int(np.argmin(np.abs(frame["time"] - t)))]
        assert fx["d"] == pytest.approx(row["plant.v_y"] + x0 * row["plant.omega"], rel=1e-9, abs=1e-12)
        assert fx["w"] == pytest.approx(row["kinematic.w"], rel=1e-6, abs=1e-9)
        assert fx["equilibrium_possible"] and abs(fx["d"]) > 1e-3
        assert fx["w"] == pytest.approx(fx["w_ss_estimate"], rel=0.1)
        t_crit.append(fx["t_crit"])
    tc = t_crit[-1]
    assert 17.0 < tc < 21.0 and abs(t_crit[0] - tc) < 1.5

    def behaviour(fr, lo, hi):
        w = fr[(fr["time"] > lo) & (fr["time"] <= hi)]
        psi = np.unwrap(np.arctan2(w["kinematic.z_d2"], w["kinematic.z_d1"]))
        return np.median(np.abs(np.diff(psi))) / 1e-3, (np.abs(w["motor.u_L"]) >= 11.999).mean()

    rate_before, sat_before = behaviour(frame, 10.0, tc - 2.0)
    rate_after, sat_after = behaviour(frame, tc + 1.0, stop)
    assert rate_before < 1.0 and sat_before == 0.0
    assert rate_after > 20.0 and sat_after > 0.2
    constrained, _ = build_system(sc, level="motor", stop_time=stop, output_interval=1e-3, fmu_dir=ssmr_fmu_dir)
    rate_c, sat_c = behaviour(run_system(constrained).check().frame, tc + 1.0, stop)
    assert rate_c < 1.0 and sat_c == 0.0


def test_default_rate_against_ten_times_faster(ssmr_fmu_dir):
    """paper-tracking-2, motor level, first second: the default 1 kHz and 10 kHz runs differ by
    less than 2 mm, 0.5 mm, 2e-3 rad in X~, Y~, theta~ (measured 0.80 mm, 0.079 mm, 1.4e-4 rad;
    docs/analysis.md gives the whole runs, where the transient's saturation dominates), while
    the analysis puts the 1 kHz pose-loop modes (slower than 5 rad/s) within 1 % of continuous
    time: the rate does not reach the pose loop."""
    sc = load_scenario("paper-tracking-2")
    frames = []
    for rate in (1000.0, 10000.0):
        s0, _ = build_system(sc, level="motor", fmu_dir=ssmr_fmu_dir)
        system, _ = build_system(sc, level="motor", rates={i.name: rate for i in s0.instances}, stop_time=1.0,
                                 output_interval=1e-3, fmu_dir=ssmr_fmu_dir)
        frames.append(run_system(system).check().frame)
    a, b = frames
    for col, tol in (("kinematic.X_err", 2e-3), ("kinematic.Y_err", 5e-4), ("kinematic.theta_err", 2e-3)):
        assert np.max(np.abs(a[col].to_numpy() - b[col].to_numpy())) < tol, col
    case = _built("paper-tracking-2", "motor", ssmr_fmu_dir)
    op = O.operating_point(case, "reference:20")
    res = F.check(op, case.rates)
    slow = res.poles[np.hypot(res.poles.s_c_real, res.poles.s_c_imag) < 5.0]
    assert len(slow) >= 3
    assert_allclose = np.testing.assert_allclose
    assert_allclose(slow.s_d_real, slow.s_c_real, rtol=0.01)


_LINEAR = ("ctrl", "slow", "plant")
_LINEAR_PAIRS = [("plant.x", "ctrl.u"), ("ctrl.y", "slow.u"), ("slow.x", "plant.u")]


def _linear_parts() -> list[Part]:
    return [Part("ctrl", "G", 0, (0,), (0,), frozenset({"u"}), ("u",), ("y",)),
            Part("slow", "I", 1, (0,), (0,), frozenset(), ("u",), ("x",)),
            Part("plant", "I", 1, (0,), (0,), frozenset(), ("u",), ("x",))]


def _linear_mats(k: float, counts, h: float) -> dict:
    """The gain and the two integrators held over their steps (counts[i] base ticks of h): exact, x += u h."""
    one, zero = np.ones((1, 1, 1)), np.zeros((1, 1, 1))
    lin = {"ctrl": Linear(np.zeros((1, 0, 0)), np.zeros((1, 0, 1)), np.zeros((1, 1, 0)), k * one),
           "slow": Linear(zero, one, one, zero), "plant": Linear(zero, one, one, zero)}
    return {n: lin[n].zoh(c * h) for n, c in zip(_LINEAR, counts)}


def _linear_lift(k: float, steps: dict[str, float], scheme: str) -> F.Lifted:
    """The master's hyperperiod map (`frozen.lift_parts`) of the test FMUs' loop plant (integrator) -> ctrl
    (gain k) -> slow (integrator) -> plant at the given steps."""
    grid = base_tick([steps[n] for n in _LINEAR], names=list(_LINEAR))
    return F.lift_parts(_linear_parts(), _LINEAR_PAIRS, _linear_mats(k, grid.counts, grid.h), list(grid.counts),
                        grid.h, scheme)


def _tick_product(lifted: F.Lifted, k: float) -> np.ndarray:
    """The plain product of the master's maps of every base tick of one hyperperiod, one after the other (an
    idle tick changes nothing), from the same schedule and linearizations as `lifted`."""
    ticks = [lifted.ticks[n] for n in _LINEAR]
    compiler = Mp.Compiler(_linear_parts(), lifted.layout, _linear_mats(k, ticks, lifted.base_step),
                           lifted.schedule)
    plain = np.eye(lifted.Phi.shape[0])
    for tick in range(math.lcm(*ticks)):
        code = sum(1 << i for i, t in enumerate(ticks) if tick % t == 0)
        if code:
            plain = compiler.pattern_map(code, slice(0, 1))[0] @ plain
    return plain


def _run_linear_loop(tfmu, k: float, x0: float, steps: dict[str, float], stop_time: float, interval: float,
                     scheme: str):
    """The master's run of `_linear_point`'s loop in the linear test FMUs (plant integrator from x0)."""
    return run_system(System(
        instances=(Instance("ctrl", tfmu["gain"], steps["ctrl"], {"k": k}),
                   Instance("slow", tfmu["integrator"], steps["slow"], {"x0": 0.0}),
                   Instance("plant", tfmu["integrator"], steps["plant"], {"x0": x0})),
        connections=tuple(Connection(s, t) for s, t in (("plant.x", "ctrl.u"), ("ctrl.y", "slow.u"),
                                                          ("slow.x", "plant.u"))),
        stop_time=stop_time, output_interval=interval, scheme=scheme)).check()


@pytest.mark.parametrize("scheme", ["gauss_seidel", "jacobi"])
def test_lift_by_runs_of_equal_ticks_is_the_tick_by_tick_product(scheme):
    """`lift_parts` composes runs of events with the same instances due by repeated squaring; the plain product
    of the master's tick maps, one tick after the other, is the same map."""
    lifted = _linear_lift(-40.0, {"ctrl": 1 / 80, "slow": 1 / 300, "plant": 1 / 1000}, scheme)
    assert lifted.log_scale == 0.0 and len(set(lifted.ticks.values())) == 3
    np.testing.assert_allclose(lifted.Phi, _tick_product(lifted, -40.0), rtol=1e-12, atol=1e-12)


def test_lift_of_a_hugely_unstable_loop_does_not_overflow():
    """A loop growing past float64 over one hyperperiod (positive feedback, gain 1e100): the map is kept
    as exp(log_scale) Phi and its largest pole given as Lifted.POLE_MAX, finite, where the plain product of the
    tick maps is inf/nan (the study's dynamic level with a 41 ms kinematic step raised LinAlgError there)."""
    steps = {"ctrl": 1 / 80, "slow": 1 / 300, "plant": 1 / 1000}
    lifted = _linear_lift(1e100, steps, "gauss_seidel")
    with np.errstate(over="ignore", invalid="ignore"):
        plain = _tick_product(lifted, 1e100)
    assert not np.all(np.isfinite(plain))
    assert lifted.log_scale > math.log(1e308) and np.all(np.isfinite(lifted.Phi))
    with np.errstate(over="raise", invalid="raise", divide="raise"):     # tiny modes too: no nan, no warning
        z = lifted.poles()
    assert np.all(np.isfinite(z)) and float(np.max(np.abs(z))) == pytest.approx(F.POLE_MAX, rel=1e-9)


@pytest.mark.parametrize("scheme", ["gauss_seidel", "jacobi"])
def test_lift_at_non_multiple_rates_is_the_masters_hyperperiod(tfmu, scheme):
    """80 Hz, 300 Hz and 1 kHz (no step a multiple of another): one base tick of 1/6000 s, a hyperperiod of
    lcm(75, 20, 6) = 300 ticks (50 ms). The loop of the linear test FMUs (exact: x += u h, y = k u) run by the
    master is the lifted map's prediction, period after period, to rounding."""
    k, x0, n = -40.0, 1.0, 12
    steps = {"ctrl": 1 / 80, "slow": 1 / 300, "plant": 1 / 1000}
    system_run = _run_linear_loop(tfmu, k, x0, steps, n * 0.05, 0.05, scheme)
    lifted = _linear_lift(k, steps, scheme)
    assert lifted.base_step == 1 / 6000 and lifted.ticks == {"ctrl": 75, "slow": 20, "plant": 6}
    assert lifted.period == pytest.approx(0.05, rel=1e-12)
    assert Mp.hyperperiod_events((75, 20, 6)) == 4 + 15 + 50 - 1 - 2 - 5 + 1
    assert system_run.base_step == lifted.base_step
    v = np.zeros(lifted.Phi.shape[0])
    v[lifted.layout.x["plant"]] = x0
    v[lifted.layout.u["ctrl"]] = x0           # Schedule.initial: the gain's input made consistent (Jacobi uses it)
    predicted = {"plant": [], "slow": []}
    for _ in range(n + 1):
        for name in predicted:
            predicted[name].append(v[lifted.layout.x[name]][0])
        v = lifted.Phi @ v
    frame = system_run.frame
    assert abs(frame["plant.x"].iloc[-1] - x0) > 0.1          # the loop moves: the comparison can fail
    np.testing.assert_allclose(frame["plant.x"], predicted["plant"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(frame["slow.x"], predicted["slow"], rtol=0, atol=1e-12)


@pytest.mark.parametrize("rate, outcome", [(700.0, "locked"), (850.0, "recovered")])
def test_chattering_start_locks_or_recovers(ssmr_fmu_dir, rate, outcome):
    """paper-tracking-1 at the motor level, every instance at one rate: the start chatters at
    both rates (frozen-time growth 197 and 100 e-folds); the 40 s runs lock at 700 Hz (voltage at
    12 V all the time after 30 s) and recover at 850 Hz (docs/analysis.md 3.2). The co-simulated
    first 16 s (`start.start_run`) tells them apart in their last second."""
    case = _built("paper-tracking-1", "motor", ssmr_fmu_dir)
    run = St.start_run(case, {n: rate for n in case.instances})
    print(f"{rate:g} Hz: {run.summary()} in {run.seconds:.1f} s")
    assert run.outcome == outcome


def test_a_start_that_locks_at_8_s_recovers_by_16_s(ssmr_fmu_dir):
    """paper-regulation-1 at the dynamic level, Jacobi, every instance at 625 Hz (the validation study's run at
    half its boundary; the 40 s run settles, torque RMS 2 % of tau_max at the end): at 7-8 s the torque still
    chatters, at 15-16 s it is calm. Co-simulated over the first 8 s (the check's first versions) the start
    is called locked, over the rule `start.window` = 16 s recovered (docs/validation.md)."""
    case = _built("paper-regulation-1", "dynamic", ssmr_fmu_dir, scheme="jacobi")
    assert case.scheme == "jacobi"
    rates = {n: 625.0 for n in case.instances}
    short = St.start_run(case, rates, window=8.0)
    full = St.start_run(case, rates)
    assert rules.get("start.window") == 16.0 and full.window == 16.0
    assert short.outcome == "locked" and full.outcome == "recovered", (short.summary(), full.summary())


def test_a_start_linear_in_frozen_time_is_still_co_simulated(ssmr_fmu_dir, fresh_book):
    """paper-tracking-1 at the motor level with the kinematic controller alone at 50 Hz (the others at
    1 kHz): the staircase of commands pins the actuation at its limit from about 1 s on and the 40 s run of the
    validation study diverges (docs/validation.md). The whole-horizon verdict co-simulates the start at every
    level with an actuation limit and calls it unstable (3 s: no interval after the start to grow over); the run
    itself shows the pinned voltage. At the default rates the start chatters for half a second and recovers:
    stable."""
    sc = load_scenario("paper-tracking-1")
    slow, info = build_system(sc, level="motor", rates={"kinematic": 50.0}, stop_time=3.0, output_interval=1e-3,
                              fmu_dir=ssmr_fmu_dir)
    v = verdict(_case(slow, info))
    assert not v.stable and v.kinds == ["start"] and "locks" in v.start, v.message
    assert "the co-simulated start" in v.message
    fr = run_system(slow).check().frame
    last = fr[fr["time"] > 2.0]
    assert (np.abs(last["motor.u_L"]) >= 0.99 * 12.0).mean() > 0.5
    ok, ok_info = build_system(sc, level="motor", stop_time=3.0, fmu_dir=ssmr_fmu_dir)
    fast = verdict(_case(ok, ok_info))
    assert fast.stable and "dies out" in fast.message, fast.message


def test_co_simulated_start_counts_a_held_bang_bang_as_chatter(ssmr_fmu_dir):
    """paper-regulation-2 at the dynamic level with the plant alone at 416.7 Hz beside 5 kHz (the study's run
    locks: torque RMS 99 % of tau_max, 417 sign changes a second to the end). The torque is computed from
    the plant's pose, so it is held 12 base ticks between the plant's steps: counted over every row, its
    reversals looked like none (the study's first rerun: 0 % reverse, 50 % at the limit, "dies out"); counted where
    it changed, the bang-bang is seen (21 % of the changes reverse at 2-3 s) and the start is locked."""
    case = _built("paper-regulation-2", "dynamic", ssmr_fmu_dir, rates={"plant": 1e6 / 2400})
    run = St.start_run(case, case.rates, window=3.0)
    assert run.outcome == "locked" and run.chatter > 2 * rules.get("start.chatter_max") and run.pinned < 0.5, \
        run.summary()


@pytest.mark.parametrize("scheme", ["gauss_seidel", "jacobi"])
def test_lift_of_a_long_hyperperiod_composes_its_events(tfmu, scheme):
    """79 Hz beside 300 Hz and 1 kHz: a hyperperiod of 1 s in 237000 base ticks (above the 65536 the lift once
    refused: the quasi-steady check said "skipped") with 1278 step events. The lift composes the events (the
    idle ticks between them change nothing); the master's run of the linear test FMUs is its prediction, second
    after second, to rounding."""
    k, x0, n = -20.0, 1.0, 3
    steps = {"ctrl": 1 / 79, "slow": 1 / 300, "plant": 1 / 1000}
    lifted = _linear_lift(k, steps, scheme)
    assert lifted.period == pytest.approx(1.0, rel=1e-12) and lifted.ticks == {"ctrl": 3000, "slow": 790, "plant": 237}
    assert Mp.hyperperiod_events(tuple(lifted.ticks.values())) == 79 + 300 + 1000 - 1 - 1 - 100 + 1   # ctrl&slow, ctrl&plant, slow&plant, all
    system_run = _run_linear_loop(tfmu, k, x0, steps, float(n), 1.0, scheme)
    v = np.zeros(lifted.Phi.shape[0])
    v[lifted.layout.x["plant"]] = x0
    v[lifted.layout.u["ctrl"]] = x0
    predicted = []
    for _ in range(n + 1):
        predicted.append(v[lifted.layout.x["plant"]][0])
        v = math.exp(lifted.log_scale) * (lifted.Phi @ v)
    frame = system_run.frame
    assert np.max(np.abs(frame["plant.x"].to_numpy() - x0)) > 0.5      # the loop moves: the comparison can fail
    np.testing.assert_allclose(frame["plant.x"], predicted, rtol=1e-9, atol=1e-12)


def test_hyperperiod_events_count_what_the_schedule_enumerates():
    """`maps.hyperperiod_events` (inclusion-exclusion) is the number of base ticks of a hyperperiod with an
    instance due; past the rule `maps.max_frozen_events` the frozen lift says so and names the steps."""
    for ticks in ((75, 20, 6), (1000, 79), (2, 25), (1, 3), (7,)):
        assert Mp.hyperperiod_events(ticks) == sum(1 for k in range(math.lcm(*ticks)) if any(k % t == 0 for t in ticks))
    with pytest.raises(ValueError, match=r"steps 3, 1000003 \(base ticks\) repeat only after 1000005 step events"):
        Mp.hyperperiod(None, (3, 1000003))


@pytest.mark.parametrize("fork", [True, False])
def test_the_start_in_the_background_is_the_start_in_process(ssmr_fmu_dir, monkeypatch, fork):
    """`start.StartInBackground` (a forked process while this one computes the growth; in this process where it
    cannot fork) gives the StartRun that `start_run` gives here, field for field but the time it took."""
    monkeypatch.setattr(St, "_can_fork", lambda: fork)
    case = _built("paper-tracking-1", "motor", ssmr_fmu_dir, stop_time=3.0)
    rates = {n: 700.0 for n in case.instances}
    background = St.StartInBackground(case, rates)
    assert (background.proc is not None) == fork
    got = background.result()
    here = St.start_run(case, rates)
    strip = lambda r: {k: v for k, v in r.to_dict().items() if k != "seconds"}
    assert strip(got) == strip(here) and got.outcome in ("locked", "recovered"), (got, here)
    assert background.proc is None          # closed once read


def test_a_start_in_the_background_stopped_unread_leaves_nothing(ssmr_fmu_dir, tmp_path, monkeypatch):
    """Closed while it co-simulates (the growth decided, or a stop signal here): the child stops within seconds,
    its FMUs torn down (no unzipped FMU folder left in TMPDIR)."""
    import tempfile
    import time
    from orchestration.engine import unzip
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    monkeypatch.setattr(tempfile, "tempdir", None)
    monkeypatch.setattr(unzip, "_ROOT", [])        # as in a process that has extracted nothing yet
    monkeypatch.setattr(unzip, "_FOLDERS", {})
    case = _built("paper-regulation-1", "motor", ssmr_fmu_dir)
    background = St.StartInBackground(case, {n: 1000.0 for n in case.instances})
    deadline = time.monotonic() + 60
    while not any(tmp_path.glob("ssmr-cosim-fmus-*")) and time.monotonic() < deadline:
        time.sleep(0.05)
    proc = background.proc
    assert proc is not None and any(tmp_path.glob("ssmr-cosim-fmus-*"))
    t0 = time.monotonic()
    background.close()
    assert time.monotonic() - t0 < 5.0 and not proc.is_alive() and background.proc is None
    assert not list(tmp_path.glob("ssmr-cosim-fmus-*"))
    background.close()                      # idempotent
