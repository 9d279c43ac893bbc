"""Static equilibrium of the wheel-loader linkage by a second formulation, against the DAE's multipliers.

At a held pose (q' = q'' = 0) the cylinder forces follow from the principle of virtual work on the
closed-form kinematics alone (fmus.loader.geometry.solve_pose: triangles and one four-bar, no multibody
engine): release the two length drivers, and for a virtual change of either cylinder length the work of
gravity, the rack-stop pair and the digging force is balanced by f dL, so f = -dW/dL (central differences).
The frame pins then follow from two free bodies per cylinder (barrel + rod: forces and moments about the
frame pin, plus the rod's axial balance with the driver force) and the whole machine's force balance (A-pin).
The model's outputs come from the Lagrange multipliers of the 27 x 27 kinematic analysis."""

from __future__ import annotations

import numpy as np
import pytest

from fmus.loader.cycle import IMPACT_TIMES
from fmus.loader.geometry import rot, solve_pose
from fmus.loader.model import LoaderParameters, WheelLoader

G = 9.81
STEP = 1e-6   # m: central-difference step of the cylinder lengths


def _cross(a, b) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def body_points(model: WheelLoader, lift: float, tilt: float, stop_on_bucket: np.ndarray) -> dict[str, np.ndarray]:
    """World centroids of every body and the load points, from the closed-form pose of two cylinder lengths."""
    geo = model.geo
    pose = solve_pose(geo, lift, tilt)
    P = pose.points
    rb, ra, rl = rot(pose.beta), rot(pose.theta), rot(pose.psi)
    ul, ut = _unit(P["D"] - P["C"]), _unit(P["F"] - P["H"])
    return {
        "arm": P["A"] + ra @ np.asarray(geo.arm_cg),
        "bucket": P["B"] + rb @ np.asarray(geo.bucket_cg),
        "payload": P["B"] + rb @ np.asarray(geo.payload_cg),
        "lever": P["E"] + rl @ np.asarray(geo.lever_cg),
        "link": 0.5 * (P["G"] + P["K"]),
        "lift_barrel": P["C"] + geo.lift_barrel_cg * ul, "lift_rod": P["D"] - geo.lift_rod_cg * ul,
        "tilt_barrel": P["H"] + geo.tilt_barrel_cg * ut, "tilt_rod": P["F"] - geo.tilt_rod_cg * ut,
        # the stop pair: the material point of the bucket at the contact, and the arm's stop point and normal
        "stop_bucket": P["B"] + rb @ stop_on_bucket, "stop_arm": P["stop"],
        "normal": ra @ geo.stop_normal, "tip": P["tip"],
        **{k: P[k] for k in ("C", "D", "H", "F")},
    }


def virtual_work(model: WheelLoader, pts: dict, base: dict, stop: float, dig: np.ndarray) -> float:
    """Work of gravity, the stop pair and the digging force from the configuration `base` to `pts`."""
    m = model.mass
    weights = {"arm": m.arm, "bucket": m.bucket, "payload": m.payload, "lever": m.lever, "link": m.link,
               "lift_barrel": m.lift_barrel, "lift_rod": m.lift_rod, "tilt_barrel": m.tilt_barrel,
               "tilt_rod": m.tilt_rod}
    work = -G * sum(mass * (pts[k][1] - base[k][1]) for k, mass in weights.items())
    relative = (pts["stop_bucket"] - base["stop_bucket"]) - (pts["stop_arm"] - base["stop_arm"])
    work += stop * float(base["normal"] @ relative)   # +F n on the bucket, -F n on the arm
    return work + float(dig @ (pts["tip"] - base["tip"]))


def cylinder_free_body(pts: dict, force: float, barrel: str, rod: str, frame: str, body: str,
                       m_barrel: float, m_rod: float) -> tuple[np.ndarray, np.ndarray]:
    """Barrel + rod as one free body: the frame pin force and the force on the rod from the body it drives.

    Unknowns: frame pin force P (2), force on the rod at the body pin R (2). Equations: the forces sum to
    zero, the moments about the frame pin, and the rod's axial balance: R . u + force + W_rod . u = 0
    (the slider transmits no axial force; the driver pushes the rod out with `force`)."""
    c, d = pts[frame], pts[body]
    u = _unit(d - c)
    wb, wr = np.array([0.0, -m_barrel * G]), np.array([0.0, -m_rod * G])
    A = np.array([[1.0, 0.0, 1.0, 0.0],
                  [0.0, 1.0, 0.0, 1.0],
                  [0.0, 0.0, -(d - c)[1], (d - c)[0]],
                  [0.0, 0.0, u[0], u[1]]])
    b = np.array([-(wb + wr)[0], -(wb + wr)[1],
                  -(_cross(pts[barrel] - c, wb) + _cross(pts[rod] - c, wr)),
                  -force - float(wr @ u)])
    x = np.linalg.solve(A, b)
    return x[:2], x[2:]


