"""Linearized-loop analysis (orchestration.analysis) and the rate check (orchestration.check): systems,
linearization, loops, the frozen-point sampled check, the whole-horizon verdict, its book and its searches.

Everything here runs python-control on the modelmath functions; the FMUs are only used by
`build_system` to resolve the scenarios (the session fixture `ssmr_fmu_dir`). The checks
against FMU co-simulations are in tests/test_analysis_fmu.py.
"""
from __future__ import annotations

import importlib
import json
import math
import sys
from dataclasses import replace
from pathlib import Path

import control as ct
import numpy as np
import pytest
from numpy.testing import assert_allclose

from modelmath import blocks
from modelmath import dynamics as dyn
from orchestration.analysis import frozen as F
from orchestration.analysis import loops as Lp
from orchestration.analysis import operating as O
from orchestration.analysis import systems as S
from orchestration.check import Case, Level, Mode, Status, messages, rules, slowest_rate, verdict
from orchestration.check import book as Bk
from orchestration.check.case import record
from orchestration.check.linearization import Linear, Part, linearize_block
from orchestration.cli import main
from orchestration.scenarios import build_system, load_scenario

COMPONENTS = Path(__file__).resolve().parents[1] / "components"
WRAPPERS = {"Plant": "ssmr_plant", "KinematicPlant": "ssmr_kinematic_plant", "Drive": "ssmr_drive",
            "Reference": "ssmr_reference", "KinematicController": "ssmr_kinematic_controller",
            "DynamicController": "ssmr_dynamic_controller", "MotorController": "ssmr_motor_controller"}


def _case(system, info) -> Case:
    """The rate check's `Case` of `build_system`'s system and info."""
    return Case.of(system, info["models"], info["paper"], info["scenario"], info["level"])


def _with(case: Case, **changes) -> Case:
    """`case` with fields of its system replaced."""
    return replace(case, system=replace(case.system, **changes))


@pytest.fixture(scope="module")
def resolve(ssmr_fmu_dir):
    """get(name, level, sets, rates) -> the `Case` of the scenario resolved by `build_system`."""
    cache = {}

    def get(name, level, sets=(), rates=None):
        key = (name, level, tuple(sets), tuple(sorted((rates or {}).items())))
        if key not in cache:
            cache[key] = _case(*build_system(load_scenario(name), level=level, sets=list(sets), rates=rates,
                                             fmu_dir=ssmr_fmu_dir))
        return cache[key]
    return get


def _nonlinear_loop(op, **breaks):
    """The nonlinear closed loop of the point's instances (each `systems.component_system`, the continuous law)
    interconnected along its connections by `systems.closed_loop` (`breaks`: its open_at / inject_at), and the
    values of its inputs: the FMU start values for the unconnected inputs, 0 for the break and injection inputs."""
    comps = [S.component_system(m.model, m.name, m.params, limits=m.limits) for m in op.models]
    loop = S.closed_loop(comps, op.connections, **breaks)
    starts = {S.label(f"{m.name}.{i}"): v for m in op.models for i, v in S.interface(m.model).input_starts.items()}
    return loop, np.array([starts.get(label, 0.0) for label in loop.input_labels], float)


def _linearized(sys_, x, u, t=0.0, central=True) -> ct.StateSpace:
    """A python-control system linearized at (t, x, u) over all its inputs and outputs by the one linearizer
    (`linearize_block`: central differences, or forward ones with the same step)."""
    A, B, C, D = linearize_block(lambda t, x, u: sys_.dynamics(t, np.asarray(x), np.asarray(u)),
                                 lambda t, x, u: sys_.output(t, np.asarray(x), np.asarray(u)), t, x, u,
                                 range(sys_.ninputs), range(sys_.noutputs), central=central)
    return ct.ss(A, B, C, D, inputs=list(sys_.input_labels), outputs=list(sys_.output_labels),
                 states=list(sys_.state_labels))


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
    spec = S.interface(model)
    assert {v.name: v.start for v in table if v.causality == "input"} == dict(spec.input_starts)
    assert tuple(v.name for v in table if v.causality == "output") == spec.output_names
    assert {v.name: v.start for v in table if v.causality == "parameter"} == dict(spec.parameter_starts)
    assert {v.name: tuple(v.depends) for v in table if v.causality == "output" and v.depends} == dict(spec.depends)
    sys_ = S.component_system(model, "x")
    assert list(sys_.input_labels) == list(spec.input_starts)
    assert list(sys_.output_labels) == list(spec.output_names)
    assert set(sys_.params) == set(spec.parameter_starts)


