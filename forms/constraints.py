r"""Global constraints on the surface: total area and enclosed volume, kept by a penalty.

    E_c = k/2 (Q - Q0)^2 / Q0,     Q = |S| = \int_S 1 dmu   or   Q = Vol = 1/3 \int_S X.n dmu,

with Q0 the value at t = 0 and a modulus k = s E0/Q0 (a tension for the area, a pressure for
the volume; s = constraints.stiffness, E0 the initial energy of the other terms, so that a
relative drift d costs s E0 d^2/2).
The penalty is part of the energy, so the energy law holds with it, and its effective
multiplier (the tension or pressure that keeps Q) is k (Q - Q0)/Q0, reported per step with the
drift (Q - Q0)/Q0. Its variation c dQ/dX[W], c = k (Q - Q0)/Q0, is assembled with c a
Constant refreshed from the state, and the Jacobian's rank-one part (k/Q0) dQ (x) dQ is applied
matrix-free on top of the assembled one (run.solvers.stepper). Why not an exact multiplier: a global
scalar unknown has no place in a DOLFINx function space on both Debian versions; the drift is
bounded by the penalty (~1/k) and reported, so the user sees what the constraint achieved.
"""
from __future__ import annotations


class GlobalConstraint:
    name = "constraint"
    quantity = "Q"

    def __init__(self, stiffness: float):
        self.stiffness = float(stiffness)
        self.modulus: float | None = None
        self.target: float | None = None

    def calibrate(self, Q0: float, E_ref: float):
        """Q0 = the value at t = 0; k = s E_ref / Q0, so that a relative drift d costs
        s E_ref d^2 / 2 (E_ref: the initial energy of the other terms)."""
        self.target = float(Q0)
        self.modulus = self.stiffness * max(abs(E_ref), 1e-300) / abs(self.target)

    def density(self, geo):  # pragma: no cover - interface
        raise NotImplementedError

    def form(self, geo):
        return self.density(geo) * geo.dA

    def value(self, Q: float) -> float:
        return 0.5 * self.modulus * (Q - self.target) ** 2 / self.target

    def multiplier(self, Q: float) -> float:
        """c = dE_c/dQ = k (Q - Q0)/Q0 (the penalty's tension or pressure)."""
        return self.modulus * (Q - self.target) / self.target


class AreaConstraint(GlobalConstraint):
    name = "area_constraint"
    quantity = "area"

    def density(self, geo):
        return 1.0 + 0.0 * geo.sqrt_det_g


class VolumeConstraint(GlobalConstraint):
    name = "volume_constraint"
    quantity = "volume"

    def form(self, geo):
        return geo.vector_integral(geo.X / 3.0)   # 1/3 \int X.n dmu, polynomial in X


CONSTRAINTS = {"area": AreaConstraint, "volume": VolumeConstraint}


def reduced_volume(area: float, volume: float) -> float:
    """v = Vol / (4 pi/3 R_A^3) with R_A = sqrt(|S|/(4 pi)): 1 for a sphere."""
    import math
    R = math.sqrt(area / (4 * math.pi))
    return volume / (4 * math.pi / 3 * R ** 3)

