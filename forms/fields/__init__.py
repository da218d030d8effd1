r"""Field kinds by tensor order: how a field's unknowns make a UFL field, its tangential part,
its surface derivatives, and how it is kept tangential (the registry ``KINDS``).

The state block ``q`` holds k numbers per node; ``kind.value(block)`` is the field:

    scalar   f                                    k = 1                (order 0)
    vector   q = (q^I)                            k = m                (order 1)
    tensor   q = (q^{IJ}), any 2-tensor           k = m^2, row-major   (order 2)
    qtensor  q in Sym_0(R^m): symmetric and       k = 2 (m = 2), 5 (m = 3)
             trace-free by construction           (order 2)

(Cartesian components, paper §sec:tangential_tensor_fields: q = q^{IJ} e_I (x) e_J.) The
molecular field mu ~ dE/dq is a block of the same kind, and every field equation is tested
with directions of the kind: for Q-tensors that is the Galerkin projection onto symmetric
trace-free tensors, so q stays symmetric and trace-free to round-off whatever the transport
(gauges.tensor explains why that keeps consistent pairs dissipative).

On a curved surface the field lives in the tangent space of the continuous normal n_h
(forms.auxiliary): the energy reads it through P_h (``tangential``), and the Cartesian rate is
completed by ``tangency_correction`` so that d/dt (q . n_h) = 0 (vectors) or
d/dt (q n_h) = d/dt (n_h^T q) = 0 (2-tensors) holds with the flow (forms.flow):

    vector   qdot + (q . ndot) n
    2-tensor qdot + (q ndot) (x) n + n (x) (q^T ndot)

whose tangential part is P_h qdot (P_h): the material time derivative.

Everything else that differs between kinds is the kind's too (forms.fields.base): a new
kind is one new entry here, and no module outside this package branches on kinds.
"""
from __future__ import annotations

from gauges.registry import Registry

from .base import Batched, FieldKind, FieldView  # noqa: F401
from .scalar import Scalar
from .tensor import QTensor, Tensor, director_and_order, qtensor_from_director  # noqa: F401
from .vector import Vector

KINDS = Registry("field kind")
for _k in (Scalar(), Vector(), Tensor(), QTensor()):
    KINDS.register(_k)


def of(geo) -> FieldKind:
    """The field kind the geometry's forms are built for (forms.geometry.SurfaceGeometry's
    ``field_kind``: vector where none was given)."""
    return geo.field_kind
