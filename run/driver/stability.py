r"""Well-posedness of a gauge/time-derivative pair at a state.

**Principal symbol (Hadamard check).** Linearize the flat flow (forms.flow) about a state with
field q and perturb with a plane wave of direction n and wave number k. The gauge term gives a
velocity V^ = i lambda k B_Psi(n)^T mu^, the time derivative feeds it back as
Phi[V] q = -lambda k^2 B_Phi(n) B_Psi(n)^T mu^, and mu^ ~ K k^2 q^, so

    d/dt q^ = -lambda K k^2 (I + k^2 C(n)) q^ + lower order,   C(n) = B_Phi(n) B_Psi(n)^T,

with B_T(n) W^ := T[W^ n^T] q (the transport operator of the registry applied to a rank-one
gradient). For consistent pairs C = B B^T is positive semi-definite. If C(n) has an eigenvalue
with negative real part for an admissible n, perturbations grow like exp(lambda K k^4 |c| t):
the flow is ill-posed (backward parabolic of fourth order) and no mesh resolves it: the finer
the mesh, the sooner it blows up. For the registry's pairs this happens exactly for
(upper, lower) and (lower, upper), with c = -(q.n)^2.

**2-tensors.** The same with B_T(n) W^ := T[W^ n^T] q = Psi_1 q + q Psi_2^T at G = W^ n^T, a
map R^m -> R^{m x m}, and C(n) = E^T B_Phi(n) B_Psi(n)^T E on the field's space (E an
orthonormal basis of all 2-tensors, or of the symmetric trace-free ones for Q-tensors: the
Galerkin projection of forms.fields). ``tensor_symbol`` evaluates it; the ill-posed pairs
of both tensor kinds are listed by tests/test_tensor.py and docs/tensor.md.

**Closed surfaces.** The same symbol in the tangent plane at each quadrature point, in a
local orthonormal tangent frame (``SymbolCheck``): at short wavelengths the surface is its
tangent plane, a normal velocity enters G[X, W] without a power of k, and the tangential
velocity carries the metric's factor (1/(1 + beta) for flow.motion = "normal"), which scales
the growth rate and not its sign. So the pairs that are ill-posed on the flat rectangle are
ill-posed on every closed surface, with the same eigenvalue -(q.n)^2 (vectors) or -|q|^2
(upper-upper against lower-lower Q-tensors).

**Spectrum.** ``spectral_abscissa`` computes the largest growth rate of the linearized
semi-discrete flow at the current state (a dense generalized eigenproblem, for small
problems); its growth under mesh refinement distinguishes ill-posedness (rates ~ h^-2 or
h^-4) from a well-posed flow (rates bounded), also at non-uniform states where the symbol
above is not the whole story.
"""
from __future__ import annotations

import numpy as np
from dolfinx import fem

from forms.fields import KINDS, Batched
from forms.flow import tangent_data, wave_data
from gauges import consistent
from forms.system import linearization, state_rate_form
from run.process import compat

N_DIRECTIONS = 36


def _B(kind, transport, q, n):
    """B_T(n) for many points: the columns T[e_j n^T] q, j = 1, 2, of the kind's transport
    (forms.fields: transport_columns), q (P, 2) or (P, 2, 2), n (P, 2) -> (P, k, 2)."""
    cols = []
    for j in range(2):
        e = np.zeros(2)
        e[j] = 1.0
        G = np.einsum("i,pj->pij", e, n).view(Batched)  # e_j n^T at every point
        cols.append(kind.transport_columns(transport, G, q))
    return np.stack(cols, axis=2)


def symbol(kind, gauge, time_derivative, q, n):
    """C(n) = E^T B_Phi(n) B_Psi(n)^T E on the kind's field space (E = kind.symbol_basis):
    (P, k, k) for fields q (P, 2) or (P, 2, 2) and unit directions n (P, 2)."""
    E = kind.symbol_basis
    # (batched matrix products: the three-operand einsum took 90 % of a check's 0.16 s on the
    # sphere at refinement 3, evaluated at every step)
    BE_phi = np.swapaxes(_B(kind, time_derivative, q, n), 1, 2) @ E     # (P, 2, k)
    BE_psi = np.swapaxes(_B(kind, gauge, q, n), 1, 2) @ E
    return np.swapaxes(BE_phi, 1, 2) @ BE_psi


