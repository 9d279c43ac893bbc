"""The wheel-loader linkage FMU (fmus/loader): Newton-Euler balance of every body with the recovered pin
reactions, constraint violation against the closed-form kinematics, a static free-body hand check of the
B-pin force, the cycle against the 980G II figures, the rack-stop table, and the built FMU through FMPy."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fmus.loader.cycle import (B_GROUND, IMPACT_PEAKS, IMPACT_TIMES, RACK_GROUND, Cycle, arm_angle_for_height, keyframes,
                               rack_stop_mean_std, rack_stop_table)
from fmus.loader.geometry import LoaderGeometry, rot, solve_pose
from fmus.loader.model import (ARM, BUCKET, LINK, PAYLOAD, LoaderParameters, WheelLoader)
from fmus.multibody import GROUND

G = 9.81


@pytest.fixture(scope="module")
def loader() -> WheelLoader:
    return WheelLoader()


def _cross(a, b) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


def newton_euler_residuals(model: WheelLoader) -> tuple[float, float]:
    """Max |sum F - m a| and |sum M_cg - J alpha| over all bodies, with the loads written out here (gravity,
    the stop pair, the digging force) and every joint's reaction from the multipliers."""
    s, st = model.system, model.state
    q, qdd = st.q, st.qdd
    nb = len(s.bodies)
    force = np.zeros((nb, 2))
    moment = np.zeros(nb)
    centroid = [q[3 * b:3 * b + 2] for b in range(nb)]
    for con in s.constraints:
        for body in (con.i, getattr(con, "j", GROUND)):
            if body == GROUND:
                continue
            fx, fy, torque = s.reaction(con, st.lam, q, body, J=st.J)
            point = centroid[body] + rot(q[3 * body + 2]) @ np.asarray(con.point_on(body))
            force[body] += (fx, fy)
            moment[body] += torque + _cross(point - centroid[body], (fx, fy))
    for b in range(nb):
        force[b, 1] -= s.mass_diag[3 * b] * model.params.g
    # rack stop: +F n on the bucket, -F n on the arm, at the stop point fixed on the arm
    theta = q[3 * ARM + 2]
    stop = np.asarray(model.geo.A) + rot(theta) @ np.asarray(model.geo.stop)
    n = rot(theta) @ model.geo.stop_normal
    for body, sign in ((BUCKET, 1.0), (ARM, -1.0)):
        f = sign * model.rack_stop * n
        force[body] += f
        moment[body] += _cross(stop - centroid[body], f)
    beta = q[3 * BUCKET + 2]
    tip = q[3 * BUCKET:3 * BUCKET + 2] + rot(beta) @ (np.asarray(model.geo.tip) - np.asarray(model.geo.bucket_cg))
    dig = np.array([model.dig_fx, model.dig_fy])
    force[BUCKET] += dig
    moment[BUCKET] += _cross(tip - centroid[BUCKET], dig)
    mass = s.mass_diag
    res_f = max(float(np.linalg.norm(force[b] - mass[3 * b] * qdd[3 * b:3 * b + 2])) for b in range(nb))
    res_m = max(abs(moment[b] - mass[3 * b + 2] * qdd[3 * b + 2]) for b in range(nb))
    return res_f, res_m


# times: carry, digging, racking, at the stop, lifting, maximum lift, dumping, lowering
TIMES = (5.0, 22.0, 25.5, IMPACT_TIMES[0] + 0.01, 28.0, 31.6, 32.7, 36.0, IMPACT_TIMES[2] + 0.01, 97.5)


@pytest.mark.parametrize("t", TIMES)
def test_newton_euler_of_every_body(loader, t):
    loader.rack_stop, loader.dig_fx, loader.dig_fy = 180e3, -120e3, 60e3
    loader.initialize(t)
    res_f, res_m = newton_euler_residuals(loader)
    scale = max(abs(v) for k, v in loader.outputs().items() if k.startswith("F"))
    assert res_f < 1e-9 * scale and res_m < 1e-9 * scale, (res_f, res_m, scale)
    loader.rack_stop = loader.dig_fx = loader.dig_fy = 0.0


