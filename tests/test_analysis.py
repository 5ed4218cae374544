"""Linearized-loop analysis (orchestration.analysis): systems, linearization, loops, sampled check.

Everything here runs python-control on the modelmath functions; the FMUs are only used by
`build_system` to resolve the scenarios (the session fixture `ssmr_fmu_dir`). The checks
against FMU co-simulations are in tests/test_analysis_fmu.py.
"""
from __future__ import annotations

import importlib
import json
import math
import sys
from pathlib import Path

import control as ct
import numpy as np
import pytest
from numpy.testing import assert_allclose

from modelmath import dynamics as dyn
from orchestration.analysis import loops as Lp
from orchestration.analysis import operating as O
from orchestration.analysis import sampled as Sm
from orchestration.analysis import systems as S
from orchestration.cli import main
from orchestration.scenarios import build_system, load_scenario

COMPONENTS = Path(__file__).resolve().parents[1] / "components"
WRAPPERS = {"Plant": "ssmr_plant", "KinematicPlant": "ssmr_kinematic_plant", "Drive": "ssmr_drive",
            "Reference": "ssmr_reference", "KinematicController": "ssmr_kinematic_controller",
            "DynamicController": "ssmr_dynamic_controller", "MotorController": "ssmr_motor_controller"}


@pytest.fixture(scope="module")
def resolve(ssmr_fmu_dir):
    cache = {}

    def get(name, level, sets=(), rates=None):
        key = (name, level, tuple(sets), tuple(sorted((rates or {}).items())))
        if key not in cache:
            cache[key] = build_system(load_scenario(name), level=level, sets=list(sets), rates=rates,
                                      fmu_dir=ssmr_fmu_dir)
        return cache[key]
    return get


# ---------------------------------------------------------------------------------------------
# the systems

@pytest.mark.parametrize("model", sorted(WRAPPERS))
def test_component_interfaces_are_the_wrappers(model):
    """Same inputs (with start values), outputs, parameters (with defaults) and declared output
    dependencies as the VARIABLES table of the wrapper."""
    sys.path.insert(0, str(COMPONENTS))
    try:
        module = importlib.import_module(WRAPPERS[model])
    finally:
        sys.path.remove(str(COMPONENTS))
    table = getattr(module, model).VARIABLES
    spec = S.SPECS[model]
    assert {v.name: v.start for v in table if v.causality == "input"} == dict(spec.inputs)
    assert tuple(v.name for v in table if v.causality == "output") == spec.outputs
    assert {v.name: v.start for v in table if v.causality == "parameter"} == dict(spec.parameters)
    assert {v.name: tuple(v.depends) for v in table if v.causality == "output" and v.depends} == dict(spec.depends)
    sys_ = S.component_system(model, "x")
    assert list(sys_.input_labels) == list(spec.inputs)
    assert list(sys_.output_labels) == list(spec.outputs)
    assert set(sys_.params) == set(spec.parameters)


def test_unknown_parameter_is_rejected():
    with pytest.raises(ValueError, match="unknown parameter"):
        S.component_system("Plant", "plant", {"mass": 1.0})


# ---------------------------------------------------------------------------------------------
# linearization

@pytest.mark.parametrize("model", [0, 1])
@pytest.mark.parametrize("state", [(0.2, 0.3, 0.4), (0.05, -0.8, 0.0), (0.0, 0.0, 0.0)])
def test_linearize_matches_analytic_velocity_jacobian(model, state):
    """Central differences (default) match modelmath's analytic Jacobians to 1e-6 relative;
    ct.linearize (forward, fixed 1e-6 step) to 2e-3 relative: k_s = 1000 s/m makes the
    smooth sign's curvature k_s^2 large near zero slip, where a forward step of 1e-6 m/s errs
    by ~k_s * 1e-6 relative."""
    v, w, vy = state
    p = S.plant_params({"model": model, "friction_map": 0})
    sys_ = S.component_system("Plant", "plant", {"model": model, "friction_map": 0})
    x = np.array([0.1, 0.2, 0.3, v, w]) if model == 0 else np.array([0.1, 0.2, 0.3, v, vy * 0.01 + 0.015 * w, w])
    u = np.array([0.01, 0.02])
    lin = O.linearize(sys_, x, u)
    fwd = O.linearize(sys_, x, u, method="ct")
    if model == 0:
        jac = np.array(dyn.constrained_velocity_jacobian(x, u, p))
        block = [3, 4]
    else:
        jac = np.array(dyn.free_body_velocity_jacobian(x, u, p))
        block = [3, 4, 5]
    scale = np.max(np.abs(jac))
    assert_allclose(lin.A[np.ix_(block, block)], jac, rtol=1e-6, atol=1e-6 * scale)
    assert_allclose(fwd.A[np.ix_(block, block)], jac, rtol=2e-3, atol=2e-3 * scale)
    assert_allclose(lin.B[block], fwd.B[block], rtol=1e-6, atol=1e-9)


