"""A small planar multibody library: Cartesian coordinates, joints, drivers, TSDA, HHT-alpha.

Typical use (see fmus/pendulum.py):

    sys = System(gravity=(0, -9.81))
    arm = sys.add_body("arm", m, J)
    pin = sys.add(Revolute(arm, (-L/2, 0), GROUND, (0, 0)))
    drv = sys.add(Angle(arm, cosine_driver(0.17, 2 * pi)))
    sys.finalize()
    st = kinematic_analysis(sys, t, q_guess)            # 0 DOF
    Fx, Fy, T = sys.reaction(pin, st.lam, st.q, arm, J=st.J)
"""

from .constraints import Angle, Distance, Revolute, Translational, constant, cosine_driver
from .forces import TSDA, PointForce
from .solvers import (HHT, ConvergenceError, State, kinematic_analysis, solve_dynamics,
                      solve_positions, solve_velocities)
from .system import GROUND, Body, System, point_state

__all__ = [
    "GROUND", "Body", "System", "point_state",
    "Revolute", "Translational", "Angle", "Distance", "constant", "cosine_driver",
    "TSDA", "PointForce",
    "HHT", "ConvergenceError", "State", "kinematic_analysis", "solve_dynamics",
    "solve_positions", "solve_velocities",
]
