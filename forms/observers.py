r"""Observer parameterizations: who the mesh nodes are (paper §consequences_gradient_flow_vector,
the paragraph after eq:L2flow).

The flow is observer-invariant. An observer parameterization X_o moves with V_o; it shares
the normal velocity with the material, V_o . n = V_m . n, so the relative velocity
w = V_m - V_o is tangential, and the material derivative of the field is

    qdot = P d_t q|_o + nabla_w q            (Cartesian components q, eq:time_derivatives_vector
                                              with (d_t q^i) d_i X_o + G[X_o, V_o] q = P d_t q|_o)

for every kind (2-tensors: nabla_w q on the tensor, P_h on both slots; forms.fields
``transport``). Every other time derivative is qdot - Phi[V_m] q with the *material*
velocity: the gauge term and Phi are those of V_m, and the mesh velocity V_o never enters the
physics.

``material``  X_o = X_m (total Lagrangian): the state has the displacement u of material
              points and V_m = udot (forms.flow, unchanged).
``normal``    V_o = (V_m . n) n: the mesh moves with the normal part of the material velocity
              only. On the flat in-plane rectangle there is none: the grid is fixed (Eulerian).
``ale``       V_o = (V_m . n) n + tau with a tangential mesh velocity that keeps the mesh
              healthy: tau = P_h (h_Y^2 Delta_Y u)/t_ale, the tangential part of the mesh
              displacement's Laplacian on the reference surface (harmonic mesh extension,
              weighted by the reference cell size h_Y^2 so that 1/t_ale is a rate): the mesh
              relaxes towards a smooth (harmonic) deformation of the reference mesh. (The
              first version relaxed towards P_h Delta_h X = 0, Barrett-Garcke-Nuernberg's
              conformal-mesh property: on the noisy sphere it lowered the smallest angle from
              54 to 44 degrees by t = 0.6, where the normal observer kept 52.6: a conformal
              mesh is not the one with the best angles.) On the flat in-plane rectangle it is
              the fixed grid too.

With an observer other than the material one, the material velocity V_m is an unknown of its
own (block "V", algebraic), N W = (n_h . W) n_h the normal part of W:

    F_V = <V_m, W>_M + lambda ( f[W] + <mu, Psi[W] q> )      (eq:L2Grad_weak)
    f[W] = dL/dX|_partial[N W] + sum_i c_i dQ_i[N W] - <mu, nabla_W q>
    F_u = <udot - V_o[V_m], Z>                               (the mesh rule, curved surfaces)
    F_q = <P d_t q|_o + nabla_w q - Phi[V_m] q + lambda mu + tangency, r>

The force is the shape derivative in the normal part of W and, for the tangential part, its
observer-invariant form -<mu, nabla_W q> (the Ericksen force written with the molecular
field, as Eulerian phase-field and liquid-crystal solvers write the Korteweg force): equal in
the continuum, where tangential reparameterizations do not change E, and the form whose
coupling to the field's transport is skew. Testing with W = V_m, r = mu:

    dE/dt = -<V_m, V_m>_M/lambda - lambda |P_h mu|^2 + <mu, (Phi - Psi)[V_m] q> + tangency
            + O,   O = dL/dX|_partial[d] + sum_i c_i dQ_i[d] + <mu, nabla_{V_o} q>,
    d = V_o - N V_m:

O, the observer defect, comes only from the mesh velocity's departure from the normal
velocity: the L2 projection error of the normal rule and, for ALE, the smoothing velocity
(the discrete energy is not invariant under sliding the nodes). It is measured and reported
with the energy law (energy.csv's ``observer_rate``). On the fixed flat grid there is no mesh
motion, O = 0 and the energy law is exact as for the material observer. A pure shape energy
(Helfrich, tension) has no tangential force at all: its material velocity is normal.
"""
from __future__ import annotations

import ufl


