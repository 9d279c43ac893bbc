"""The reference mechanism of the thesis's Figure 3-1 ("Pendulum"), in-process model.

Bodies (index): lift arm 1 (0), bucket 2 (1), rod 3 (2), hydraulic cylinder 4 (3). The lift arm is pinned
to the ground at O = (0, 0); the rod is pinned to the arm at A, L1/3 from O; the bucket is pinned to the
arm's end B and hangs below B at the constant absolute angle phi2 = -pi/2 (= -5 pi/2, Section 3.1); the
cylinder is pinned to the ground at G = (d, 0); rod and cylinder are joined by a slider along the line
A-G, with a TSDA between their centroids (Eqs. 3.6-3.10). 12 coordinates, 11 joint equations.

mode 0 (driven): phi1(t) = amplitude cos(2 pi t / period) is a driving constraint (0 DOF): kinematic
analysis at every time, multipliers from Eq. 3.17.
mode 1 (force-driven): no driver, the mechanism moves under gravity, the TSDA and the actuator force
f_act (1 DOF), integrated by HHT-alpha from phi1(0) = amplitude, phi1_dot(0) = 0.

Reaction outputs (global components, N):
  Fr2 = force on the bucket (2) from the lift arm at B;  Fr3 = force on the rod (3) from the lift arm at A;
  FO = force on the lift arm (1) from the ground at O;   FG = force on the cylinder (4) from the ground at G;
  driver_torque = torque on the lift arm from the driver (N m, counter-clockwise positive; 0 in mode 1);
  tsda_force = f, positive in tension.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from .multibody import (GROUND, HHT, TSDA, Angle, Revolute, State, System, Translational, constant,
                        cosine_driver, kinematic_analysis, solve_dynamics, solve_positions, solve_velocities)


@dataclass
class PendulumParameters:
    """Parameters (SI). Inertias are centroidal; the defaults are slender rods, J = m L^2 / 12."""

    amplitude: float = 0.17453
    period: float = 2.0 * math.pi
    m1: float = 10.0
    m2: float = 1.0
    m3: float = 2.0
    m4: float = 3.0
    J1: float = 10.0 * 10.0**2 / 12.0
    J2: float = 1.0 * 2.0**2 / 12.0
    J3: float = 2.0 * 1.2**2 / 12.0
    J4: float = 3.0 * 1.2**2 / 12.0
    L1: float = 10.0
    Lb: float = 2.0
    Lr: float = 1.2
    Lc: float = 1.2
    d: float = 5.0
    k: float = 4000.0
    c: float = 50.0
    l0: float = 0.70
    g: float = 9.81
    mode: int = 0
    step: float = 1e-3
    alpha: float = -0.1


#: name -> (unit, description) of every parameter, for the FMU's modelDescription
PARAMETER_INFO: dict[str, tuple[str, str]] = {
    "amplitude": ("rad", "driver amplitude: phi1(t) = amplitude cos(2 pi t / period); initial phi1 in mode 1"),
    "period": ("s", "driver period"),
    "m1": ("kg", "mass of the lift arm (body 1)"),
    "m2": ("kg", "mass of the bucket (body 2)"),
    "m3": ("kg", "mass of the rod (body 3)"),
    "m4": ("kg", "mass of the hydraulic cylinder (body 4)"),
    "J1": ("kg.m2", "centroidal moment of inertia of the lift arm"),
    "J2": ("kg.m2", "centroidal moment of inertia of the bucket"),
    "J3": ("kg.m2", "centroidal moment of inertia of the rod"),
    "J4": ("kg.m2", "centroidal moment of inertia of the cylinder"),
    "L1": ("m", "lift arm length O-B (A at L1/3 from O)"),
    "Lb": ("m", "bucket length (centroid Lb/2 below B)"),
    "Lr": ("m", "rod length (A to its far end; centroid at Lr/2 from A)"),
    "Lc": ("m", "cylinder length (G to its far end; centroid at Lc/2 from G)"),
    "d": ("m", "ground pin of the cylinder G = (d, 0)"),
    "k": ("N/m", "TSDA stiffness"),
    "c": ("N.s/m", "TSDA damping"),
    "l0": ("m", "TSDA free length (between the rod and cylinder centroids)"),
    "g": ("m/s2", "gravity, acting along -y"),
    "mode": ("", "0 = kinematically driven (phi1 prescribed), 1 = force-driven (f_act input, HHT)"),
    "step": ("s", "internal step (driven: branch tracking; force-driven: HHT step)"),
    "alpha": ("", "HHT-alpha parameter in [-1/3, 0]"),
}

OUTPUT_INFO: dict[str, tuple[str, str]] = {
    "Fr2x": ("N", "B pin: force on the bucket from the lift arm, x"),
    "Fr2y": ("N", "B pin: force on the bucket from the lift arm, y"),
    "Fr3x": ("N", "A pin: force on the rod from the lift arm, x"),
    "Fr3y": ("N", "A pin: force on the rod from the lift arm, y"),
    "FOx": ("N", "O pin: force on the lift arm from the ground, x"),
    "FOy": ("N", "O pin: force on the lift arm from the ground, y"),
    "FGx": ("N", "G pin: force on the cylinder from the ground, x"),
    "FGy": ("N", "G pin: force on the cylinder from the ground, y"),
    "driver_torque": ("N.m", "torque on the lift arm from the driver (0 in mode 1)"),
    "tsda_force": ("N", "TSDA force k (l - l0) + c l_dot + f_act, positive in tension"),
    **{f"{c}{i}": ("rad" if c == "phi" else "m", f"{c} of body {i} (centroid)")
       for i in range(1, 5) for c in ("x", "y", "phi")},
    "phi1_dot": ("rad/s", "lift arm angular velocity"),
    "phi1_ddot": ("rad/s2", "lift arm angular acceleration"),
    "constraint_violation": ("", "2-norm of the position constraints Phi(q, t)"),
}
OUTPUTS = tuple(OUTPUT_INFO)
INPUT_INFO = {"f_act": ("N", "actuator force added to the TSDA force (positive in tension)")}

ARM, BUCKET, ROD, CYL = 0, 1, 2, 3
_COORD_NAMES = tuple((f"x{i}", f"y{i}", f"phi{i}") for i in range(1, 5))


class Pendulum:
    """The mechanism with a co-simulation interface: initialize(t0), set f_act, advance(t), outputs().

    The internal grid is t0 + k * step whatever the communication points; in mode 1 an output between
    grid points is the cubic Hermite interpolant of (q, q_dot) between the neighbouring HHT steps (the
    step beyond is computed but not committed, so the input set at the next communication point still
    drives it), followed by the index-1 solve for accelerations and multipliers.
    """

    def __init__(self, params: PendulumParameters | None = None, **overrides):
        self.p = replace(params or PendulumParameters(), **overrides)
        self.f_act = 0.0
        self._build()

    # -- model ---------------------------------------------------------------------------------
    def _build(self) -> None:
        p = self.p
        if p.mode not in (0, 1):
            raise ValueError(f"mode must be 0 (driven) or 1 (force-driven), got {p.mode}")
        if not p.step > 0 or not p.period > 0:
            raise ValueError(f"step and period must be positive, got step={p.step}, period={p.period}")
        bad = [n for n in ("m1", "m2", "m3", "m4", "J1", "J2", "J3", "J4", "L1", "Lb", "Lr", "Lc", "d")
               if not getattr(p, n) > 0]
        if bad:
            raise ValueError(f"parameters must be positive: {', '.join(bad)}")
        s = System(gravity=(0.0, -p.g))
        for m, J, name in ((p.m1, p.J1, "lift arm"), (p.m2, p.J2, "bucket"), (p.m3, p.J3, "rod"),
                           (p.m4, p.J4, "cylinder")):
            s.add_body(name, m, J)
        self.pin_O = s.add(Revolute(ARM, (-p.L1 / 2, 0.0), GROUND, (0.0, 0.0), name="O"))
        self.pin_A = s.add(Revolute(ARM, (-p.L1 / 2 + p.L1 / 3, 0.0), ROD, (-p.Lr / 2, 0.0), name="A"))
        self.pin_B = s.add(Revolute(ARM, (p.L1 / 2, 0.0), BUCKET, (-p.Lb / 2, 0.0), name="B"))
        self.pin_G = s.add(Revolute(CYL, (p.Lc / 2, 0.0), GROUND, (p.d, 0.0), name="G"))
        self.slider = s.add(Translational(ROD, CYL, name="slider"))
        self.bucket_angle = s.add(Angle(BUCKET, constant(-math.pi / 2), name="bucket angle"))
        self.driver = None
        if p.mode == 0:
            self.driver = s.add(Angle(ARM, cosine_driver(p.amplitude, p.period), name="driver"))
        self.tsda = s.add_force(TSDA(ROD, (0.0, 0.0), CYL, (0.0, 0.0), p.k, p.c, p.l0,
                                     actuator=lambda t: self.f_act, name="TSDA"))
        self.system = s.finalize()

    def initial_guess(self, phi1: float) -> np.ndarray:
        """A rough configuration for the Newton-Raphson assembly (Table 3-1 style, not consistent)."""
        p = self.p
        c, s = math.cos(phi1), math.sin(phi1)
        ax, ay = p.L1 / 3 * c, p.L1 / 3 * s
        th = math.atan2(-ay, p.d - ax)
        return np.array([p.L1 / 2 * c, p.L1 / 2 * s, phi1,
                         p.L1 * c, p.L1 * s - p.Lb / 2, -math.pi / 2,
                         ax + p.Lr / 2 * math.cos(th), ay + p.Lr / 2 * math.sin(th), th + 0.05,
                         p.d - p.Lc / 2 * math.cos(th), -p.Lc / 2 * math.sin(th), th - 0.05])

    # -- co-simulation interface ---------------------------------------------------------------
    def initialize(self, t0: float = 0.0) -> None:
        p = self.p
        self.t0, self.k = float(t0), 0
        self._eps = 1e-9 * p.step
        if p.mode == 0:
            phi1 = cosine_driver(p.amplitude, p.period)(t0)[0]
            self._grid_state = kinematic_analysis(self.system, t0, self.initial_guess(phi1))
            self.state = self._grid_state
        else:
            phi1 = p.amplitude  # at rest at the driver's initial angle
            fix = {3 * ARM + 2: phi1}
            q = solve_positions(self.system, self.initial_guess(phi1), t0, fixed=fix)
            v = solve_velocities(self.system, q, t0, fixed={3 * ARM + 2: 0.0})
            self.hht = HHT(self.system, p.step, alpha=p.alpha)
            self.hht.initialize(t0, q, v)
            self.state = solve_dynamics(self.system, q, v, t0)
        self.time = float(t0)

    def _grid_time(self, k: int) -> float:
        return self.t0 + k * self.p.step

    def advance(self, t_end: float) -> None:
        """Advance to the communication point t_end (>= current time) with the current f_act."""
        if self.p.mode == 0:
            st = self._grid_state
            while self._grid_time(self.k + 1) <= t_end + self._eps:
                self.k += 1
                st = kinematic_analysis(self.system, self._grid_time(self.k), _predict(st, self._grid_time(self.k)))
            self._grid_state = st
            if abs(t_end - st.t) <= self._eps:
                self.state = st
            else:  # exact kinematics at the communication point, the grid only tracks the branch
                self.state = kinematic_analysis(self.system, t_end, _predict(st, t_end))
        else:
            hht = self.hht
            while self._grid_time(hht.k + 1) <= t_end + self._eps:
                hht.step()
            if abs(t_end - hht.t) <= self._eps:
                q, v = hht.q, hht.v
            else:
                t1, q1, v1, *_ = hht.peek()
                q, v = _hermite(hht.t, hht.q, hht.v, t1, q1, v1, t_end)
            self.state = solve_dynamics(self.system, q, v, t_end)
        self.time = float(t_end)

    def outputs(self) -> dict[str, float]:
        """All output variables at the current time (names as in the FMU)."""
        st, s = self.state, self.system
        q = st.q
        out: dict[str, float] = {}
        for name, con, body in (("Fr2", self.pin_B, BUCKET), ("Fr3", self.pin_A, ROD), ("FO", self.pin_O, ARM),
                                ("FG", self.pin_G, CYL)):
            fx, fy, _ = s.reaction(con, st.lam, q, body, J=st.J)
            out[name + "x"], out[name + "y"] = fx, fy
        out["driver_torque"] = s.reaction(self.driver, st.lam, q, ARM, J=st.J)[2] if self.driver else 0.0
        out["tsda_force"] = self.tsda.force(q.tolist(), st.qd.tolist(), st.t)
        ql = q.tolist()
        for i, (xn, yn, pn) in enumerate(_COORD_NAMES):
            out[xn], out[yn], out[pn] = ql[3 * i], ql[3 * i + 1], ql[3 * i + 2]
        out["phi1_dot"] = float(st.qd[2])
        out["phi1_ddot"] = float(st.qdd[2])
        out["constraint_violation"] = st.phi_norm
        return out

    def simulate(self, t_end: float, dt: float, f_act: Callable[[float], float] | None = None,
                 t0: float = 0.0) -> dict[str, np.ndarray]:
        """Run on the grid t0 + i dt (like FMPy's CS loop: f_act(t_i) is held over [t_i, t_i+1))."""
        n = int(round((t_end - t0) / dt))
        self.initialize(t0)
        rows = [self.outputs()]
        times = [t0]
        for i in range(n):
            self.f_act = 0.0 if f_act is None else float(f_act(t0 + i * dt))
            t = t0 + (i + 1) * dt
            self.advance(t)
            rows.append(self.outputs())
            times.append(t)
        res = {name: np.array([r[name] for r in rows]) for name in OUTPUTS}
        res["time"] = np.array(times)
        return res

    def energy(self) -> float:
        """Kinetic + gravity + spring energy of the current state (for conservation checks)."""
        kin, pot = self.system.energy(self.state.q, self.state.qd, self.state.t)
        return kin + pot


def _predict(st: State, t: float) -> np.ndarray:
    dt = t - st.t
    return st.q + dt * st.qd + 0.5 * dt * dt * st.qdd


def _hermite(t0: float, q0, v0, t1: float, q1, v1, t: float):
    """Cubic Hermite interpolation of positions (and its derivative for velocities)."""
    h = t1 - t0
    s = (t - t0) / h
    h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
    d00, d10, d01, d11 = 6 * s**2 - 6 * s, 3 * s**2 - 4 * s + 1, -6 * s**2 + 6 * s, 3 * s**2 - 2 * s
    q = h00 * q0 + h10 * h * v0 + h01 * q1 + h11 * h * v1
    v = (d00 * q0 + d01 * q1) / h + d10 * v0 + d11 * v1
    return q, v


#: variable name -> unit, written into the FMU's modelDescription by fmus.build
UNITS = {n: u for n, (u, _) in {**PARAMETER_INFO, **INPUT_INFO, **OUTPUT_INFO}.items()}
