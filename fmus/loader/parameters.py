"""The wheel-loader FMU's parameters (payload, masses, pin positions) and what they make: the linkage's
geometry and masses for the model, and the key of the per-time responses they shape (fmus/loader/tables.py).

Kept apart from fmus/loader/model.py (the mechanics); the FMU script and the tables read them too.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

from .geometry import LoaderGeometry, LoaderMasses


@dataclass
class LoaderParameters:
    """FMU parameters: payload, masses and the geometry numbers most worth varying (SI)."""

    payload_mass: float = LoaderMasses.payload
    payload_cg_x: float = LoaderGeometry.payload_cg[0]
    payload_cg_y: float = LoaderGeometry.payload_cg[1]
    bucket_mass: float = LoaderMasses.bucket
    arm_mass: float = LoaderMasses.arm
    stop_x: float = LoaderGeometry.stop[0]
    stop_y: float = LoaderGeometry.stop[1]
    stop_normal_deg: float = LoaderGeometry.stop_normal_deg
    tip_x: float = LoaderGeometry.tip[0]
    tip_y: float = LoaderGeometry.tip[1]
    g: float = 9.81
    # pin positions (their tolerances): frame pins in the world, the others in their body frames
    A_x: float = LoaderGeometry.A[0]
    A_y: float = LoaderGeometry.A[1]
    C_x: float = LoaderGeometry.C[0]
    C_y: float = LoaderGeometry.C[1]
    H_x: float = LoaderGeometry.H[0]
    H_y: float = LoaderGeometry.H[1]
    B_x: float = LoaderGeometry.B[0]
    D_x: float = LoaderGeometry.D[0]
    D_y: float = LoaderGeometry.D[1]
    E_x: float = LoaderGeometry.E[0]
    E_y: float = LoaderGeometry.E[1]
    F_x: float = LoaderGeometry.F[0]
    G_x: float = LoaderGeometry.G[0]
    G_y: float = LoaderGeometry.G[1]
    link_length: float = LoaderGeometry.link_length
    K_x: float = LoaderGeometry.K[0]
    K_y: float = LoaderGeometry.K[1]

    def response_key(self) -> tuple[float, ...]:
        """The parameters that shape the per-time responses: all but payload_mass (they are per kg of it)."""
        return tuple(float(getattr(self, f.name)) for f in fields(self) if f.name != "payload_mass")

    def geometry(self) -> LoaderGeometry:
        pins = {p: (getattr(self, f"{p}_x"), getattr(self, f"{p}_y")) for p in ("A", "C", "H", "D", "E", "G", "K")}
        return replace(LoaderGeometry(), payload_cg=(self.payload_cg_x, self.payload_cg_y),
                       stop=(self.stop_x, self.stop_y), stop_normal_deg=self.stop_normal_deg,
                       tip=(self.tip_x, self.tip_y), B=(self.B_x, 0.0), F=(self.F_x, 0.0),
                       link_length=self.link_length, **pins)

    def masses(self) -> LoaderMasses:
        m = LoaderMasses()
        scale_b = self.bucket_mass / m.bucket
        scale_a = self.arm_mass / m.arm
        return replace(m, payload=self.payload_mass, bucket=self.bucket_mass, bucket_inertia=m.bucket_inertia * scale_b,
                       arm=self.arm_mass, arm_inertia=m.arm_inertia * scale_a)
