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

Each provider names its blocks (name, components, description) and gives the extra
Lagrangian (or None); ``providers`` says which a model needs.
"""
from __future__ import annotations

import ufl


class ProjectedNormal:
    name = "normal_field"

    def blocks(self, m):
        return [("nh", m, "continuous normal n_h (L2 projection of the cell normal)"),
                ("Ln", m, "multiplier of the normal projection")]

    def lagrangian(self, geo, parts):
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


def providers(needs, moving: bool) -> list:
    """The auxiliary unknowns of a curved surface whose energy ``needs`` them (the energy
    terms' ``needs``). On a fixed surface n_h is computed once and is not an unknown
    (fixed_normal_forms); the mean-curvature vector is one only with surface motion too, but
    bending is refused on fixed surfaces."""
    out = []
    if "normal_field" in needs and moving:
        out.append(ProjectedNormal())
    if "mean_curvature" in needs:
        out.append(MeanCurvatureVector())
    return out


def fixed_normal_forms(mesh, chart, V, quadrature_degree: int):
    """(mass form on V, right-hand side <n, w>) of n_h on a fixed surface, X = Y."""
    from .geometry import SurfaceGeometry
    geo = SurfaceGeometry(mesh, chart, None, quadrature_degree)
    return ProjectedNormal.projection_forms(geo, ufl.TrialFunction(V), ufl.TestFunction(V))
