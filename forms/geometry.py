r"""Total-Lagrangian geometry of a moving surface, written for general surfaces.

The surface is a parameterization over a fixed reference (parameter) domain,

    X = Y + u ,

with the chart Y of the reference surface and the unknown displacement u. The computational
mesh only supplies reference cells: every quantity is built from reference-cell derivatives

    X_xi = [ c_sym | J_Y + du/dxi ],    du/dxi = grad(u) * Jacobian(mesh),

where J_Y = dY/dxi is the chart Jacobian (a cellwise field, so the mesh's own embedding drops
out; for a closed surface it is ``Jacobian(mesh)`` itself) and ``c_sym`` are the constant
columns dX/dy^i = e_i of parameter directions along which the scene is invariant (a symmetry
reduction: the y^1-invariant flat scene lives on a 1D mesh along y^2).

From X_xi (paper §sec:notations):

    g      = X_xi^T X_xi                        (metric, covariant proxy g_ij)
    dmu    = w sqrt(det g) dxi                  (area element; w = length of reduced directions)
    P      = X_xi g^{-1} X_xi^T                 (tangential projection; any codimension)
    grad_S f = f_xi g^{-1} X_xi^T               (surface derivative of Cartesian components)
    G[W]   = P grad_S W                         (tab:gradients_of_W, R^3-calculus column)
    S, A   = sym G, skew G

``G[W] q = P (d_q W)``: its covariant proxy is G_ij = <d_j W, d_i X> (eq:tangential_part_of_gradW).
When the ambient dimension equals the surface dimension (a flat surface with in-plane
displacements) P is the identity and is not built: nothing that is identically zero or
one is carried into the forms.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import ufl


@dataclass
class Chart:
    """The reference parameterization Y as seen from the reference mesh.

    J        : UFL expression, shape (m, tdim_mesh), dY/dxi on each cell.
    fixed    : constant ambient vectors dY/dy^i = dX/dy^i for parameter directions that the
               mesh does not resolve (invariance directions); they come first in X_xi.
    weight   : measure of the unresolved directions (e.g. L_x for the y^1-invariant reduction),
               so that integrals are integrals over the whole surface.
    m        : ambient dimension (2 for a flat surface with in-plane motion, 3 in general).
    """

    J: ufl.core.expr.Expr
    m: int
    fixed: Sequence[Sequence[float]] = field(default_factory=tuple)
    weight: float = 1.0

    @property
    def surface_dim(self) -> int:
        return len(self.fixed) + self.J.ufl_shape[1]


def _columns(fixed, A):
    """Matrix [fixed columns | A] as a UFL matrix (m x k)."""
    m, n = A.ufl_shape
    rows = []
    for i in range(m):
        rows.append([float(c[i]) for c in fixed] + [A[i, j] for j in range(n)])
    return ufl.as_matrix(rows)


class _WeightedMeasure:
    """``f * dA`` = ``(f * density) * dx``: a UFL measure with a density attached."""

    def __init__(self, density, dx):
        self.density, self.dx = density, dx

    def __rmul__(self, f):
        return (f * self.density) * self.dx


class SurfaceGeometry:
    r"""Geometry of S = X(reference) with X = Y + u, as UFL expressions of u.

    ``ufl.derivative`` of anything built here with respect to u is the variation in the
    direction of a deformation W of the surface (eq:variation_X_partial_raw_vector, with
    Cartesian field components held fixed).
    """

    def __init__(self, mesh, chart: Chart, u, quadrature_degree: int):
        self.mesh = mesh
        self.chart = chart
        self.u = u
        self.m = chart.m
        self.dim = chart.surface_dim
        if u.ufl_shape != (self.m,):
            raise ValueError(f"displacement has shape {u.ufl_shape}, chart expects ({self.m},)")
        self.J_mesh = ufl.Jacobian(mesh)
        self.quadrature_degree = int(quadrature_degree)
        self.dx = ufl.Measure("dx", domain=mesh,
                              metadata={"quadrature_degree": self.quadrature_degree})
        # dxi = dx / |J_mesh| (pseudo-determinant for manifold meshes).
        JtJ = self.J_mesh.T * self.J_mesh
        self._dxi_factor = 1.0 / ufl.sqrt(ufl.det(JtJ))
        self.Y_xi = _columns(chart.fixed, chart.J)
        self.X_xi = self.d_xi(u, base=chart.J)
        self.g = self.X_xi.T * self.X_xi
        self.det_g = ufl.det(self.g)
        self.g_inv = ufl.inv(self.g)
        self.sqrt_det_g = ufl.sqrt(self.det_g)
        self.codim = self.m - self.dim

    # -- derivatives in reference coordinates -------------------------------------------------
    def d_xi(self, f, base=None):
        """[d f/d y^sym | d f/d xi] (shape (m_f, dim)); invariance directions give zeros."""
        fxi = ufl.grad(f) * self.J_mesh
        if base is not None:
            fxi = base + fxi
            return _columns(self.chart.fixed, fxi)
        zeros = [[0.0] * fxi.ufl_shape[0] for _ in self.chart.fixed]
        return _columns(zeros, fxi)

    # -- measures -------------------------------------------------------------------------------
    @property
    def area_density(self):
        """dmu / dx: converts mesh integrals into integrals over the current surface."""
        return self.chart.weight * self.sqrt_det_g * self._dxi_factor

    @property
    def dA(self):
        """Current surface measure: ``f * geo.dA`` integrates f over S."""
        return _WeightedMeasure(self.area_density, self.dx)

    @property
    def reference_area_density(self):
        """Area density of the reference surface Y (u = 0)."""
        gY = self.Y_xi.T * self.Y_xi
        return self.chart.weight * ufl.sqrt(ufl.det(gY)) * self._dxi_factor

    # -- tangent space --------------------------------------------------------------------------
    @property
    def P(self):
        """Tangential projection P = X_xi g^{-1} X_xi^T (identity in codimension 0)."""
        if self.codim == 0:
            return ufl.Identity(self.m)
        return self.X_xi * self.g_inv * self.X_xi.T

    def tangential(self, v):
        return v if self.codim == 0 else self.P * v

    def grad_S(self, f):
        r"""Surface derivative of a field with Cartesian components: f_xi g^{-1} X_xi^T."""
        return self.d_xi(f) * self.g_inv * self.X_xi.T

    def G(self, W):
        """G[X, W] = Pi_{T^2 S}(grad_{R^3} W) (tab:gradients_of_W)."""
        return self.tangential_left(self.grad_S(W))

    def tangential_left(self, T):
        return T if self.codim == 0 else self.P * T

    def S(self, W):
        return ufl.sym(self.G(W))

    def A(self, W):
        return ufl.skew(self.G(W))

    # -- orientation ----------------------------------------------------------------------------
    @property
    def orientation(self):
        r"""Signed area ratio dmu/dmu_Y with the sign of the orientation.

        det g is a Gram determinant, never negative: a surface that folds over itself has
        det g -> 0 at the fold and det g > 0 beyond it. Tangling is the change of sign of the
        oriented ratio: det(X_xi)/det(Y_xi) in codimension 0, and
        (X_1 x X_2).(Y_1 x Y_2)/|Y_1 x Y_2|^2 for surfaces in R^3.
        """
        if self.codim == 0:
            return ufl.det(self.X_xi) / ufl.det(self.Y_xi)
        if self.m == 3 and self.dim == 2:
            nX = ufl.cross(self.X_xi[:, 0], self.X_xi[:, 1])
            nY = ufl.cross(self.Y_xi[:, 0], self.Y_xi[:, 1])
            return ufl.dot(nX, nY) / ufl.dot(nY, nY)
        raise NotImplementedError("orientation for this (ambient, surface) dimension pair")
