r"""Auxiliary unknowns that carry curvature with first derivatives only.

FFCx 0.5 cannot compile second derivatives on manifold meshes (design.md §5), and C0 elements
have none anyway; curvature therefore enters through mixed variables, each with an algebraic
equation in the DAE (no time derivative of its own):

* ``ProjectedNormal``: n_h, the L2 projection of the cell normal n(u) onto continuous
  Lagrange fields, <n_h - n(u), eta> = 0 for all eta. The fields' tangent space is its
  orthogonal complement (forms.geometry.P_field) and II_h = -P_h grad_S n^ P_h. Energies that
  depend on n_h get their exact variation in u through the multiplier L_n of the projection
  (the Lagrangian <L_n, n_h - n(u)>; stationarity in n_h: dE/dn_h[z] + <L_n, z> = 0). On a
  fixed surface n_h is computed once and is not an unknown.
* ``MeanCurvatureVector``: H_v = Delta_S X, <H_v, xi> + <grad_S X, grad_S xi> = 0 for all xi;
  its multiplier -kappa H_v is eliminated into the Helfrich term's Lagrangian, so the
  algebraic equation is that Lagrangian's derivative in H_v.

Each provider names its blocks (name, components, description), gives the extra Lagrangian
(or None) and says whether it is an unknown at all.
"""
from __future__ import annotations

import ufl


class ProjectedNormal:
    name = "normal_field"

    def __init__(self, moving: bool):
        self.moving = moving

    def blocks(self, m):
        if not self.moving:
            return []
        return [("nh", m, "continuous normal n_h (L2 projection of the cell normal)"),
                ("Ln", m, "multiplier of the normal projection")]

    def lagrangian(self, geo, parts):
        if not self.moving:
            return None
        Ln = parts["Ln"]
        return ufl.inner(Ln, parts["nh"]) * geo.dA - geo.vector_integral(Ln)

    @staticmethod
    def projection_forms(geo, z, w):
        """(mass form in the trial z and test w, right-hand side <n, w>) of the projection."""
        return ufl.inner(z, w) * geo.dA, geo.vector_integral(w)


class MeanCurvatureVector:
    name = "mean_curvature"

    def blocks(self, m):
        return [("H", m, "mean-curvature vector H_v = Delta_S X (mixed)")]

    def lagrangian(self, geo, parts):
        return None   # its constraint lives in the Helfrich term's Lagrangian

    @staticmethod
    def projection_forms(geo, z, w):
        """(mass form, right-hand side) of H_v = Delta_S X at the current surface."""
        return (ufl.inner(z, w) * geo.dA,
                -ufl.tr(geo.g_inv * geo.X_xi.T * geo.d_xi(w)) * geo.dA)


PROVIDERS = {"normal_field": ProjectedNormal, "mean_curvature": MeanCurvatureVector}