def tensor_symbol(gauge, time_derivative, q, n, kind="qtensor"):
    """C(n) of a 2-tensor kind (by name) for 2x2 tensors q (P, 2, 2): (P, k, k) with k = 4
    (tensor) or 2 (qtensor)."""
    return symbol(KINDS[kind], gauge, time_derivative, q, n)


def min_real_eig(C):
    """Smallest real part of the eigenvalues of a stack of square matrices."""
    if C.shape[-1] == 2:
        return _min_real_eig(C)
    return np.linalg.eigvals(C).real.min(axis=-1)


def _min_real_eig(C):
    """Smallest real part of the eigenvalues of 2x2 matrices (P, 2, 2)."""
    tr = C[:, 0, 0] + C[:, 1, 1]
    det = C[:, 0, 0] * C[:, 1, 1] - C[:, 0, 1] * C[:, 1, 0]
    disc = tr * tr / 4 - det
    re = np.where(disc >= 0, tr / 2 - np.sqrt(np.abs(disc)), tr / 2)
    return re


def tangent_frames(X_xi, n):
    """Orthonormal frames (P, 3, 2) of the planes normal to n (P, 3): t1 along the first
    tangent vector X_xi[:, :, 0] projected onto the plane, t2 = n^ x t1."""
    n = n / np.linalg.norm(n, axis=1)[:, None]
    t1 = X_xi[:, :, 0] - np.einsum("pi,pi->p", X_xi[:, :, 0], n)[:, None] * n
    t1 = t1 / np.linalg.norm(t1, axis=1)[:, None]
    return np.stack([t1, np.cross(n, t1)], axis=2)