# held poses: racked against the stop at ground (a rack-stop hold) and at maximum lift, both with a full bucket
POSES = (IMPACT_TIMES[1] + 0.25, IMPACT_TIMES[2] + 5.15)


@pytest.mark.parametrize("t", POSES)
def test_virtual_work_and_free_bodies_equal_the_multipliers(t):
    model = WheelLoader(LoaderParameters(payload_mass=9100.0))
    stop, dig = 170e3, np.array([-90e3, 50e3])
    model.rack_stop, (model.dig_fx, model.dig_fy) = stop, dig
    model.initialize(t)
    out = model.outputs()
    assert np.max(np.abs(model.state.qdd)) < 1e-6 and np.max(np.abs(model.state.qd)) < 1e-9   # statics
    assert model.cycle.fill(t) == 1.0

    lift, tilt = model.cycle.lift_length(t)[0], model.cycle.tilt_length(t)[0]
    pose = solve_pose(model.geo, lift, tilt)
    stop_on_bucket = rot(-pose.beta) @ (pose.points["stop"] - pose.points["B"])
    base = body_points(model, lift, tilt, stop_on_bucket)
    forces = {}
    for name, (dl, dt) in (("lift_force", (STEP, 0.0)), ("tilt_force", (0.0, STEP))):
        plus = virtual_work(model, body_points(model, lift + dl, tilt + dt, stop_on_bucket), base, stop, dig)
        minus = virtual_work(model, body_points(model, lift - dl, tilt - dt, stop_on_bucket), base, stop, dig)
        forces[name] = -(plus - minus) / (2.0 * STEP)
    m = model.mass
    fc, r_d = cylinder_free_body(base, forces["lift_force"], "lift_barrel", "lift_rod", "C", "D",
                                 m.lift_barrel, m.lift_rod)
    fh, r_f = cylinder_free_body(base, forces["tilt_force"], "tilt_barrel", "tilt_rod", "H", "F",
                                 m.tilt_barrel, m.tilt_rod)
    weight = float(np.sum(model.system.mass_diag[0::3])) * G   # every body, the payload at its fill
    fa = -(fc + fh + dig + np.array([0.0, -weight]))          # the whole machine: frame pins A, C, H

    scale = max(abs(v) for k, v in out.items() if k.startswith("F") or k.endswith("_force"))
    tol = 1e-6 * scale   # central differences of a smooth closed form: error ~ STEP^2
    assert out["lift_force"] == pytest.approx(forces["lift_force"], abs=tol)
    assert out["tilt_force"] == pytest.approx(forces["tilt_force"], abs=tol)
    for name, value in (("FC", fc), ("FH", fh), ("FA", fa), ("FD", -r_d), ("FF", -r_f)):
        assert np.allclose([out[name + "x"], out[name + "y"]], value, rtol=0, atol=tol), (name, value)
    assert np.linalg.norm(fa) > 1e5 and abs(forces["lift_force"]) + abs(forces["tilt_force"]) > 1e5   # far above tol


def test_cylinders_stay_within_their_hydraulic_capacity_at_the_impacts():
    """The tilt geometry's requirement (fmus/loader/README.md, plausibility): at every impact, at the mean
    + 2 std rack-stop force, the lift cylinders push (no tension while they hold the arm) and neither
    cylinder exceeds bore area x relief pressure of this class (~1.4 MN lift, ~1.05 MN tilt, estimates)."""
    from fmus.loader.cycle import IMPACT_PEAKS, IMPACT_SCATTER

    model = WheelLoader()
    for ti, peak, scatter in zip(IMPACT_TIMES, IMPACT_PEAKS, IMPACT_SCATTER):
        model.rack_stop = peak * (1.0 + 2.0 * scatter)
        model.initialize(ti)
        out = model.outputs()
        assert 0.0 < out["lift_force"] < 1.4e6, (ti, out["lift_force"])
        assert 0.0 < out["tilt_force"] < 1.05e6, (ti, out["tilt_force"])