def test_unknown_parameter_is_rejected():
    with pytest.raises(ValueError, match="unknown parameter"):
        S.component_system("Plant", "plant", {"mass": 1.0})


# ---------------------------------------------------------------------------------------------
# linearization

@pytest.mark.parametrize("model", [0, 1])
@pytest.mark.parametrize("state", [(0.2, 0.3, 0.4), (0.05, -0.8, 0.0), (0.0, 0.0, 0.0)])
def test_linearize_matches_analytic_velocity_jacobian(model, state):
    """Central differences (`linearize_block`'s default) match modelmath's analytic Jacobians to 1e-6
    relative; forward differences (the same 1e-6 step at these |x| < 1) to 2e-3 relative: k_s = 1000 s/m
    makes the smooth sign's curvature k_s^2 large near zero slip, where a forward step of 1e-6 m/s errs
    by ~k_s * 1e-6 relative."""
    v, w, vy = state
    p = record("Plant", {"model": model, "friction_map": 0})
    sys_ = S.component_system("Plant", "plant", {"model": model, "friction_map": 0})
    x = np.array([0.1, 0.2, 0.3, v, w]) if model == 0 else np.array([0.1, 0.2, 0.3, v, vy * 0.01 + 0.015 * w, w])
    u = np.array([0.01, 0.02])
    lin = _linearized(sys_, x, u)
    fwd = _linearized(sys_, x, u, central=False)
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
    op = O.operating_point(resolve("paper-tracking-2", "motor"), "turn:0.5")
    ch = ("motor.u_L", "drive.u_L")
    lti = O.linear_closed_loop(op, open_at=[ch])
    nl, u = _nonlinear_loop(op, open_at=[ch])
    lin = _linearized(nl, op.x, u, op.t)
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
    op = O.operating_point(resolve("paper-tracking-2", "motor", sets=(("plant", "friction_map", 0),)), "turn:0.5")
    ch = ("dynamic.tau_d_L", "motor.tau_d_L")
    nl, u0 = _nonlinear_loop(op, inject_at=[ch])
    lti = O.linear_closed_loop(op, inject_at=[ch])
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
    dU = np.zeros((lti.ninputs, timepts.size))      # by label: the linear loop has a pad input of its own
    dU[list(lti.input_labels).index("d:motor:tau_d_L")] = step
    lin = ct.forced_response(lti, timepts, dU)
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
    op = O.operating_point(resolve("paper-tracking-2", "motor"), "straight:0.2")
    n = op.notes
    assert n["found"] and n["residual"] < 1e-9
    assert n["psi"] == pytest.approx(-math.pi / 2, abs=1e-3)
    assert n["z2"] == pytest.approx(-n["delta_d"], rel=0.05)
    assert n["w"] == pytest.approx(0.0, abs=1e-9)
    assert n["v_x"] == pytest.approx(0.2, rel=1e-3)


def test_steady_turn_constrained_obeys_the_constraint(resolve):
    """Constrained plant: the steady turn is a relative equilibrium with v_y + x0 omega = 0 and
    w = 0; every closed-loop pole is stable."""
    op = O.operating_point(resolve("paper-tracking-1", "motor", sets=(("plant", "friction_map", 0),)), "turn:0.5")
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
    case = resolve("paper-tracking-1", "motor", sets=(("plant", "model", 1), ("plant", "friction_map", 0)))
    early = O.operating_point(case, "turn:0.5@5")
    fx = O.icr_mismatch_effect(early)
    assert len(early.states["plant"]) == 6
    assert early.notes["found"] and fx["equilibrium_possible"]
    assert abs(fx["d"]) > 5e-3                              # ICR near the COM, not at x0 = -15 mm
    assert fx["w"] == pytest.approx(fx["w_ss_estimate"], rel=0.2)
    assert abs(fx["psi_dot"]) < 1e-6
    late = O.operating_point(case, "turn:0.5")
    fx_late = O.icr_mismatch_effect(late)
    assert not late.notes["found"] and not fx_late["equilibrium_possible"]
    assert fx_late["g_gain"] == pytest.approx(2.0 / 0.01 ** 2, rel=0.01)
    assert 5 < fx_late["t_crit"] < 40


