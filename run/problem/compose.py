"""From a validated scene to the discrete problem: the reference surface (run.surfaces), the
energy with its coefficients as mesh constants, the unknowns the model calls for
(run.scene.Scene.model: forms.flow.FlowModel), the normal field of a fixed curved surface,
the global constraints, and GradientFlow with the scene's solver settings."""
from __future__ import annotations

from mpi4py import MPI

from forms.auxiliary import fixed_normal_forms
from forms.constraints import CONSTRAINTS
from run.process import petsc_options


def fixed_normal(surface, degree: int, quadrature_degree: int):
    """n_h on a fixed surface: the L2 projection of the cell normal, computed once
    (forms.auxiliary.fixed_normal_forms; CG with Jacobi on the mass matrix)."""
    from dolfinx import fem
    import dolfinx.fem.petsc as fem_petsc
    from petsc4py import PETSc
    from run.process import compat
    mesh = surface.mesh
    V = compat.function_space(mesh, compat.element(mesh, "Lagrange", degree, shape=(3,)))
    a, L = fixed_normal_forms(mesh, surface.chart, V, quadrature_degree)
    A = fem_petsc.assemble_matrix(compat.compile_form(a))
    A.assemble()
    b = fem_petsc.assemble_vector(compat.compile_form(L))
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


def build_problem(scene, comm=MPI.COMM_WORLD, petsc_prefix: str = petsc_options.PREFIX):
    """The GradientFlow of a scene (a run.scene.Scene), with its forms compiled."""
    from dolfinx import fem
    from petsc4py import PETSc
    from run.problem.gradient_flow import GradientFlow
    surface = scene.surface_kind.build(comm, scene.surface)
    energy = scene.total_energy(lambda v: fem.Constant(surface.mesh, PETSc.ScalarType(v)))
    degree = scene.discretization.degree
    nh = fixed_normal(surface, degree, scene.quadrature_degree) \
        if scene.needs_fixed_normal else None
    model = scene.model(energy, fixed_normal=nh)
    c = scene.constraints
    constraints = [CONSTRAINTS[k](c.stiffness) for k in ("area", "volume") if getattr(c, k)]
    return GradientFlow(surface, model, degree, scene.quadrature_degree, scene.flow.mobility,
                        prefix=petsc_prefix, constraints=constraints)
