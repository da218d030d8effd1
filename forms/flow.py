r"""The L2-gradient flow of a surface energy with a tangential field, as one DAE.

The field q is of any kind (forms.fields: scalar, vector, 2-tensor, Q-tensor), mu of the same
kind; Psi, Phi and the tangency correction come from the kind and its gauge family by tensor
order (gauges.FAMILIES): Psi[W] q reads Psi_1 q + q Psi_2^T for 2-tensors, P_h q P_h the
tangential part, and the Q-tensor projection Pi_Q replaces P_h (forms.fields).

State y = (u, q, mu, aux...): displacement (X = Y + u), Cartesian field components, the
molecular field mu ~ dE/dq carried as an unknown (so the injected gauge term needs first
derivatives only), and the auxiliary unknowns that carry curvature (forms.auxiliary). Only the
blocks a model calls for exist: a fixed surface has no u, a purely geometric flow no q and mu,
a flat scene no curvature unknowns. With ydot = d/dt y at a fixed reference point, the flow
eq:L2flow, V = -lambda dE/dX, D_t q = -lambda dE/dq, with the total variation eq:L2Grad_weak
reads, for all test functions (W, r, s, z...),

    F_u  = <V, W>_M + lambda ( dL/dX|_partial[W] + <mu, Psi[X, W] q> )
    F_q  = <qdot - Phi[X, V] q + lambda P_h mu + (q . d/dt n^) n^, r>
    F_mu = <mu, s> - dL/dq[s]
    F_b  = dL/db[z]                                  (each auxiliary block b: algebraic)

with L the Lagrangian (the energy plus the auxiliary constraints, forms.energies/auxiliary),
V = udot, all inner products over the current surface S, and the metric
<V, W>_M = <V, W> (flow.motion = "full") or <V, W> + beta <P V, P W> ("normal": tangential
velocities are penalized away, the model of Nitschke-Reuther-Voigt 2020). P_h q is the
material derivative's tangential part; the term (q . d/dt n^) n^ turns the Cartesian rate into
the one that keeps q tangential (d/dt (q . n^) = 0), so D_t q = P_h qdot - Phi q as in
eq:time_derivatives_vector. On flat in-plane scenes P_h = I and that term vanishes.

Testing with W = V, r = mu and using F_mu and F_b gives the semi-discrete energy law
(eq:dissipation)

    dE/dt = -<V, V>_M/lambda - lambda |P_h mu|^2 + <mu, (Phi - Psi)[X, V] q>
            - <q . d/dt n^, n^ . mu>,

the last term a discretization defect (mu is tangential only up to the projection error of
continuous fields; zero on flat scenes) that is measured and reported. Terms whose operator is
zero (material gauge, material time derivative) are not built.
"""
from __future__ import annotations

from dataclasses import dataclass

import ufl

from . import auxiliary
from .geometry import SurfaceGeometry
from .observers import Material, transport
from .variations import Blocks, partial, partial_along

MOTIONS = ("full", "normal", "none")
#: beta of the "normal" metric <V, W> + beta <P V, P W> (tangential velocity ~ 1/beta)
NORMAL_PENALTY = 1e4