def test_lti_interconnection_equals_linearized_nonlinear_loop(resolve):
    """Linearizing each component and interconnecting (what the loops use) equals linearizing
    the interconnected nonlinear closed loop, both with a break input/output."""
    system, info = resolve("paper-tracking-2", "motor")
    op = O.operating_point(system, info, "turn:0.5")
    ch = ("motor.u_L", "drive.u_L")
    lti = O.linear_closed_loop(op, open_at=[ch])
    nl = S.closed_loop(op.models, op.connections, open_at=[ch])
    u = S.closed_loop_inputs(op.models, nl)
    lin = O.linearize(nl, op.x, u, op.t)
    assert list(lin.state_labels) == list(lti.state_labels) or lin.nstates == lti.nstates
    assert_allclose(lin.A, lti.A, rtol=1e-4, atol=1e-7 * np.max(np.abs(lti.A)))
    i_lin = list(lin.input_labels).index("in:drive:u_L")
    i_lti = list(lti.input_labels).index("in:drive:u_L")
    o = "out:motor:u_L"
    g1 = ct.ss(lin.A, lin.B[:, [i_lin]], lin.C[[list(lin.output_labels).index(o)]], 0)
    g2 = ct.ss(lti.A, lti.B[:, [i_lti]], lti.C[[list(lti.output_labels).index(o)]], 0)
    w = np.logspace(-1, 5, 40)
    assert_allclose(ct.frequency_response(g1, w).complex.ravel(), ct.frequency_response(g2, w).complex.ravel(),
                    rtol=1e-5, atol=1e-9)


def test_small_step_linear_matches_nonlinear(resolve):
    """A step of 1e-4 N m on the torque demand (added to dynamic.tau_d_L -> motor.tau_d_L) at
    the steady turn (motor level): the linear closed loop's response equals the difference of
    two nonlinear responses (ct.input_output_response, with and without the step) within 2 % of
    the response's peak over 0.1 s."""
    system, info = resolve("paper-tracking-2", "motor", sets=(("plant", "friction_map", 0),))
    op = O.operating_point(system, info, "turn:0.5")
    ch = ("dynamic.tau_d_L", "motor.tau_d_L")
    nl = S.closed_loop(op.models, op.connections, inject_at=[ch])
    lti = O.linear_closed_loop(op, inject_at=[ch])
    u0 = S.closed_loop_inputs(op.models, nl)
    k = list(nl.input_labels).index("d:motor:tau_d_L")
    timepts = np.linspace(0.0, 0.1, 201)
    step = 1e-4
    U0 = np.tile(u0[:, None], (1, timepts.size))
    U1 = U0.copy()
    U1[k] += step
    kw = dict(solve_ivp_method="LSODA", solve_ivp_kwargs={"rtol": 1e-10, "atol": 1e-12, "max_step": 5e-4})
    t0 = op.t
    base = ct.input_output_response(nl, timepts + t0, U0, op.x, **kw)
    pert = ct.input_output_response(nl, timepts + t0, U1, op.x, **kw)
    lin = ct.forced_response(lti, timepts, np.tile((U1 - U0)[:, :1], (1, timepts.size)))
    for sig in ("plant:v_x", "plant:omega", "drive:tau_L", "motor:u_L", "dynamic:u_tilde1"):
        j = list(nl.output_labels).index(sig)
        jl = list(lti.output_labels).index(sig)
        diff = pert.outputs[j] - base.outputs[j]
        peak = np.max(np.abs(lin.outputs[jl]))
        assert peak > 0
        assert np.max(np.abs(diff - lin.outputs[jl])) < 0.02 * peak, sig


# ---------------------------------------------------------------------------------------------
# operating points

def test_straight_line_point_trails_the_reference(resolve):
    """On a straight line the relative equilibrium has w = 0, z = z_d = (0, -delta_d): the robot
    drives at the reference speed delta_d behind it (psi = -pi/2), the delay the paper sees."""
    system, info = resolve("paper-tracking-2", "motor")
    op = O.operating_point(system, info, "straight:0.2")
    n = op.notes
    assert n["found"] and n["residual"] < 1e-9
    assert n["psi"] == pytest.approx(-math.pi / 2, abs=1e-3)
    assert n["z2"] == pytest.approx(-n["delta_d"], rel=0.05)
    assert n["w"] == pytest.approx(0.0, abs=1e-9)
    assert n["v_x"] == pytest.approx(0.2, rel=1e-3)


