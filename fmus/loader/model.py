"""The 980G-class Z-bar loader linkage on the planar multibody engine (fmus/multibody), kinematically driven.

Nine bodies: lift arm, bucket, tilt lever, tilt link, lift cylinder barrel + rod, tilt cylinder barrel + rod,
and the payload (a body welded to the bucket whose mass follows the cycle's fill fraction). Eleven revolute
joints (A, B, E, G, K, C, D, H, F and the payload weld's pin), a weld angle, two sliders (rod in barrel) and
two distance drivers (the cylinder lengths of fmus.loader.cycle): 27 coordinates, 27 equations, 0 DOF. At
every time the engine's kinematic analysis gives q, q', q'' from the drivers and the multipliers from
Phi_q^T lambda = Q^A - M q'' (Eq. 3.17 of the reference), i.e. every pin reaction.

Loads: gravity; the rack-stop force (input rack_stop >= 0 pushes the bucket away from the stop): an equal and
opposite pair at the stop point fixed on the lift arm, along the stop normal fixed in the arm (on the bucket
+F n, on the arm -F n); the digging force (inputs dig_fx, dig_fy, world components) on the bucket's cutting
edge. Inputs are held over a communication step (FMI 2 co-simulation).

Reaction outputs (world components, N, both sides lumped; one side carries half):
  FB = force on the bucket from the lift arm (B-pin)        FA = force on the lift arm from the frame (A-pin)
  FK = force on the bucket from the tilt link               FG = force on the tilt link from the tilt lever
  FE = force on the tilt lever from the lift arm            FF = force on the tilt lever from the tilt rod
  FD = force on the lift arm from the lift rod              FC = force on the lift barrel from the frame
  FH = force on the tilt barrel from the frame
  lift_force, tilt_force: axial cylinder forces, positive pushing (the rod out of the barrel)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from .cycle import Cycle
from .geometry import Pose, rot, solve_pose
from .parameters import LoaderParameters
from .variables import (ARM, BODY_NAMES, BUCKET, INPUT_INFO, KINEMATIC, LEVER, LIFT_BARREL, LIFT_ROD, LINK,  # noqa: F401
                        OUTPUT_INFO,
                        OUTPUTS, PARAMETER_INFO, PAYLOAD, TILT_BARREL, TILT_ROD, UNITS, _LINEAR, _PINS)

if TYPE_CHECKING:
    from collections.abc import Callable

    from ..multibody import State


@dataclass
class _Entry:
    """Per time: the prescribed motion, its kinematic outputs (values in KINEMATIC order), and the linear
    outputs' responses to the five load cases of WheelLoader._load_columns: one flat list, per output in _LINEAR
    order its five coefficients (one list rather than five keeps the objects a process's first run makes, and
    the garbage collector traverses, few)."""

    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    kinematic: list
    response: list


@dataclass
class RackStopPair:
    """Equal and opposite point forces at the stop point fixed on the lift arm, along a normal fixed in the
    arm: +F n on the bucket, -F n on the arm, both applied at the same spatial point (an internal force pair:
    it changes the pin loads of the bucket-arm loop, not the resultant on the machine)."""

    arm: int
    bucket: int
    s_arm: tuple[float, float]       # stop point, arm centroidal frame
    n_arm: tuple[float, float]       # unit normal, arm frame
    fn: callable
    name: str = "rack stop"

    def vectors(self, q) -> tuple[np.ndarray, np.ndarray]:
        ka = 3 * self.arm
        r = rot(q[ka + 2])
        point = np.array([q[ka], q[ka + 1]]) + r @ np.asarray(self.s_arm)
        return point, r @ np.asarray(self.n_arm)

    def add_to(self, Q, q, qd, t: float) -> None:
        force = float(self.fn(t))
        if force == 0.0:
            return
        point, n = self.vectors(q)
        fx, fy = force * n[0], force * n[1]
        for body, sign in ((self.bucket, 1.0), (self.arm, -1.0)):
            k = 3 * body
            rx, ry = point[0] - q[k], point[1] - q[k + 1]
            Q[k] += sign * fx
            Q[k + 1] += sign * fy
            Q[k + 2] += sign * (rx * fy - ry * fx)

    def potential(self, q, qd, t: float) -> float:
        return 0.0


def _sub(p, c) -> tuple[float, float]:
    return (float(p[0]) - float(c[0]), float(p[1]) - float(c[1]))


@dataclass
class WheelLoader:
    """The linkage with a co-simulation interface: initialize(t0), set inputs, advance(t), outputs()."""

    params: LoaderParameters = field(default_factory=LoaderParameters)
    #: time -> _Entry of earlier runs. The motion is prescribed, so the kinematics and the load responses
    #: depend on the geometry and the fixed masses only, not on the payload or the inputs: an FMU instance
    #: shares them between runs. The caller keys the dict by the parameters that shape it.
    kinematics: dict | None = None
    cycle: Cycle | None = None   # a prebuilt cycle of the same geometry (Cycle.build costs ~0.5 s)

    def __post_init__(self) -> None:
        self._payload_slice = slice(3 * PAYLOAD, 3 * PAYLOAD + 3)
        self.rack_stop = 0.0
        self.dig_fx = 0.0
        self.dig_fy = 0.0
        self.applied = 0.0
        self.time = 0.0
        self._current_t, self._current = None, None
        self._impulses = [0.0, 0.0]
        self.geo = self.params.geometry()
        self.mass = self.params.masses()
        if self.cycle is None:
            self.cycle = Cycle.build(self.geo)

    def __getattr__(self, name: str):
        """The engine model (`system`, the joints, `local`) is built on first use: a run whose per-time
        responses are all precomputed (fmus.loader.tables) never needs it, nor the engine's scipy imports."""
        d = self.__dict__
        if name.startswith("__") or "_payload_slice" not in d or "system" in d or d.get("_building"):
            raise AttributeError(name)
        d["_building"] = True
        try:
            self._build()
        finally:
            d["_building"] = False
        return getattr(self, name)

    # -- model ---------------------------------------------------------------------------------------------
    def _build(self) -> None:
        from ..multibody import GROUND, Angle, Distance, PointForce, Revolute, System, Translational, constant

        geo, m = self.geo, self.mass
        s = System(gravity=(0.0, -self.params.g))
        s.add_body("lift arm", m.arm, m.arm_inertia)
        s.add_body("bucket", m.bucket, m.bucket_inertia)
        s.add_body("tilt lever", m.lever, m.lever_inertia)
        s.add_body("tilt link", m.link, m.link_inertia)
        s.add_body("lift barrel", m.lift_barrel, m.lift_barrel_inertia)
        s.add_body("lift rod", m.lift_rod, m.lift_rod_inertia)
        s.add_body("tilt barrel", m.tilt_barrel, m.tilt_barrel_inertia)
        s.add_body("tilt rod", m.tilt_rod, m.tilt_rod_inertia)
        s.add_body("payload", 0.0, 0.0)  # mass set per time from the fill fraction
        # centroidal local coordinates of every pin
        acg, bcg, lcg = geo.arm_cg, geo.bucket_cg, geo.lever_cg
        kcg = (0.5 * geo.link_length, 0.0)
        self.local = {
            ("A", ARM): _sub((0.0, 0.0), acg), ("B", ARM): _sub(geo.B, acg), ("D", ARM): _sub(geo.D, acg),
            ("E", ARM): _sub(geo.E, acg), ("stop", ARM): _sub(geo.stop, acg),
            ("B", BUCKET): _sub((0.0, 0.0), bcg), ("K", BUCKET): _sub(geo.K, bcg), ("tip", BUCKET): _sub(geo.tip, bcg),
            ("P", BUCKET): _sub(geo.payload_cg, bcg),
            ("E", LEVER): _sub((0.0, 0.0), lcg), ("F", LEVER): _sub(geo.F, lcg), ("G", LEVER): _sub(geo.G, lcg),
            ("G", LINK): _sub((0.0, 0.0), kcg), ("K", LINK): _sub((geo.link_length, 0.0), kcg),
            ("C", LIFT_BARREL): (-geo.lift_barrel_cg, 0.0), ("D", LIFT_ROD): (geo.lift_rod_cg, 0.0),
            ("H", TILT_BARREL): (-geo.tilt_barrel_cg, 0.0), ("F", TILT_ROD): (geo.tilt_rod_cg, 0.0),
        }
        L = self.local
        self.pin_A = s.add(Revolute(ARM, L["A", ARM], GROUND, geo.A, name="A"))
        self.pin_B = s.add(Revolute(ARM, L["B", ARM], BUCKET, L["B", BUCKET], name="B"))
        self.pin_E = s.add(Revolute(ARM, L["E", ARM], LEVER, L["E", LEVER], name="E"))
        self.pin_G = s.add(Revolute(LEVER, L["G", LEVER], LINK, L["G", LINK], name="G"))
        self.pin_K = s.add(Revolute(LINK, L["K", LINK], BUCKET, L["K", BUCKET], name="K"))
        self.pin_C = s.add(Revolute(LIFT_BARREL, L["C", LIFT_BARREL], GROUND, geo.C, name="C"))
        self.pin_D = s.add(Revolute(LIFT_ROD, L["D", LIFT_ROD], ARM, L["D", ARM], name="D"))
        self.pin_H = s.add(Revolute(TILT_BARREL, L["H", TILT_BARREL], GROUND, geo.H, name="H"))
        self.pin_F = s.add(Revolute(TILT_ROD, L["F", TILT_ROD], LEVER, L["F", LEVER], name="F"))
        self.slide_lift = s.add(Translational(LIFT_ROD, LIFT_BARREL, L["D", LIFT_ROD], L["C", LIFT_BARREL],
                                              normal=(0.0, 1.0), name="lift slider"))
        self.slide_tilt = s.add(Translational(TILT_ROD, TILT_BARREL, L["F", TILT_ROD], L["H", TILT_BARREL],
                                              normal=(0.0, 1.0), name="tilt slider"))
        self.drive_lift = s.add(Distance(LIFT_BARREL, L["C", LIFT_BARREL], LIFT_ROD, L["D", LIFT_ROD],
                                         self.cycle.lift_length, name="lift cylinder"))
        self.drive_tilt = s.add(Distance(TILT_BARREL, L["H", TILT_BARREL], TILT_ROD, L["F", TILT_ROD],
                                         self.cycle.tilt_length, name="tilt cylinder"))
        self.weld_pin = s.add(Revolute(PAYLOAD, (0.0, 0.0), BUCKET, L["P", BUCKET], name="payload pin"))
        self.weld_angle = s.add(Angle(PAYLOAD, constant(0.0), BUCKET, name="payload weld"))
        n = math.radians(geo.stop_normal_deg)
        self.stop_force = s.add_force(RackStopPair(ARM, BUCKET, L["stop", ARM], (math.cos(n), math.sin(n)),
                                                   lambda t: self.rack_stop))
        self.dig_force = s.add_force(PointForce(BUCKET, L["tip", BUCKET], lambda t: (self.dig_fx, self.dig_fy),
                                                name="digging force"))
        self.system = s.finalize()

    def set_fill(self, t: float) -> float:
        """Put the payload mass of time t into the engine's mass vector (the payload body is rigid with the
        bucket; the momentum the material brings in while filling is neglected: the bucket is slow then)."""
        mp = self.params.payload_mass * self.cycle.fill(t)
        self.system.mass_diag[self._payload_slice] = (mp, mp, mp * self.mass.payload_gyration2)
        return mp

    def guess(self, t: float) -> np.ndarray:
        """Consistent coordinates from the closed-form kinematics (the engine's Newton start)."""
        pose = solve_pose(self.geo, self.cycle.lift_length(t)[0], self.cycle.tilt_length(t)[0])
        return self.coordinates(pose)

    def coordinates(self, pose: Pose) -> np.ndarray:
        geo, P = self.geo, pose.points
        q = np.zeros(self.system.n)

        def put(body: int, origin: np.ndarray, angle: float, cg) -> None:
            q[3 * body:3 * body + 2] = origin + rot(angle) @ np.asarray(cg, dtype=float)
            q[3 * body + 2] = angle

        put(ARM, P["A"], pose.theta, geo.arm_cg)
        put(BUCKET, P["B"], pose.beta, geo.bucket_cg)
        put(LEVER, P["E"], pose.psi, geo.lever_cg)
        put(LINK, P["G"], pose.link_angle, (0.5 * geo.link_length, 0.0))
        put(LIFT_BARREL, P["C"], pose.lift_angle, (geo.lift_barrel_cg, 0.0))
        put(LIFT_ROD, P["D"], pose.lift_angle, (-geo.lift_rod_cg, 0.0))
        put(TILT_BARREL, P["H"], pose.tilt_angle, (geo.tilt_barrel_cg, 0.0))
        put(TILT_ROD, P["F"], pose.tilt_angle, (-geo.tilt_rod_cg, 0.0))
        put(PAYLOAD, P["B"], pose.beta, geo.payload_cg)
        return q

    # -- the engine path (every multiplier, for validation) ------------------------------------------------
    def analyse(self, t: float, q_guess: np.ndarray | None = None) -> State:
        """Kinematic analysis at t by the engine, multipliers for the current payload fill and inputs."""
        from ..multibody import kinematic_analysis

        self.set_fill(t)
        return kinematic_analysis(self.system, t, self.guess(t) if q_guess is None else q_guess)

    @property
    def state(self) -> State:
        """The engine's full state at the current time and inputs (what the outputs are computed from)."""
        return self.analyse(self.time, self._entry_at(self.time).q)

    # -- the fast path: outputs as exact linear combinations of per-time load responses --------------------
    def _load_columns(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, t: float) -> np.ndarray:
        """Right-hand sides Q - M q'' of Phi_q^T lambda = Q - M q'' (n, 5) for: the empty machine, 1 kg of
        payload, 1 N of rack stop, 1 N of digging force along x and along y. The multipliers, hence every
        reaction, are linear in these (the motion is prescribed), so the outputs of any payload and inputs
        are exact combinations of five responses."""
        s, k = self.system, self._payload_slice
        saved = (self.rack_stop, self.dig_fx, self.dig_fy, s.mass_diag[k].copy())
        cols = np.zeros((s.n, 5))
        try:
            self.rack_stop = self.dig_fx = self.dig_fy = 0.0
            s.mass_diag[k] = 0.0
            cols[:, 0] = s.applied_forces(q, qd, t) - s.mass_diag * qdd
            ql, qdl = q.tolist(), qd.tolist()
            cols[k, 1] = (0.0, -self.params.g, 0.0)
            cols[k, 1] -= np.array([1.0, 1.0, self.mass.payload_gyration2]) * qdd[k]
            for col, attr in ((2, "rack_stop"), (3, "dig_fx"), (4, "dig_fy")):
                setattr(self, attr, 1.0)
                self.stop_force.add_to(cols[:, col], ql, qdl, t)
                self.dig_force.add_to(cols[:, col], ql, qdl, t)
                setattr(self, attr, 0.0)
        finally:
            self.rack_stop, self.dig_fx, self.dig_fy, s.mass_diag[k] = saved
        return cols

    def _linear_map(self, J: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Rows mapping the multipliers to the linear outputs (_LINEAR): the force on a body through a
        constraint is -Phi_q(body block)^T lambda (the engine's System.reaction convention)."""
        rows = []
        for _, attr, body in _PINS.values():
            con, k = getattr(self, attr), 3 * body
            for c in (0, 1):
                row = np.zeros(self.system.m)
                row[con.row:con.row + con.n_eq] = -J[con.row:con.row + con.n_eq, k + c]
                rows.append(row)
        for driver, rod, barrel in ((self.drive_lift, LIFT_ROD, LIFT_BARREL), (self.drive_tilt, TILT_ROD, TILT_BARREL)):
            phi, k = q[3 * barrel + 2], 3 * rod
            row = np.zeros(self.system.m)
            row[driver.row] = -(J[driver.row, k] * math.cos(phi) + J[driver.row, k + 1] * math.sin(phi))
            rows.append(row)
        return np.array(rows)

    def _entry(self, t: float, q_guess: Callable[[], np.ndarray] | None) -> _Entry:
        """The per-time responses, computed once per geometry (cached in `kinematics` when given); q_guess
        gives the Newton start only when they must be computed (a cached time needs none: making it at
        every step cost ~20 % of a run on the stored grid), None for the closed-form kinematics."""
        key = round(t, 9)
        hit = None if self.kinematics is None else self.kinematics.get(key)
        if hit is not None:
            return hit
        from scipy.linalg import lapack

        from ..multibody import kinematic_analysis

        st = kinematic_analysis(self.system, t, self.guess(t) if q_guess is None else q_guess())
        lu, piv, info = lapack.dgetrf(st.J)
        cols = self._load_columns(st.q, st.qd, st.qdd, t)
        # one column at a time: a multi-column dgetrs was ~700x slower here (OpenBLAS threading)
        lam = np.column_stack([lapack.dgetrs(lu, piv, cols[:, i].copy(), trans=1)[0] for i in range(5)])
        q = st.q
        theta, beta = q[3 * ARM + 2], q[3 * BUCKET + 2]
        bx, by = self.local["B", ARM]
        kin = [  # in KINEMATIC order
            math.degrees(math.remainder(beta, 2 * math.pi)),            # bucket_angle
            math.degrees(math.remainder(theta, 2 * math.pi)),           # arm_angle
            math.degrees(math.remainder(beta - theta, 2 * math.pi)),    # relative_angle
            float(q[3 * ARM + 1] + math.sin(theta) * bx + math.cos(theta) * by),   # B_height
            self.cycle.lift_length(t)[0], self.cycle.tilt_length(t)[0],  # lift_length, tilt_length
            float(st.phi_norm),                                         # constraint_violation
        ]
        entry = _Entry(q, st.qd, st.qdd, kin, (self._linear_map(st.J, q) @ lam).ravel().tolist())
        if self.kinematics is not None:
            self.kinematics[key] = entry
        return entry

    def _entry_at(self, t: float) -> _Entry:
        return self._current if self._current_t == t else self._entry(t, None)

    def _compute(self, entry: _Entry, t: float) -> dict[str, float]:
        # plain floats: numpy's elementwise form gives the same bits but costs ~30 % more per step (22 values)
        mp = self.params.payload_mass * self.cycle.fill(t)
        f, dx, dy = self.applied, self.dig_fx, self.dig_fy
        r = iter(entry.response)   # five coefficients per output
        out = {name: a + mp * b + f * c + dx * d + dy * e for name, a, b, c, d, e in zip(_LINEAR, r, r, r, r, r)}
        out["FB"] = math.hypot(out["FBx"], out["FBy"])
        out.update(zip(KINEMATIC, entry.kinematic))
        out["payload"] = mp
        out["rack_stop_applied"] = float(f)
        out["FBx_impulse"], out["rack_stop_impulse"] = self._impulses
        return out

    # -- co-simulation interface ---------------------------------------------------------------------------
    def initialize(self, t0: float = 0.0) -> None:
        self.applied = self.rack_stop
        self.time = round(float(t0), 9)
        self._impulses = [0.0, 0.0]
        self._current_t, self._current = self.time, self._entry(self.time, None)
        self._out = self._compute(self._current, self.time)

    def advance(self, t_end: float) -> None:
        """Outputs at t_end with the inputs held since the last communication point. Times count to the
        nanosecond (the key of the per-time responses): a master's start + n h or t + (next - t) and this
        model's own grid then give the same outputs bit for bit."""
        t_end = round(float(t_end), 9)
        e = self._current
        dt = t_end - self.time
        self.applied = self.rack_stop
        entry = self._entry(t_end, lambda: e.q + dt * e.qd + 0.5 * dt * dt * e.qdd)
        self.time = float(t_end)
        self._current_t, self._current = self.time, entry
        old, new = self._out, self._compute(entry, self.time)
        # impulses: correlation-sensitive outputs (the pointwise B-pin force of this algebraic model is not)
        self._impulses[0] += 0.5 * dt * (old["FBx"] + new["FBx"])
        self._impulses[1] += 0.5 * dt * (old["rack_stop_applied"] + new["rack_stop_applied"])
        new["FBx_impulse"], new["rack_stop_impulse"] = self._impulses
        self._out = new

    def outputs(self) -> dict[str, float]:
        """All output variables at the current time (names as in the FMU)."""
        return dict(self._out)

    def engine_outputs(self) -> dict[str, float]:
        """The linear outputs straight from the engine's multipliers and System.reaction (for the tests)."""
        st, s = self.state, self.system
        out: dict[str, float] = {}
        for name, (_, attr, body) in _PINS.items():
            fx, fy, _ = s.reaction(getattr(self, attr), st.lam, st.q, body, J=st.J)
            out[name + "x"], out[name + "y"] = fx, fy
        for name, driver, rod, barrel in (("lift_force", self.drive_lift, LIFT_ROD, LIFT_BARREL),
                                          ("tilt_force", self.drive_tilt, TILT_ROD, TILT_BARREL)):
            fx, fy, _ = s.reaction(driver, st.lam, st.q, rod, J=st.J)
            phi = st.q[3 * barrel + 2]
            out[name] = fx * math.cos(phi) + fy * math.sin(phi)
        return out

    def simulate(self, t_end: float, dt: float, rack_stop=None, dig=None, t0: float = 0.0) -> dict[str, np.ndarray]:
        """Run on the grid t0 + i dt like FMPy's co-simulation loop (inputs at t_i held over [t_i, t_i+1))."""
        n = int(round((t_end - t0) / dt))
        self.rack_stop = 0.0 if rack_stop is None else float(rack_stop(t0))
        self.initialize(t0)
        rows, times = [self.outputs()], [t0]
        for i in range(n):
            t = t0 + i * dt
            self.rack_stop = 0.0 if rack_stop is None else float(rack_stop(t))
            self.dig_fx, self.dig_fy = (0.0, 0.0) if dig is None else dig(t)
            self.advance(t0 + (i + 1) * dt)
            rows.append(self.outputs())
            times.append(t0 + (i + 1) * dt)
        res = {name: np.array([r[name] for r in rows]) for name in OUTPUTS}
        res["time"] = np.array(times)
        return res