@dataclass(frozen=True)
class FlowModel:
    """What a scene calls for, in the terms the forms are built from (run.scene.Scene.model:
    no mesh is needed to size a scene with it)."""

    energy: object
    kind: object = None                 # forms.fields kind of the field; None: no field
    gauge: object = None                # None without a field
    time_derivative: object = None
    motion: str = "full"
    m: int = 2                          # ambient dimension of u, q, mu
    normal_penalty: float = NORMAL_PENALTY
    fixed_normal: object = None         # n_h on a fixed curved surface (a Function)
    aux: tuple = ()                     # forms.auxiliary providers (curvature unknowns)
    # "exact": the preconditioner is the Jacobian; "geometry-frozen": the Jacobian of the
    # residual with the field energy's dependence on the geometry frozen (preconditioner_rows)
    preconditioner: str = "exact"
    # the observer parameterization (forms.observers): who the mesh nodes are
    observer: object = Material()
    curved: bool = False                # a surface in R^3 (its mesh can move normally)
    # an observer's transported material displacement f (block "f"): where the material
    # point now at a node started, f = X_m(t) - X_m(0)
    material_points: bool = False

    @classmethod
    def of(cls, energy, kind, gauge, time_derivative, motion: str, m: int, curved: bool,
           preconditioner: str = "exact", fixed_normal=None, observer=None,
           material_points: bool = False) -> "FlowModel":
        """The model of a field of ``kind`` (None: a geometric flow) with this energy: the
        auxiliary unknowns that carry curvature where the energy needs them on a curved
        surface (forms.auxiliary.providers), and those the observer's mesh rule reads."""
        observer = Material() if observer is None or motion == "none" else observer
        needs = set(energy.needs) | (set(observer.needs) if motion != "none" else set())
        aux = auxiliary.providers(needs, motion != "none") if curved else []
        return cls(energy=energy, kind=kind, gauge=gauge, time_derivative=time_derivative,
                   motion=motion, m=m, fixed_normal=fixed_normal, aux=tuple(aux),
                   preconditioner=preconditioner, observer=observer, curved=curved,
                   material_points=material_points and not observer.material)

    @property
    def field(self) -> bool:
        return self.kind is not None

    @property
    def tangential_mobility(self) -> float:
        """The factor of the tangential velocity in the metric (``metric``): a tangential
        force f gives V_t = -lambda f / (1 + beta) with the penalty of flow.motion = "normal",
        -lambda f with "full", nothing on a fixed surface. The principal symbol of a pair
        (run.driver.stability) scales with it."""
        return {"full": 1.0, "normal": 1.0 / (1.0 + self.normal_penalty),
                "none": 0.0}[self.motion]

    @property
    def material(self) -> bool:
        """Mesh nodes are material points (V_m = udot)."""
        return self.observer.material

    @property
    def velocity_block(self) -> str | None:
        """The block whose test function carries the momentum balance <V_m, W>_M + ...:
        "u" for the material observer, "V" otherwise (None without motion)."""
        if self.motion == "none":
            return None
        return "u" if self.material else "V"

    def block_list(self):
        out = []
        if self.motion != "none":
            out += self.observer.blocks(self.m, self.curved)
            if self.material_points:
                out.append(("f", self.m, "displacement of the material point at the node "
                            "(transported)"))
        if self.field:
            k = self.kind.size(self.m)
            out += [("q", k, f"{self.kind.description}, Cartesian components"),
                    ("mu", k, "molecular field ~ dE/dq")]
        for a in self.aux:
            out += a.blocks(self.m)
        return out


@dataclass(frozen=True)
class FlowForms:
    """UFL pieces of the flow; all integrals are over the current surface."""

    geo: SurfaceGeometry
    blocks: Blocks
    F: ufl.Form                     # residual F(y, ydot; v)
    energy: ufl.Form                # E[X, q]
    energy_terms: dict              # name -> form
    active: list                    # human-readable list of the terms in F
    lagrangian: ufl.Form            # L (= energy where nothing is eliminated)
    parts: dict                     # block name -> UFL vector of y
    rates: dict                     # block name -> UFL vector of ydot
    model: FlowModel
    by_block: dict                  # block name -> the part of F tested in that block
    by_block_pc: dict | None = None  # the geometry-frozen rows (preconditioner_rows)
    y: object = None                # the state the forms are built on


def metric(model: FlowModel, geo, V, W):
    """<V, W>_M per unit area: the L2 metric of the velocity, or with the tangential part
    penalized (flow.motion = "normal")."""
    M = ufl.inner(V, W)
    if model.motion == "normal":
        M = M + model.normal_penalty * ufl.inner(geo.P * V, geo.P * W)
    return M


class _Rows:
    """The residual by the block its test function belongs to (the Jacobian of a curved
    problem is compiled block by block: one kernel for all of it is too big for the C
    compiler); F is their sum, in the order the terms were added."""

    def __init__(self):
        self.by_block, self.F = {}, None

    def add(self, block, term):
        self.by_block[block] = term if block not in self.by_block else \
            self.by_block[block] + term
        self.F = term if self.F is None else self.F + term