def test_steady_turn_constrained_obeys_the_constraint(resolve):
    """Constrained plant: the steady turn is a relative equilibrium with v_y + x0 omega = 0 and
    w = 0; every closed-loop pole is stable."""
    system, info = resolve("paper-tracking-1", "motor", sets=(("plant", "friction_map", 0),))
    op = O.operating_point(system, info, "turn:0.5")
    n = op.notes
    assert n["found"] and len(op.states["plant"]) == 5
    assert abs(n["icr_mismatch"]) < 1e-12 and abs(n["w"]) < 1e-9
    assert (Lp.pole_table(op)["real"] < 0).all()


def test_free_body_icr_mismatch_breaks_the_equilibrium(resolve):
    """Free body: its ICR sits where friction puts it, d = v_y + x0 omega != 0 enters w_dot as
    -2 d. Early (delta_d = 0.39 at t = 5 s) the loop absorbs it: a relative equilibrium exists
    with w close to -2 d / k1 and psi at rest. Late (delta_d = eps1) |d| > delta_d |eta_r|: there
    is no equilibrium (the oscillator keeps turning) - what the runs show as the late
    degradation of free-body tracking (docs/analysis.md)."""
    system, info = resolve("paper-tracking-1", "motor", sets=(("plant", "model", 1), ("plant", "friction_map", 0)))
    early = O.operating_point(system, info, "turn:0.5@5")
    fx = O.icr_mismatch_effect(early)
    assert len(early.states["plant"]) == 6
    assert early.notes["found"] and fx["equilibrium_possible"]
    assert abs(fx["d"]) > 5e-3                              # ICR near the COM, not at x0 = -15 mm
    assert fx["w"] == pytest.approx(fx["w_ss_estimate"], rel=0.2)
    assert abs(fx["psi_dot"]) < 1e-6
    late = O.operating_point(system, info, "turn:0.5")
    fx_late = O.icr_mismatch_effect(late)
    assert not late.notes["found"] and not fx_late["equilibrium_possible"]
    assert fx_late["g_gain"] == pytest.approx(2.0 / 0.01 ** 2, rel=0.01)
    assert 5 < fx_late["t_crit"] < 40


# ---------------------------------------------------------------------------------------------
# the sampled-data model of the master

def _synthetic(order, h, k=300.0):
    """Controller u = -k x (feedthrough), deadbeat actuator (tau = 1 us), integrator plant."""
    ctrl = ct.nlsys(None, lambda t, x, u, p: [-k * u[0]], inputs=["x"], outputs=["u"], name="ctrl")
    act = ct.nlsys(lambda t, x, u, p: [(u[0] - x[0]) / 1e-6], lambda t, x, u, p: [x[0]], states=["a"],
                   inputs=["u"], outputs=["y"], name="act")
    plant = ct.nlsys(lambda t, x, u, p: [u[0]], lambda t, x, u, p: [x[0]], states=["x"], inputs=["f"],
                     outputs=["x"], name="plant")
    specs = {"ctrl": S.ComponentSpec("C", {"x": 0.0}, ("u",), {}, {"u": ("x",)}),
             "act": S.ComponentSpec("A", {"u": 0.0}, ("y",), {}), "plant": S.ComponentSpec("P", {"f": 0.0}, ("x",), {})}
    sysm = {"ctrl": ctrl, "act": act, "plant": plant}
    models = [S.Model(n, specs[n].model, {}, sysm[n], h, True, specs[n]) for n in order]
    conns = (("plant.x", "ctrl.x"), ("ctrl.u", "act.u"), ("act.y", "plant.f"))
    return O.OperatingPoint("syn", "syn", 0.0, models, conns,
                            {m.name: np.zeros(m.system.nstates) for m in models}).refresh()


@pytest.mark.parametrize("order, scheme, poly", [
    (("ctrl", "act", "plant"), "gauss_seidel", [1, -(1 - 0.3)]),            # no delay: z = 1 - k h
    (("ctrl", "plant", "act"), "gauss_seidel", [1, -1, 0.3]),               # act after plant: one tick
    (("ctrl", "act", "plant"), "jacobi", [1, -1, 0, 0.3]),                  # ctrl and act one tick each
])
def test_lifted_model_reproduces_the_master_ordering(order, scheme, poly):
    """Hand-derived discrete poles of controller -> fast actuator -> integrator at k h = 0.3.
    Gauss-Seidel with the actuator listed first: the plant steps with the actuator output at
    t_k + h (z = 1 - k h); listed after the plant, it arrives one tick later
    (z^2 - z + k h = 0); Jacobi, as the master runs it (read every output at t_k, then set every
    input, then step): the controller's output at t_k comes from x(t_{k-1}) and the actuator's
    from its input at t_{k-1}, the plant's output goes on undelayed: x_{k+1} = x_k - k h x_{k-2}
    (z^3 - z^2 + k h = 0)."""
    op = _synthetic(order, 1e-3)
    z = Sm.lift(op, None, scheme).poles()
    assert_allclose(np.sort_complex(z), np.sort_complex(np.roots(poly)), atol=1e-6)


