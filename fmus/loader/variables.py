"""The wheel-loader FMU's variables (names, units, descriptions) and the body numbering of its engine model.

Kept apart from fmus/loader/model.py so that the model stays about its mechanics; fmus.build reads UNITS.
"""

from __future__ import annotations

ARM, BUCKET, LEVER, LINK, LIFT_BARREL, LIFT_ROD, TILT_BARREL, TILT_ROD, PAYLOAD = range(9)
BODY_NAMES = ("lift arm", "bucket", "tilt lever", "tilt link", "lift barrel", "lift rod", "tilt barrel",
              "tilt rod", "payload")

PARAMETER_INFO: dict[str, tuple[str, str]] = {
    "payload_mass": ("kg", "payload of a full bucket (fills while digging, empties while dumping)"),
    "payload_cg_x": ("m", "payload centroid in the bucket frame (origin B-pin, x along the floor)"),
    "payload_cg_y": ("m", "payload centroid in the bucket frame, y"),
    "bucket_mass": ("kg", "empty bucket mass (inertia scaled with it)"),
    "arm_mass": ("kg", "lift arm mass, both sides and the cross tube (inertia scaled with it)"),
    "stop_x": ("m", "rack stop contact point in the lift arm frame (origin A-pin, x towards B), x"),
    "stop_y": ("m", "rack stop contact point in the lift arm frame, y"),
    "stop_normal_deg": ("deg", "direction of the rack-stop force on the bucket, in the lift arm frame"),
    "tip_x": ("m", "cutting edge in the bucket frame, x (the digging force acts here)"),
    "tip_y": ("m", "cutting edge in the bucket frame, y"),
    "g": ("m/s2", "gravity, along -y"),
    "A_x": ("m", "A-pin (lift arm pivot) on the front frame, x (world: origin on the ground below the front axle)"),
    "A_y": ("m", "A-pin on the front frame, y"),
    "C_x": ("m", "lift cylinder barrel pin on the front frame, x (world)"),
    "C_y": ("m", "lift cylinder barrel pin on the front frame, y"),
    "H_x": ("m", "tilt cylinder barrel pin on the front frame, x (world)"),
    "H_y": ("m", "tilt cylinder barrel pin on the front frame, y"),
    "B_x": ("m", "B-pin in the lift arm frame (origin A-pin, x-axis through B): the arm length A-B"),
    "D_x": ("m", "lift cylinder rod pin D in the lift arm frame, x"),
    "D_y": ("m", "lift cylinder rod pin D in the lift arm frame, y"),
    "E_x": ("m", "tilt lever pivot E in the lift arm frame, x"),
    "E_y": ("m", "tilt lever pivot E in the lift arm frame, y"),
    "F_x": ("m", "tilt rod pin F in the lever frame (origin E, x-axis through F): the lever arm E-F"),
    "G_x": ("m", "tilt link pin G in the lever frame, x"),
    "G_y": ("m", "tilt link pin G in the lever frame, y"),
    "link_length": ("m", "tilt link length G-K"),
    "K_x": ("m", "tilt link pin K in the bucket frame (origin B-pin, x along the floor), x"),
    "K_y": ("m", "tilt link pin K in the bucket frame, y"),
}
INPUT_INFO: dict[str, tuple[str, str]] = {
    "rack_stop": ("N", "rack-stop impact force between bucket and lift arm (>= 0 pushes them apart)"),
    "dig_fx": ("N", "digging force on the cutting edge, world x (forward > 0)"),
    "dig_fy": ("N", "digging force on the cutting edge, world y (up > 0)"),
}
_PINS = {
    "FB": ("B-pin: force on the bucket from the lift arm", "pin_B", BUCKET),
    "FA": ("A-pin: force on the lift arm from the front frame", "pin_A", ARM),
    "FK": ("tilt link pin K: force on the bucket from the tilt link", "pin_K", BUCKET),
    "FG": ("tilt lever pin G: force on the tilt link from the tilt lever", "pin_G", LINK),
    "FE": ("tilt lever pivot E: force on the tilt lever from the lift arm", "pin_E", LEVER),
    "FF": ("tilt rod pin F: force on the tilt lever from the tilt cylinder rod", "pin_F", LEVER),
    "FD": ("lift rod pin D: force on the lift arm from the lift cylinder rod", "pin_D", ARM),
    "FC": ("lift barrel pin C: force on the lift cylinder barrel from the frame", "pin_C", LIFT_BARREL),
    "FH": ("tilt barrel pin H: force on the tilt cylinder barrel from the frame", "pin_H", TILT_BARREL),
}
OUTPUT_INFO: dict[str, tuple[str, str]] = {
    **{f"{p}{c}": ("N", f"{text}, {c}") for p, (text, _, _) in _PINS.items() for c in ("x", "y")},
    "FB": ("N", "B-pin force magnitude"),
    "lift_force": ("N", "lift cylinder axial force, positive pushing"),
    "tilt_force": ("N", "tilt cylinder axial force, positive pushing"),
    "bucket_angle": ("deg", "bucket floor angle (rack back > 0, dump < 0)"),
    "arm_angle": ("deg", "lift arm angle above horizontal (A-pin to B-pin)"),
    "relative_angle": ("deg", "bucket angle relative to the lift arm"),
    "B_height": ("m", "B-pin height above the ground"),
    "lift_length": ("m", "lift cylinder length (pin to pin)"),
    "tilt_length": ("m", "tilt cylinder length (pin to pin)"),
    "payload": ("kg", "payload in the bucket now"),
    "rack_stop_applied": ("N", "the rack-stop force applied during the step"),
    "FBx_impulse": ("N.s", "time integral of FBx from the start (trapezoid rule over communication steps)"),
    "rack_stop_impulse": ("N.s", "time integral of rack_stop_applied from the start (same rule)"),
    "constraint_violation": ("", "2-norm of the position constraints Phi(q, t)"),
}
OUTPUTS = tuple(OUTPUT_INFO)
#: outputs linear in the loads (pin components and cylinder forces)
_LINEAR = tuple(f"{p}{c}" for p in _PINS for c in ("x", "y")) + ("lift_force", "tilt_force")
#: outputs of the prescribed motion alone (the order of a per-time entry's kinematic values)
KINEMATIC = ("bucket_angle", "arm_angle", "relative_angle", "B_height", "lift_length", "tilt_length",
             "constraint_violation")
#: variable name -> unit, written into the FMU's modelDescription by fmus.build
UNITS = {n: u for n, (u, _) in {**PARAMETER_INFO, **INPUT_INFO, **OUTPUT_INFO}.items()}