def _lagrangian(model, geo, parts, q, E):
    """L: the energy plus the auxiliary constraints' Lagrangians (forms.auxiliary), with the
    eliminated multipliers of the energy terms (Helfrich); E itself where there are none."""
    extra = [x for x in (a.lagrangian(geo, parts) for a in model.aux) if x is not None]
    if not extra and not model.energy.eliminates:
        return E
    L = model.energy.lagrangian_form(geo, q)
    for x in extra:
        L = L + x
    return L


def material_velocity(parts, rates):
    """V_m: the rate of the material displacement, or the V block of an observer."""
    return parts["V"] if "V" in parts else rates["u"]


def relative_velocity(parts, rates):
    """w = V_m - V_o of an observer (None for the material one)."""
    if "V" not in parts:
        return None
    return parts["V"] - rates["u"] if "u" in rates else parts["V"]


def force(model, geo, L, y, blocks, parts, q, W, v=None, test_block=None):
    r"""f[W] of the momentum balance (the injected gauge term is added by the caller).

    Material observer: dL/dX|_partial[W]. Other observers (forms.observers): the shape
    derivative in the normal part of W and the observer-invariant form of the tangential
    force, f[W] = dL/dX|_partial[(n . W) n] - <mu, nabla_W q> (nabla_W sees the tangential
    part of W only): the same force in the continuum, and the one whose tangential coupling
    to the field's transport is skew, so that the energy law holds up to the normal
    velocity's projection error only (energy_rate_terms)."""
    if model.material:
        return partial(L, y, blocks, u=W)
    f = None
    if "u" in parts:
        f = partial_along(L, y, blocks, "u", geo.normal_part, W, v, test_block)
    if q is not None:
        kind, m = model.kind, model.m
        mu = kind.value(parts["mu"], m)
        t = -ufl.inner(mu, transport(kind, geo, q, W)) * geo.dA
        f = t if f is None else f + t
    return f


def _field_rows(rows, model, geo, parts, rates, tests, q, lam, active):
    """The field's terms: the injected gauge term in the u-row, <D_t q + lambda mu, r> and
    <mu, s> (eq:L2Grad_weak, eq:time_derivatives_vector and their tensor forms)."""
    kind, m, fam, dA = model.kind, model.m, model.kind.family, geo.dA
    vb = model.velocity_block
    mu = kind.value(parts["mu"], m)
    r, s = kind.value(tests["q"], m), kind.value(tests["mu"], m)
    if vb is not None:
        inj = fam.injected_gauge_term(model.gauge, geo, mu, q, tests[vb])
        if inj is not None:
            rows.add(vb, lam * inj * dA)
            active.append(f"gauge term lambda <mu, Psi[W] q>, Psi of the {model.gauge.label}")
    Dq = kind.value(rates["q"], m)
    if vb is not None:
        conv = fam.convective_term(model.time_derivative, geo, q,
                                   material_velocity(parts, rates))
        if conv is not None:
            Dq = Dq - conv
            active.append(f"-Phi[V] q of the {model.time_derivative.label}")
        w = relative_velocity(parts, rates)
        if w is not None:
            Dq = Dq + transport(kind, geo, q, w)
            active.append("transport nabla_w q by the relative velocity w = V_m - V_o")
    ndot = rates.get("nh")       # d/dt n_h (None on a fixed surface)
    corr = None if ndot is None else kind.tangency_correction(q, geo.n_field, ndot)
    if corr is not None:
        Dq = Dq + corr
        active.append("tangency correction of the rate (keeps q tangential to n_h as the "
                      "surface turns)")
    # P_h^T P_h mu rather than P_h mu: P_h = I - n_h n_h is a projector only up to O(h^2)
    # (n_h is not normalized), and with P_h^2 the semi-discrete rate is exactly
    # <mu, dq/dt> = -lambda ||P_h mu||^2 <= 0 (energy_rate_terms); with P_h alone it would be
    # -lambda <mu, P_h mu>, which differs from it by (1 - |n_h|^2)(n_h . mu)^2 and is not
    # sign-definite (for 2-tensors Pi^* Pi with Pi = P_h . P_h or the Q-tensor projection:
    # the same argument, forms.fields)
    mu_t = mu if geo.codim == 0 else kind.project_adjoint(geo, kind.project(geo, mu))
    rows.add("q", ufl.inner(Dq + lam * mu_t, r) * dA)
    rows.add("mu", ufl.inner(mu, s) * dA)
    active.append("<D_t q + lambda mu, r>, <mu, s> - dE/dq[s] (mixed molecular field)")


