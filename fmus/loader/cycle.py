"""The synthetic ~100 s working cycle (four dig - lift - dump passes) and the synthetic rack-stop force table.

The cycle is written as poses, (B-pin height, bucket floor angle), at keyframe times: the pose numbers are the
980G II brochure figures the reference quotes (B-pin height 4505 mm at maximum lift, rack back 36 deg at
ground, 46 deg at carry, 61 deg at maximum lift, dump 45 deg at maximum lift). Between keyframes the lift arm
angle and the bucket angle relative to the arm are blended by the quintic smoothstep s(x) = 6x^5 - 15x^4 +
10x^3 (zero velocity and acceleration at the keyframes, continuous acceleration; blending the relative angle
keeps the bucket between its keyframe positions on the arm, so it never passes the rack stop). Inverse
kinematics turns this pose path into the two cylinder-length histories, tabulated every 0.02 s, and a C2 cubic
spline through the table gives L(t), L'(t), L''(t): the cylinders, not the poses, drive the model, as in the
manufacturer's kinematic model.

Per pass, relative to its rack-stop impact time t_i (26.78, 50.16, 70.26, 92.06 s, the reference's times):
  t_i - 6.0   bucket flat on the ground (penetration into the pile; the bucket fills from t_i - 5)
  t_i - 2.0   still flat, then the operator racks back ...
  t_i - 0.05  ... against the rack stops (36 deg at ground); the impact pulse follows (rack_stop_table)
  t_i + 0.5   hold, then lift: carry pose (B-pin 1.0 m, 46 deg) at t_i + 2.0
  t_i + 5.0   maximum lift (B-pin 4.505 m, 61 deg), hold to t_i + 5.3
  t_i + 6.5   dumped (-45 deg at maximum lift; the bucket empties from t_i + 5.3), hold to t_i + 7.0
  t_i + 8.0   bucket levelled (floor flat) at maximum lift, then lowered ...
  t_i + 12.0  ... to the ground, bucket flat (the return-to-dig)
Before the first pass the empty bucket is carried (B-pin 1.0 m, 46 deg) until 14 s and lowered to the
ground by 18 s. The fourth pass dumps at 98.56 s; its lowering is cut by the end of the record at 100 s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .geometry import LoaderGeometry, lift_lengths, tilt_lengths

IMPACT_TIMES: tuple[float, ...] = (26.78, 50.16, 70.26, 92.06)
CYCLE_END = 105.0
B_GROUND = 0.45        # B-pin height with the bucket floor flat on the ground (B is 0.45 m above the floor)
B_CARRY = 1.00
B_MAX = 4.505          # 980G II: B-pin height at maximum lift
RACK_GROUND, RACK_CARRY, RACK_MAX, DUMP_MAX = 36.0, 46.0, 61.0, -45.0  # deg, 980G II figures

# one pass: (time relative to the impact, B-pin height, bucket floor angle in degrees)
PASS: tuple[tuple[float, float, float], ...] = (
    (-6.0, B_GROUND, 0.0),
    (-2.0, B_GROUND, 0.0),
    (-0.05, B_GROUND, RACK_GROUND),
    (0.5, B_GROUND, RACK_GROUND),
    (2.0, B_CARRY, RACK_CARRY),
    (5.0, B_MAX, RACK_MAX),
    (5.3, B_MAX, RACK_MAX),
    (6.5, B_MAX, DUMP_MAX),
    (7.0, B_MAX, DUMP_MAX),
    (8.0, B_MAX, 0.0),
    (12.0, B_GROUND, 0.0),
)
FILL_START, FILL_END = -5.0, -0.05      # payload fill fraction 0 -> 1 (digging)
EMPTY_START, EMPTY_END = 5.3, 6.5       # 1 -> 0 (dumping)


def smoothstep(x: float) -> tuple[float, float, float]:
    """Quintic smoothstep on [0, 1] and its first two derivatives (clamped outside)."""
    if x <= 0.0:
        return 0.0, 0.0, 0.0
    if x >= 1.0:
        return 1.0, 0.0, 0.0
    return (x**3 * (10.0 - 15.0 * x + 6.0 * x * x), 30.0 * x * x * (1.0 - x) ** 2,
            60.0 * x * (1.0 - x) * (1.0 - 2.0 * x))


def keyframes(impacts: tuple[float, ...] = IMPACT_TIMES) -> list[tuple[float, float, float]]:
    """(time, B-pin height, bucket angle in degrees) of the whole cycle."""
    frames = [(0.0, B_CARRY, RACK_CARRY), (14.0, B_CARRY, RACK_CARRY), (18.0, B_GROUND, 0.0)]
    for ti in impacts:
        frames += [(round(ti + dt, 6), h, b) for dt, h, b in PASS]
    frames.append((CYCLE_END, B_GROUND, 0.0))
    times = [f[0] for f in frames]
    if any(b <= a for a, b in zip(times, times[1:])):
        raise ValueError("cycle keyframes overlap: impacts must be at least 18 s apart and the first >= 24 s")
    return frames


def arm_angle_for_height(geo: LoaderGeometry, height: float) -> float:
    """Lift arm angle that puts the B-pin at a height (the B-pin lies on the arm's x-axis)."""
    bx, by = geo.B
    reach = math.hypot(bx, by)
    return math.asin((height - geo.A[1]) / reach) - math.atan2(by, bx)


TABLE_STEP = 0.02  # s: spacing of the cylinder-length table behind the splines


def poses(frames: list[tuple[float, float, float]], t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cycle.pose at every time of t (arrays): the keyframes blended by the quintic smoothstep."""
    f = np.array(frames, dtype=float)
    i = np.clip(np.searchsorted(f[:, 0], t, side="right") - 1, 0, len(f) - 2)
    t0, t1 = f[i, 0], f[i + 1, 0]
    x = np.clip((t - t0) / (t1 - t0), 0.0, 1.0)
    s = x**3 * (10.0 - 15.0 * x + 6.0 * x * x)
    return f[i, 1] + (f[i + 1, 1] - f[i, 1]) * s, f[i, 2] + (f[i + 1, 2] - f[i, 2]) * s


@dataclass
class Cycle:
    """Cylinder lengths L(t), L'(t), L''(t) and the payload fill fraction over the working cycle."""

    frames: list[tuple[float, float, float]]   # (time, arm angle, bucket angle relative to the arm) [rad]
    times: np.ndarray                          # the length table
    lift: np.ndarray
    tilt: np.ndarray
    impacts: tuple[float, ...] = IMPACT_TIMES

    @classmethod
    def build(cls, geo: LoaderGeometry, impacts: tuple[float, ...] = IMPACT_TIMES) -> "Cycle":
        from scipy.interpolate import CubicSpline   # here: a precomputed cycle (from_arrays) needs no scipy

        frames = [(t, arm_angle_for_height(geo, h), 0.0) for t, h, _ in keyframes(impacts)]
        frames = [(t, th, math.radians(b) - th) for (t, th, _), (_, _, b) in zip(frames, keyframes(impacts))]
        times = np.arange(round(CYCLE_END / TABLE_STEP) + 1) * TABLE_STEP
        theta, rel = poses(frames, times)
        lift, tilt = lift_lengths(geo, theta), tilt_lengths(geo, theta, theta + rel)
        cyc = cls(frames, times, lift, tilt, tuple(impacts))
        cyc._coeffs = [CubicSpline(times, v, bc_type="clamped").c.T.tolist() for v in (lift, tilt)]
        return cyc

    def arrays(self) -> dict[str, np.ndarray]:
        """Everything that defines the cycle, as arrays (fmus.loader.tables stores them in the FMU)."""
        return {"frames": np.array(self.frames, dtype=float), "times": self.times, "lift": self.lift,
                "tilt": self.tilt, "impacts": np.array(self.impacts, dtype=float),
                "lift_coeffs": np.array(self._coeffs[0]), "tilt_coeffs": np.array(self._coeffs[1])}

    @classmethod
    def from_arrays(cls, a: dict[str, np.ndarray]) -> "Cycle":
        """The cycle of arrays(): bit for bit the one built (the spline coefficients are stored, not refitted)."""
        cyc = cls([tuple(f) for f in a["frames"].tolist()], a["times"], a["lift"], a["tilt"],
                  tuple(a["impacts"].tolist()))
        cyc._coeffs = [a["lift_coeffs"].tolist(), a["tilt_coeffs"].tolist()]
        return cyc

    def pose(self, t: float) -> tuple[float, float]:
        """(arm angle, bucket angle relative to the arm) of the pose path at time t."""
        times = [f[0] for f in self.frames]
        i = int(np.searchsorted(times, t, side="right")) - 1
        if i < 0:
            return self.frames[0][1:]
        if i >= len(times) - 1:
            return self.frames[-1][1:]
        (t0, a0, r0), (t1, a1, r1) = self.frames[i], self.frames[i + 1]
        s = smoothstep((t - t0) / (t1 - t0))[0]
        return a0 + (a1 - a0) * s, r0 + (r1 - r0) * s

    def _eval(self, which: int, t: float) -> tuple[float, float, float]:
        """The C2 cubic spline through the length table (uniform spacing: direct indexing, plain floats, as
        the drivers call it several times per step)."""
        t = min(max(t, 0.0), CYCLE_END)
        coeffs = self._coeffs[which]
        i = min(int(t / TABLE_STEP), len(coeffs) - 1)
        x = t - i * TABLE_STEP  # == self.times[i] exactly (the table is arange(n) * TABLE_STEP)
        c3, c2, c1, c0 = coeffs[i]
        return (((c3 * x + c2) * x + c1) * x + c0, (3.0 * c3 * x + 2.0 * c2) * x + c1, 6.0 * c3 * x + 2.0 * c2)

    def lift_length(self, t: float) -> tuple[float, float, float]:
        return self._eval(0, t)

    def tilt_length(self, t: float) -> tuple[float, float, float]:
        return self._eval(1, t)

    def fill(self, t: float) -> float:
        """Payload fill fraction: 0 (empty) .. 1 (full), filling while digging, emptying while dumping."""
        for ti in self.impacts:
            if ti + FILL_START <= t <= ti + EMPTY_END:
                if t < ti + FILL_END:
                    return smoothstep((t - ti - FILL_START) / (FILL_END - FILL_START))[0]
                if t <= ti + EMPTY_START:
                    return 1.0
                return 1.0 - smoothstep((t - ti - EMPTY_START) / (EMPTY_END - EMPTY_START))[0]
        return 0.0


# ---- the synthetic rack-stop force table -------------------------------------------------------------------
#: per impact: peak mean force [N] and the std as a fraction of the mean (the second impact scatters less:
#: the reference finds a tighter B-pin distribution there)
IMPACT_PEAKS: tuple[float, ...] = (180e3, 150e3, 200e3, 165e3)
IMPACT_SCATTER: tuple[float, ...] = (0.15, 0.10, 0.20, 0.12)
PULSE_DURATION = 0.12   # s: from t_i - 0.05 to t_i + 0.07
PULSE_LEAD = 0.05
PULSE_RAMP = 0.03       # s: sin^2 rise and fall; the plateau t_i - 0.02 .. t_i + 0.04 holds the peak


def impact_shape(x: np.ndarray) -> np.ndarray:
    """Unit impact pulse on x = (t - start) / duration in [0, 1]: sin^2 ramps of PULSE_RAMP and a flat top.

    The flat top covers the reference's sample pairs (t_i, t_i + 0.02) and the step before them: FMI 2
    co-simulation holds an input over a communication step, so a model output at t sees the input of t - h;
    on the plateau that makes no difference for h <= 0.02 s.
    """
    r = PULSE_RAMP / PULSE_DURATION
    x = np.asarray(x, dtype=float)
    rise = np.sin(0.5 * np.pi * np.clip(x / r, 0.0, 1.0)) ** 2
    fall = np.sin(0.5 * np.pi * np.clip((1.0 - x) / r, 0.0, 1.0)) ** 2
    return np.where((x > 0.0) & (x < 1.0), np.minimum(rise, fall), 0.0)


def rack_stop_mean_std(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std of the rack-stop force at times t: four impact pulses, zero in between."""
    t = np.asarray(t, dtype=float)
    mean = np.zeros_like(t)
    std = np.zeros_like(t)
    for ti, peak, frac in zip(IMPACT_TIMES, IMPACT_PEAKS, IMPACT_SCATTER):
        pulse = impact_shape((t - (ti - PULSE_LEAD)) / PULSE_DURATION)
        mean += peak * pulse
        std += frac * peak * pulse
    return mean, std


def rack_stop_table(coarse: float = 1.0, fine: float = 0.01, stop: float = 100.0) -> np.ndarray:
    """(time, mean, std) rows: `coarse` spacing where the force is zero, `fine` around each impact (linear
    interpolation between the rows reproduces zero between the impacts exactly)."""
    t = [np.arange(0.0, stop + 0.5 * coarse, coarse)]
    for ti in IMPACT_TIMES:
        t0 = ti - PULSE_LEAD
        t.append(np.arange(t0 - 0.05, t0 + PULSE_DURATION + 0.05 + 0.5 * fine, fine))
    times = np.unique(np.round(np.concatenate(t), 6))
    mean, std = rack_stop_mean_std(times)
    return np.column_stack([times, mean, std])
