r"""Every form the discrete problem assembles, built from its spaces and functions
(run.problem.GradientFlow compiles and assembles them; nothing there builds UFL).

* the residual of the flow (forms.flow) with the global constraints' variations
  c_i dQ_i/dX[W] (forms.constraints; c_i = k_i (Q_i - Q0_i)/Q0_i is a Constant the problem
  refreshes from the state), and its Jacobian dF/dy + shift dF/dydot, one kernel per block
  row on curved surfaces (one kernel for the whole mixed Jacobian of the full
  Frank-Oseen-Helfrich flow is C code the compiler needs many minutes for; one per block pair
  compiles fastest but assembles slowest), or of the geometry-frozen rows
  (forms.flow.preconditioner_rows);
* what is measured at a state: the energy terms, the constrained quantities and their
  variations (the rank-one vectors of the constraints' Jacobian), area, enclosed volume, the
  oriented area ratio and the vertex positions (as expressions), the energy-law rates
  (eq:dissipation);
* the mass matrices and right-hand sides of the projections that set the algebraic blocks
  consistently (n_h, L_n, H_v, mu), the semi-discrete velocity V = -lambda grad_L2 E and the
  normal field's rate, and the nodal normal and mean curvature the output draws;
* for the well-posedness analysis: the rate of the field at a state (state_rate_form) and
  the linearization of the residual (linearization).
"""
from __future__ import annotations

from dataclasses import dataclass

import ufl
from ufl.algorithms import expand_derivatives

from . import flow as flow_mod
from .observers import transport
from .variations import partial, partial_along


@dataclass(frozen=True)
class ProblemForms:
    """The UFL of one problem (see the module docstring); None where the model has no such
    part (no displacement, no field, a flat scene)."""

    flow: flow_mod.FlowForms
    F: ufl.Form                  # residual F(y, ydot; v), constraints included
    J: list                      # Jacobian kernels (rows), summed into one matrix
    exact_jacobian: bool         # False: J is the geometry-frozen preconditioner
    Q: list                      # constrained quantities Q_i (scalar forms)
    dQ: list                     # dQ_i/dX[W], W the test function of the momentum row
    dQ_cols: list                # dQ_i/dX[du] (the Jacobian's columns; = dQ for material)
    energy_terms: dict           # name -> scalar form (energy.csv's E_<name>)
    aux: dict                    # name -> form: masses, projections' right-hand sides
    rates: dict                  # V2, mu2, extra, tangency (eq:dissipation), where defined
    area: ufl.Form | None
    volume: ufl.Form | None
    orientation: object = None   # oriented area ratio (an expression at quadrature points)
    vertices: object = None      # X at the vertices of a triangle (an expression)


def _jacobian_rows(rows: dict, y, ydot, dy, shift) -> list:
    """dF_i/dy + shift dF_i/dydot for every block row i with integrals."""
    out = []
    for Fi in rows.values():
        Ji = expand_derivatives(ufl.derivative(Fi, y, dy) + shift * ufl.derivative(Fi, ydot, dy))
        if Ji.integrals():
            out.append(Ji)
    return out