def flow_forms(mesh, chart, model: FlowModel, y, ydot, v, mobility,
               quadrature_degree: int, y_frozen=None) -> FlowForms:
    """Residual of the gradient flow (see module docstring)."""
    names = model.block_list()
    blocks = Blocks([(n, k) for n, k, _ in names])
    parts, rates, tests = blocks.split(y), blocks.split(ydot), blocks.split(v)
    u = parts.get("u")
    kind, m = model.kind, model.m
    q = kind.value(parts["q"], m) if "q" in parts else None
    nh = parts.get("nh", model.fixed_normal)
    geo = SurfaceGeometry(mesh, chart, u, quadrature_degree,
                          normal_field=nh if chart.m - chart.surface_dim > 0 else None,
                          field_kind=kind, mean_curvature=parts.get("H"))
    lam, energy = mobility, model.energy
    E = energy.form(geo, q)
    active = [f"energy {d}" for d in energy.describe()]
    L = _lagrangian(model, geo, parts, q, E)
    rows = _Rows()
    # lambda dL/dX|_partial[W] - dL/dq[s], both from ufl.derivative
    vb = model.velocity_block
    if vb is not None:
        f = force(model, geo, L, y, blocks, parts, q, tests[vb], v, vb)
        if f is not None:
            rows.add(vb, lam * f)
    if q is not None:
        rows.add("mu", -partial(L, y, blocks, q=tests["mu"]))
    if vb is not None:
        rows.add(vb, metric(model, geo, material_velocity(parts, rates), tests[vb]) * geo.dA)
        active.append("<V, W> (L2 metric on S for the surface velocity)" if model.motion == "full"
                      else f"<V, W> + {model.normal_penalty:g} <P V, P W> (normal motion: "
                      "tangential velocity penalized)")
        if not model.material:
            active.append(model.observer.description)
            if u is None:
                active.append("force -<mu, nabla_W q> (observer-invariant form on the fixed "
                              "grid)")
    if vb == "V" and u is not None:
        rows.add("u", ufl.inner(rates["u"], tests["u"]) * geo.dA
                 - model.observer.mesh_velocity(geo, parts["V"], tests["u"]))
        active.append("mesh rule <udot - V_o[V_m], Z>")
    if "f" in parts:
        # d_t f|_o + (grad_S f) w = V_m: f is carried with the material points and grows
        # with their velocity (the Cartesian material derivative, no projection)
        f_t = rates["f"] + geo.d_xi(parts["f"]) * (geo.g_inv * (geo.X_xi.T *
                                                               relative_velocity(parts, rates)))
        rows.add("f", ufl.inner(f_t - parts["V"], tests["f"]) * geo.dA)
        active.append("material displacement d_t f + grad_w f = V_m (transported)")
    if q is not None:
        _field_rows(rows, model, geo, parts, rates, tests, q, lam, active)
    for n, _, desc in names:
        if n not in ("u", "q", "mu", "V", "f"):
            rows.add(n, partial(L, y, blocks, **{n: tests[n]}))
            active.append(f"algebraic: dL/d{n} = 0 ({desc})")
    pc_rows = None
    if model.preconditioner == "geometry-frozen" and u is not None and q is not None:
        pc_rows = preconditioner_rows(mesh, chart, model, blocks, y, y_frozen, rates, tests,
                                      rows.by_block, geo, q, lam, quadrature_degree)
        active.append("preconditioner: the Jacobian with the field energy's dependence on the "
                      "geometry frozen (solver.preconditioner = geometry-frozen)")
    return FlowForms(geo=geo, blocks=blocks, F=rows.F, energy=E,
                     energy_terms=energy.term_forms(geo, q), active=active, lagrangian=L,
                     parts=parts, rates=rates, model=model, by_block=rows.by_block,
                     by_block_pc=pc_rows, y=y)


