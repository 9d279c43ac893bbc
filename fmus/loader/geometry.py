"""Geometry, mass properties and closed-form position kinematics of a 980G-class Z-bar loader linkage.

World frame = front frame (non-engine end frame, NEEF), which is ground: origin on the ground below the front
axle, x forward, y up, angles counter-clockwise (a positive bucket rotation racks the bucket back, lip up).
Body frames:
  lift arm   origin A-pin, x-axis towards the B-pin             (angle theta: arm angle above horizontal)
  bucket     origin B-pin, x-axis parallel to the bucket floor  (angle beta: the floor angle; rack back > 0,
             dump < 0, as in Caterpillar's 'rack back @ ...' and 'dump angle @ maximum lift' figures)
  tilt lever origin at its pivot E on the lift arm, x-axis towards F (tilt cylinder rod pin)
  tilt link  origin at G (lever end), x-axis towards K (bucket pin)
  cylinders  barrel origin at its frame pin, rod origin at its body pin; both x-axes along the cylinder, from
             the frame pin towards the rod pin
Left and right sides are lumped: every mass and inertia is the sum of both sides, every force the sum of both
sides; per-side pin forces are half (the linkage is symmetric about the machine's centre plane, loads in that
plane). The numbers and their reasons are in fmus/loader/README.md.

The closed-form kinematics here (triangles and one four-bar) are independent of the multibody engine: they
seed its Newton solve and check it in the tests.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

Vec = tuple[float, float]


def rot(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


def _angle(v: np.ndarray) -> float:
    return math.atan2(v[1], v[0])


def _apex_angle(a: float, b: float, c: float) -> float:
    """Angle between sides a and b of a triangle whose third side is c (law of cosines)."""
    cos_g = (a * a + b * b - c * c) / (2.0 * a * b)
    if not -1.0 <= cos_g <= 1.0:
        raise ValueError(f"linkage cannot close: triangle sides {a:.4f}, {b:.4f}, {c:.4f}")
    return math.acos(cos_g)


@dataclass(frozen=True)
class LoaderGeometry:
    """Pin positions [m] (frame points in world coordinates, the others in their body frames) and masses."""

    # front frame (ground) pins
    A: Vec = (-0.450, 2.100)        # lift arm pivot (A-pin)
    C: Vec = (-0.200, 1.300)        # lift cylinder barrel pin
    H: Vec = (0.200, 2.150)         # tilt cylinder barrel pin (on the loader tower, ahead of the A-pin)
    # lift arm (origin A, x towards B)
    B: Vec = (3.350, 0.000)         # bucket pin (B-pin)
    D: Vec = (2.200, -0.300)        # lift cylinder rod pin
    E: Vec = (1.990, 0.550)         # tilt lever pivot
    stop: Vec = (2.950, 0.280)      # rack stop contact point on the lift arm
    stop_normal_deg: float = 55.0   # direction of the stop force on the bucket, in the arm frame
    arm_cg: Vec = (1.600, 0.100)
    # tilt lever (origin E, x towards F)
    F: Vec = (1.000, 0.000)         # tilt cylinder rod pin
    G: Vec = (-0.985, 0.174)        # tilt link pin (1.000 m from E, 190 deg from E-F: a lever bent by 10 deg)
    lever_cg: Vec = (0.000, 0.090)
    # tilt link (G to K)
    link_length: float = 0.900
    # bucket (origin B, x along the floor)
    K: Vec = (-0.250, 0.460)        # tilt link pin
    tip: Vec = (1.650, -0.450)      # cutting edge (digging force acts here)
    bucket_cg: Vec = (0.550, 0.100)
    payload_cg: Vec = (0.750, 0.200)
    # cylinders: centre of mass distance from the barrel's frame pin / from the rod's body pin
    lift_barrel_cg: float = 0.700
    lift_rod_cg: float = 0.600
    tilt_barrel_cg: float = 0.650
    tilt_rod_cg: float = 0.550
    # assembly branches (which side of a triangle the moving pin lies on; fixed by the design)
    lift_branch: int = 1
    tilt_branch: int = -1
    link_branch: int = -1

    @property
    def stop_normal(self) -> np.ndarray:
        a = math.radians(self.stop_normal_deg)
        return np.array([math.cos(a), math.sin(a)])


@dataclass(frozen=True)
class LoaderMasses:
    """Lumped (both sides) masses [kg] and centroidal inertias [kg m^2] about the axis normal to the plane."""

    arm: float = 4200.0
    arm_inertia: float = 4200.0 * (3.6**2 + 0.5**2) / 12.0
    bucket: float = 3400.0
    bucket_inertia: float = 3400.0 * (1.7**2 + 1.3**2) / 12.0
    lever: float = 650.0
    lever_inertia: float = 650.0 * 2.0**2 / 12.0
    link: float = 260.0
    link_inertia: float = 260.0 * 1.48**2 / 12.0
    lift_barrel: float = 640.0
    lift_barrel_inertia: float = 640.0 * 1.4**2 / 12.0
    lift_rod: float = 300.0
    lift_rod_inertia: float = 300.0 * 1.3**2 / 12.0
    tilt_barrel: float = 700.0
    tilt_barrel_inertia: float = 700.0 * 1.3**2 / 12.0
    tilt_rod: float = 320.0
    tilt_rod_inertia: float = 320.0 * 1.2**2 / 12.0
    payload: float = 9500.0
    # the payload is a heap of material moving with the bucket: a block of about 1.5 m x 1.1 m
    payload_gyration2: float = (1.5**2 + 1.1**2) / 12.0


@dataclass
class Pose:
    """World positions of every pin and the body angles for one cylinder-length pair."""

    theta: float                  # lift arm angle
    psi: float                    # tilt lever angle (E -> F)
    beta: float                   # bucket floor angle
    lift_angle: float             # lift cylinder axis angle (C -> D)
    tilt_angle: float             # tilt cylinder axis angle (H -> F)
    link_angle: float             # tilt link axis angle (G -> K)
    points: dict[str, np.ndarray] = field(default_factory=dict)


def arm_point(geo: LoaderGeometry, theta: float, local: Vec) -> np.ndarray:
    return np.asarray(geo.A) + rot(theta) @ np.asarray(local)


def solve_pose(geo: LoaderGeometry, lift_length: float, tilt_length: float) -> Pose:
    """Forward position kinematics: lift arm from the lift triangle A-C-D, tilt lever from the tilt triangle
    E-H-F, bucket from the four-bar E-G-K-B."""
    a, c, h = (np.asarray(p, dtype=float) for p in (geo.A, geo.C, geo.H))
    d_loc, e_loc, b_loc = (np.asarray(p, dtype=float) for p in (geo.D, geo.E, geo.B))
    # lift: angle of A->D in the world = angle(A->C) + branch * apex angle at A
    ac = c - a
    gamma = _apex_angle(np.linalg.norm(ac), np.linalg.norm(d_loc), lift_length)
    theta = _angle(ac) + geo.lift_branch * gamma - _angle(d_loc)
    e = a + rot(theta) @ e_loc
    b = a + rot(theta) @ b_loc
    d = a + rot(theta) @ d_loc
    # tilt lever: angle of E->F = angle(E->H) + branch * apex angle at E
    f_loc, g_loc = np.asarray(geo.F, dtype=float), np.asarray(geo.G, dtype=float)
    eh = h - e
    gamma = _apex_angle(np.linalg.norm(eh), np.linalg.norm(f_loc), tilt_length)
    psi = _angle(eh) + geo.tilt_branch * gamma - _angle(f_loc)
    f = e + rot(psi) @ f_loc
    g = e + rot(psi) @ g_loc
    # four-bar: K at distance link_length from G and |K_loc| from B
    k_loc = np.asarray(geo.K, dtype=float)
    bg = g - b
    gamma = _apex_angle(np.linalg.norm(bg), np.linalg.norm(k_loc), geo.link_length)
    beta = _angle(bg) + geo.link_branch * gamma - _angle(k_loc)
    k = b + rot(beta) @ k_loc
    pts = {
        "A": a, "B": b, "C": c, "D": d, "E": e, "F": f, "G": g, "H": h, "K": k,
        "tip": b + rot(beta) @ np.asarray(geo.tip),
        "stop": a + rot(theta) @ np.asarray(geo.stop),
    }
    theta, psi, beta = (math.remainder(a, 2.0 * math.pi) for a in (theta, psi, beta))
    return Pose(theta=theta, psi=psi, beta=beta, lift_angle=_angle(d - c), tilt_angle=_angle(f - h),
                link_angle=_angle(k - g), points=pts)


def lift_length_for(geo: LoaderGeometry, theta: float) -> float:
    """Inverse kinematics of the lift cylinder: its length for an arm angle."""
    return float(np.linalg.norm(arm_point(geo, theta, geo.D) - np.asarray(geo.C)))


def _branch_side(origin: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Sign of the rotation from origin->a to origin->b (which side of a triangle a pin lies on)."""
    u, v = a - origin, b - origin
    return math.copysign(1.0, u[0] * v[1] - u[1] * v[0])