@pytest.mark.parametrize("scheme, poly", [
    ("gauss_seidel", lambda g: [1, -(1 - 0.3 * g)]),
    ("jacobi", lambda g: [1, -1, 0, 0.3 * g]),
])
@pytest.mark.parametrize("g", [1.0, 0.5, 0.1])
def test_gain_on_a_connection_scales_the_loop_gain(scheme, poly, g):
    """`lift(gains=...)`: gain g on ctrl.u -> act.u is the loop gain k h scaled by g in the
    hand-derived poles of the test above (z = 1 - g k h; z^3 - z^2 + g k h)."""
    op = _synthetic(("ctrl", "act", "plant"), 1e-3)
    z = Sm.lift(op, None, scheme, gains={"ctrl.u": g}).poles()
    assert_allclose(np.sort_complex(z), np.sort_complex(np.roots(poly(g))), atol=1e-6)


def test_multirate_hyperperiod(resolve):
    """Dynamic level at its default rates (controllers 1 kHz / 5 kHz, plant 5 kHz): the map
    covers the 1 ms hyperperiod and the slow modes are those of continuous time."""
    system, info = resolve("paper-tracking-2", "dynamic")
    op = O.operating_point(system, info, "straight:0.2")
    res = Sm.check(op, Sm.rates_of(system))
    assert res.period == pytest.approx(1e-3)
    slow = res.poles[res.poles.abs_z > 0.99]
    assert_allclose(slow.s_d_real, slow.s_c_real, rtol=0.02)


def test_finding_b_dynamic_level_velocity_loop(resolve):
    """Finding (b): at the dynamic level with k3 = 10 (paper-tracking-2) the fastest velocity-loop
    pole is about k3 / lambda_min(M2), lambda_min(M2) close to I + m x0^2 = 0.0038 kg m^2;
    1 kHz is predicted unstable, 5 kHz stable with the margin."""
    system, info = resolve("paper-tracking-2", "dynamic")
    op = O.operating_point(system, info, "turn:0.5")
    lam = op.notes["lambda_min_M2"]
    assert lam == pytest.approx(0.0036 + 1.0 * 0.015 ** 2, rel=0.01)
    poles = Lp.pole_table(op)
    fastest = poles["wn"].max()
    assert fastest == pytest.approx(10.0 / lam, rel=0.15)
    assert not Sm.check(op, {m.name: 1000.0 for m in op.models}).stable
    assert Sm.check(op, {m.name: 5000.0 for m in op.models}).ok


def test_finding_a_eps2_boundary_layer(resolve):
    """Finding (a): with eps2 = 0.02 the boundary-layer gain rho^2 ||Y_d||^2 / eps2 (~2e4) puts
    velocity-loop poles near 1e4-1e5 rad/s: unstable sampled at 1 and 5 kHz; with eps2 = 2 the
    gain is 100 times smaller and 5 kHz is fine."""
    fast = {}
    for eps2 in (0.02, 2.0):
        system, info = resolve("paper-tracking-2", "dynamic", sets=(("dynamic", "eps2", eps2),))
        op = O.operating_point(system, info, "turn:0.5")
        fast[eps2] = Lp.pole_table(op)["wn"].max()
        assert op.notes["robust_gain"] == pytest.approx(4.0 * op.notes["Y_d_norm"] ** 2 / eps2, rel=0.05)
        for f in (1000.0, 5000.0):
            stable = Sm.check(op, {m.name: f for m in op.models}).stable
            assert stable == (eps2 == 2.0 and f == 5000.0), (eps2, f)
    assert fast[0.02] > 1e4 and fast[0.02] > 4 * fast[2.0]


@pytest.mark.parametrize("name", ["paper-tracking-2", "paper-regulation-2"])
def test_finding_c_motor_level_at_1khz(resolve, name):
    """Finding (c): at the motor level 1 kHz for all instances passes (no warning); 100 Hz does not."""
    system, info = resolve(name, "motor")
    assert Sm.predict_unstable(system, info) == []
    slow, info_slow = resolve(name, "motor", rates={i.name: 100.0 for i in system.instances})
    msgs = Sm.predict_unstable(slow, info_slow)
    assert msgs and all("UNSTABLE" in m for m in msgs)


