"""The model math against the paper's own identities, at random points (no copied numbers)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp

from modelmath import dynamic_law as dl
from modelmath import dynamics as dyn
from modelmath import kinematic_law as kl
from modelmath import kinematics as km
from modelmath import transform as tr
from modelmath.friction import normal_forces, sgn_hat, wheel_forces
from modelmath.params import G, DynamicGains, KinematicGains, PlantParams

RNG = np.random.default_rng(20041)
N = 200


def random_state(rng):
    """A random robot/reference/oscillator configuration."""
    q = rng.uniform([-2, -2, -2 * math.pi], [2, 2, 2 * math.pi])
    q_r = rng.uniform([-2, -2, -math.pi], [2, 2, math.pi])
    eta = rng.uniform([-0.5, -2.0], [0.5, 2.0])
    eta_r = rng.uniform([-0.3, -1.0], [0.3, 1.0])
    eta_r_dot = rng.uniform(-0.5, 0.5, 2)
    return q, q_r, eta, eta_r, eta_r_dot


def test_P_nonsingular_and_Z_equals_P_qtilde():
    """(76), (88), (93): Z = [w, z1, z2] = P q~, and det P = -2 for every argument."""
    for _ in range(N):
        q, q_r, *_ = random_state(RNG)
        x0 = RNG.uniform(-0.039, 0.039)
        qt = tr.errors(tuple(q), tuple(q_r))
        w, z1, z2, _ = tr.auxiliary(qt, q[2], x0)
        P = np.array(tr.P_matrix(q[2], qt[2], x0))
        assert_allclose(P @ np.array(qt), [w, z1, z2], rtol=1e-12, atol=1e-12)
        assert_allclose(np.linalg.det(P), -2.0, rtol=1e-12)


def test_S_annihilates_A_and_u_eta_round_trip():
    """(15): A(q) S(q) = 0; (94) and (96) are inverse to each other."""
    for _ in range(N):
        q, q_r, eta, eta_r, _ = random_state(RNG)
        x0 = RNG.uniform(-0.039, 0.039)
        assert_allclose(np.array(km.pfaffian_A(q[2], x0)) @ np.array(km.S_matrix(q[2], x0)), [0, 0], atol=1e-15)
        qt = tr.errors(tuple(q), tuple(q_r))
        _, z1, _, l = tr.auxiliary(qt, q[2], x0)
        u = tr.u_from_eta(*eta, z1, l, *eta_r, x0)
        assert_allclose(tr.eta_from_u(*u, z1, l, *eta_r, x0), eta, rtol=1e-12, atol=1e-12)


def _reference_rates(q_r, eta_r, x0):
    return np.array(km.pose_rate(q_r[2], eta_r[0], eta_r[1], x0))


def test_transformation_gives_nonholonomic_integrator():
    """(73)-(74), (92), (94): along (68), d/dt [w, z] = [u^T J^T z + f, u] (finite differences)."""
    eps = 1e-6
    for _ in range(50):
        q, q_r, eta, eta_r, _ = random_state(RNG)
        x0 = RNG.uniform(-0.039, 0.039)
        qd = np.array(km.pose_rate(q[2], *eta, x0))
        qrd = _reference_rates(q_r, eta_r, x0)

        def Z(s):
            qq, qr = np.array(q) + s * qd, np.array(q_r) + s * qrd
            w, z1, z2, _ = tr.auxiliary(tr.errors(tuple(qq), tuple(qr)), qq[2], x0)
            return np.array([w, z1, z2])
        numeric = (Z(eps) - Z(-eps)) / (2 * eps)
        w, z1, z2, l = tr.auxiliary(tr.errors(tuple(q), tuple(q_r)), q[2], x0)
        u = tr.u_from_eta(*eta, z1, l, *eta_r, x0)
        f = tr.drift_f(z1, z2, *eta_r, x0)
        assert_allclose(numeric, kl.kinematic_error_rate(u, (z1, z2), f), rtol=1e-6, atol=1e-7)


def test_oscillator_norm_follows_delta_d():
    """(103)-(105): ||z_d(t)|| = delta_d(t) along (100) for arbitrary w(t), f(t)."""
    gains = KinematicGains(k1=1.3, k2=0.7, alpha1=0.4, delta_d0=1.8, phi=0.6)
    def w_of(t): return 0.3 * math.sin(1.3 * t) + 0.1
    def f_of(t): return 0.2 * math.cos(0.7 * t)
    sol = solve_ivp(lambda t, z: kl.oscillator_rate(t, z, w_of(t), f_of(t), gains), (0, 15),
                    kl.z_d_initial(gains), rtol=1e-11, atol=1e-12, dense_output=True)
    t = np.linspace(0, 15, 200)
    norm = np.linalg.norm(sol.sol(t), axis=0)
    assert_allclose(norm, [kl.delta_d(tt, gains)[0] for tt in t], rtol=5e-7)  # solver tolerance
    # the polar form used by the FMU: psi_dot = phase_rate gives the same z_d
    psi = solve_ivp(lambda t, p: [kl.phase_rate(t, w_of(t), f_of(t), gains)], (0, 15), [gains.phi],
                    rtol=1e-11, atol=1e-12, dense_output=True)
    d = np.array([kl.delta_d(tt, gains)[0] for tt in t])
    assert_allclose(np.vstack([d * np.cos(psi.sol(t)[0]), d * np.sin(psi.sol(t)[0])]), sol.sol(t), atol=1e-7)


def _closed_loop_kinematic(t, s, gains, eta_r, x0):
    """Ideal kinematic closed loop: q, z_d and a reference moving with constant eta_r."""
    q, q_r, zd = s[0:3], s[3:6], s[6:8]
    qt = tr.errors(tuple(q), tuple(q_r))
    w, z1, z2, l = tr.auxiliary(qt, q[2], x0)
    f = tr.drift_f(z1, z2, *eta_r, x0)
    terms = kl.law(t, w, (z1, z2), f, tuple(zd), gains)
    eta = tr.eta_from_u(*terms.u_d, z1, l, *eta_r, x0)
    return np.concatenate([km.pose_rate(q[2], *eta, x0), _reference_rates(q_r, eta_r, x0),
                           kl.oscillator_rate(t, zd, w, f, gains)])


def test_lyapunov_rate_of_kinematic_loop():
    """(108): V1_dot = -k1 w^2 - k2 |z~|^2 along the kinematic closed loop (98)-(102)."""
    eps = 1e-4
    for _ in range(50):
        q, q_r, _, eta_r, _ = random_state(RNG)
        x0 = RNG.uniform(-0.03, 0.03)
        gains = KinematicGains(k1=RNG.uniform(0.3, 3), k2=RNG.uniform(0.3, 3), alpha1=RNG.uniform(0.1, 1),
                               delta_d0=RNG.uniform(0.5, 3), phi=RNG.uniform(-3, 3), x0=x0)
        t = RNG.uniform(0, 10)
        psi = RNG.uniform(-math.pi, math.pi)
        d = kl.delta_d(t, gains)[0]
        s = np.concatenate([q, q_r, [d * math.cos(psi), d * math.sin(psi)]])

        def V1(state):
            w, z1, z2, _ = tr.auxiliary(tr.errors(tuple(state[0:3]), tuple(state[3:6])), state[2], x0)
            return 0.5 * w * w + 0.5 * ((state[6] - z1) ** 2 + (state[7] - z2) ** 2)
        rate = _closed_loop_kinematic(t, s, gains, eta_r, x0)
        h = eps / max(1.0, np.abs(rate).max())   # step along the flow, scaled to its speed
        numeric = (V1(s + h * rate) - V1(s - h * rate)) / (2 * h)
        w, z1, z2, _ = tr.auxiliary(tr.errors(tuple(q), tuple(q_r)), q[2], x0)
        expected = -gains.k1 * w * w - gains.k2 * ((s[6] - z1) ** 2 + (s[7] - z2) ** 2)
        assert numeric == pytest.approx(expected, rel=1e-5, abs=1e-6)


def test_u_d_rate_matches_numerical_derivative():
    """The analytic u_d_dot (chain rule through (98)-(102), (92)) against a central difference
    along a motion with arbitrary measured velocities and a time-varying reference."""
    eps = 1e-6
    for _ in range(50):
        q, q_r, eta, eta_r, eta_r_dot = random_state(RNG)
        x0 = RNG.uniform(-0.03, 0.03)
        gains = KinematicGains(k1=RNG.uniform(0.3, 3), k2=RNG.uniform(0.3, 3), alpha1=RNG.uniform(0.1, 1),
                               delta_d0=RNG.uniform(0.5, 3), phi=0.0, x0=x0)
        t0 = RNG.uniform(0, 10)
        zd0 = np.array(kl.z_d_initial(gains)) * kl.delta_d(t0, gains)[0] / gains.delta_d0

        def signals(s):
            qq = np.array(q) + s * np.array(km.pose_rate(q[2], *eta, x0))
            er = np.array(eta_r) + s * np.array(eta_r_dot)
            # reference pose moves with S(q_r) eta_r (first order is enough for a derivative at s=0)
            qr = np.array(q_r) + s * _reference_rates(q_r, eta_r, x0)
            w, z1, z2, l = tr.auxiliary(tr.errors(tuple(qq), tuple(qr)), qq[2], x0)
            f = tr.drift_f(z1, z2, *er, x0)
            return w, (z1, z2), f, l, er
        w, z, f, l, _ = signals(0.0)
        zd_dot = kl.oscillator_rate(t0, zd0, w, f, gains)

        def u_d(s):
            ws, zs, fs, _, _ = signals(s)
            zd = zd0 + s * np.array(zd_dot)
            return np.array(kl.law(t0 + s, ws, zs, fs, tuple(zd), gains).u_d)
        numeric = (u_d(eps) - u_d(-eps)) / (2 * eps)
        u = tr.u_from_eta(*eta, z[0], l, *eta_r, x0)
        f_dot = kl.drift_rate(z[0], z[1], u, *eta_r, *eta_r_dot, x0)
        analytic = kl.u_d_rate(t0, w, z, f, tuple(zd0), u, f_dot, gains)
        assert_allclose(analytic, numeric, rtol=2e-5, atol=2e-5)


def _random_kin2(rng, x0):
    q, q_r, eta, eta_r, eta_r_dot = random_state(rng)
    w, z1, z2, l = tr.auxiliary(tr.errors(tuple(q), tuple(q_r)), q[2], x0)
    return dl.transformed_state(*eta, z1, z2, l, *eta_r, *eta_r_dot, x0), (q, q_r, eta, eta_r, eta_r_dot)


def test_regressor_equals_transformed_dynamics():
    """(114): Y_d theta = M2 u_d_dot + C2 u_d + R2, at random states and parameters."""
    g = DynamicGains()
    for _ in range(N):
        x0 = RNG.uniform(-0.03, 0.03)
        kin, _ = _random_kin2(RNG, x0)
        m, I, mu_s, mu_l = RNG.uniform(0.5, 2), RNG.uniform(0.001, 0.01), RNG.uniform(0.02, 0.18), RNG.uniform(0.2, 0.8)
        ud, udd = RNG.uniform(-1, 1, 2), RNG.uniform(-1, 1, 2)
        M2, C2, R2, _ = dl.transformed_matrices(kin, m, I, mu_s, mu_l, x0, g.a, g.b, g.c, g.r, g.k_s)
        lhs = np.array(M2) @ udd + np.array(C2) @ ud + np.array(R2)
        Y = np.array(dl.regressor(kin, tuple(ud), tuple(udd), x0, g.a, g.b, g.c, g.k_s))
        assert Y.shape == (2, 4)
        assert_allclose(Y @ np.array([m, I, mu_s * m, mu_l * m]), lhs, rtol=1e-10, atol=1e-12)


def test_M2_rate_is_C2_plus_C2T():
    """(125): d M2/dt = C2 + C2^T along the constrained motion (central difference in time)."""
    g = DynamicGains()
    eps = 1e-6
    for _ in range(50):
        x0 = RNG.uniform(-0.03, 0.03)
        q, q_r, eta, eta_r, eta_r_dot = random_state(RNG)
        qd = np.array(km.pose_rate(q[2], *eta, x0))
        qrd = _reference_rates(q_r, eta_r, x0)

        def M2(s):
            qq, qr = np.array(q) + s * qd, np.array(q_r) + s * qrd
            w, z1, z2, l = tr.auxiliary(tr.errors(tuple(qq), tuple(qr)), qq[2], x0)
            kin = dl.transformed_state(*eta, z1, z2, l, *eta_r, *eta_r_dot, x0)
            return np.array(dl.transformed_matrices(kin, 1.0, 0.0036, 0.1, 0.5, x0, g.a, g.b, g.c, g.r, g.k_s)[0])
        w, z1, z2, l = tr.auxiliary(tr.errors(tuple(q), tuple(q_r)), q[2], x0)
        kin = dl.transformed_state(*eta, z1, z2, l, *eta_r, *eta_r_dot, x0)
        C2 = np.array(dl.transformed_matrices(kin, 1.0, 0.0036, 0.1, 0.5, x0, g.a, g.b, g.c, g.r, g.k_s)[1])
        assert_allclose((M2(eps) - M2(-eps)) / (2 * eps), C2 + C2.T, rtol=1e-5, atol=1e-7)


def _inertial_resistance(X, Y, theta, v_x, v_y, omega, p):
    """R of (30)-(33) from the per-wheel forces, written independently of dynamics.py."""
    vix, viy = km.wheel_velocities(v_x, v_y, omega, p.a, p.b, p.c)
    from modelmath.friction import friction_coefficients
    mu_l, mu_s = friction_coefficients(X, Y, p.friction_map, p.mu_l, p.mu_s, p.friction_wavelength)
    fs, fl = wheel_forces(vix, viy, normal_forces(p.a, p.b, p.m), mu_l, mu_s, p.k_s)
    ct, st = math.cos(theta), math.sin(theta)
    m_r = -p.a * (fl[0] + fl[3]) + p.b * (fl[1] + fl[2]) + p.c * (-fs[0] - fs[1] + fs[2] + fs[3])
    return np.array([ct * sum(fs) - st * sum(fl), st * sum(fs) + ct * sum(fl), m_r])


@pytest.mark.parametrize("friction_map", [0, 1])
def test_reduced_model_is_free_body_with_constraint_force(friction_map):
    """(43)-(46): the reduced model's q_ddot satisfies M q_ddot + R - B tau = A^T lambda,
    i.e. S^T (M q_ddot + R - B tau) = 0; and the free body (42) with the same lateral
    acceleration balance gives the same longitudinal and angular accelerations."""
    for _ in range(N):
        p = PlantParams(x_icr0=RNG.uniform(-0.03, 0.03), friction_map=friction_map,
                        mu_l=RNG.uniform(0.2, 0.8), mu_s=RNG.uniform(0.02, 0.18), k_s=RNG.uniform(10, 2000))
        x = np.concatenate([RNG.uniform([-2, -2, -4], [2, 2, 4]), RNG.uniform([-0.5, -3], [0.5, 3])])
        tau = RNG.uniform(-0.25, 0.25, 2)
        X, Y, th, v, w = x
        dX, dY, dth, dv, dw = dyn.constrained_rhs(0.0, x, tau, p)
        x0 = p.x_icr0
        S = np.array(km.S_matrix(th, x0))
        S_dot = w * np.array([[-math.sin(th), x0 * math.cos(th)], [math.cos(th), x0 * math.sin(th)], [0, 0]])
        q_ddot = S_dot @ [v, w] + S @ [dv, dw]
        M = np.diag([p.m, p.m, p.I])
        B = np.array([[math.cos(th)] * 2, [math.sin(th)] * 2, [-p.c, p.c]]) / p.r
        resid = M @ q_ddot + _inertial_resistance(X, Y, th, v, -x0 * w, w, p) - B @ tau
        assert_allclose(S.T @ resid, [0, 0], atol=1e-9 * (1 + np.abs(resid).max()))
        # the residual is a pure constraint force: parallel to A^T
        A = np.array(km.pfaffian_A(th, x0))
        lam = resid @ A / (A @ A)
        assert_allclose(resid, lam * A, atol=1e-9 * (1 + abs(lam)))
        assert_allclose([dX, dY, dth], S @ [v, w], rtol=1e-14, atol=1e-15)


def test_free_body_matches_inertial_form():
    """free_body_rhs (local frame) equals (42) in the inertial frame: M q_ddot = B tau - R."""
    for _ in range(N):
        p = PlantParams(model="free_body", mu_l=RNG.uniform(0.2, 0.8), k_s=RNG.uniform(10, 2000))
        x = np.concatenate([RNG.uniform([-2, -2, -4], [2, 2, 4]), RNG.uniform(-0.5, 0.5, 2), RNG.uniform(-3, 3, 1)])
        tau = RNG.uniform(-0.25, 0.25, 2)
        X, Y, th, vx, vy, w = x
        d = dyn.free_body_rhs(0.0, x, tau, p)
        ct, st = math.cos(th), math.sin(th)
        # q_ddot from d/dt [Rot(theta) (v_x, v_y)]
        xdd = ct * (d[3] - w * vy) - st * (d[4] + w * vx) + 0 * w
        xdd = ct * d[3] - st * d[4] - w * (st * vx + ct * vy)
        ydd = st * d[3] + ct * d[4] + w * (ct * vx - st * vy)
        B = np.array([[ct] * 2, [st] * 2, [-p.c, p.c]]) / p.r
        lhs = np.array([p.m * xdd, p.m * ydd, p.I * d[5]]) + _inertial_resistance(X, Y, th, vx, vy, w, p)
        assert_allclose(lhs, B @ tau, rtol=1e-9, atol=1e-9)


def test_velocity_jacobians_match_finite_differences():
    """The integrator's analytic stiff-block Jacobians against central differences."""
    eps = 1e-7
    for model, f, jac, block in [("constrained", dyn.constrained_rhs, dyn.constrained_velocity_jacobian, (3, 4)),
                                 ("free_body", dyn.free_body_rhs, dyn.free_body_velocity_jacobian, (3, 4, 5))]:
        for _ in range(50):
            p = PlantParams(model=model, friction_map=0, k_s=RNG.uniform(10, 300))
            x = list(RNG.uniform(-0.3, 0.3, len(block) + 3))
            tau = RNG.uniform(-0.2, 0.2, 2)
            J = np.array(jac(x, tau, p))
            num = np.zeros_like(J)
            for j, bj in enumerate(block):
                xp, xm = list(x), list(x)
                xp[bj] += eps
                xm[bj] -= eps
                num[:, j] = (np.array(f(0, xp, tau, p))[list(block)] - np.array(f(0, xm, tau, p))[list(block)]) / (2 * eps)
            assert_allclose(J, num, rtol=1e-5, atol=1e-4 * (1 + np.abs(num).max()))


def test_friction_odd_and_bounded():
    """(21)-(24): friction forces are odd in the velocity and bounded by mu N_i."""
    normals = normal_forces(0.039, 0.05, 1.3)
    assert sum(normals) == pytest.approx(1.3 * G)
    for _ in range(N):
        vix, viy = RNG.normal(0, 0.1, 4), RNG.normal(0, 0.1, 4)
        mu_l, mu_s, k_s = RNG.uniform(0.2, 0.8), RNG.uniform(0.02, 0.18), RNG.uniform(1, 1e4)
        fs, fl = wheel_forces(vix, viy, normals, mu_l, mu_s, k_s)
        fs_m, fl_m = wheel_forces(-vix, -viy, normals, mu_l, mu_s, k_s)
        assert_allclose(fs_m, -np.array(fs), rtol=1e-15)
        assert_allclose(fl_m, -np.array(fl), rtol=1e-15)
        assert np.all(np.abs(fs) < mu_s * np.array(normals))
        assert np.all(np.abs(fl) < mu_l * np.array(normals))
    assert sgn_hat(1.0, 1e6) == pytest.approx(1.0, abs=1e-6)