class SymbolCheck:
    r"""Pointwise Hadamard check of a pair at the quadrature points of the mesh.

    Flat in-plane scenes: C(n) with q and the wave directions n in the plane (the rows of
    X_xi^{-1} for a reduced scene). Closed surfaces: the same symbol in the tangent plane at
    each quadrature point, in a local orthonormal frame F = (t1, t2) of the fields' tangent
    space (normal n_h): q_loc = F^T q (F), n = cos(a) t1 + sin(a) t2. A plane wave of short
    wavelength sees the surface as its tangent plane: G[X, W] = P grad_S W P ~ i k P W^ n^T
    keeps only the tangential part of W^ (a normal velocity w n gives -w II, no power of
    k), so the k^4 term of the flat symbol is the whole principal part, times the metric's
    tangential mobility (forms.flow.FlowModel.tangential_mobility: 1/(1 + beta) for
    flow.motion = "normal", which slows the growth but keeps its sign)."""

    def __init__(self, problem):
        self.p = problem
        geo = problem.geo
        self.closed = geo.codim == 1 and problem.m == 3
        if not self.closed and (geo.codim != 0 or problem.m != 2):
            raise NotImplementedError(f"a surface of dimension {geo.dim} in R^{problem.m} "
                                      "has no principal symbol here")
        pts = compat.quadrature_points(problem.mesh, 2)
        self.kind = problem.kind
        if self.kind.symbol_basis is None:
            raise NotImplementedError(f"a {self.kind.description} has one gauge: nothing to "
                                      "check")
        q, grads = wave_data(problem.flow)
        self._eq = compat.expression(q, pts)
        if self.closed:
            X_xi, n = tangent_data(problem.flow)
            self._ex, self._enormal = compat.expression(X_xi, pts), compat.expression(n, pts)
            self.reduced, self.n_fixed = False, 0
        else:
            # rows of X_xi^{-1}: current gradients of the parameters; the resolved ones are
            # the admissible wave directions of a reduced (symmetric) scene
            self._en = compat.expression(grads, pts)
            self.reduced = len(problem.surface.chart.fixed) > 0
            self.n_fixed = len(problem.surface.chart.fixed)
        self._cells = problem.blocks.cells
        self.consistent = consistent(problem.gauge, problem.time_derivative)
        #: the factor of the symbol from the metric of the velocity (1 for flow.motion = full)
        self.mobility = problem.flow.model.tangential_mobility

    def _field_and_directions(self):
        """q in the symbol's plane (P, 2) or (P, 2, 2) and the unit wave directions there."""
        mesh, cells = self.p.mesh, self._cells
        m = 3 if self.closed else 2
        q = np.asarray(compat.eval_expression(self._eq, mesh, cells)).reshape(
            (-1,) + self.kind.shape(m))
        ang = np.pi * np.arange(N_DIRECTIONS) / N_DIRECTIONS
        circle = [np.tile([np.cos(a), np.sin(a)], (q.shape[0], 1)) for a in ang]
        if self.closed:
            X = np.asarray(compat.eval_expression(self._ex, mesh, cells)).reshape(-1, 3, 2)
            n = np.asarray(compat.eval_expression(self._enormal, mesh, cells)).reshape(-1, 3)
            # the tangential part in the frame, Galerkin-projected onto the kind's field
            # space like the flow's own field (Q-tensors: P_h is a projector only up to
            # O(h^2), so F^T q F has a small trace, which is not part of the field)
            q = self.kind.in_frame(q, tangent_frames(X, n))
            E = self.kind.symbol_basis
            flat = q.reshape(len(q), -1) @ E @ E.T
            return flat.reshape(q.shape), circle
        if self.reduced:
            N = np.asarray(compat.eval_expression(self._en, mesh, cells)).reshape(-1, 2, 2)
            return q, [N[:, self.n_fixed, :]]
        return q, circle

    def worst(self):
        """(min over points and directions of min Re eig C(n) / |q|^2, the reference point
        there: (y1, y2) flat, (x, y, z) on a closed surface).

        Negative means ill-posed at this state; 0 for consistent pairs. Without the factor
        ``mobility`` (which does not change the sign)."""
        p = self.p
        nan = (np.nan,) * (3 if self.closed else 2)
        if self.consistent:
            return 0.0, nan
        q, dirs = self._field_and_directions()
        npts = q.shape[0] // max(len(self._cells), 1)
        q2 = np.sum(q.reshape(len(q), -1) ** 2, axis=1)
        keep = q2 > 1e-12
        worst = np.full(q.shape[0], np.inf)
        for n in dirs:
            n = n / np.linalg.norm(n, axis=1)[:, None]
            C = symbol(self.kind, p.gauge, p.time_derivative, q, n)
            worst = np.minimum(worst, min_real_eig(C))
        worst = np.where(keep, worst / np.maximum(q2, 1e-300), np.inf)
        if worst.size:
            k = int(np.argmin(worst))
            local = (float(worst[k]), tuple(p.surface.Y0[k // npts]))
        else:
            local = (np.inf, nan)
        allv = p.comm.allgather(local)
        w, where = min(allv, key=lambda a: a[0])
        return (0.0 if not np.isfinite(w) else w), where


def set_state_rate(problem):
    """Set problem.ydot to the semi-discrete rate at the state: V = -lambda grad_L2 E and
    qdot from F_q (forms.system.state_rate_form; mu's rate does not enter F)."""
    p = problem
    p.energy_law()  # computes p.V
    qdot = fem.Function(p.Vf)
    Vo = p.mesh_velocity()
    p.mass_f.solve(compat.compile_form(state_rate_form(p.flow, p.V, p.Vf, p.lam, Vo)), qdot)
    ydot = np.zeros_like(p.ydot.x.array)
    if Vo is not None:
        ydot[p.maps["u"]] = Vo.x.array
    ydot[p.maps["q"]] = qdot.x.array
    p.ydot.x.array[:] = ydot
    p.ydot.x.scatter_forward()


def spectral_abscissa(problem, max_dofs: int = 6000) -> float:
    """max Re sigma over the finite eigenvalues of (J_y + sigma J_ydot) v = 0, the
    linearization of F(y, ydot) = 0 at the current state with its own rate (serial, dense)."""
    import scipy.linalg
    import dolfinx.fem.petsc as fem_petsc
    p = problem
    if p.comm.size != 1:
        raise NotImplementedError("spectral_abscissa is serial")
    n = p.W.dofmap.index_map.size_global
    if n > max_dofs:
        raise ValueError(f"{n} dofs: too large for a dense eigenvalue problem")
    set_state_rate(p)
    mats = []
    for a in linearization(p.flow.F, p.y, p.ydot, p.W):
        A = fem_petsc.assemble_matrix(compat.compile_form(a))
        A.assemble()
        mats.append(A.convert("dense").getDenseArray().copy())
    w = scipy.linalg.eig(-mats[0], mats[1], right=False)
    w = w[np.isfinite(w)]
    return float(np.max(w.real))


def local_growth_order(sigmas, hs) -> float:
    """Observed exponent beta in sigma ~ h^-beta from the last two resolutions."""
    s = np.asarray(sigmas, float)
    h = np.asarray(hs, float)
    if s[-1] <= 0 or s[-2] <= 0:
        return 0.0
    return float(np.log(s[-1] / s[-2]) / np.log(h[-2] / h[-1]))

