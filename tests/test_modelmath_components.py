"""Drive, motor law, reference and integrators against analytic solutions and second methods."""
from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp

from modelmath import drive, integrate, motor_law, reference
from modelmath.params import DriveParams

RNG = np.random.default_rng(59)


def test_drive_exact_step_matches_ode_solution():
    """(59): the exact current step equals a tight ODE solution of di/dt from current_rate."""
    p = DriveParams(i_max=1e9)
    for _ in range(20):
        i0, u, w, h = RNG.uniform(-1, 1), RNG.uniform(-12, 12), RNG.uniform(-50, 50), RNG.uniform(1e-6, 1e-3)
        sol = solve_ivp(lambda t, i: [drive.current_rate(i[0], u, w, p)], (0, h), [i0], method="Radau",
                        rtol=1e-12, atol=1e-14)
        assert drive.current_step(i0, u, w, h, p) == pytest.approx(sol.y[0, -1], rel=1e-8, abs=1e-12)


def test_drive_steady_state_and_free_running_speed():
    """(58)-(59): steady current (u - 2 k_e n omega)/(2 R_a) and its torque; zero current at the
    free-running speed u / (2 k_e n); the current limit caps the torque at 2 k_i n i_max."""
    p = DriveParams()
    u, w = 6.0, 3.0
    i_ss = drive.steady_current(u, w, p)
    assert drive.current_rate(i_ss, u, w, p) == pytest.approx(0.0, abs=1e-12)
    assert drive.current_step(0.0, u, w, 1.0, p) == pytest.approx(i_ss, rel=1e-12)
    assert drive.torque(i_ss, p) == pytest.approx(2 * p.k_i * p.n * (u - 2 * p.k_e * p.n * w) / (2 * p.R_a))
    w_free = drive.free_running_speed(u, p)
    assert drive.steady_current(u, w_free, p) == pytest.approx(0.0, abs=1e-15)
    assert drive.current_step(0.0, 12.0, 0.0, 1.0, p) == p.i_max          # stall current 1.54 A is limited
    assert drive.torque(p.i_max, p) == pytest.approx(p.tau_max) and p.tau_max == pytest.approx(0.24624)


@pytest.mark.parametrize("h", [1e-5, 1e-4, 1e-3, 5e-3])
def test_zoh_motor_law_delivers_the_torque_increment_of_144(h):
    """With u held over h, the drive's torque change equals h (tau_d_dot + k4 tau~ + B^T u~)
    exactly (no limits), the continuous-time requirement (144) sampled at the step ends."""
    p = DriveParams(i_max=1e9, u_max=1e9)
    gain = motor_law.zoh_gain(h, p)
    for _ in range(10):
        i0, w = RNG.uniform(-0.5, 0.5, 2), RNG.uniform(-20, 20, 2)
        tdd, tt, cpl = RNG.uniform(-1, 1, 2), RNG.uniform(-0.1, 0.1, 2), RNG.uniform(-1, 1, 2)
        k4 = 2.0
        u = motor_law.voltage_law(tdd, tt, cpl, i0, w, p, k4, gain)
        for s in range(2):
            i1 = drive.current_step(i0[s], u[s], w[s], h, p)
            d_tau = drive.torque(i1, p) - drive.torque(i0[s], p)
            assert d_tau == pytest.approx(h * (tdd[s] + k4 * tt[s] + cpl[s]), rel=1e-9, abs=1e-15)


def test_zoh_gain_tends_to_L_a():
    p = DriveParams()
    assert motor_law.zoh_gain(1e-9, p) == pytest.approx(p.L_a, rel=1e-5)
    assert motor_law.zoh_gain(1e-3, p) > 10 * p.L_a      # at 1 ms (145) as written would be 18x too weak