# ---------------------------------------------------------------------------------------------
# the sampled-data model of the master

def _synthetic(order, h, k=300.0, scheme="gauss_seidel"):
    """Controller u = -k x (feedthrough), deadbeat actuator (tau = 1 us), integrator plant, listed in `order`, each
    stepping every h: the master's hyperperiod map (`frozen.lift_parts`) of their linearizations held over h."""
    parts = {"ctrl": Part("ctrl", "C", 0, (0,), (0,), frozenset({"x"}), ("x",), ("u",)),
             "act": Part("act", "A", 1, (0,), (0,), frozenset(), ("u",), ("y",)),
             "plant": Part("plant", "P", 1, (0,), (0,), frozenset(), ("f",), ("x",))}
    one, zero = np.ones((1, 1, 1)), np.zeros((1, 1, 1))
    lin = {"ctrl": Linear(np.zeros((1, 0, 0)), np.zeros((1, 0, 1)), np.zeros((1, 1, 0)), -k * one),
           "act": Linear(-1e6 * one, 1e6 * one, one, zero), "plant": Linear(zero, one, one, zero)}
    pairs = [("plant.x", "ctrl.x"), ("ctrl.u", "act.u"), ("act.y", "plant.f")]
    return F.lift_parts([parts[n] for n in order], pairs, {n: lin[n].zoh(h) for n in order}, [1, 1, 1], h, scheme)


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
    z = _synthetic(order, 1e-3, scheme=scheme).poles()
    assert_allclose(np.sort_complex(z), np.sort_complex(np.roots(poly)), atol=1e-6)


@pytest.mark.parametrize("scheme, poly", [
    ("gauss_seidel", lambda g: [1, -(1 - 0.3 * g)]),
    ("jacobi", lambda g: [1, -1, 0, 0.3 * g]),
])
@pytest.mark.parametrize("g", [1.0, 0.5, 0.1])
def test_gain_on_a_connection_scales_the_loop_gain(scheme, poly, g):
    """A gain g on ctrl.u -> act.u (here: the controller's gain k scaled by g) is the loop gain k h scaled by g in
    the hand-derived poles of the test above (z = 1 - g k h; z^3 - z^2 + g k h)."""
    z = _synthetic(("ctrl", "act", "plant"), 1e-3, k=300.0 * g, scheme=scheme).poles()
    assert_allclose(np.sort_complex(z), np.sort_complex(np.roots(poly(g))), atol=1e-6)


def test_multirate_hyperperiod(resolve):
    """Dynamic level at its default rates (controllers 1 kHz / 5 kHz, plant 5 kHz): the map
    covers the 1 ms hyperperiod and the slow modes are those of continuous time."""
    case = resolve("paper-tracking-2", "dynamic")
    op = O.operating_point(case, "straight:0.2")
    res = F.check(op, case.rates)
    assert res.period == pytest.approx(1e-3)
    slow = res.poles[res.poles.abs_z > 0.99]
    assert_allclose(slow.s_d_real, slow.s_c_real, rtol=0.02)


def test_finding_b_dynamic_level_velocity_loop(resolve):
    """Finding (b): at the dynamic level with k3 = 10 (paper-tracking-2) the fastest velocity-loop
    pole is about k3 / lambda_min(M2), lambda_min(M2) close to I + m x0^2 = 0.0038 kg m^2;
    1 kHz is predicted unstable, 5 kHz stable with the margin."""
    op = O.operating_point(resolve("paper-tracking-2", "dynamic"), "turn:0.5")
    lam = op.notes["lambda_min_M2"]
    assert lam == pytest.approx(0.0036 + 1.0 * 0.015 ** 2, rel=0.01)
    poles = Lp.pole_table(op)
    fastest = poles["wn"].max()
    assert fastest == pytest.approx(10.0 / lam, rel=0.15)
    assert not F.check(op, {m.name: 1000.0 for m in op.models}).stable
    assert F.check(op, {m.name: 5000.0 for m in op.models}).ok