def problem_forms(mesh, chart, model, W, Vc, Vf, y, ydot, lam, shift, c, constraints,
                  quadrature_degree: int, V=None, ndot=None, y_frozen=None,
                  Vo=None) -> ProblemForms:
    """The forms of a model (forms.flow.FlowModel) on its state space W (y, ydot), the
    block space Vc (m components: u, n_h, H_v and the velocity V, the normal rate ndot) and
    the field's block space Vf; ``lam``, ``shift``, ``c`` are Constants (the mobility, TS's
    shift, the constraints' multipliers), y_frozen the state of the last preconditioner
    assembly (geometry-frozen), ``V``/``Vo`` the Functions of the material and the mesh
    velocity at a state (for the energy law; Vo is V for the material observer)."""
    v, dy = ufl.TestFunction(W), ufl.TrialFunction(W)
    flow = flow_mod.flow_forms(mesh, chart, model, y, ydot, v, lam, quadrature_degree,
                               y_frozen=y_frozen)
    geo, blocks, names = flow.geo, flow.blocks, flow.blocks.names
    Q = [cst.form(geo) for cst in constraints]
    tests = blocks.split(v)
    vb = model.velocity_block
    # the constraints' forces: in the normal part of W for an observer (forms.flow.force)
    if vb is None or model.material:
        dQ = [partial(q, y, blocks, u=tests[vb]) for q in Q] if vb else []
    else:
        dQ = [partial_along(q, y, blocks, "u", geo.normal_part, tests[vb], v, vb) for q in Q]
    dQ_cols = dQ if vb == "u" else [partial(q, y, blocks, u=tests["u"]) for q in Q]
    F = flow.F
    rows = dict(flow.by_block)
    pc_rows = dict(flow.by_block_pc) if flow.by_block_pc else None
    for ci, dq in zip(c, dQ):
        F = F + lam * ci * dq
        rows[vb] = rows[vb] + lam * ci * dq
        if pc_rows is not None:
            pc_rows[vb] = pc_rows[vb] + lam * ci * dq
    if geo.codim == 0:
        J = [ufl.derivative(F, y, dy) + shift * ufl.derivative(F, ydot, dy)]
    else:
        J = _jacobian_rows(rows if pc_rows is None else pc_rows, y, ydot, dy, shift)

    m, kind = model.m, model.kind
    w, z = ufl.TestFunction(Vc), ufl.TrialFunction(Vc)
    aux = {"mass": ufl.inner(z, w) * geo.dA}
    if vb is not None:
        L_V = flow_mod.velocity_functional(flow, w, lam, y)
        for ci, q in zip(c, Q):
            L_V = L_V - lam * ci * (partial(q, y, blocks, u=w) if model.material else
                                    partial_along(q, y, blocks, "u", geo.normal_part, w))
        if L_V is None:
            L_V = ufl.inner(ufl.zero(m), w) * geo.dA
        aux["L_V"] = L_V
        if model.motion == "normal":
            aux["mass_V"] = flow_mod.metric(model, geo, z, w) * geo.dA
        L_mesh = flow_mod.mesh_velocity_functional(flow, V, w)
        if L_mesh is not None:
            aux["L_mesh"] = L_mesh
    if "q" in names:
        wf, zf = ufl.TestFunction(Vf), ufl.TrialFunction(Vf)
        aux["L_mu"] = partial(flow.lagrangian, y, blocks, q=wf)
        aux["mass_f"] = ufl.inner(kind.value(zf, m), kind.value(wf, m)) * geo.dA
    aux.update(_auxiliary_rhs(flow, y, w, Vo if Vo is not None else V, m, mesh.topology.dim))
    curved_surface = m == 3 and mesh.topology.dim == 2
    return ProblemForms(
        flow=flow, F=F, J=J, exact_jacobian=pc_rows is None, Q=Q, dQ=dQ, dQ_cols=dQ_cols,
        energy_terms=flow.energy_terms, aux=aux,
        rates={k: a for k, a in flow_mod.energy_rate_terms(
            flow, V, ndot, Vo, list(zip(c, Q)), w).items() if a is not None},
        area=1.0 * geo.dA if m == 3 else None,
        volume=geo.vector_integral(geo.X / 3.0) if curved_surface and geo.codim == 1 else None,
        orientation=geo.orientation if "u" in names else None,
        vertices=geo.X if curved_surface else None)


def _auxiliary_rhs(flow, y, w, V, m: int, tdim: int) -> dict:
    """Right-hand sides that set the auxiliary blocks consistently at t = 0 (and the normal
    field's rate for the energy law, along the mesh velocity V), and the nodal normal and mean curvature of any curved
    surface for the output."""
    geo, parts, blocks = flow.geo, flow.parts, flow.blocks
    out = {}
    if "nh" in parts:
        out["rhs_nh"] = geo.vector_integral(w)
        # L_n = -Riesz(dE/dn_h): from dL/dn_h[z] = dE/dn_h[z] + <L_n, z> = 0 with L_n = 0
        out["rhs_Ln"] = -partial(flow.lagrangian, y, blocks, nh=w)
        if "u" in parts:
            # d/dt <n_h - n(u), w>_{dA(u)} = 0: <ndot, w> = -d/du <n_h - n, w>[V] (n_h fixed)
            res = ufl.inner(parts["nh"], w) * geo.dA - geo.vector_integral(w)
            out["rhs_ndot"] = -ufl.derivative(res, y, blocks.embed(u=V))
    lb = -ufl.tr(geo.g_inv * geo.X_xi.T * geo.d_xi(w)) * geo.dA   # <Delta_S X, w>
    if "H" in parts:
        out["rhs_H"] = lb
    if m == 3 and tdim == 2:
        out["out_n"] = geo.vector_integral(w)
        out["out_H"] = lb
    return out


def state_rate_form(flow, V, Vf, lam, Vo=None):
    r"""<-lambda mu + Phi[V] q - nabla_w q, r> for r in the field's block space Vf: with the
    kind's mass matrix, the rate of q at the mesh nodes at a state with material velocity V
    (w = V - Vo the relative velocity of an observer, forms.observers; F_q = 0 solved for
    qdot on a flat scene; mu's rate does not enter F). For the spectrum of the linearized
    flow (run.driver.stability)."""
    model, parts = flow.model, flow.parts
    kind, m = model.kind, model.m
    q, mu = kind.value(parts["q"], m), kind.value(parts["mu"], m)
    rhs = -lam * mu
    conv = kind.family.convective_term(model.time_derivative, flow.geo, q, V)
    if conv is not None:
        rhs = rhs + conv
    if not model.material:
        rhs = rhs - transport(kind, flow.geo, q, V if Vo is None else V - Vo)
    return ufl.inner(rhs, kind.value(ufl.TestFunction(Vf), m)) * flow.geo.dA


def linearization(F, y, ydot, W) -> tuple:
    """(dF/dy, dF/dydot) as bilinear forms on W."""
    dy = ufl.TrialFunction(W)
    return ufl.derivative(F, y, dy), ufl.derivative(F, ydot, dy)