def test_constraints_and_closed_form_kinematics(loader):
    """The engine's Newton solution satisfies Phi = 0 and puts every pin where the closed-form triangles /
    four-bar of geometry.solve_pose put it, over the whole cycle."""
    worst_phi = worst_pin = 0.0
    q = None
    for t in np.arange(0.0, 100.0, 0.37):
        st = loader.analyse(float(t), q)
        q = st.q
        worst_phi = max(worst_phi, st.phi_norm)
        pose = solve_pose(loader.geo, loader.cycle.lift_length(t)[0], loader.cycle.tilt_length(t)[0])
        for name, body in (("B", BUCKET), ("K", LINK), ("tip", BUCKET)):
            local = loader.local[("K", LINK) if name == "K" else (name, body)]
            pin = q[3 * body:3 * body + 2] + rot(q[3 * body + 2]) @ np.asarray(local)
            worst_pin = max(worst_pin, float(np.linalg.norm(pin - pose.points[name])))
    assert worst_phi < 1e-10
    assert worst_pin < 1e-9


def test_static_hand_check_of_the_b_pin(loader):
    """Free bodies written out by hand at a held pose (q'' = 0): the bucket with its payload, and the tilt
    link (a two-pin member with its own weight). Unknowns: the link force on the bucket F_K (2) from the
    link's moments about G and the bucket's moments about B, then F_B from the bucket's force balance."""
    t = IMPACT_TIMES[1] + 0.25  # racked against the stop at ground, full bucket, held
    F_stop, dig = 150e3, np.array([-80e3, 40e3])
    loader.rack_stop, (loader.dig_fx, loader.dig_fy) = F_stop, dig
    loader.initialize(t)
    out = loader.outputs()
    assert np.max(np.abs(loader.state.qdd)) < 1e-6  # a held pose: statics applies

    geo, m = loader.geo, loader.mass
    pose = solve_pose(geo, loader.cycle.lift_length(t)[0], loader.cycle.tilt_length(t)[0])
    P = pose.points
    Rb = rot(pose.beta)
    c_bucket = P["B"] + Rb @ np.asarray(geo.bucket_cg)
    c_payload = P["B"] + Rb @ np.asarray(geo.payload_cg)
    c_link = 0.5 * (P["G"] + P["K"])
    n = rot(pose.theta) @ geo.stop_normal
    w_bucket, w_payload, w_link = (np.array([0.0, -mass * G]) for mass in (m.bucket, m.payload, m.link))
    # link about G:  (K - G) x (-F_K) + (c_link - G) x w_link = 0
    # bucket about B: (K - B) x F_K + sum of the moments of the known loads about B = 0
    known = (_cross(c_bucket - P["B"], w_bucket) + _cross(c_payload - P["B"], w_payload)
             + _cross(P["stop"] - P["B"], F_stop * n) + _cross(P["tip"] - P["B"], dig))
    kg, kb = P["K"] - P["G"], P["K"] - P["B"]
    # r x F = r_x F_y - r_y F_x, linear in (F_x, F_y)
    A = np.array([[kg[1], -kg[0]], [-kb[1], kb[0]]])
    b = np.array([-_cross(c_link - P["G"], w_link), -known])
    F_K = np.linalg.solve(A, b)
    F_B = -(F_K + w_bucket + w_payload + F_stop * n + dig)
    assert out["FBx"] == pytest.approx(F_B[0], rel=1e-6)
    assert out["FBy"] == pytest.approx(F_B[1], rel=1e-6)
    assert out["FKx"] == pytest.approx(F_K[0], rel=1e-6)
    # the pair is internal: the frame feels only the weights and the digging force (A, C, H balance them)
    frame = sum(np.array([out[f"{p}x"], out[f"{p}y"]]) for p in ("FA", "FC", "FH"))
    weight = sum(b.mass for b in loader.system.bodies[:PAYLOAD]) * G + m.payload * G
    assert frame == pytest.approx(np.array([-dig[0], weight - dig[1]]), rel=1e-9)
    loader.rack_stop = loader.dig_fx = loader.dig_fy = 0.0