def test_finding_a_eps2_boundary_layer(resolve):
    """Finding (a): with eps2 = 0.02 the boundary-layer gain rho^2 ||Y_d||^2 / eps2 (~2e4) puts
    velocity-loop poles near 1e4-1e5 rad/s: unstable sampled at 1 and 5 kHz; with eps2 = 2 the
    gain is 100 times smaller and 5 kHz is fine."""
    fast = {}
    for eps2 in (0.02, 2.0):
        op = O.operating_point(resolve("paper-tracking-2", "dynamic", sets=(("dynamic", "eps2", eps2),)), "turn:0.5")
        fast[eps2] = Lp.pole_table(op)["wn"].max()
        assert op.notes["robust_gain"] == pytest.approx(4.0 * op.notes["Y_d_norm"] ** 2 / eps2, rel=0.05)
        for f in (1000.0, 5000.0):
            stable = F.check(op, {m.name: f for m in op.models}).stable
            assert stable == (eps2 == 2.0 and f == 5000.0), (eps2, f)
    assert fast[0.02] > 1e4 and fast[0.02] > 4 * fast[2.0]


@pytest.mark.parametrize("name", ["paper-tracking-2", "paper-regulation-2"])
def test_finding_c_motor_level_at_1khz(resolve, name):
    """Finding (c): at the motor level 1 kHz for all instances passes the frozen-point check at every quasi-steady
    point (`frozen.default_points`, the rate margin included); at 100 Hz some point fails, and each one that fails
    is unstable (not only short of the margin)."""
    def failing(case):
        ops = F.default_points(case)
        assert ops
        return [r for r in (F.check(op, case.rates, case.scheme) for op in ops) if not r.ok]
    case = resolve(name, "motor")
    assert failing(case) == []
    bad = failing(resolve(name, "motor", rates={n: 100.0 for n in case.instances}))
    assert bad and all(not r.stable for r in bad)


def test_torque_loop_cancellation_margin(resolve):
    """(145) cancels the drive's 2 R_a i_a with positive current feedback: broken at the drive
    voltage, |1 + L| gets as small as ~1e-2 (gain margin well below 1 dB), i.e. a few per cent of
    error in R_a or in the voltage gain moves the current pole at -k4 into the right half plane."""
    op = O.operating_point(resolve("paper-tracking-2", "motor"), "straight:0.2")
    res, _ = Lp.analyze_loops(op, loops=[l for l in Lp.level_loops(op.connections) if l.name == "torque"])
    m = res[0].margins["drive.u_L"]
    assert m["sm"] < 0.05 and 0 < m["gm_db"] < 1.0


# ---------------------------------------------------------------------------------------------
# CLI

def test_analyze_command_writes_report(tmp_path, ssmr_fmu_dir, capsys, monkeypatch):
    monkeypatch.setenv("SSMR_COSIM_CACHE_DIR", str(tmp_path / "cache"))
    # a 2 s run: the whole-horizon rate searches (common and per instance) take minutes over 40 s
    assert main(["--fmu-dir", str(ssmr_fmu_dir), "analyze", "paper-regulation-2", "--level", "kinematic",
                 "--at", "standstill", "--at", "straight:0.1", "--out-dir", str(tmp_path), "--no-build",
                 "--stop-time", "2", "--per-instance"]) == 0
    out = capsys.readouterr().out
    assert "pose" in out
    report = (tmp_path / "kinematic_report.md").read_text()
    assert "Over the whole horizon at the scenario's rates (the verdict `ssmr-cosim run` gives): **stable**" in report
    assert "verdict, whole horizon (gauss_seidel): stable" in out and "slowest rates stable over the whole horizon" in out
    assert [p.name.split("-")[0] for p in (tmp_path / "cache" / "check").glob("*.npz")] == ["points"]  # one trajectory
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
    p = record("Drive", drive.params)
    t = np.linspace(0.0, 5e-3, 201)
    u = np.tile(np.array([[12.0], [-12.0], [0.0], [0.0]]), (1, t.size))
    resp = ct.input_output_response(drive, t, u, [0.0, 0.0], solve_ivp_method="LSODA",
                                    solve_ivp_kwargs={"rtol": 1e-8, "atol": 1e-10})
    i = resp.states
    assert np.max(np.abs(i)) <= p.i_max * (1 + 1e-6)      # LSODA at rtol 1e-8
    assert np.abs(i[:, -1]).min() >= p.i_max * (1 - blocks.I_LAYER)
    exact = drv.clip(drv.current_step(0.0, 12.0, 0.0, 5e-3, p), p.i_max)     # the wrapper's step
    assert exact == p.i_max and abs(i[0, -1] - exact) <= blocks.I_LAYER * p.i_max