def test_torque_loop_cancellation_margin(resolve):
    """(145) cancels the drive's 2 R_a i_a with positive current feedback: broken at the drive
    voltage, |1 + L| gets as small as ~1e-2 (gain margin well below 1 dB), i.e. a few per cent of
    error in R_a or in the voltage gain moves the current pole at -k4 into the right half plane."""
    system, info = resolve("paper-tracking-2", "motor")
    op = O.operating_point(system, info, "straight:0.2")
    res, _ = Lp.analyze_loops(op, loops=[l for l in Lp.level_loops(op.connections) if l.name == "torque"])
    m = res[0].margins["drive.u_L"]
    assert m["sm"] < 0.05 and 0 < m["gm_db"] < 1.0


# ---------------------------------------------------------------------------------------------
# CLI

def test_analyze_command_writes_report(tmp_path, ssmr_fmu_dir, capsys, monkeypatch):
    monkeypatch.setattr(importlib.import_module("orchestration.analysis.horizon"), "CACHE_DIR", tmp_path / "cache")
    # a 2 s run: the whole-horizon rate searches (common and per instance) take minutes over 40 s
    assert main(["--fmu-dir", str(ssmr_fmu_dir), "analyze", "paper-regulation-2", "--level", "kinematic",
                 "--at", "standstill", "--at", "straight:0.1", "--out-dir", str(tmp_path), "--no-build",
                 "--stop-time", "2", "--per-instance"]) == 0
    out = capsys.readouterr().out
    assert "pose" in out
    report = (tmp_path / "kinematic_report.md").read_text()
    assert "Over the whole horizon at the scenario's rates (the verdict `ssmr-cosim run` gives): **stable**" in report
    assert "verdict, whole horizon (gauss_seidel): stable" in out and "slowest rates stable over the whole horizon" in out
    assert [p.name.split("-")[0] for p in (tmp_path / "cache").glob("*.npz")] == ["tangent"]   # one trajectory
    for name in ("kinematic_report.md", "kinematic_margins.csv", "kinematic_poles.csv", "kinematic_rates.csv",
                 "kinematic_horizon.csv", "kinematic_horizon.png",
                 "kinematic_standstill_2_pose_bode.png", "kinematic_standstill_2_pose_nyquist.png",
                 "kinematic_standstill_2_poles.png"):
        assert (tmp_path / name).is_file(), name
    import pandas as pd
    margins = pd.read_csv(tmp_path / "kinematic_margins.csv")
    assert set(margins["loop"]) == {"pose"} and len(margins) == 4
    rates = pd.read_csv(tmp_path / "kinematic_rates.csv")      # the whole horizon's slowest rates, nothing else
    assert list(rates["instance"]) == ["(all, same rate)", "reference", "kinematic", "plant"], rates
    assert (rates["slowest_stable_hz"] > 0).all() and list(rates["rate_hz"].iloc[1:]) == [1000.0] * 3


# ---------------------------------------------------------------------------------------------
# the drive's continuous stand-in

def test_continuous_current_limit_holds_i_max():
    """The drive's continuous stand-in with the current-limited amplifier: a saturating voltage
    drives the current to i_max and holds it there within the 0.1 % boundary layer (I_LAYER),
    the wrapper's exact step clips it at i_max: the two agree to 0.1 % of i_max."""
    from modelmath import drive as drv
    drive = S.component_system("Drive", "drive")
    p = S.drive_params(drive.params)
    t = np.linspace(0.0, 5e-3, 201)
    u = np.tile(np.array([[12.0], [-12.0], [0.0], [0.0]]), (1, t.size))
    resp = ct.input_output_response(drive, t, u, [0.0, 0.0], solve_ivp_method="LSODA",
                                    solve_ivp_kwargs={"rtol": 1e-8, "atol": 1e-10})
    i = resp.states
    assert np.max(np.abs(i)) <= p.i_max * (1 + 1e-6)      # LSODA at rtol 1e-8
    assert np.abs(i[:, -1]).min() >= p.i_max * (1 - S.I_LAYER)
    exact = drv.clip(drv.current_step(0.0, 12.0, 0.0, 5e-3, p), p.i_max)     # the wrapper's step
    assert exact == p.i_max and abs(i[0, -1] - exact) <= S.I_LAYER * p.i_max


