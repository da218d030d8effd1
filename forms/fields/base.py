r"""What every field kind provides (the interface of forms.fields.KINDS entries).

A kind says how its state block makes a UFL field and how that field is read on a surface
(its tangential part, its derivatives, its norms), and it owns everything else that differs
between kinds, so that a new kind is one new entry and no module branches on kinds:

* the scene's data of the kind: its [energy] keys and default energy, its default initial
  data, the number of field.initial expressions and their description;
* nodal data (numpy): Cartesian values <-> block values, the initial block from the
  interpolated expressions, the ``FieldView`` output shows (ParaView point data, the
  pictures' colour and glyphs, the field the defect finder winds around);
* the pieces of the well-posedness check (run.driver.stability): T[G] q as a matrix of the
  wave direction, an orthonormal basis of the field space, why a pair is ill-posed;
* the solver's preconditioner choice (frozen_geometry_preconditioner).
"""
from __future__ import annotations

import numpy as np
import ufl

from gauges import FAMILIES

_WORDS = {2: "two", 3: "three", 4: "four", 9: "nine"}


class Batched(np.ndarray):
    """A stack of matrices whose ``.T`` transposes each matrix (so the gauge registry's
    operators, written as matrix algebra, act on many points at once)."""

    @property
    def T(self):
        return np.swapaxes(np.asarray(self), -1, -2).view(Batched)


def pad3(a: np.ndarray) -> np.ndarray:
    """(n, k) -> (n, 3) with zeros: ParaView's vectors have three components."""
    out = np.zeros((len(a), 3))
    out[:, : a.shape[1]] = a
    return out


class FieldView:
    """A field's nodal values at a snapshot (rank 0), as the output shows them.

    ``values``: Cartesian nodal values of the kind's shape; ``colour`` (values per node) and
    ``label`` colour the pictures, ``glyphs`` (vectors per node, or None) are drawn on them,
    as lines if ``headless``; ``defect_field`` is what the defect finder winds around (None:
    no defects); ``scalar`` a field drawn as colour only."""

    label = ""
    headless = False

    def __init__(self, values: np.ndarray, normals: np.ndarray | None):
        self.values = values
        self.normals = normals

    def point_data(self) -> dict:
        raise NotImplementedError

    def molecular_point_data(self) -> dict:
        """ParaView point data of mu, a field of the same kind."""
        raise NotImplementedError

    @property
    def colour(self) -> np.ndarray:
        raise NotImplementedError

    @property
    def glyphs(self) -> np.ndarray | None:
        return None

    @property
    def defect_field(self) -> np.ndarray | None:
        return None

    @property
    def scalar(self) -> np.ndarray | None:
        return None


