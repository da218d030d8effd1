"""The validated scene as a frozen, typed object.

``run.scene.validate`` checks a TOML table key by key (run.scene.checks) and returns a
``Scene``: one frozen dataclass per section whose fields are the section's keys (the schema,
run.scene.schema, is their only source of defaults, types and checks), and the facts other
modules need as properties, derived once from the registries that own them:

    flat, closed, m, reduced          the surface kind (run.surfaces.SURFACES)
    field_kind, has_field             the field kind (forms.fields.KINDS), None without a field
    gauge, time_derivative            their objects (gauges.FAMILIES of the kind's order)
    consistent                        the pair dissipates (Phi = Psi, eq:dissipation)
    moving, matrix_free, preconditioner, quadrature_degree, scheme, petsc_options
    total_energy(), active_terms      the energy the scene calls for (forms.energies)
    model(), unknowns_per_node        the unknowns of the flow (forms.flow.FlowModel)

No module outside this wing indexes the raw TOML tables: they read these attributes.
``as_dict()`` gives the scene back as TOML-like tables (summary.json records it; validating
it again gives the same Scene; run.scene.with_changes a validated variant).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import cached_property
from typing import Any


#: Newton's absolute tolerance on the residual norm, snes_atol of
#: run.process.petsc_options.DEFAULT_PETSC (which imports PETSc; tests/test_scene.py checks
#: that they agree)
NEWTON_ATOL = 1e-10


def _frozen(v):
    """Lists (TOML arrays) as tuples, recursively, so that a section is immutable."""
    if isinstance(v, list):
        return tuple(_frozen(x) for x in v)
    return v


def _thawed(v):
    if isinstance(v, tuple):
        return [_thawed(x) for x in v]
    return v


@dataclass(frozen=True)
class SurfaceSection:
    kind: str
    size: tuple
    cells: tuple
    symmetry: str
    displacement: tuple
    radius: float
    axes: tuple
    radii: tuple
    file: str
    refinement: int
    geometry_degree: int


@dataclass(frozen=True)
class FieldSection:
    kind: str
    initial: tuple
    director: tuple
    order: str
    noise: float
    seed: int


@dataclass(frozen=True)
class EnergySection:
    K: float
    omega: float
    L: float
    a: float
    c: float
    kappa: float
    H0: float
    sigma: float


@dataclass(frozen=True)
class FlowSection:
    gauge: str
    time_derivative: str
    mobility: float
    motion: str
    check_well_posed: bool
    observer: str
    material_points: bool
    ale_time: float


@dataclass(frozen=True)
class ConstraintsSection:
    area: bool
    volume: bool
    stiffness: float


@dataclass(frozen=True)
class TimeSection:
    t_end: float
    dt: float
    dt_max: float
    dt_min: float
    adaptive: bool
    growth: float
    scheme: str
    energy_control: bool
    error_control: str
    rtol: float
    atol: float
    steady_tol: float
    limit: float


@dataclass(frozen=True)
class DiscretizationSection:
    degree: int
    quadrature_degree: int


@dataclass(frozen=True)
class SolverSection:
    reuse_preconditioner: int
    linear: str
    preconditioner: str
    jacobian: str


@dataclass(frozen=True)
class OutputSection:
    times: tuple
    vtk: bool
    plots: bool
    progress: float
    tangle_tol: float
    min_angle: float
    checkpoint: bool
    checkpoint_every: int
    checkpoint_minutes: float


@dataclass(frozen=True)
class LimitsSection:
    max_unknowns: int
    max_quadrature_degree: int
    max_snapshots: int
    max_steps: int
    max_mesh_bytes: int
    max_steps_ahead: int


@dataclass(frozen=True)
class TermRequest:
    """A [terms.NAME] table: a registered energy term (forms.energies.TERMS) and its
    coefficients."""

    name: str
    coefficients: tuple      # ((coefficient name, value), ...)

    @property
    def values(self) -> dict:
        return dict(self.coefficients)


#: the section classes by TOML table name (tests/test_scene.py: their fields are the schema's)
SECTIONS = {"surface": SurfaceSection, "field": FieldSection, "energy": EnergySection,
            "flow": FlowSection, "constraints": ConstraintsSection, "time": TimeSection,
            "discretization": DiscretizationSection, "solver": SolverSection,
            "output": OutputSection, "limits": LimitsSection}


@dataclass(frozen=True)
class Scene:
    surface: SurfaceSection
    field: FieldSection
    energy: EnergySection
    flow: FlowSection
    constraints: ConstraintsSection
    time: TimeSection
    discretization: DiscretizationSection
    solver: SolverSection
    output: OutputSection
    limits: LimitsSection
    terms: tuple = ()        # (TermRequest, ...)
    petsc: tuple = ()        # ((option, value), ...) under the solver's prefix

    @classmethod
    def from_tables(cls, tables: dict) -> "Scene":
        """From the validated tables of run.scene.checks (every key present)."""
        sections = {name: sec(**{k: _frozen(v) for k, v in tables[name].items()})
                    for name, sec in SECTIONS.items()}
        terms = tuple(TermRequest(n, tuple(c.items())) for n, c in tables.get("terms", {}).items())
        return cls(**sections, terms=terms, petsc=tuple(tables.get("petsc", {}).items()))

    @classmethod
    def recorded(cls, tables: dict) -> "Scene":
        """From the tables a summary.json recorded (``as_dict``): keys that a later gaugeflow
        added (e.g. time.steady_tol) take the schema's default, so that older runs can still
        be read (run.compare); keys the schema no longer has are dropped."""
        from run.scene.schema import SCHEMA
        full = {}
        for name, keys in SCHEMA.items():
            given = tables.get(name) or {}
            if name in ("terms", "petsc"):
                full[name] = dict(given)
                continue
            full[name] = {k: key.default for k, key in keys.items()}
            full[name].update({k: v for k, v in given.items() if k in keys})
        return cls.from_tables(full)

    def as_dict(self) -> dict:
        """The scene as TOML-like tables (lists, not tuples): what summary.json records and
        what validates again to this Scene."""
        out = {name: {k: _thawed(v) for k, v in dataclasses.asdict(getattr(self, name)).items()}
               for name in SECTIONS}
        out["terms"] = {t.name: dict(t.coefficients) for t in self.terms}
        out["petsc"] = dict(self.petsc)
        return out

    # -- the surface ---------------------------------------------------------------------------
    @property
    def surface_kind(self):
        """The entry of run.surfaces.SURFACES: builds and sizes the reference surface."""
        from run.surfaces import SURFACES
        return SURFACES[self.surface.kind]

    @property
    def flat(self) -> bool:
        """The flat periodic rectangle (in-plane motion), not a closed surface in R^3."""
        return self.surface_kind.flat

    @property
    def closed(self) -> bool:
        return not self.flat

    @property
    def m(self) -> int:
        """Ambient dimension: Cartesian components of u, q and the expressions."""
        return 2 if self.flat else 3

    @property
    def reduced(self) -> bool:
        """The y1-invariant flat scene, solved on a 1D mesh along y2."""
        return self.flat and self.surface.symmetry == "y1"

    # -- the field and its pair ----------------------------------------------------------------
    @property
    def field_kind(self):
        """The entry of forms.fields.KINDS, or None without a field (field.kind = "none")."""
        from forms.fields import KINDS
        return KINDS[self.field.kind] if self.field.kind in KINDS else None

    @property
    def has_field(self) -> bool:
        return self.field_kind is not None

    @property
    def gauge(self):
        """The gauge object (gauges.FAMILIES[order].GAUGES), None without a field."""
        k = self.field_kind
        return None if k is None else k.family.GAUGES[self.flow.gauge]

    @property
    def time_derivative(self):
        k = self.field_kind
        return None if k is None else k.family.TIME_DERIVATIVES[self.flow.time_derivative]

    @property
    def consistent(self) -> bool:
        """Phi = Psi (gauges.consistent, eq:dissipation); a geometric flow has no pair and
        dissipates."""
        from gauges import consistent
        return not self.has_field or consistent(self.gauge, self.time_derivative)

    @property
    def moving(self) -> bool:
        return self.flow.motion != "none"

    # -- the solver ----------------------------------------------------------------------------
    @property
    def matrix_free(self) -> bool:
        """solver.jacobian: "auto" is matrix-free on closed surfaces, whose Jacobian costs
        about 30 residuals (GradientFlow.assemble_jacobian), for the material observer; an observer's
        Newton iteration does not converge with the matrix-free operator around the reused
        factorization on the moving sphere (DIVERGED_MAX_IT at every step) and converges
        quadratically with the assembled one: assembled."""
        j = self.solver.jacobian
        return j == "matrix-free" or (j == "auto" and self.closed and
                                      self.flow.observer == "material")

    @property
    def error_control(self) -> str:
        """time.error_control: "auto" is "differential" for an observer on a closed surface
        (its algebraic blocks held the moving sphere's step 100x below the material
        observer's) and for time.atol below Newton's absolute tolerance (NEWTON_ATOL:
        Newton's error in mu is then at the tolerance, and measured on mu it holds BDF4/5
        at tiny steps mid-run); "all" otherwise: the stricter control, which keeps E and the
        energy law more accurate at a given tolerance (on the fixed flat grid
        "differential" took 2x larger steps with the energy law holding only to 11 % over
        the Q-tensor scene's run). run.solvers.stepper says which blocks each measures."""
        e = self.time.error_control
        if e != "auto":
            return e
        if self.flow.observer != "material" and self.closed:
            return "differential"
        return "differential" if self.time.atol < NEWTON_ATOL else "all"

    @property
    def preconditioner(self) -> str:
        """solver.preconditioner: "auto" is geometry-frozen where the field kind asks for it
        on a moving surface with the matrix-free operator (forms.fields: 2-tensors, whose
        exact Jacobian compiles for tens of minutes), exact otherwise."""
        p = self.solver.preconditioner
        if p != "auto":
            return p
        k = self.field_kind
        frozen = k is not None and k.frozen_geometry_preconditioner \
            and self.flow.observer == "material"   # its rows are the material observer's
        return "geometry-frozen" if frozen and self.moving and self.matrix_free else "exact"

    @property
    def quadrature_degree(self) -> int:
        """discretization.quadrature_degree, 0 meaning 2 p + 2."""
        d = self.discretization
        return d.quadrature_degree or 2 * d.degree + 2

    @property
    def scheme(self):
        from run.solvers.schemes import SCHEMES
        return SCHEMES[self.time.scheme]

    @property
    def petsc_options(self) -> dict:
        return dict(self.petsc)

    # -- the energy and the unknowns -----------------------------------------------------------
    def total_energy(self, const=float):
        """The energy the scene calls for (forms.energies.Energy): the field kind's own terms
        (forms.fields), the [terms] tables, Helfrich bending and surface tension where their
        coefficient is positive. ``const`` makes each coefficient (fem.Constant of the mesh for
        the forms, so that changing a coefficient does not recompile them; plain floats to
        size a scene)."""
        from forms.energies import Energy, Helfrich, SurfaceTension, make_term
        e = self.energy
        k = self.field_kind
        terms = [] if k is None else k.energy_terms(lambda key: const(getattr(e, key)), self.flat)
        for t in self.terms:     # (none given twice: run.scene.terms.terms_checks)
            terms.append(make_term(t.name, const, **t.values))
        if e.kappa > 0:
            terms.append(Helfrich(const(e.kappa), const(e.H0) if e.H0 != 0 else 0.0))
        if e.sigma > 0:
            terms.append(SurfaceTension(const(e.sigma)))
        return Energy(terms)

    @cached_property
    def active_terms(self) -> tuple:
        """Names of the energy terms (the E_<name> columns of energy.csv)."""
        return tuple(t.name for t in self.total_energy())

    def model(self, energy=None, fixed_normal=None):
        """The unknowns and operators of the flow (forms.flow.FlowModel); ``energy`` built with
        ``total_energy`` (float coefficients if not given), ``fixed_normal`` the computed n_h
        of a fixed curved surface (needs_fixed_normal). No mesh is needed."""
        from forms.flow import FlowModel
        return FlowModel.of(energy if energy is not None else self.total_energy(),
                            kind=self.field_kind, gauge=self.gauge,
                            time_derivative=self.time_derivative, motion=self.flow.motion,
                            m=self.m, curved=self.closed, preconditioner=self.preconditioner,
                            fixed_normal=fixed_normal, observer=self.observer,
                            material_points=self.flow.material_points)

    @property
    def observer(self):
        """The observer parameterization (forms.observers) of flow.observer."""
        from forms.observers import make
        return make(self.flow.observer, self.flow.ale_time)

    @property
    def needs_fixed_normal(self) -> bool:
        """A fixed curved surface whose energy reads the continuous normal n_h: it is computed
        once (run.problem.compose) instead of being an unknown."""
        return self.closed and not self.moving and "normal_field" in self.total_energy().needs

    @cached_property
    def unknowns_per_node(self) -> int:
        """Components of the state per Lagrange node (for the input limits)."""
        return sum(k for _, k, _ in self.model().block_list())

    @cached_property
    def nodes(self) -> int:
        """Lagrange nodes of the scene's mesh, from the scene alone."""
        return self.surface_kind.nodes(self.surface, self.discretization.degree)

    @cached_property
    def cells(self) -> int:
        return self.surface_kind.cells(self.surface)

    def __getitem__(self, key: Any):
        raise TypeError("a Scene is typed: read scene.flow.gauge, not scene['flow']['gauge'] "
                        "(as_dict() gives the TOML tables)")
