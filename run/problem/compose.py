"""From a validated scene to a discrete problem with its initial state: the surface (from the
surface registry), the energy (only terms with a coefficient), the gauge and time derivative
(from the gauge registry), the unknowns the model calls for (forms.flow.FlowModel), the global
constraints, and the initial state."""
from __future__ import annotations

import numpy as np
from mpi4py import MPI

from forms import auxiliary
from forms.constraints import CONSTRAINTS
from forms.energies import (make_term, DoubleWell, Elastic, Energy, ExtrinsicCurvature, FrankOseenElastic,
                            Gradient, Helfrich, Landau, SurfaceElastic,
                            SurfaceTension)
from forms.fields import KINDS, qtensor_from_director
from forms.flow import FlowModel
from run import surfaces
from run.process.errors import InputError
from run.scene.expressions import Expression
from run.scene.tomltext import show

#: beta of the "normal" metric <V, W> + beta <P V, P W> (tangential velocity ~ 1/beta)
NORMAL_PENALTY = 1e4


def is_flat(scene) -> bool:
    return scene["surface"]["kind"] == "periodic-rectangle"


def matrix_free(scene) -> bool:
    """solver.jacobian: "auto" is matrix-free on closed surfaces (run.stepper)."""
    j = scene["solver"]["jacobian"]
    return j == "matrix-free" or (j == "auto" and not is_flat(scene))


def preconditioner(scene) -> str:
    """solver.preconditioner: "auto" is geometry-frozen for 2-tensors on moving closed
    surfaces with the matrix-free operator (their exact Jacobian compiles for tens of
    minutes), exact otherwise."""
    p = scene["solver"]["preconditioner"]
    if p != "auto":
        return p
    tensor = scene["field"]["kind"] in ("tensor", "qtensor")
    moving = scene["flow"]["motion"] != "none"
    return "geometry-frozen" if tensor and moving and matrix_free(scene) else "exact"


def has_field(scene) -> bool:
    return scene["field"]["kind"] != "none"


def build_energy(scene: dict, const=float):
    """The total energy of the scene. ``const`` makes the coefficients (fem.Constant of the
    mesh for the forms, so changing K or omega does not recompile them; plain floats to
    size a scene). Only terms with a coefficient are built; the extrinsic K/2 |II q|^2 only
    on curved surfaces."""
    e = scene["energy"]
    terms = []
    kind = scene["field"]["kind"]
    if kind == "vector":
        K = const(e["K"])
        terms.append(FrankOseenElastic(K))
        if not is_flat(scene):
            terms.append(ExtrinsicCurvature(K))
        terms.append(DoubleWell(const(e["omega"])))
    elif kind == "scalar":
        # Ginzburg-Landau: K/2 |grad f|^2 + omega/4 (f^2 - 1)^2 (a scalar has no extrinsic
        # part: grad_S f is tangential)
        terms += [Gradient(const(e["K"])), DoubleWell(const(e["omega"]), tangential=False)]
    elif kind in ("tensor", "qtensor"):
        # one-constant L/2 |grad_S q|^2 = intrinsic + extrinsic part, Landau bulk terms
        Lc = const(e["L"])
        terms.append(Elastic(Lc) if is_flat(scene) else SurfaceElastic(Lc))
        terms.append(Landau(const(e["a"]), const(e["c"])))
    for name, values in scene.get("terms", {}).items():
        if any(t.name == name for t in terms):
            raise InputError(f"[terms.{name}] is already part of the scene's energy (set its "
                             "coefficient in [energy] instead)")
        terms.append(make_term(name, const, **values))
    if e["kappa"] > 0:
        terms.append(Helfrich(const(e["kappa"]), const(e["H0"]) if e["H0"] != 0 else 0.0))
    if e["sigma"] > 0:
        terms.append(SurfaceTension(const(e["sigma"])))
    return Energy(terms)


