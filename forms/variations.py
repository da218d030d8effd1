r"""Partial variations of an energy, from ``ufl.derivative`` only.

The state lives in one mixed function y = (u, q, mu, ...). A partial variation is the
Gateaux derivative of E with respect to one block of y, the other blocks held fixed:

    dE/dX[W] := d/de E[u + e W, q]            (eq:variation_X_partial_raw_vector; the Cartesian
                                               components of q are fixed, the energy re-projects
                                               them onto the varied tangent space)
    dE/dq[s] := d/de E[u, q + e s]            (eq:variation_q_raw_vector)

Directions are test or trial functions (or their components) of the block's shape: UFL's
Gateaux derivative needs plain arguments there, so scale the result, not the direction.
"""
from __future__ import annotations

import ufl


class Blocks:
    """Names and sizes of the blocks of a mixed state vector y (all vector-valued)."""

    def __init__(self, names_and_sizes):
        self.names = [n for n, _ in names_and_sizes]
        self.sizes = dict(names_and_sizes)
        self.offsets = {}
        o = 0
        for n, k in names_and_sizes:
            self.offsets[n] = o
            o += k
        self.size = o

    def split(self, y):
        """The blocks of a mixed function (or argument) as UFL vectors, by name."""
        return {n: ufl.as_vector([y[self.offsets[n] + i] for i in range(self.sizes[n])])
                for n in self.names}

    def embed(self, **directions):
        """A full-size direction with the given blocks and zeros elsewhere."""
        comps = []
        for n in self.names:
            d = directions.get(n)
            if d is None:
                comps += [ufl.zero()] * self.sizes[n]
            else:
                if d.ufl_shape != (self.sizes[n],):
                    raise ValueError(f"direction for {n} has shape {d.ufl_shape}")
                comps += [d[i] for i in range(self.sizes[n])]
        return ufl.as_vector(comps)


def partial(E, y, blocks: Blocks, **directions):
    """sum over the named blocks b of dE/db[direction_b] (a form of one rank higher than E
    when the directions are arguments)."""
    return ufl.derivative(E, y, blocks.embed(**directions))



def partial_along(E, y, blocks: Blocks, block: str, direction_of, W, v=None, test_block=None):
    r"""dE/d(block)[direction_of(W)] for a direction that is an expression of the argument
    W (e.g. its normal part (n_h . W) n_h).

    UFL's Gateaux derivative differentiates along arguments only (it needs the gradient of
    the direction as that of a terminal): differentiate along W, then substitute the
    expression in the result. W is an argument of the block's shape, or (with ``v`` and
    ``test_block``) the ``test_block`` part of the state's mixed argument v, whose other
    components are left as they are."""
    from ufl.algorithms import expand_derivatives
    F = expand_derivatives(ufl.derivative(E, y, blocks.embed(**{block: W})))
    D = direction_of(W)
    if v is None:
        return expand_derivatives(ufl.replace(F, {W: D}))
    comps = [v[i] for i in range(blocks.size)]
    o = blocks.offsets[test_block]
    for i in range(blocks.sizes[test_block]):
        comps[o + i] = D[i]
    return expand_derivatives(ufl.replace(F, {v: ufl.as_vector(comps)}))