def test_payload_and_rack_stop_enter_linearly(loader):
    """B-pin force is affine in the rack-stop input (superposition through a kinematically driven model)."""
    t = IMPACT_TIMES[0] + 0.01
    values = []
    for f in (0.0, 1e5, 2e5):
        loader.rack_stop = f
        loader.initialize(t)
        values.append(loader.outputs()["FBx"])
    loader.rack_stop = 0.0
    assert values[2] - values[1] == pytest.approx(values[1] - values[0], rel=1e-9)
    assert abs(values[1] - values[0]) > 0.5e5  # the stop loads the B-pin substantially


def test_cycle_poses_match_the_980g_figures():
    geo = LoaderGeometry()
    cyc = Cycle.build(geo)
    for t, height, beta in keyframes():
        if t > 100.0:
            continue
        pose = solve_pose(geo, cyc.lift_length(t)[0], cyc.tilt_length(t)[0])
        assert pose.points["B"][1] == pytest.approx(height, abs=1e-6)
        assert math.degrees(pose.beta) == pytest.approx(beta, abs=1e-4)
    rel = []
    for t in np.arange(0.0, 100.0, 0.05):
        pose = solve_pose(geo, cyc.lift_length(t)[0], cyc.tilt_length(t)[0])
        rel.append(math.degrees(pose.beta - pose.theta))
    stop_angle = RACK_GROUND - math.degrees(arm_angle_for_height(geo, B_GROUND))  # racked at the stop
    assert max(rel) <= stop_angle + 1e-4  # the bucket never passes the rack stop (spline error ~ 2e-6 deg)
    assert cyc.lift.max() / cyc.lift.min() < 1.7 and cyc.tilt.max() / cyc.tilt.min() < 1.7


def test_rack_stop_table():
    table = rack_stop_table()
    t, mean, std = table.T
    assert np.all(np.diff(t) > 0) and t[0] == 0.0 and t[-1] == 100.0
    for ti, peak in zip(IMPACT_TIMES, IMPACT_PEAKS):
        window = (t >= ti - 0.06) & (t <= ti + 0.08)
        assert mean[window].max() == pytest.approx(peak)
        # the reference's sample pairs (t_i, t_i + 0.02), and t_i - 0.02 (the input an output at t_i sees
        # through a 0.02 s held-input step), sit on the plateau of each impact
        m3, s3 = rack_stop_mean_std(np.array([ti - 0.02, ti, ti + 0.02]))
        assert np.allclose(m3, peak, rtol=1e-12) and np.allclose(s3, s3[0])
    quiet = np.ones_like(t, bool)
    for ti in IMPACT_TIMES:
        quiet &= (t < ti - 0.05) | (t > ti + 0.07)
    assert np.all(mean[quiet] == 0.0) and np.all(std[quiet] == 0.0)
    assert np.all(std <= 0.2 * mean + 1e-9)


def test_built_fmu_equals_the_in_process_model(reference_fmus):
    """The FMU built by fmus.build, run by FMPy over an impact, equals WheelLoader.simulate (same held-input
    convention), and FMPy's validation finds nothing."""
    from fmpy import simulate_fmu
    from fmpy.validation import validate_fmu

    fmu = reference_fmus / "WheelLoader.fmu"
    assert validate_fmu(str(fmu)) == []
    tab = rack_stop_table()
    sel = (tab[:, 0] >= 25.0) & (tab[:, 0] <= 28.0)
    signal = np.zeros(sel.sum(), dtype=[("time", float), ("rack_stop", float)])
    signal["time"], signal["rack_stop"] = tab[sel, 0], tab[sel, 1]
    names = ["FBx", "FBy", "FAx", "tilt_force", "bucket_angle", "payload"]
    res = simulate_fmu(str(fmu), start_time=26.0, stop_time=27.2, output_interval=0.02, input=signal,
                       output=names, start_values={"payload_mass": 8000.0})
    model = WheelLoader(LoaderParameters(payload_mass=8000.0))
    ref = model.simulate(27.2, 0.02, rack_stop=lambda s: np.interp(s, signal["time"], signal["rack_stop"]),
                         t0=26.0)
    for name in names:
        assert np.allclose(res[name], ref[name], rtol=1e-9, atol=1e-6), name
    assert res["payload"][-1] == pytest.approx(8000.0)