def test_run_warnings_check_the_whole_horizon_once_cached(resolve, tmp_path, monkeypatch):
    """`analysis.predict_unstable` (what `ssmr-cosim run` prints): without the computation
    (compute=False) and nothing cached it says how to get the run checked (a `note:`, not a
    warning); computed once (compute=True: a note of what it does, of the time it took, and the
    verdict), the next call reads the verdict from the cache. The kinematic level of
    paper-regulation-2 at its default 1 kHz is stable over the whole horizon: notes only."""
    from orchestration import analysis
    monkeypatch.setattr(importlib.import_module("orchestration.analysis.horizon"), "CACHE_DIR", tmp_path)
    system, info = resolve("paper-regulation-2", "kinematic")
    first = analysis.predict_unstable(system, info, compute=False)
    assert len(first) == 1 and first[0].startswith("note: ") and "ssmr-cosim analyze" in first[0]
    computed = analysis.predict_unstable(system, info, compute=True)
    assert all(m.startswith("note: ") for m in computed) and "whole horizon stable" in computed[-1]
    assert any("once for these parameters" in m for m in computed)
    assert len(list(tmp_path.glob("tangent-*.json"))) == 1
    assert analysis.predict_unstable(system, info, compute=False) == [computed[-1]]


# ---------------------------------------------------------------------------------------------
# the whole horizon (horizon.py)

@pytest.fixture(scope="module")
def horizon_cache(tmp_path_factory):
    return tmp_path_factory.mktemp("horizon")


def test_horizon_predicts_the_late_jacobi_divergence(resolve, horizon_cache):
    """paper-tracking-2 at the kinematic level with Jacobi coupling: the runs diverge to NaN at
    kinematic = 100 Hz (t = 23.5 s) and 125 Hz (30.4 s) and settle within the paper's bounds at
    200 Hz (docs/analysis.md 3.4). The whole-horizon verdict calls 100 Hz unstable before the run's
    NaN and 250 Hz stable (200 Hz grows 8.0 e-folds, over GROWTH_MAX = 7.5: the safe side)."""
    from orchestration.analysis import horizon as H
    system, info = resolve("paper-tracking-2", "kinematic")
    from dataclasses import replace
    system = replace(system, scheme="jacobi")
    slow = H.horizon_verdict(system, info, {"kinematic": 100.0}, cache_dir=horizon_cache)
    assert slow.predicted == "unstable" and 15.0 < slow.first_time < 23.5, slow.reason
    assert slow.kinds[0] == "growth" and slow.mode.startswith("growth from t = ")
    fast = H.horizon_verdict(system, info, {"kinematic": 250.0}, cache_dir=horizon_cache)
    assert fast.predicted == "stable" and math.isnan(fast.first_time), fast.reason


def test_each_coupling_co_simulates_its_own_start(resolve, horizon_cache, monkeypatch):
    """Gauss-Seidel and Jacobi share the whole-horizon points (the trajectory does not depend on the
    coupling); the co-simulated start must run the system asked about, not the one the points were
    first built for (the study's first rerun co-simulated every Jacobi start with Gauss-Seidel). The
    dynamic level (an actuation limit: its start is co-simulated), 2 s."""
    from dataclasses import replace
    from orchestration.analysis import horizon as H
    system, info = resolve("paper-tracking-2", "dynamic")
    system = replace(system, stop_time=2.0)
    seen = []
    class Recorded:                 # the co-simulated start, recorded instead of run
        def __init__(self, system, info, rates):
            seen.append((system.scheme, rates["kinematic"]))

        def result(self):
            return None

        def close(self):
            pass
    monkeypatch.setattr(H, "StartInBackground", Recorded)
    for scheme in ("gauss_seidel", "jacobi"):
        H.horizon_verdict(replace(system, scheme=scheme), info, {"kinematic": 125.0}, cache_dir=horizon_cache)
    assert seen == [("gauss_seidel", 125.0), ("jacobi", 125.0)]


def test_a_failed_rate_search_keeps_the_verdict(resolve, horizon_cache, monkeypatch):
    """When the slowest-rate search after an unstable verdict fails, `ssmr-cosim run`'s warning still gives
    the verdict and says why the rate is missing (it had fallen back to the quasi-steady points, losing it)."""
    from dataclasses import replace
    from orchestration.analysis import horizon_report as HR
    system, info = resolve("paper-tracking-2", "kinematic")
    system = replace(system, scheme="jacobi", instances=tuple(
        replace(i, step=0.01) if i.name == "kinematic" else i for i in system.instances))

    def broken(*args, **kwargs):
        raise RuntimeError("no such rate")
    monkeypatch.setattr(HR, "slowest_cached", broken)
    msgs = [m for m in HR.horizon_messages(system, info, cache_dir=horizon_cache) if not m.startswith("note: ")]
    assert len(msgs) == 1 and "predicted UNSTABLE over the whole run" in msgs[0], msgs
    assert "the slowest safe common rate was not found (RuntimeError: no such rate)" in msgs[0]