def test_run_warnings_check_the_whole_horizon_once_cached(resolve, tmp_path, monkeypatch):
    """`orchestration.check.messages` (what `ssmr-cosim run` prints): without the computation (Mode.CACHED)
    and nothing cached it says how to get the run checked (a note, not a warning); computed once (Mode.ON: a
    note of what it does, of the time it took, and the verdict), the next call reads the verdict from the cache
    in the user cache folder. The kinematic level of paper-regulation-2 at its default 1 kHz is stable over the
    whole horizon: notes only."""
    monkeypatch.setenv("SSMR_COSIM_CACHE_DIR", str(tmp_path))
    case = resolve("paper-regulation-2", "kinematic")
    first = list(messages(case, Mode.CACHED))
    assert len(first) == 1 and first[0].level is Level.NOTE and "ssmr-cosim analyze" in first[0].text
    computed = list(messages(case, Mode.ON))
    assert all(m.level is Level.NOTE for m in computed) and "whole horizon stable" in computed[-1].text
    assert any("once for these parameters" in m.text for m in computed)
    assert len(list((tmp_path / "check").glob("verdicts-*.json"))) == 1
    again = list(messages(case, Mode.CACHED))
    assert [(m.level, m.text) for m in again] == [(computed[-1].level, computed[-1].text)]
    assert again[0].verdict.cached


# ---------------------------------------------------------------------------------------------
# the whole horizon (orchestration.check)

@pytest.fixture(scope="module")
def horizon_cache(tmp_path_factory):
    return tmp_path_factory.mktemp("horizon")


def test_horizon_predicts_the_late_jacobi_divergence(resolve, horizon_cache):
    """paper-tracking-2 at the kinematic level with Jacobi coupling: the runs diverge to NaN at
    kinematic = 100 Hz (t = 23.5 s) and 125 Hz (30.4 s) and settle within the paper's bounds at
    200 Hz (docs/validation.md). The whole-horizon verdict calls 100 Hz unstable before the run's
    NaN and 250 Hz stable (200 Hz grows 8.0 e-folds, over the rule growth.max = 7.5: the safe side)."""
    case = _with(resolve("paper-tracking-2", "kinematic"), scheme="jacobi")
    slow = verdict(case, {"kinematic": 100.0}, cache=horizon_cache)
    assert slow.status is Status.UNSTABLE and 15.0 < slow.first_time < 23.5, slow.message
    assert slow.kinds[0] == "growth" and slow.mode.startswith("growth from t = ")
    fast = verdict(case, {"kinematic": 250.0}, cache=horizon_cache)
    assert fast.status is Status.STABLE and math.isnan(fast.first_time), fast.message


def test_each_coupling_co_simulates_its_own_start(resolve, horizon_cache, monkeypatch):
    """Gauss-Seidel and Jacobi share the whole-horizon points (the trajectory does not depend on the
    coupling); the co-simulated start must run the case asked about, not the one the points were
    first built for (the study's first rerun co-simulated every Jacobi start with Gauss-Seidel). The
    dynamic level (an actuation limit: its start is co-simulated), 2 s."""
    from orchestration.check import start as St
    case = _with(resolve("paper-tracking-2", "dynamic"), stop_time=2.0)
    seen = []

    class Recorded:                 # the co-simulated start, recorded instead of run
        def __init__(self, case, rates, window=None):
            seen.append((case.scheme, rates["kinematic"]))

        def result(self):
            return None

        def close(self):
            pass
    monkeypatch.setattr(St, "StartInBackground", Recorded)
    for scheme in ("gauss_seidel", "jacobi"):
        verdict(_with(case, scheme=scheme), {"kinematic": 125.0}, cache=horizon_cache)
    assert seen == [("gauss_seidel", 125.0), ("jacobi", 125.0)]


def test_a_failed_rate_search_keeps_the_verdict(resolve, horizon_cache, monkeypatch):
    """When the slowest-rate search after an unstable verdict fails, `ssmr-cosim run`'s warning still gives
    the verdict and says why the rate is missing (it had fallen back to the quasi-steady points, losing it)."""
    from orchestration.check import search
    case = resolve("paper-tracking-2", "kinematic")
    case = _with(case, scheme="jacobi", instances=tuple(
        replace(i, step=0.01) if i.name == "kinematic" else i for i in case.system.instances))

    def broken(*args, **kwargs):
        raise RuntimeError("no such rate")
    monkeypatch.setattr(search, "slowest_rate", broken)
    msgs = [m.text for m in messages(case, cache=horizon_cache) if m.level is not Level.NOTE]
    assert len(msgs) == 1 and "predicted UNSTABLE over the whole run" in msgs[0], msgs
    assert "the slowest safe common rate was not found (RuntimeError: no such rate)" in msgs[0]