def preconditioner_rows(mesh, chart, model, blocks, y, y_frozen, rates, tests, by_block, geo,
                        q, lam, quadrature_degree):
    r"""The residual rows whose Jacobian is the "geometry-frozen" preconditioner of a
    matrix-free Newton solve (the operator stays the exact Jacobian, applied by finite
    differences of the exact residual, so the solution is unchanged).

    The field energy E_f (the terms that need the field) enters as
        u row     lambda dE_f/dX|_partial[W]    -> left out
        mu row    -dE_f/dq[s]                   -> with the geometry (u, n_h, H_v) frozen at
                                                   the state of the last assembly (y_frozen)
        aux rows  dE_f/dn_h[z] ...              -> left out
    and everything else (the metric, bending and tension, the gauge term, the transport and
    tangency terms, the auxiliary definitions) exactly; the constraints are added to the u
    row by run.problem. Its Jacobian keeps the stiff elastic operator of q and the geometric
    operator of u and drops the second derivatives of E_f with respect to the geometry: for a
    2-tensor on a moving surface those are kernels of megabytes of C that take tens of
    minutes to compile."""
    field_terms = [t for t in model.energy if "field" in t.needs]
    rest_terms = [t for t in model.energy if "field" not in t.needs]
    parts_f = blocks.split(y_frozen)
    nh_f = parts_f.get("nh", model.fixed_normal)
    geo_f = SurfaceGeometry(mesh, chart, parts_f["u"], quadrature_degree,
                            normal_field=nh_f if chart.m - chart.surface_dim > 0 else None,
                            field_kind=model.kind, mean_curvature=parts_f.get("H"))
    L_field_f = sum(t.lagrangian(geo_f, q) for t in field_terms) * geo_f.dA
    parts = blocks.split(y)
    L_rest = None
    if rest_terms:
        L_rest = sum(t.lagrangian(geo, q) for t in rest_terms) * geo.dA
    for a in model.aux:
        x = a.lagrangian(geo, parts)
        if x is not None:
            L_rest = x if L_rest is None else L_rest + x
    kind, m = model.kind, model.m
    mu = kind.value(parts["mu"], m)
    W = tests["u"]
    rows = {"u": metric(model, geo, rates["u"], W) * geo.dA}
    if L_rest is not None:
        rows["u"] += lam * partial(L_rest, y, blocks, u=W)
    inj = kind.family.injected_gauge_term(model.gauge, geo, mu, q, W)
    if inj is not None:
        rows["u"] += lam * inj * geo.dA
    rows["q"] = by_block["q"]
    rows["mu"] = ufl.inner(mu, kind.value(tests["mu"], m)) * geo.dA \
        - partial(L_field_f, y, blocks, q=tests["mu"])
    if L_rest is not None:
        rows["mu"] = rows["mu"] - partial(L_rest, y, blocks, q=tests["mu"])
    for n in blocks.names:
        if n not in ("u", "q", "mu") and L_rest is not None:
            rows[n] = partial(L_rest, y, blocks, **{n: tests[n]})
    return rows


def velocity_functional(flow: FlowForms, W, mobility, y):
    r"""-lambda ( f[W] + <mu, Psi[W] q> ): the right-hand side of <V, W>_M for the
    semi-discrete material velocity V = -lambda grad_L2 E at the state y (W a test function of
    the displacement space; f the force of the observer, see ``force``)."""
    geo, parts, model = flow.geo, flow.parts, flow.model
    kind, m = model.kind, model.m
    q = kind.value(parts["q"], m) if "q" in parts else None
    f = force(model, geo, flow.lagrangian, y, flow.blocks, parts, q, W)
    L = None if f is None else -mobility * f
    if q is not None:
        inj = kind.family.injected_gauge_term(model.gauge, geo, kind.value(parts["mu"], m),
                                              q, W)
        if inj is not None:
            L = -mobility * inj * geo.dA if L is None else L - mobility * inj * geo.dA
    return L