def build_model(scene: dict, energy, m: int) -> FlowModel:
    """The unknowns and operators the scene calls for (no mesh needed: run.scene sizes a
    scene with it before anything is allocated)."""
    f = scene["flow"]
    field = has_field(scene)
    kind = KINDS[scene["field"]["kind"]] if field else KINDS["vector"]
    fam = kind.family
    moving = f["motion"] != "none"
    aux = []
    if not is_flat(scene):
        needs = energy.needs
        if "normal_field" in needs:
            aux.append(auxiliary.ProjectedNormal(moving))
        if "mean_curvature" in needs:
            aux.append(auxiliary.MeanCurvatureVector())
    return FlowModel(energy=energy, gauge=fam.GAUGES[f["gauge"]] if field else None,
                     time_derivative=fam.TIME_DERIVATIVES[f["time_derivative"]] if field
                     else None,
                     motion=f["motion"], field=field, m=m, normal_penalty=NORMAL_PENALTY,
                     aux=aux, kind=kind, preconditioner=preconditioner(scene))


def unknowns_per_node(scene: dict) -> int:
    """Components of the state per Lagrange node (for the input limits)."""
    m = 2 if is_flat(scene) else 3
    return sum(k for _, k, _ in build_model(scene, build_energy(scene), m).block_list())


def fixed_normal(surface, degree: int, scene):
    """n_h on a fixed surface: the L2 projection of the cell normal, computed once."""
    import ufl
    from dolfinx import fem
    import dolfinx.fem.petsc as fem_petsc
    from forms.geometry import SurfaceGeometry
    from run.process import compat
    mesh = surface.mesh
    V = compat.function_space(mesh, compat.element(mesh, "Lagrange", degree, shape=(3,)))
    geo = SurfaceGeometry(mesh, surface.chart, None, _qdeg(scene))
    z, w = ufl.TrialFunction(V), ufl.TestFunction(V)
    a, L = auxiliary.ProjectedNormal.projection_forms(geo, z, w)   # <n_h, w> = <n, w>
    A = fem_petsc.assemble_matrix(compat.compile_form(a))
    A.assemble()
    b = fem_petsc.assemble_vector(compat.compile_form(L))
    from petsc4py import PETSc
    b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    nh = fem.Function(V, name="n_h")
    ksp = PETSc.KSP().create(mesh.comm)
    ksp.setOperators(A)
    ksp.setType("cg")
    ksp.getPC().setType("jacobi")
    ksp.setTolerances(rtol=1e-12, atol=1e-14, max_it=2000)
    ksp.solve(b, compat.petsc_vec(nh))
    nh.x.scatter_forward()
    return nh


def _qdeg(scene):
    d = scene["discretization"]
    return d["quadrature_degree"] or 2 * d["degree"] + 2


def build_problem(scene: dict, comm=MPI.COMM_WORLD, petsc_prefix: str = "gf_"):
    from dolfinx import fem
    from petsc4py import PETSc
    from run.problem import GradientFlow
    s, d, f = scene["surface"], scene["discretization"], scene["flow"]
    surface = surfaces.SURFACES[s["kind"]].build(comm, scene)
    energy = build_energy(scene, lambda v: fem.Constant(surface.mesh, PETSc.ScalarType(v)))
    model = build_model(scene, energy, surface.chart.m)
    if any(isinstance(a, auxiliary.ProjectedNormal) and not a.moving for a in model.aux):
        model.aux = [a for a in model.aux if not isinstance(a, auxiliary.ProjectedNormal)]
        model.fixed_normal = fixed_normal(surface, d["degree"], scene)
    c = scene["constraints"]
    constraints = [CONSTRAINTS[k](c["stiffness"]) for k in ("area", "volume") if c[k]]
    return GradientFlow(surface, model, d["degree"], _qdeg(scene), f["mobility"],
                        petsc_options=scene.get("petsc"), prefix=petsc_prefix,
                        reuse_preconditioner=scene["solver"]["reuse_preconditioner"],
                        constraints=constraints)


def _splitmix(x: np.ndarray) -> np.ndarray:
    """A 64-bit integer hash (splitmix64), vectorized."""
    x = (x + np.uint64(0x9E3779B97F4A7C15)) & np.uint64(0xFFFFFFFFFFFFFFFF)
    x = ((x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)) & np.uint64(0xFFFFFFFFFFFFFFFF)
    x = ((x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)) & np.uint64(0xFFFFFFFFFFFFFFFF)
    return x ^ (x >> np.uint64(31))


