"""The multibody engine and the Pendulum in-process model against independent truths.

Truths: the closed-form geometry of the linkage (one angle phi1 fixes everything), per-body Newton-Euler
equations written by hand, and a minimal-coordinate Lagrange ODE for phi1 integrated by solve_ivp.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fmus.multibody import (GROUND, HHT, Distance, Revolute, System, cosine_driver,
                            kinematic_analysis, solve_dynamics)
from fmus.pendulum import CYL, ROD, Pendulum, PendulumParameters
from fmus.reduced import fr2y_decomposition

P = PendulumParameters()


def cross(a, b):
    return a[0] * b[1] - a[1] * b[0]


def geometry(phi: float, p: PendulumParameters = P):
    """Closed-form q(phi1) and its first two derivatives d q / d phi1, d2 q / d phi1^2 (12 each)."""
    e, e1 = np.array([math.cos(phi), math.sin(phi)]), np.array([-math.sin(phi), math.cos(phi)])
    G = np.array([p.d, 0.0])
    A, A1, A2 = p.L1 / 3 * e, p.L1 / 3 * e1, -p.L1 / 3 * e
    w, w1, w2 = G - A, -A1, -A2
    rho2 = w @ w
    th = math.atan2(w[1], w[0])
    th1 = cross(w, w1) / rho2
    th2 = cross(w, w2) / rho2 - 2 * cross(w, w1) * (w @ w1) / rho2**2
    u, n = np.array([math.cos(th), math.sin(th)]), np.array([-math.sin(th), math.cos(th)])
    u1, u2 = th1 * n, th2 * n - th1**2 * u
    r = [p.L1 / 2 * e, p.L1 * e + np.array([0, -p.Lb / 2]), A + p.Lr / 2 * u, G - p.Lc / 2 * u]
    r1 = [p.L1 / 2 * e1, p.L1 * e1, A1 + p.Lr / 2 * u1, -p.Lc / 2 * u1]
    r2 = [-p.L1 / 2 * e, -p.L1 * e, A2 + p.Lr / 2 * u2, -p.Lc / 2 * u2]
    ang = [(phi, 1.0, 0.0), (-math.pi / 2, 0.0, 0.0), (th, th1, th2), (th, th1, th2)]
    q = np.concatenate([[*r[i], ang[i][0]] for i in range(4)])
    dq = np.concatenate([[*r1[i], ang[i][1]] for i in range(4)])
    ddq = np.concatenate([[*r2[i], ang[i][2]] for i in range(4)])
    return q, dq, ddq


def masses(p: PendulumParameters = P):
    return np.array([p.m1, p.m1, p.J1, p.m2, p.m2, p.J2, p.m3, p.m3, p.J3, p.m4, p.m4, p.J4])


def tsda_length(q, p: PendulumParameters = P):
    return math.hypot(q[9] - q[6], q[10] - q[7])


def lagrange_rhs(p: PendulumParameters, f_act=lambda t: 0.0):
    """phi1'' from mu(phi) phi'' + kappa(phi) phi'^2 = -dV/dphi - (c l' phi' + f_act) l'."""
    mdiag = masses(p)

    def rhs(t, y):
        phi, w = y
        q, dq, ddq = geometry(phi, p)
        mu = dq @ (mdiag * dq)
        kappa = dq @ (mdiag * ddq)
        length = tsda_length(q, p)
        dl = ((q[9] - q[6]) * (dq[9] - dq[6]) + (q[10] - q[7]) * (dq[10] - dq[7])) / length
        f = p.k * (length - p.l0) + p.c * dl * w + f_act(t)
        Q = -p.g * (mdiag[1::3] @ dq[1::3]) - f * dl
        return [w, (Q - kappa * w * w) / mu]

    return rhs


def newton_euler_reactions(p, q, qd, qdd, f_tsda):
    """Pin reactions from each body's Newton-Euler equations, given the motion (no multipliers used).

    Returns Fr2 (on bucket at B), Fr3 (on rod at A), FO (on arm at O), FG (on cylinder at G).
    The rod-cylinder pair is solved for Fr3, FG and the slider's normal force N (at the rod's centroid)
    and torque tau (on the rod).
    """
    g = np.array([0.0, -p.g])
    r = [q[3 * i:3 * i + 2] for i in range(4)]
    a = [qdd[3 * i:3 * i + 2] for i in range(4)]
    alpha = qdd[2::3]
    Fr2 = p.m2 * (a[1] - g)
    th = q[8]
    n = np.array([-math.sin(th), math.cos(th)])
    d34 = r[3] - r[2]
    Ft_rod = f_tsda * d34 / np.linalg.norm(d34)  # tension pulls the rod towards the cylinder
    Apt = p.L1 / 3 * np.array([math.cos(q[2]), math.sin(q[2])])
    G = np.array([p.d, 0.0])
    # unknowns x = [Fr3x, Fr3y, N, tau, FGx, FGy]
    K = np.zeros((6, 6))
    b = np.zeros(6)
    K[0:2, 0:2] = np.eye(2)
    K[0:2, 2] = n
    b[0:2] = p.m3 * a[2] - Ft_rod - p.m3 * g
    sA = Apt - r[2]
    K[2, 0], K[2, 1], K[2, 3] = -sA[1], sA[0], 1.0
    b[2] = p.J3 * alpha[2]
    K[3:5, 4:6] = np.eye(2)
    K[3:5, 2] = -n
    b[3:5] = p.m4 * a[3] + Ft_rod - p.m4 * g
    sG, s3 = G - r[3], r[2] - r[3]
    K[5, 4], K[5, 5], K[5, 3] = -sG[1], sG[0], -1.0
    K[5, 2] = -cross(s3, n)
    b[5] = p.J4 * alpha[3]
    x = np.linalg.solve(K, b)
    Fr3, FG = x[0:2], x[4:6]
    FO = p.m1 * (a[0] - g) + Fr3 + Fr2
    return Fr2, Fr3, FO, FG


# ------------------------------------------------------------------------------------------------
# driven mode (0 DOF)

@pytest.fixture(scope="module")
def driven():
    return Pendulum().simulate(1.0, 1e-3)


def test_driven_kinematics_match_closed_form_geometry(driven):
    w = 2 * math.pi / P.period
    worst_q = worst_v = worst_a = 0.0
    for i in range(0, 1001, 10):
        t = driven["time"][i]
        phi, dphi, ddphi = P.amplitude * math.cos(w * t), -P.amplitude * w * math.sin(w * t), \
            -P.amplitude * w * w * math.cos(w * t)
        q, dq, ddq = geometry(phi)
        got = np.array([driven[f"{c}{b}"][i] for b in range(1, 5) for c in ("x", "y", "phi")])
        worst_q = max(worst_q, np.max(np.abs(got - q)))
    m = Pendulum()
    for t in (0.0, 0.37, 1.0):
        m.initialize(0.0)
        m.advance(t)
        phi, dphi, ddphi = (P.amplitude * math.cos(w * t), -P.amplitude * w * math.sin(w * t),
                            -P.amplitude * w * w * math.cos(w * t))
        q, dq, ddq = geometry(phi)
        worst_v = max(worst_v, np.max(np.abs(m.state.qd - dq * dphi)))
        worst_a = max(worst_a, np.max(np.abs(m.state.qdd - (dq * ddphi + ddq * dphi**2))))
    print(f"driven kinematics vs closed form: |q| {worst_q:.2e}, |q_dot| {worst_v:.2e}, |q_ddot| {worst_a:.2e}")
    assert worst_q < 1e-10 and worst_v < 1e-10 and worst_a < 1e-10
    assert np.max(driven["constraint_violation"]) < 1e-10
    assert np.allclose(driven["phi1_dot"][::100], [P.amplitude * -w * math.sin(w * t) for t in driven["time"][::100]],
                       atol=1e-12)


def test_reference_b_pin_reaction_near_table_4_1(driven):
    """Table 4-1: F_r2y = 8.0936 N at 0.1 s and 8.3910 N at 0.6 s from the full DAE."""
    assert driven["Fr2y"][100] == pytest.approx(8.0936, rel=0.01)
    assert driven["Fr2y"][600] == pytest.approx(8.3910, rel=0.01)


def _all_body_residuals(m: Pendulum) -> float:
    """max over bodies of |m a - F|, |J alpha - M| with every force recovered from the multipliers."""
    s, st = m.system, m.state
    q, qd, qdd, lam, J = st.q, st.qd, st.qdd, st.lam, st.J
    g = np.array([0.0, -m.p.g])
    F = {b: np.zeros(2) for b in range(4)}
    T = {b: 0.0 for b in range(4)}
    rc = {b: q[3 * b:3 * b + 2] for b in range(4)}

    def add(b, force, torque_about_centroid):
        F[b] += force
        T[b] += torque_about_centroid

    for con in s.constraints:
        bodies = [b for b in (getattr(con, "i", GROUND), getattr(con, "j", GROUND)) if b != GROUND]
        for b in bodies:
            fx, fy, tp = s.reaction(con, lam, q, b, J=J)
            sx, sy = con.point_on(b)
            c, sn = math.cos(q[3 * b + 2]), math.sin(q[3 * b + 2])
            arm = np.array([c * sx - sn * sy, sn * sx + c * sy])
            add(b, np.array([fx, fy]), tp + cross(arm, (fx, fy)))
    f = m.tsda.force(q.tolist(), qd.tolist(), st.t)
    d34 = rc[CYL] - rc[ROD]
    add(ROD, f * d34 / np.linalg.norm(d34), 0.0)
    add(CYL, -f * d34 / np.linalg.norm(d34), 0.0)
    worst = 0.0
    mass = masses(m.p)
    for b in range(4):
        worst = max(worst, np.max(np.abs(mass[3 * b] * qdd[3 * b:3 * b + 2] - (F[b] + mass[3 * b] * g))))
        worst = max(worst, abs(mass[3 * b + 2] * qdd[3 * b + 2] - T[b]))
    return worst


@pytest.mark.parametrize("mode", [0, 1])
def test_newton_euler_per_body_with_recovered_reactions(mode):
    m = Pendulum(mode=mode)
    m.initialize(0.0)
    m.f_act = 30.0
    worst = 0.0
    for t in (0.05, 0.4):
        m.advance(t)
        worst = max(worst, _all_body_residuals(m))
    print(f"mode {mode}: Newton-Euler residual {worst:.2e} N (N m)")
    assert worst < 1e-9


def test_driven_reactions_match_hand_written_newton_euler(driven):
    m = Pendulum()
    m.initialize(0.0)
    for t in (0.1, 0.6):
        m.advance(t)
        out = m.outputs()
        Fr2, Fr3, FO, FG = newton_euler_reactions(P, m.state.q, m.state.qd, m.state.qdd, out["tsda_force"])
        for name, ref in (("Fr2", Fr2), ("Fr3", Fr3), ("FO", FO), ("FG", FG)):
            assert np.allclose([out[name + "x"], out[name + "y"]], ref, rtol=0, atol=1e-9), name


# ------------------------------------------------------------------------------------------------
# force-driven mode (1 DOF, HHT)

F_ACT = lambda t: 150.0 * math.sin(2 * math.pi * t)  # noqa: E731  (a smooth actuator input, N)


def ode_solution(p: PendulumParameters, t_eval, f_act=F_ACT):
    sol = solve_ivp(lagrange_rhs(p, f_act), (0.0, t_eval[-1]), [p.amplitude, 0.0], method="DOP853",
                    rtol=1e-12, atol=1e-13, t_eval=t_eval)
    assert sol.success
    return sol.y


def hht_run(p: PendulumParameters, t_out, f_act=F_ACT):
    """In-process force-driven run with a continuous actuator function (engine test, not the FMU path)."""
    m = Pendulum(p)
    m.tsda.actuator = f_act
    m.initialize(0.0)
    rows = []
    for t in t_out:
        m.advance(t)
        rows.append((m.state.q.copy(), m.state.qd.copy(), m.outputs()))
    return m, rows


T_OUT = np.round(np.arange(0, 51) * 0.02, 12)


@pytest.fixture(scope="module")
def ode_ref():
    return ode_solution(replace_p(mode=1), T_OUT)


def replace_p(**kw) -> PendulumParameters:
    from dataclasses import replace
    return replace(P, **kw)


def _errors(p, ode_y, rows):
    err_q = err_f = 0.0
    scale = {}
    refs = []
    for k, (q, qd, out) in enumerate(rows):
        phi, w = ode_y[:, k]
        gq, dq, ddq = geometry(phi, p)
        err_q = max(err_q, np.max(np.abs(q - gq)))
        acc = lagrange_rhs(p, F_ACT)(T_OUT[k], [phi, w])[1]
        qdd = dq * acc + ddq * w * w
        f = p.k * (tsda_length(gq, p) - p.l0) + p.c * (((gq[9] - gq[6]) * (dq[9] - dq[6]) + (gq[10] - gq[7])
                                                          * (dq[10] - dq[7])) / tsda_length(gq, p)) * w + F_ACT(T_OUT[k])
        refs.append((out, newton_euler_reactions(p, gq, dq * w, qdd, f)))
    for name, j in (("Fr2", 0), ("Fr3", 1), ("FO", 2), ("FG", 3)):
        scale[name] = max(np.max(np.abs(r[j])) for _, r in refs)
    for out, r in refs:
        for name, j in (("Fr2", 0), ("Fr3", 1), ("FO", 2), ("FG", 3)):
            err_f = max(err_f, np.max(np.abs(np.array([out[name + "x"], out[name + "y"]]) - r[j])) / scale[name])
    return err_q, err_f


def test_force_driven_matches_minimal_coordinate_ode(ode_ref):
    """h = 2.5e-4 s: the second-order error constant on the 10 m arm is ~5.5 m/s^2 (5.5e-6 m at 1 ms)."""
    p = replace_p(mode=1, step=2.5e-4)
    _, rows = hht_run(p, T_OUT)
    err_q, err_f = _errors(p, ode_ref, rows)
    print(f"HHT h=2.5e-4 vs solve_ivp: positions {err_q:.2e} m, reactions {err_f:.2e} (relative)")
    assert err_q < 1e-6
    assert err_f < 1e-4
    assert max(out["constraint_violation"] for _, _, out in rows) < 1e-10


def test_hht_second_order_by_step_halving(ode_ref):
    errs = []
    for h in (4e-3, 2e-3, 1e-3):
        p = replace_p(mode=1, step=h)
        _, rows = hht_run(p, T_OUT)
        errs.append(_errors(p, ode_ref, rows))
    eq = np.array([e[0] for e in errs])
    ef = np.array([e[1] for e in errs])
    order_q, order_f = np.log2(eq[:-1] / eq[1:]), np.log2(ef[:-1] / ef[1:])
    print(f"position errors {eq}, orders {order_q}; reaction errors {ef}, orders {order_f}")
    assert np.all(order_q > 1.8) and np.all(order_q < 2.3)
    assert np.all(order_f > 1.8)


def test_energy_drift_shrinks_as_h_squared():
    drifts = []
    for h in (4e-3, 2e-3, 1e-3):
        m = Pendulum(mode=1, c=0.0, step=h)
        m.initialize(0.0)
        e0 = m.energy()
        drift = 0.0
        for t in np.arange(1, 101) * 0.02:
            m.advance(t)
            drift = max(drift, abs(m.energy() - e0))
        drifts.append(drift)
    drifts = np.array(drifts)
    orders = np.log2(drifts[:-1] / drifts[1:])
    print(f"energy drift over 2 s (c=0): {drifts} J, orders {orders}")
    assert np.all(orders > 1.8) and np.all(orders < 2.3)


def test_output_grid_does_not_change_the_physics():
    """Same internal grid, communication steps 0.01 s and 0.003 s: equal at the common points."""
    a, b = Pendulum(mode=1), Pendulum(mode=1)
    ra, rb = a.simulate(0.3, 0.01), b.simulate(0.3, 0.003)
    for t in (0.03, 0.06, 0.3):
        ia, ib = int(round(t / 0.01)), int(round(t / 0.003))
        for name in ("phi1", "Fr2y", "Fr3x", "FOy"):
            assert ra[name][ia] == pytest.approx(rb[name][ib], abs=1e-12)
    # between grid points the Hermite output stays within HHT accuracy of a fine grid
    c = Pendulum(mode=1, step=1e-4).simulate(0.3, 0.003)
    assert np.max(np.abs(rb["phi1"] - c["phi1"])) < 1e-6


# ------------------------------------------------------------------------------------------------
# engine pieces not exercised by the pendulum

def test_distance_driver_and_relative_angle_slider_crank():
    """Crank-slider driven by the length of a 'cylinder' (Distance) against closed-form geometry."""
    s = System(gravity=(0.0, -9.81))
    crank = s.add_body("crank", 2.0, 0.1)
    s.add(Revolute(crank, (-0.5, 0.0), GROUND, (0.0, 0.0)))
    drive = s.add(Distance(crank, (0.5, 0.0), GROUND, (2.0, 0.0), cosine_driver(0.2, 1.0, offset=1.5)))
    s.finalize()
    q = np.array([0.3, 0.3, 1.0])
    for t in (0.0, 0.1, 0.35):
        st = kinematic_analysis(s, t, q)
        q = st.q
        length = 1.5 + 0.2 * math.cos(2 * math.pi * t)
        # |P - (2, 0)| = length with P = (cos phi, sin phi): cos phi = (1 + 4 - length^2) / 4
        phi = math.acos((5 - length**2) / 4)
        assert abs(st.q[2] - phi) < 1e-12
        assert st.phi_norm < 1e-12
        # the driver's multiplier times the length is the axial force; moment balance about O:
        fx, fy, _ = s.reaction(drive, st.lam, st.q, crank, J=st.J)
        P_ = np.array([math.cos(phi), math.sin(phi)])
        gravity_moment = cross(st.q[:2], (0.0, -9.81 * 2.0))
        inertia_o = 0.1 + 2.0 * 0.25
        assert cross(P_, (fx, fy)) + gravity_moment == pytest.approx(inertia_o * st.qdd[2], abs=1e-9)
        assert cross(P_ - np.array([2.0, 0.0]), (fx, fy)) == pytest.approx(0.0, abs=1e-9)  # axial force


def test_hht_free_pendulum_small_amplitude_period():
    """A single free pendulum (1 DOF, no driver): HHT against the small-amplitude harmonic solution."""
    s = System(gravity=(0.0, -9.81))
    bar = s.add_body("bar", 1.0, 1.0 / 12.0)
    s.add(Revolute(bar, (-0.5, 0.0), GROUND, (0.0, 0.0)))
    s.finalize()
    th0 = -math.pi / 2 + 1e-3
    q = np.array([0.5 * math.cos(th0), 0.5 * math.sin(th0), th0])
    hht = HHT(s, 1e-3, alpha=-0.1)
    hht.initialize(0.0, q, np.zeros(3))
    omega = math.sqrt(9.81 * 0.5 / (1.0 / 12.0 + 0.25))
    for _ in range(1000):
        hht.step()
    exact = -math.pi / 2 + 1e-3 * math.cos(omega * 1.0)
    assert hht.q[2] == pytest.approx(exact, abs=5e-7)
    st = solve_dynamics(s, hht.q, hht.v, hht.t)
    assert st.phi_norm < 1e-12


def test_reduced_decomposition_gap_is_the_driver_torque(driven):
    """Full minus reduced Fr2y = driver torque / (L1 cos phi1): the moment equation lacks the driver."""
    red = np.array([fr2y_decomposition(driven["Fr3x"][i], driven["Fr3y"][i], driven["Fr2x"][i],
                                       driven["phi1"][i], driven["phi1_ddot"][i], P.m1, P.L1, P.g)
                    for i in range(len(driven["time"]))])
    expected = driven["driver_torque"] / (P.L1 * np.cos(driven["phi1"]))
    assert np.max(np.abs(driven["Fr2y"] - red - expected)) < 1e-9
    # without a driver (force-driven mode) the reduced model is exact
    r = Pendulum(mode=1).simulate(0.5, 0.01)
    red1 = [fr2y_decomposition(r["Fr3x"][i], r["Fr3y"][i], r["Fr2x"][i], r["phi1"][i], r["phi1_ddot"][i],
                               P.m1, P.L1, P.g) for i in range(len(r["time"]))]
    assert np.max(np.abs(r["Fr2y"] - red1)) < 1e-9


def test_distance_driver_velocity_and_acceleration_by_differences():
    """gamma and nu of the distance driver against central differences of the closed-form angle."""
    s = System(gravity=(0.0, 0.0))
    crank = s.add_body("crank", 1.0, 0.1)
    s.add(Revolute(crank, (-0.5, 0.0), GROUND, (0.0, 0.0)))
    s.add(Distance(crank, (0.5, 0.0), GROUND, (2.0, 0.0), cosine_driver(0.2, 1.0, offset=1.5)))
    s.finalize()

    def phi(t):
        length = 1.5 + 0.2 * math.cos(2 * math.pi * t)
        return math.acos((5 - length**2) / 4)

    t, h = 0.21, 1e-4
    st = kinematic_analysis(s, t, np.array([0.3, 0.3, 1.0]))
    d1 = (phi(t + h) - phi(t - h)) / (2 * h)
    d2 = (phi(t + h) - 2 * phi(t) + phi(t - h)) / h**2
    assert st.qd[2] == pytest.approx(d1, rel=1e-7)
    assert st.qdd[2] == pytest.approx(d2, rel=1e-5)


def test_point_force_balancing_gravity():
    """A horizontal bar pinned at one end, held by an upward point force m g / 2 at the tip: at rest."""
    from fmus.multibody import PointForce
    s = System(gravity=(0.0, -9.81))
    bar = s.add_body("bar", 2.0, 2.0 / 12.0)
    pin = s.add(Revolute(bar, (-0.5, 0.0), GROUND, (0.0, 0.0)))
    s.add_force(PointForce(bar, (0.5, 0.0), lambda t: (0.0, 2.0 * 9.81 / 2)))
    s.finalize()
    q = np.array([0.5, 0.0, 0.0])
    st = solve_dynamics(s, q, np.zeros(3), 0.0)
    assert np.max(np.abs(st.qdd)) < 1e-12
    fx, fy, torque = s.reaction(pin, st.lam, q, bar, J=st.J)
    assert (fx, fy, torque) == pytest.approx((0.0, 9.81, 0.0), abs=1e-12)


@pytest.mark.parametrize("bad", [{"step": 0.0}, {"m2": -1.0}, {"mode": 2}, {"alpha": -0.5}])
def test_bad_parameters_are_refused(bad):
    with pytest.raises(ValueError):
        Pendulum(**{"mode": 1, **bad}).initialize(0.0)
