"""Margins for asserts that hold up to round-off only.

An assembled integral is a sum over cells and quadrature points of integrand values, each of
them a sum of products. Its round-off -- and the difference between two algebraically equal
kernels, or between the serial and a parallel summation order (other cells per rank, other
vertex orderings, another reduction order) -- is bounded by

    C * eps * (integral of the absolute sizes of what is summed),

not by a fixed fraction of the result: the result can be much smaller than the terms that
cancel in it. ``roundoff_bound`` assembles that scale: the integral of |t| for every term t
given (a UFL scalar integrated with the test's measure, or a Form: the absolute value of its
own integrands with its own measures and quadrature). Pass the integrands of both sides and,
where a kernel's intermediate terms are much larger than its integrand, those terms' sizes.

The intermediate terms of the geometry are those of g^{-1} = adj(g)/det g: the products
g_11 g_22 and g_12^2 cancel in det g, so anything computed through g^{-1} (grad_S, G[W],
their derivatives in X) carries a relative round-off of ``metric_condition`` =
(|g_11 g_22| + g_12^2)/det g times eps: 1 for orthogonal tangent vectors, unbounded at a fold
(and independent of the tangent vectors' lengths: unit reduced directions next to resolved
ones of length h do not cancel).

C is measured, not guessed; see its comment.
"""
from __future__ import annotations

import numpy as np
import ufl
from mpi4py import MPI
from dolfinx import fem

from run.process import compat

EPS = np.finfo(float).eps

# C: the worst |a - b| / (eps * scale) of the asserts that use it is a few units (the area
# sums: many positive terms, no larger intermediate ones), below 1 for the rest, serially and
# on 2 ranks; C = 64 leaves room for other summation orders, partitions, compilers and CPUs,
# and a real error (a wrong factor or sign in a closed form, even a 1e-6 relative one) is
# still orders of magnitude above the bound.
C = 64.0


def assemble(form) -> float:
    """A scalar form, summed over the ranks."""
    return MPI.COMM_WORLD.allreduce(fem.assemble_scalar(compat.compile_form(form)), op=MPI.SUM)


def frob(A):
    """|A|, the Frobenius norm of a UFL tensor (the size of its entries)."""
    return ufl.sqrt(ufl.inner(A, A))


def det_terms(A):
    """|A_11 A_22| + |A_12 A_21|: the sizes of the two products whose difference is det A
    (A a 2x2 UFL matrix)."""
    if A.ufl_shape != (2, 2):
        raise ValueError(f"det_terms needs a 2x2 matrix, not {A.ufl_shape}")
    return abs(A[0, 0] * A[1, 1]) + abs(A[0, 1] * A[1, 0])


def metric_condition(geo):
    """(|g_11 g_22| + g_12^2)/det g >= 1: the relative size of the terms that cancel in
    det g and g^{-1} (see the module docstring)."""
    return det_terms(geo.g) / geo.det_g


def _abs_form(term, measure):
    if isinstance(term, ufl.Form):
        term = ufl.algorithms.expand_derivatives(term)
        return sum(abs(itg.integrand()) * ufl.Measure(
            itg.integral_type(), domain=itg.ufl_domain(), subdomain_id=itg.subdomain_id(),
            metadata=itg.metadata()) for itg in term.integrals())
    if measure is None:
        raise ValueError("a UFL expression needs the measure it is integrated with")
    return abs(ufl.as_ufl(term)) * measure


def abs_integral(*terms, measure=None) -> float:
    """sum_t int |t|: the scale of the round-off of an assembled sum of these terms."""
    return sum(assemble(_abs_form(t, measure)) for t in terms)


def roundoff_bound(*terms, measure=None, C: float = C) -> float:
    """C * eps * sum_t int |t| (see the module docstring)."""
    return C * EPS * abs_integral(*terms, measure=measure)


def roundoff_bound_sq(*terms, measure=None, C: float = C) -> float:
    """(C eps)^2 * sum_t int |t|^2: the bound on int |R|^2 dA of a residual R that vanishes
    up to round-off, |R| <= C eps |t| pointwise (t: the sizes of the terms R is made of)."""
    return (C * EPS) ** 2 * abs_integral(*(t * t for t in terms), measure=measure)


def roundoff_ratio(a: float, b: float, scale: float) -> float:
    """|a - b| / (eps * scale): what the constant C of a margin has to cover."""
    return abs(a - b) / (EPS * scale)