def mesh_velocity_functional(flow: FlowForms, V, Z):
    """<V_o[V_m], Z> of the observer's mesh rule at the state (None for the material observer
    and on the fixed flat grid)."""
    if flow.model.material or "u" not in flow.parts:
        return None
    return flow.model.observer.mesh_velocity(flow.geo, V, Z)


def energy_rate_terms(flow: FlowForms, V, ndot=None, Vo=None, constraints=(), arg=None):
    r"""Forms of the energy law at a state with material velocity V (a Function, or None on a
    fixed surface), normal-field rate ``ndot`` (d/dt n_h, a Function, or None) and, for an
    observer, the mesh velocity ``Vo`` (a Function; None on the fixed flat grid):

    ``V2``  = <V, V>_M, ``mu2`` = ||P_h mu||^2,
    ``extra`` = <mu, (Phi - Psi)[X, V] q>  (None for consistent pairs),
    ``tangency`` = -<q . d/dt n^, n^ . mu> (None where there is no normal field rate),
    ``observer`` = dL/dX|_partial[d] + sum_i c_i dQ_i[d] + <mu, nabla_d q>,
    d = Vo - (n . V) n, the observer defect of a moving observer mesh: the mesh velocity's
    departure from the normal velocity (its projection error, and the ALE smoothing;
    forms.observers; ``constraints`` the pairs (c_i, Q_i) of the global constraints, ``arg``
    an argument of the displacement's shape to differentiate along),
    so that dissipation = V2/lambda + lambda mu2 and the predicted rate is
    -dissipation + extra + tangency + observer (eq:dissipation).
    """
    geo, parts, model = flow.geo, flow.parts, flow.model
    out = {"V2": None, "mu2": None, "extra": None, "tangency": None, "observer": None}
    if V is not None:
        out["V2"] = metric(model, geo, V, V) * geo.dA
    if V is not None and Vo is not None and not model.material:
        # d = V_o - N V: dL/dX[d] + sum_i c_i dQ_i[d] + <mu, nabla_{V_o} q> (the derivation
        # in forms.observers; nabla sees the tangential part only)
        d = Vo - geo.normal_part(V)
        along = (lambda E: partial_along(E, flow.y, flow.blocks, "u", lambda W: d, arg))
        O = along(flow.lagrangian)
        for c, Q in constraints:
            O = O + c * along(Q)
        if "q" in parts:
            kind, m = model.kind, model.m
            O = O + ufl.inner(kind.value(parts["mu"], m),
                              transport(kind, geo, kind.value(parts["q"], m), Vo)) * geo.dA
        out["observer"] = O
    if "q" not in parts:
        return out
    kind, m = model.kind, model.m
    q, mu = kind.value(parts["q"], m), kind.value(parts["mu"], m)
    mu_t = mu if geo.codim == 0 else kind.project(geo, mu)
    out["mu2"] = ufl.inner(mu_t, mu_t) * geo.dA
    if V is not None:
        M = kind.family.rate_mismatch(model.gauge, model.time_derivative, geo, q, V)
        if M is not None:
            out["extra"] = ufl.inner(mu, M) * geo.dA
    if ndot is not None and "nh" in parts:
        corr = kind.tangency_correction(q, geo.n_field, ndot)
        if corr is not None:
            out["tangency"] = -ufl.inner(corr, mu) * geo.dA
    return out


def wave_data(flow: FlowForms):
    r"""(q, g^{-1} X_xi^T) at the state: the field as a Cartesian vector or matrix and the
    current gradients of the parameters, whose rows are the wave directions of the principal
    symbol (run.driver.stability, flat scenes)."""
    kind, m = flow.model.kind, flow.model.m
    return kind.value(flow.parts["q"], m), flow.geo.g_inv * flow.geo.X_xi.T


def tangent_data(flow: FlowForms):
    r"""(X_xi, n) at the state of a closed surface: the current tangent vectors (3 x 2) and
    the normal of the fields' tangent space (n_h, else the cell's), from which
    run.driver.stability builds a local orthonormal tangent frame for the principal symbol."""
    geo = flow.geo
    n = geo.n_field if geo.normal_field is not None else geo.n
    return geo.X_xi, n
