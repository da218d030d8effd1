"""Order 0: a scalar field f (paper §scalar_fields), with its one gauge."""
from __future__ import annotations

import numpy as np
import ufl

from .base import FieldKind, FieldView


class ScalarView(FieldView):
    label = "f"

    def point_data(self):
        return {"f": self.values}

    def molecular_point_data(self):
        return {"mu": self.values}

    @property
    def colour(self):
        return self.values

    @property
    def scalar(self):
        return self.values


class Scalar(FieldKind):
    name, order = "scalar", 0
    description = "scalar field f (order 0)"
    view_class = ScalarView
    energy_keys = ("K", "omega")
    default_initial = {2: ("cos(2*pi*y)",), 3: ("z",)}

    def energy_terms(self, coefficient, flat):
        """Ginzburg-Landau K/2 |grad f|^2 + omega/4 (f^2 - 1)^2 (a scalar has no extrinsic
        part: grad_S f is tangential, and no tangent space)."""
        from ..energies import DoubleWell, Gradient
        return [Gradient(coefficient("K")), DoubleWell(coefficient("omega"), tangential=False)]

    def initial_description(self, m):
        return "one expression (the scalar field)"

    def size(self, m):
        return 1

    def shape(self, m):
        return ()

    def value(self, block, m):
        return block[0]

    def tangential(self, geo, q):
        return q

    def d_xi(self, geo, f):
        return geo.d_xi(ufl.as_vector([f]))[0, :]

    def gradient_norm2(self, geo, q):
        a = self.d_xi(geo, q)
        return ufl.dot(a, ufl.dot(geo.g_inv, a))

    def from_cartesian(self, T, normals):
        return np.asarray(T, float).reshape(-1, 1)

    def to_cartesian(self, block, m):
        return np.asarray(block).reshape(-1)
