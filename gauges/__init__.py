"""Gauges of surface independence and the matching time derivatives, by tensor order.

``FAMILIES[order]`` is the module of one order (0 scalar, 1 vector, 2 tensor); each has the
registries ``GAUGES`` and ``TIME_DERIVATIVES`` and the functions ``injected_gauge_term``,
``convective_term`` and ``rate_mismatch`` used by forms.flow, so tests loop over
``for order, fam in FAMILIES.items(): for name in fam.GAUGES``.
"""
from .registry import Registry, UnknownName  # noqa: F401
from .transport import consistent  # noqa: F401
from . import scalar, tensor, vector  # noqa: F401

FAMILIES = {0: scalar, 1: vector, 2: tensor}


def pairs(order: int):
    """All (gauge, time derivative) pairs of one order (16 for vectors, 36 for 2-tensors)."""
    fam = FAMILIES[order]
    return [(g, d) for g in fam.GAUGES for d in fam.TIME_DERIVATIVES]