def test_impulse_outputs():
    """rack_stop_impulse integrates the held input exactly (0.09 s x peak per pulse on a 0.01 s grid), and
    the B-pin impulse grows by dFBx/dF times it (superposition)."""
    model = WheelLoader(kinematics={})
    stop = lambda s: float(rack_stop_mean_std(np.array([s]))[0][0])  # noqa: E731
    with_stop = model.simulate(27.0, 0.01, rack_stop=stop, t0=26.6)
    without = model.simulate(27.0, 0.01, t0=26.6)
    assert with_stop["rack_stop_impulse"][-1] == pytest.approx(0.09 * IMPACT_PEAKS[0], rel=1e-9)
    model.rack_stop = 0.0
    model.initialize(IMPACT_TIMES[0])
    f0 = model.outputs()["FBx"]
    model.rack_stop = 1.0
    model.initialize(IMPACT_TIMES[0])
    gain = model.outputs()["FBx"] - f0
    extra = with_stop["FBx_impulse"][-1] - without["FBx_impulse"][-1]
    assert extra == pytest.approx(gain * 0.09 * IMPACT_PEAKS[0], rel=1e-6)


@pytest.mark.parametrize("t", (5.0, IMPACT_TIMES[0] + 0.01, 31.6, 32.7, 36.0))
def test_fast_outputs_equal_the_engine_reactions(t):
    """The outputs are combinations of five per-time load responses (exact: the multipliers are linear in
    the payload and the inputs); they must equal System.reaction on the engine's multipliers."""
    model = WheelLoader(LoaderParameters(payload_mass=8700.0))
    model.rack_stop, model.dig_fx, model.dig_fy = 123e3, -45e3, 77e3
    model.initialize(t)
    fast, engine = model.outputs(), model.engine_outputs()
    scale = max(abs(v) for v in engine.values())
    for name, value in engine.items():
        assert fast[name] == pytest.approx(value, abs=1e-10 * scale), name


def test_cycle_table_in_one_pass_equals_the_pointwise_inverse_kinematics():
    """Cycle.build's vectorised length table (geometry.lift_lengths / tilt_lengths) against the pointwise
    lift_length_for / tilt_length_for along Cycle.pose, on the default geometry and on one with every pin
    moved by a few millimetres (the tolerance study's case)."""
    from dataclasses import replace

    from fmus.loader.geometry import lift_length_for, tilt_length_for

    moved = replace(LoaderGeometry(), A=(-0.447, 2.104), H=(0.204, 2.146), E=(1.986, 0.553), K=(-0.246, 0.457),
                    link_length=0.904)
    for geo in (LoaderGeometry(), moved):
        cyc = Cycle.build(geo)
        tilt = None
        for n in range(0, len(cyc.times), 7):
            theta, rel = cyc.pose(float(cyc.times[n]))
            assert cyc.lift[n] == pytest.approx(lift_length_for(geo, theta), abs=1e-12)
            tilt = tilt_length_for(geo, theta, theta + rel, near=tilt)
            assert cyc.tilt[n] == pytest.approx(tilt, abs=1e-12)


def test_pin_parameters_reach_the_fmu(reference_fmus):
    """A pin moved through the FMU's parameters (no precomputed table applies) gives the in-process model of
    the same parameters, and the tilt force responds to the tilt-cylinder frame pin."""
    from fmpy import simulate_fmu

    moved = {"H_x": 0.21, "H_y": 2.14, "K_y": 0.465}
    res = simulate_fmu(str(reference_fmus / "WheelLoader.fmu"), start_time=26.7, stop_time=26.9, output_interval=0.02,
                       output=["FBx", "tilt_force", "lift_force"], start_values=moved)
    ref = WheelLoader(LoaderParameters(**moved)).simulate(26.9, 0.02, t0=26.7)
    default = WheelLoader().simulate(26.9, 0.02, t0=26.7)
    for name in ("FBx", "tilt_force", "lift_force"):
        np.testing.assert_allclose(res[name], ref[name], rtol=1e-12, atol=1e-6, err_msg=name)
    assert np.abs(ref["tilt_force"] - default["tilt_force"]).max() > 1e3