def test_horizon_verdict_is_read_back_from_the_cache(resolve, horizon_cache):
    """The same verdict from the book, with the book dropped from the process (`book.forget`: as a new process
    reads it)."""
    import time
    case = _with(resolve("paper-tracking-2", "kinematic"), scheme="jacobi")
    first = verdict(case, {"kinematic": 100.0}, cache=horizon_cache)
    Bk.forget()
    t0 = time.perf_counter()
    again = verdict(case, {"kinematic": 100.0}, cache=horizon_cache)
    print(f"cached verdict read in {time.perf_counter() - t0:.3f} s (computed in {first.seconds:.1f} s)")
    assert again.cached
    same = [{k: v for k, v in d.to_dict().items() if k not in ("cached", "seconds")} for d in (first, again)]
    assert json.dumps(same[0], sort_keys=True) == json.dumps(same[1], sort_keys=True)


def _stub_verdict(case, rates, f: float, growth_from: float, start_from: float | None):
    """A `Verdict` at `rates` whose growth passes from `growth_from` (growth growth.max (growth_from / f)^4) and,
    when the start is co-simulated (`start_from` not None), whose start passes from `start_from`."""
    from orchestration.check import decide
    from orchestration.check.decision import Verdict
    from orchestration.check.findings import Finding
    found = [Finding("growth", f < growth_from, 1.0 if f < growth_from else math.nan, "stub growth")]
    if start_from is not None and f >= growth_from:
        found.append(Finding("start", f < start_from, 0.0 if f < start_from else math.nan, "stub start"))
    status, first, message = decide(found)
    return Verdict(status, tuple(found), message, dict(rates), case.scheme, first,
                   rules.get("growth.max") * (growth_from / f) ** 4)


def _stubbed_search(resolve, monkeypatch, name: str, growth_from: float, start_from: float):
    """`slowest_rate` of `name` (paper-regulation-1, motor level) with its decisions stubbed: the growth
    passes from `growth_from` (growth growth.max (growth_from / rate)^4), the co-simulated start from `start_from`;
    (result, [(rate, co_simulated), ...])."""
    from orchestration.check import search
    case = resolve("paper-regulation-1", "motor")
    judged = []

    def fake_judge(book, case, rates, cosimulate=True, stop_over=None):
        f = rates[name]
        judged.append((f, cosimulate))
        return _stub_verdict(case, rates, f, growth_from, start_from if cosimulate else None)
    monkeypatch.setattr(search, "judge", fake_judge)
    monkeypatch.setattr(search, "verdict", lambda *a, **k: None)
    return search.slowest_rate(case, [name], cache=None), judged


def test_slowest_rate_search_brackets_up_from_where_the_start_fails(resolve, monkeypatch):
    """The slowest-rate search, its decisions stubbed (growth stable from 300 Hz, the co-simulated start from
    700 Hz): the growth's boundary to 1 %, then the whole verdict bracketed upwards from it (doubling) and
    resolved to the rule search.start_rtol. No candidate above twice the start's boundary is judged (the second
    phase once bisected from 100 kHz down: a 100 kHz candidate co-simulated 16 s at the motor level took minutes),
    and none is judged twice."""
    f, judged = _stubbed_search(resolve, monkeypatch, "motor", 300.0, 700.0)
    assert 700.0 <= f <= 700.0 * math.exp(rules.get("search.start_rtol")) * 1.001, f
    growth_phase = [r for r, c in judged if not c]
    start_phase = [r for r, c in judged if c]
    assert min(r for r in growth_phase if r >= 300.0) <= 300.0 * math.exp(rules.get("search.growth_rtol")) * 1.001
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
    """The whole verdict the search judged at its answer is kept in the book, so the verdict `slowest_rate`
    leaves with it reads it back instead of co-simulating the start again (5 s at the dynamic level's 5 kHz)."""
    from orchestration.check import decision, search
    case = resolve("paper-regulation-1", "motor")
    judged = []

    def fake_judge(book, case, rates, cosimulate=True, stop_over=None):
        f = rates["motor"]
        judged.append((f, cosimulate))
        return _stub_verdict(case, rates, f, 300.0, 700.0 if cosimulate else None)
    monkeypatch.setattr(search, "judge", fake_judge)
    monkeypatch.setattr(decision, "judge", fake_judge)
    f = slowest_rate(case, ["motor"], cache=tmp_path)
    assert [c for r, c in judged if r == f] == [True], judged


