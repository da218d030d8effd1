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

from .fields import KINDS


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

    @classmethod
    def of_mesh(cls, mesh, m: int) -> "Chart":
        """The mesh is the reference surface itself (closed surfaces, planar test meshes):
        J_Y = Jacobian(mesh)."""
        return cls(J=ufl.Jacobian(mesh), m=m)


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

    def __init__(self, mesh, chart: Chart, u, quadrature_degree: int, normal_field=None,
                 field_kind=None, mean_curvature=None):
        """``u`` is the displacement (None: a fixed surface, X = Y). ``normal_field`` is a
        continuous approximation n_h of the normal (a Function or block of the state): the
        tangent space of the *fields* is then its orthogonal complement, P_h = I - n^ n^
        with n^ = n_h/|n_h|, so that they can be differentiated across cells (the cell
        normal jumps between cells; forms.auxiliary). ``field_kind`` is the forms.fields kind
        the energies read the field as (None: vector), ``mean_curvature``
        the mixed mean-curvature vector H_v of the state (forms.auxiliary; Helfrich reads
        it)."""
        self.mesh = mesh
        self.field_kind = field_kind if field_kind is not None else KINDS["vector"]
        self.mean_curvature = mean_curvature
        self.chart = chart
        self.u = u
        self.m = chart.m
        self.dim = chart.surface_dim
        if u is not None and u.ufl_shape != (self.m,):
            raise ValueError(f"displacement has shape {u.ufl_shape}, chart expects ({self.m},)")
        self.normal_field = normal_field
        self.J_mesh = ufl.Jacobian(mesh)
        self.quadrature_degree = int(quadrature_degree)
        self.dx = ufl.Measure("dx", domain=mesh,
                              metadata={"quadrature_degree": self.quadrature_degree})
        # dxi = dx / |J_mesh| (pseudo-determinant for manifold meshes).
        JtJ = self.J_mesh.T * self.J_mesh
        self._dxi_factor = 1.0 / ufl.sqrt(ufl.det(JtJ))
        self.Y_xi = _columns(chart.fixed, chart.J)
        self.X_xi = self.Y_xi if u is None else self.d_xi(u, base=chart.J)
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

    # -- position, normal, enclosed volume -------------------------------------------------------
    @property
    def X(self):
        """Current position X = Y + u (closed surfaces: Y is the mesh's own coordinate)."""
        Y = ufl.SpatialCoordinate(self.mesh)
        return Y if self.u is None else Y + self.u

    @property
    def n(self):
        """Cell normal X_1 x X_2 / |X_1 x X_2| (outward for the oriented closed meshes)."""
        if not (self.m == 3 and self.dim == 2):
            raise NotImplementedError("normals are built for surfaces in R^3")
        c = ufl.cross(self.X_xi[:, 0], self.X_xi[:, 1])
        return c / ufl.sqrt(ufl.dot(c, c))

    @property
    def volume_density(self):
        """X.n/3 per unit area: its integral is the enclosed volume (divergence theorem)."""
        return ufl.dot(self.X, self.n) / 3.0

    @property
    def normal_measure(self):
        """n dmu/dx = (X_1 x X_2) w / |J_mesh|: the vector area element. Polynomial in X_xi
        (the sqrt(det g) of n and of dmu cancel), which keeps derivatives of forms with
        n dmu small."""
        c = ufl.cross(self.X_xi[:, 0], self.X_xi[:, 1])
        return self.chart.weight * self._dxi_factor * c

    def vector_integral(self, v):
        r"""\int_S v . n dmu as a form, through normal_measure."""
        return ufl.dot(v, self.normal_measure) * self.dx

    # -- surface gradients through the metric ---------------------------------------------------
    def gradient_inner(self, A_xi, B_xi):
        r"""<grad_S a, grad_S b> = tr(a_xi g^{-1} b_xi^T) for reference derivatives a_xi, b_xi
        (X_xi^T X_xi = g removes the X_xi^T of grad_S a = a_xi g^{-1} X_xi^T): the same value
        with far smaller expressions (and derivatives, and generated code)."""
        return ufl.inner(A_xi * self.g_inv, B_xi)

    # -- tangent space --------------------------------------------------------------------------
    @property
    def P(self):
        """Tangential projection P = X_xi g^{-1} X_xi^T (identity in codimension 0)."""
        if self.codim == 0:
            return ufl.Identity(self.m)
        return self.X_xi * self.g_inv * self.X_xi.T

    @property
    def n_field(self):
        """n_h, the continuous normal of the fields' tangent space. It is used as it is, not
        normalized: |n_h| = 1 + O(h^2) for the L2 projection of unit normals, and the forms
        stay polynomial in n_h, which keeps their derivatives (and the generated code) small;
        with n_h/|n_h| the Jacobian of the full flow does not compile in useful time."""
        return self.normal_field

    @property
    def P_field(self):
        """Projection onto the fields' tangent space: P_h = I - n_h n_h with the continuous
        normal field (a projector up to O(h^2)), else the cell's P."""
        if self.normal_field is None:
            return self.P
        n = self.n_field
        return ufl.Identity(self.m) - ufl.outer(n, n)

    def tangential(self, v):
        """The tangential part of a field (P_h v; v itself on flat in-plane scenes)."""
        return v if self.codim == 0 else self.P_field * v

    def grad_S(self, f):
        r"""Surface derivative of a field with Cartesian components: f_xi g^{-1} X_xi^T."""
        return self.d_xi(f) * self.g_inv * self.X_xi.T

    def G(self, W):
        """G[X, W] = Pi_{T^2 S}(grad_{R^3} W) (tab:gradients_of_W); with a continuous normal
        field projected on both sides onto the fields' tangent space."""
        G = self.tangential_left(self.grad_S(W))
        return G if self.normal_field is None else G * self.P_field

    def normal_part(self, W):
        """(n_h . W) n_h with the continuous normal field (the cell's n without one; None in
        codimension 0, where nothing is normal)."""
        if self.codim == 0:
            return None
        n = self.normal_field if self.normal_field is not None else self.n
        return ufl.dot(W, n) * n

    def tangential_left(self, T):
        return T if self.codim == 0 else self.P_field * T

    def tangential_both(self, T):
        """P_h T P_h: the tangential 2-tensor part of a 3x3 tensor."""
        return T if self.codim == 0 else self.P_field * T * self.P_field

    def shape_operator(self):
        """II_h = -P_h grad_S(n_h) P_h from the continuous normal field (first derivatives of
        n_h only, which FFCx 0.5 compiles on manifold meshes)."""
        if self.normal_field is None:
            raise ValueError("the shape operator needs a continuous normal field")
        return -self.tangential_both(self.grad_S(self.n_field))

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