def test_horizon_verdict_is_read_back_from_the_cache(resolve, horizon_cache):
    """The same verdict from the book, in a fresh `HorizonPoints` (as a new process reads it)."""
    import time
    from orchestration.analysis import horizon as H
    from dataclasses import replace
    system, info = resolve("paper-tracking-2", "kinematic")
    system = replace(system, scheme="jacobi")
    first = H.horizon_verdict(system, info, {"kinematic": 100.0}, cache_dir=horizon_cache)
    H._MEMO.clear()
    t0 = time.perf_counter()
    again = H.horizon_verdict(system, info, {"kinematic": 100.0}, cache_dir=horizon_cache)
    print(f"cached verdict read in {time.perf_counter() - t0:.3f} s (computed in {first.seconds:.1f} s)")
    assert again.cached
    same = [{k: v for k, v in d.to_dict().items() if k not in ("cached", "seconds")} for d in (first, again)]
    assert json.dumps(same[0], sort_keys=True) == json.dumps(same[1], sort_keys=True)


def _stubbed_search(resolve, monkeypatch, name: str, growth_from: float, start_from: float):
    """`slowest_stable_rate` of `name` (paper-regulation-1, motor level) with its decisions stubbed: the growth
    passes from `growth_from` (growth GROWTH_MAX (growth_from / rate)^4), the co-simulated start from `start_from`;
    (result, [(rate, co_simulated), ...])."""
    from types import SimpleNamespace
    from orchestration.analysis import horizon as H
    from orchestration.analysis import horizon_rates as HRt
    system, info = resolve("paper-regulation-1", "motor")
    judged = []

    def fake_judge(hp, system, info, rates, co_simulate=True, stop_over=None):
        f = rates[name]
        judged.append((f, co_simulate))
        kinds = ["growth"] if f < growth_from else ["start"] if co_simulate and f < start_from else []
        return SimpleNamespace(stable=not kinds, kinds=kinds, growth=H.GROWTH_MAX * (growth_from / f) ** 4,
                               at_every_rate=False)
    monkeypatch.setattr(HRt, "judge", fake_judge)
    monkeypatch.setattr(HRt, "horizon_verdict", lambda *a, **k: None)
    return HRt.slowest_stable_rate(system, info, [name], cache_dir=None), judged


def test_slowest_rate_search_brackets_up_from_where_the_start_fails(resolve, monkeypatch):
    """The slowest-rate search, its decisions stubbed (growth stable from 300 Hz, the co-simulated start from
    700 Hz): the growth's boundary to 1 %, then the whole verdict bracketed upwards from it (doubling) and
    resolved to START_RTOL. No candidate above twice the start's boundary is judged (a bisection from 100 kHz down
    would co-simulate 16 s at the motor level at 100 kHz: minutes), and none is judged twice."""
    from orchestration.analysis import horizon_rates as HRt
    f, judged = _stubbed_search(resolve, monkeypatch, "motor", 300.0, 700.0)
    assert 700.0 <= f <= 700.0 * math.exp(HRt.START_RTOL) * 1.001, f
    growth_phase = [r for r, c in judged if not c]
    start_phase = [r for r, c in judged if c]
    assert min(r for r in growth_phase if r >= 300.0) <= 300.0 * math.exp(HRt.GROWTH_RTOL) * 1.001
    assert len(growth_phase) <= 5, growth_phase
    # one more than the search's: its answer rounded up to a rate the master runs beside the others' 1 kHz
    assert max(start_phase) <= 2 * 2 * 300.0 * 1.02 and len(start_phase) <= 7, start_phase
    assert len(set(judged)) == len(judged), judged
    assert f == float(f"{f:.2g}") or f == float(f"{f:.3g}"), f


def test_slowest_rate_search_stops_at_the_instances_own_stable_rate(resolve, monkeypatch):
    """Per instance, when the verdict at the instance's own rate is stable, the co-simulated phase never judges
    above it (the growth passes from 50 Hz, the start only at the own 1 kHz: the answer is 1 kHz, and no
    candidate above it; before, it doubled up to 97 kHz, each a 16 s co-simulation)."""
    f, judged = _stubbed_search(resolve, monkeypatch, "dynamic", 50.0, 1000.0)
    assert f == 1000.0 and max(r for r, _ in judged) == 1000.0, judged