@pytest.mark.parametrize("book", ["{garbage", "[1, 2]", '{"gauss_seidel|x": {"predicted": 1}, "slowest|y": {"rate": "fast"}}'])
def test_a_damaged_cache_is_computed_again(resolve, tmp_path, book):
    """A truncated points file and a book that is not one (bad JSON, not a mapping, entries of the wrong shape):
    the verdict is computed again, the same as from a clean cache, and the cache is whole again after it."""
    case = resolve("paper-regulation-2", "kinematic")
    clean = verdict(case, cache=tmp_path)
    points, books = list(tmp_path.glob("points-*.npz")), list(tmp_path.glob("verdicts-*.json"))
    assert len(points) == len(books) == 1
    points[0].write_bytes(points[0].read_bytes()[:100])
    books[0].write_text(book)
    Bk.forget()
    again = verdict(case, cache=tmp_path)
    assert not again.cached and (again.status, again.growth) == (clean.status, clean.growth)
    Bk.forget()
    assert verdict(case, cache=tmp_path).cached
    with np.load(points[0]) as data:
        assert data.files


def test_one_instances_slowest_rate_is_one_the_master_runs(resolve, horizon_cache):
    """The kinematic controller's slowest safe rate beside the 1 kHz plant and reference (paper-tracking-2, its
    run at 80 Hz diverges at 29.4 s; `ssmr-cosim analyze` gives it per instance): stable there, unstable a little
    below, and a rate the master runs with its default tick budget (the search's 86.66 Hz would need 1.7e8 base
    ticks over 40 s beside 1 kHz; rounded up to 87 Hz, 3.5e6)."""
    from orchestration.engine.master import DEFAULT_MAX_TICKS
    from orchestration.engine.ticks import base_tick
    case = resolve("paper-tracking-2", "kinematic")
    slowed = _with(case, instances=tuple(replace(i, step=1.0 / 80.0) if i.name == "kinematic" else i
                                         for i in case.system.instances))
    rate = slowest_rate(slowed, ["kinematic"], cache=horizon_cache)
    assert 80.0 < rate < 1000.0, rate
    assert verdict(slowed, {"kinematic": rate}, cache=horizon_cache).stable
    assert not verdict(slowed, {"kinematic": 0.9 * rate}, cache=horizon_cache).stable
    steps = [1.0 / rate if i.name == "kinematic" else i.step for i in slowed.system.instances]
    assert 40.0 / base_tick(steps, names=list(slowed.instances)).h <= DEFAULT_MAX_TICKS


@pytest.mark.parametrize("root, edited", [("orchestration", "check/search.py"), ("modelmath", "blocks.py")])
def test_the_book_follows_the_slowest_rate_searchs_source(tmp_path, monkeypatch, root, edited):
    """The book keeps the slowest-rate search's answers beside the verdicts: an edit of check/search.py (as of
    any source of `book.SOURCES`: the check, the engine, the model math, the wrappers) files
    them under another book, not under the old answers. A copy of the sources, unedited, digests the same (the
    digest names each file relative to its root); edited, another."""
    import shutil
    Bk.sources_digest.cache_clear()
    before = Bk.sources_digest()
    roots = Bk._roots()
    copies = {name: tmp_path / name for name in roots}
    for name, pattern in Bk.SOURCES:
        for f in roots[name].glob(pattern):
            dest = copies[name] / f.relative_to(roots[name])
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(f, dest)
    monkeypatch.setattr(Bk, "_roots", lambda: copies)
    try:
        Bk.sources_digest.cache_clear()
        assert Bk.sources_digest() == before
        target = copies[root] / edited
        target.write_bytes(target.read_bytes() + b"\n# edited\n")
        Bk.sources_digest.cache_clear()
        assert Bk.sources_digest() != before
    finally:
        monkeypatch.undo()
        Bk.sources_digest.cache_clear()
    assert Bk.sources_digest() == before