@pytest.mark.parametrize("kind", [1, 2])
def test_reference_derivatives_and_model_64(kind):
    """Analytic path derivatives against central differences; theta_r from (64) reproduces the
    path: integrating S(q_r) eta_r of (62) with the computed eta_r returns X_r, Y_r."""
    eps = 1e-5
    for t in RNG.uniform(0, 40, 10):
        p = reference.path(kind, t)
        pp, pm = reference.path(kind, t + eps), reference.path(kind, t - eps)
        assert_allclose([(pp[0] - pm[0]) / (2 * eps), (pp[1] - pm[1]) / (2 * eps)], p[2:4], rtol=1e-7, atol=1e-9)
        assert_allclose([(pp[2] - pm[2]) / (2 * eps), (pp[3] - pm[3]) / (2 * eps)], p[4:6], rtol=1e-6, atol=1e-8)
    x0 = -0.015

    def rhs(t, s):
        X, Y, th = s
        pt = reference.path(kind, t)
        v, w = reference.velocities(th, pt[2], pt[3], x0)
        return [v * math.cos(th) + x0 * w * math.sin(th), v * math.sin(th) - x0 * w * math.cos(th), w]
    sol = solve_ivp(rhs, (0, 20), [0.0, 0.0, reference.initial_heading(kind)], rtol=1e-10, atol=1e-12,
                    dense_output=True)
    for t in (5.0, 12.0, 20.0):
        X, Y, th = sol.sol(t)
        pt = reference.path(kind, t)
        assert_allclose([X, Y], pt[:2], atol=1e-7)
        # velocity_rates: derivative of (v_r, omega_r) along theta_r(t)
        v, w = reference.velocities(th, pt[2], pt[3], x0)
        vd, wd = reference.velocity_rates(th, w, *pt[2:6], x0)
        e = 1e-5
        tp, tm = sol.sol(t + e)[2], sol.sol(t - e)[2]
        vp = reference.velocities(tp, *reference.path(kind, t + e)[2:4], x0)
        vm = reference.velocities(tm, *reference.path(kind, t - e)[2:4], x0)
        assert_allclose([vd, wd], [(vp[0] - vm[0]) / (2 * e), (vp[1] - vm[1]) / (2 * e)], rtol=1e-4, atol=1e-6)


def test_integrators_converge_at_their_order():
    """RK4 is 4th order and ROS2 2nd order on x' = -x + sin(t) (an exact solution is known)."""
    def f(t, x, u, p):
        return [-x[0] + math.sin(t)]

    def jac(x, u, p):
        return ((-1.0,),)
    exact = lambda t: 1.5 * math.exp(-t) + 0.5 * (math.sin(t) - math.cos(t))  # x(0) = 1
    errs_rk, errs_ros = [], []
    for n in (40, 80, 160):
        errs_rk.append(abs(integrate.rk4(f, 0.0, [1.0], None, 2.0, None, n)[0] - exact(2.0)))
        x = [1.0]
        h = 2.0 / n
        for k in range(n):
            x = _ros2_scalar(f, k * h, x, h)
        errs_ros.append(abs(x[0] - exact(2.0)))
    assert math.log2(errs_rk[1] / errs_rk[2]) == pytest.approx(4, abs=0.3)
    assert math.log2(errs_ros[1] / errs_ros[2]) == pytest.approx(2, abs=0.3)


def _ros2_scalar(f, t, x, h):
    """ROS2 on a 1-state problem through the generic block interface (block = the state itself)."""
    def f2(t, y, u, p):
        return [0.0] + f(t, y[1:], u, p)

    def jac(y, u, p):
        return ((0.0, 0.0), (0.0, -1.0))
    return integrate.ros2(f2, jac, (0, 1), t, [0.0] + list(x), None, h, None)[1:]


@pytest.mark.parametrize("record, copy, derived", [
    ("PlantParams", "plant_constants", ()),
    ("KinematicGains", "kinematic_constants", ("alpha0",)),
    ("DynamicGains", "dynamic_constants", ("theta0",)),
])
def test_native_copies_hold_every_field_of_their_record(record, copy, derived):
    """modelmath.records: the copy the compiled laws read has every field of its record with the record's value
    (a field added to a record and not to its copy would be read from nothing), and the derived values the
    records' properties give; one copy per record (cached by identity), a copy passes through as itself."""
    import dataclasses
    from modelmath import params, records
    cls, make = getattr(params, record), getattr(records, copy)
    values = {f.name: (f.default if isinstance(f.default, str) else
                       type(f.default)(f.default * 1.1 if isinstance(f.default, float) else f.default))
              for f in dataclasses.fields(cls)}
    p = cls(**values)
    c = make(p)
    for f in dataclasses.fields(cls):
        assert getattr(c, f.name) == getattr(p, f.name), f.name
    for name in derived:
        assert getattr(c, name) == getattr(p, name)
    assert make(p) is c and make(c) is c
    assert make(cls(**values)) is not c      # another record (equal, not the same): its own copy