def transport(kind, geo, q, w):
    r"""nabla_w q: the derivative of the Cartesian components along a tangential w,
    (d_xi q) g^{-1} X_xi^T w, projected onto the kind's tangential fields (Pi, forms.fields)."""
    D = kind.d_xi(geo, q)
    c = geo.g_inv * (geo.X_xi.T * w)
    Tq = sum(D[..., a] * c[a] for a in range(len(geo.chart.fixed), geo.dim))
    return Tq if geo.codim == 0 else kind.project(geo, Tq)


class Observer:
    """One observer parameterization: the blocks it adds to the state and the mesh rule."""

    name = ""
    description = ""
    #: True: mesh nodes are material points (V_m = udot, no V block)
    material = False
    #: the forms.auxiliary needs it adds on a moving curved surface (the normal part N W of
    #: the force's direction is taken with n_h: with the cell normal its derivative would
    #: need second derivatives of u, which FFCx 0.5 cannot compile on manifold meshes)
    needs = frozenset({"normal_field"})

    def blocks(self, m: int, moving_mesh: bool) -> list:
        """The state blocks of the motion: (name, components, description)."""
        out = [("u", m, "displacement of the mesh (observer) X_o - Y")] if moving_mesh else []
        return out + [("V", m, "material velocity V_m (algebraic)")]

    def mesh_velocity(self, geo, V, Z):
        r"""<V_o[V_m], Z>: the right-hand side of the mesh rule <udot, Z> = <V_o, Z>, here
        <N V_m, Z> (an L2 projection of the normal velocity)."""
        return ufl.inner(geo.normal_part(V), Z) * geo.dA

    def __init__(self, t_ale: float = 0.01):
        # only ALE's mesh rule reads it; every observer takes the flow section's value, so
        # that ``make`` needs no branch on the class
        self.t_ale = float(t_ale)


class Material(Observer):
    name = "material"
    description = "material (total Lagrangian): mesh nodes are material points"
    material = True
    needs = frozenset()

    def blocks(self, m, moving_mesh):
        return [("u", m, "displacement X - Y")]


class Normal(Observer):
    name = "normal"
    description = ("normal observer: the mesh moves with the normal part (V_m . n) n of the "
                   "material velocity (a fixed grid on the flat rectangle); the field is "
                   "carried by the relative velocity w = V_m - V_o")


class ALE(Observer):
    name = "ale"
    description = ("ALE observer: the mesh moves with (V_m . n) n plus the tangential "
                   "smoothing velocity P_h (h_Y^2 Delta_Y u)/t_ale (a fixed grid on the flat "
                   "rectangle); the field is carried by w = V_m - V_o")

    def mesh_velocity(self, geo, V, Z):
        r"""<N V_m + tau, Z> with the tangential smoothing of the mesh displacement u,
        <tau, Z> = -<h_Y^2 grad_Y u, grad_Y (P_h Z)>_Y / t_ale = <h_Y^2 P_h Delta_Y u, Z>_Y/t_ale:
        the Laplacian of the displacement with respect to the reference surface Y (the
        harmonic mesh extension of ALE fluid-structure codes; zero at t = 0 and for a uniform
        dilation, whose Delta_Y u is normal), h_Y^2 = sqrt(det g_Y) the reference cell's
        size, so that 1/t_ale is a rate. First derivatives of u and n_h only."""
        base = super().mesh_velocity(geo, V, Z)
        gY = geo.Y_xi.T * geo.Y_xi
        u_xi = geo.d_xi(geo.u)
        PZ_xi = geo.d_xi(geo.tangential(Z))
        h2 = ufl.sqrt(ufl.det(gY))
        lap = ufl.inner(u_xi * ufl.inv(gY), PZ_xi)
        return base - (1.0 / self.t_ale) * h2 * lap * geo.reference_area_density * geo.dx
OBSERVERS = {c.name: c for c in (Material, Normal, ALE)}


def make(name: str, t_ale: float = 0.01) -> Observer:
    return OBSERVERS[name](t_ale)