def tilt_length_for(geo: LoaderGeometry, theta: float, beta: float, near: float | None = None) -> float:
    """Inverse kinematics of the tilt cylinder: its length for an arm angle and a bucket floor angle.

    A length is valid when solve_pose maps it back to this pose on its assembly branches (the side of K
    from B->G is link_branch, the side of F from E->H is tilt_branch). Where two lever positions are both
    valid, `near` (the previous length along a path) picks the continuous one.
    """
    a = np.asarray(geo.A, dtype=float)
    b = a + rot(theta) @ np.asarray(geo.B)
    e = a + rot(theta) @ np.asarray(geo.E)
    h = np.asarray(geo.H, dtype=float)
    k = b + rot(beta) @ np.asarray(geo.K)
    f_loc, g_loc = np.asarray(geo.F), np.asarray(geo.G)
    ek = k - e
    gamma = _apex_angle(np.linalg.norm(ek), np.linalg.norm(g_loc), geo.link_length)
    valid = []
    for sign in (1, -1):
        psi = _angle(ek) + sign * gamma - _angle(g_loc)
        g = e + rot(psi) @ g_loc
        f = e + rot(psi) @ f_loc
        if _branch_side(b, g, k) == geo.link_branch and _branch_side(e, h, f) == geo.tilt_branch:
            valid.append(float(np.linalg.norm(f - h)))
    if not valid:
        raise ValueError(f"no tilt cylinder length reaches bucket angle {math.degrees(beta):.2f} deg "
                         f"at arm angle {math.degrees(theta):.2f} deg on this assembly")
    if near is None:
        return valid[0]
    return min(valid, key=lambda length: abs(length - near))