class FieldKind:
    """Interface of one kind; see the module docstring of forms.fields."""

    name = ""
    order = 1
    description = ""
    view_class = FieldView
    #: the [energy] keys of the kind's own energy (energy_terms)
    energy_keys: tuple = ()
    #: field.initial when a scene does not give it, by ambient dimension m (2 flat, 3 closed)
    default_initial: dict = {}
    #: kinds that can start from field.director and field.order instead: the director by m
    default_director: dict | None = None
    default_order = ""
    #: solver.preconditioner = "auto" takes the geometry-frozen Jacobian on moving surfaces:
    #: the exact Jacobian of the kind's energy in the geometry compiles for tens of minutes
    frozen_geometry_preconditioner = False
    #: why an inconsistent pair of this kind can be ill-posed (run.driver.checks), in words
    ill_posed_reason = ""

    @property
    def family(self):
        """The gauge family of the kind's tensor order (gauges.FAMILIES)."""
        return FAMILIES[self.order]

    # -- the scene's data of the kind ---------------------------------------------------------
    def energy_terms(self, coefficient, flat: bool) -> list:
        """The kind's own energy, a list of forms.energies terms; ``coefficient(key)`` is the
        value of energy.<key> (one of energy_keys)."""
        raise NotImplementedError

    def initial_description(self, m: int) -> str:
        """What field.initial must hold, in words (for the message of a wrong count)."""
        raise NotImplementedError

    def n_initial(self, m: int) -> int:
        """Number of expressions of field.initial (Cartesian components)."""
        return self.size(m)

    # -- the block and its UFL field ------------------------------------------------------------
    def size(self, m: int) -> int:
        raise NotImplementedError

    def shape(self, m: int) -> tuple:
        """Shape of the Cartesian field: (), (m,) or (m, m)."""
        raise NotImplementedError

    def value(self, block, m: int):
        raise NotImplementedError

    # -- the tangent space -----------------------------------------------------------------
    def tangential(self, geo, q):
        """The field as the energy reads it: its tangential part (P_h q, P_h q P_h)."""
        raise NotImplementedError

    def project(self, geo, T):
        """Pi: the orthogonal projection onto the kind's tangential fields (with P_h)."""
        return self.tangential(geo, T)

    def project_adjoint(self, geo, T):
        """Pi^*, so that <Pi^* Pi mu, mu> = ||Pi mu||^2 exactly even though P_h is a
        projector only up to O(h^2) (forms.flow)."""
        return self.project(geo, T)

    def tangency_correction(self, q, n, ndot):
        return None

    # -- derivatives ---------------------------------------------------------------------------
    def d_xi(self, geo, f):
        """Reference derivatives of a field of this kind (shape + (dim,))."""
        raise NotImplementedError

    def gradient_norm2(self, geo, q):
        r"""|nabla q|^2, the covariant derivative of the tangential field (P_h on every
        slot of grad_S(P_h q ...)); on flat in-plane scenes |grad q|^2."""
        raise NotImplementedError

    def extrinsic_norm2(self, geo, q):
        r"""|grad_S q|^2 - |nabla q|^2: the normal parts of the surface derivative of the
        Cartesian components, written with n_h (None if there are none)."""
        return None

    def norm2(self, geo, q):
        t = self.tangential(geo, q)
        return ufl.inner(t, t)

    # -- nodal data (numpy) ---------------------------------------------------------------------
    def from_cartesian(self, T: np.ndarray, normals: np.ndarray | None) -> np.ndarray:
        """Block values (n, k) from Cartesian values (n, m) / (n, m, m) / (n,), projected
        onto the tangent space of the unit ``normals`` (None on flat in-plane scenes)."""
        raise NotImplementedError

    def to_cartesian(self, block: np.ndarray, m: int) -> np.ndarray:
        raise NotImplementedError

    def initial_block(self, values: np.ndarray, m: int, normals, director: bool = False):
        """Block values from the interpolated field.initial expressions (n, n_initial), or
        with ``director`` from field.director and field.order (kinds with a default_director)."""
        T = values.reshape((-1,) + self.shape(m))
        return self.from_cartesian(T, normals)

    def view(self, block: np.ndarray, m: int, normals=None) -> FieldView:
        """What the output shows of a field of this kind, from its nodal block values."""
        return self.view_class(self.to_cartesian(block, m), normals)

    # -- the principal symbol of a pair (run.driver.stability; in a tangent frame: in_frame) ----
    #: orthonormal basis (columns) of the field space in row-major Cartesian components,
    #: m = 2; None: the kind has a single gauge, there is no pair to check
    symbol_basis: np.ndarray | None = None

    def in_frame(self, q, F) -> np.ndarray:
        """The components of tangential fields q (P, 3) or (P, 3, 3) in orthonormal tangent
        frames F (P, 3, 2): F^T q (vectors), F^T q F (2-tensors), the flat symbol's input."""
        raise NotImplementedError

    def transport_columns(self, transport, G, q) -> np.ndarray:
        """T[G] q for many points (P, ...) as (P, k) numbers: Psi[G] q (vectors), Psi_1 q +
        q Psi_2^T (2-tensors); zeros for the zero transport."""
        raise NotImplementedError