def point_noise(points: np.ndarray, seed: int, ncomp: int) -> np.ndarray:
    """Uniform random numbers in [-1, 1] per point and component, a function of the point's
    coordinates and the seed only: the same on every number of ranks and dof numbering."""
    key = np.round(np.asarray(points, float) * 1e9).astype(np.int64).view(np.uint64)
    h = _splitmix(np.full(len(points), np.uint64(seed & 0xFFFFFFFFFFFFFFFF)))
    for k in range(key.shape[1]):
        h = _splitmix(h ^ key[:, k])
    out = np.empty((len(points), ncomp))
    for c in range(ncomp):
        h = _splitmix(h + np.uint64(c + 1))
        out[:, c] = (h >> np.uint64(11)).astype(np.float64) / float(1 << 53) * 2.0 - 1.0
    return out


def _expr_fn(exprs, flat, Lx=1.0, Ly=1.0):
    if flat:
        return lambda p: np.column_stack([e(p[:, 0], p[:, 1], Lx, Ly) for e in exprs])
    return lambda p: np.column_stack([e(p[:, 0], p[:, 1], z=p[:, 2]) for e in exprs])


def _check_block(problem, block, name, given, mismatch, Lx, Ly):
    if not problem.finite():
        raise InputError(f"{name} = {show(given)} evaluates to NaN or inf on the mesh")
    scale = max(1.0, float(problem.comm.allreduce(
        np.max(np.abs(problem.block(block)), initial=0.0), op=MPI.MAX)))
    if mismatch > 1e-9 * scale:
        raise InputError(f"{name} = {show(given)} is not periodic on the "
                         f"{Lx:g} x {Ly:g} rectangle (values differ by {mismatch:.3g} "
                         "across the identified sides)")


def set_initial_state(problem, scene: dict):
    """u0, q0 from the scene's expressions (q0 projected onto the tangent space and perturbed
    by field.noise), then every algebraic block consistently (run.problem.consistent_start).
    Non-periodic, non-finite or tangling initial data are InputErrors."""
    flat = is_flat(scene)
    Lx, Ly = scene["surface"]["size"]
    if problem.has("u"):
        given = scene["surface"]["displacement"]
        fn = _expr_fn([Expression(e) for e in given], flat, Lx, Ly)
        with np.errstate(all="ignore"):   # non-finite values are reported below, in words
            mismatch = problem.set_block_from_points("u", fn)
        _check_block(problem, "u", "surface.displacement", given, mismatch, Lx, Ly)
    if problem.has("q"):
        fld = scene["field"]
        if problem.has("nh"):
            problem.project_normal()      # the field's tangent space comes from the surface
        director = bool(fld["director"]) and not fld["initial"]
        if director:
            given = {"director": fld["director"], "order": fld["order"]}
            name = "field.director with field.order"
            exprs = list(fld["director"]) + [fld["order"]]
        else:
            given, name = fld["initial"], "field.initial"
            exprs = list(fld["initial"])
        fn = _expr_fn([Expression(e) for e in exprs], flat, Lx, Ly)
        n = len(exprs)
        if fld["noise"] > 0:
            base, amp, seed = fn, fld["noise"], fld["seed"]
            # noise on the Cartesian components (the director's, not on S), as for vectors
            nd = n - 1 if director else n
            width = 2 if flat else 3

            def fn(p, base=base):  # noqa: E306
                v = base(p)
                noise = point_noise(p, seed, max(width, nd))
                v[:, :nd] += amp * noise[:, :nd]
                return v
        with np.errstate(all="ignore"):
            mismatch = problem.set_field_from_points(fn, n, director=director)
        _check_block(problem, "q", name, given, mismatch, Lx, Ly)
        qc = problem.field_cartesian("q")
        qn = problem.comm.allreduce(float(np.max(np.abs(qc), initial=0.0)), op=MPI.MAX)
        if qn == 0.0 and not flat:
            raise InputError(f"{name} = {show(given)} has no tangential part on "
                             "this surface (it is zero or normal everywhere)")
    omin, where = problem.orientation_min()
    if omin <= 0:
        at = ", ".join(f"{w:.3g}" for w in where)
        raise InputError(f"surface.displacement folds the initial surface: det(dX/dY) = "
                         f"{omin:.3g} near ({at})")
    problem.consistent_start()
    problem.set_constraint_targets()