def _rotate(angles: np.ndarray, local) -> np.ndarray:
    """rot(angle) @ local for every angle: (n, 2)."""
    x, y = float(local[0]), float(local[1])
    c, s = np.cos(angles), np.sin(angles)
    return np.column_stack([c * x - s * y, s * x + c * y])


def _apex_angles(a: np.ndarray, b: float, c: float) -> np.ndarray:
    cos_g = (a * a + b * b - c * c) / (2.0 * a * b)
    if np.any(np.abs(cos_g) > 1.0):
        i = int(np.argmax(np.abs(cos_g)))
        raise ValueError(f"linkage cannot close: triangle sides {a[i]:.4f}, {b:.4f}, {c:.4f}")
    return np.arccos(cos_g)


def _sides(origin: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    u, v = a - origin, b - origin
    return np.copysign(1.0, u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0])


def lift_lengths(geo: LoaderGeometry, theta: np.ndarray) -> np.ndarray:
    """lift_length_for at every arm angle (Cycle.build's length table in one pass)."""
    return np.linalg.norm(np.asarray(geo.A) + _rotate(theta, geo.D) - np.asarray(geo.C), axis=1)


def tilt_lengths(geo: LoaderGeometry, theta: np.ndarray, beta: np.ndarray) -> np.ndarray:
    """tilt_length_for along a path of poses, in one pass: the valid lever position per pose, and where both
    are valid the one nearest to the previous length (the first pose: the first branch, as near=None)."""
    a = np.asarray(geo.A, dtype=float)
    b, e = a + _rotate(theta, geo.B), a + _rotate(theta, geo.E)
    h = np.asarray(geo.H, dtype=float)
    k = b + _rotate(beta, geo.K)
    ek = k - e
    g_loc = np.asarray(geo.G, dtype=float)
    gamma = _apex_angles(np.linalg.norm(ek, axis=1), float(np.linalg.norm(g_loc)), geo.link_length)
    lengths, valid = [], []
    for sign in (1, -1):
        psi = np.arctan2(ek[:, 1], ek[:, 0]) + sign * gamma - _angle(g_loc)
        g, f = e + _rotate(psi, g_loc), e + _rotate(psi, geo.F)
        valid.append((_sides(b, g, k) == geo.link_branch) & (_sides(e, h[None, :], f) == geo.tilt_branch))
        lengths.append(np.linalg.norm(f - h, axis=1))
    if not np.all(valid[0] | valid[1]):
        i = int(np.argmin(valid[0] | valid[1]))
        raise ValueError(f"no tilt cylinder length reaches bucket angle {math.degrees(beta[i]):.2f} deg "
                         f"at arm angle {math.degrees(theta[i]):.2f} deg on this assembly")
    out = np.where(valid[0], lengths[0], lengths[1])
    for i in np.flatnonzero(valid[0] & valid[1]):
        if i:
            near = out[i - 1]
            out[i] = min((lengths[0][i], lengths[1][i]), key=lambda length: abs(length - near))
    return out


def with_changes(geo: LoaderGeometry, **changes) -> LoaderGeometry:
    return replace(geo, **changes)