def test_the_slowest_rate_is_co_simulated_once(resolve, monkeypatch, tmp_path):
    """The whole verdict the search judged at its answer is kept in the book, so the verdict `slowest_stable_rate`
    returns with it reads it back instead of co-simulating the start again (5 s at the dynamic level's 5 kHz)."""
    from orchestration.analysis import horizon as H
    from orchestration.analysis import horizon_rates as HRt
    system, info = resolve("paper-regulation-1", "motor")
    judged = []

    def fake_judge(hp, system, info, rates, co_simulate=True, stop_over=None):
        f = rates["motor"]
        judged.append((f, co_simulate))
        kinds = ["growth"] if f < 300.0 else ["start"] if co_simulate and f < 700.0 else []
        return H.HorizonVerdict("unstable" if kinds else "stable", "stub", math.nan, rates=dict(rates),
                                scheme=system.scheme, growth=H.GROWTH_MAX * (300.0 / f) ** 4, kinds=kinds)
    monkeypatch.setattr(HRt, "judge", fake_judge)
    monkeypatch.setattr(H, "judge", fake_judge)
    f = HRt.slowest_stable_rate(system, info, ["motor"], cache_dir=tmp_path)
    assert [c for r, c in judged if r == f] == [True], judged


@pytest.mark.parametrize("book", ["{garbage", "[1, 2]", '{"gauss_seidel|x": {"predicted": 1}, "slowest|y": {"rate": "fast"}}'])
def test_a_damaged_cache_is_computed_again(resolve, tmp_path, book):
    """A truncated points file and a book that is not one (bad JSON, not a mapping, entries of the wrong shape):
    the verdict is computed again, the same as from a clean cache, and the cache is whole again after it."""
    from orchestration.analysis import horizon as H
    system, info = resolve("paper-regulation-2", "kinematic")
    clean = H.horizon_verdict(system, info, cache_dir=tmp_path)
    for f in tmp_path.glob("tangent-*.npz"):
        f.write_bytes(f.read_bytes()[:100])
    for f in tmp_path.glob("tangent-*.json"):
        f.write_text(book)
    H.forget()
    again = H.horizon_verdict(system, info, cache_dir=tmp_path)
    assert not again.cached and (again.predicted, again.growth) == (clean.predicted, clean.growth)
    H.forget()
    assert H.horizon_verdict(system, info, cache_dir=tmp_path).cached


def test_one_instances_slowest_rate_is_one_the_master_runs(resolve, horizon_cache):
    """The kinematic controller's slowest safe rate beside the 1 kHz plant and reference (paper-tracking-2, its
    run at 80 Hz diverges at 29.4 s; `ssmr-cosim analyze` gives it per instance): stable there, unstable a little
    below, and a rate the master runs with its default tick budget (the search's 86.66 Hz would need 1.7e8 base
    ticks over 40 s beside 1 kHz; rounded up to 87 Hz, 3.5e6)."""
    from dataclasses import replace
    from orchestration.analysis import horizon as H
    from orchestration.analysis.horizon_rates import slowest_cached
    from orchestration.analysis.tangent import event_steps
    from orchestration.engine.master import DEFAULT_MAX_TICKS
    system, info = resolve("paper-tracking-2", "kinematic")
    slowed = replace(system, instances=tuple(replace(i, step=1.0 / 80.0) if i.name == "kinematic" else i
                                             for i in system.instances))
    rate = slowest_cached(slowed, info, ["kinematic"], cache_dir=horizon_cache)
    assert 80.0 < rate < 1000.0, rate
    assert H.horizon_verdict(slowed, info, {"kinematic": rate}, cache_dir=horizon_cache).stable
    assert not H.horizon_verdict(slowed, info, {"kinematic": 0.9 * rate}, cache_dir=horizon_cache).stable
    steps = [1.0 / rate if i.name == "kinematic" else i.step for i in slowed.instances]
    assert 40.0 / event_steps(steps, [i.name for i in slowed.instances]).h <= DEFAULT_MAX_TICKS


def test_the_book_follows_the_slowest_rate_searchs_source(tmp_path, monkeypatch):
    """The book keeps the slowest-rate search's answers beside the verdicts: an edit of horizon_rates.py (as of
    tangent.py, chatter.py, composition.py, horizon.py) files them under another book, not under the old answers."""
    from orchestration.analysis import horizon as H
    from orchestration.analysis import horizon_rates as HRt
    H._book_digest.cache_clear()
    before = H._book_digest()
    edited = tmp_path / "horizon_rates.py"
    edited.write_bytes(Path(HRt.__file__).read_bytes() + b"\n# edited\n")
    monkeypatch.setattr(HRt, "__file__", str(edited))
    H._book_digest.cache_clear()
    try:
        assert H._book_digest() != before
    finally:
        monkeypatch.undo()
        H._book_digest.cache_clear()
    assert H._book_digest() == before
