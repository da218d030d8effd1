r"""Linear solvers of the Newton steps by name (``solver.linear``), as PETSc options under
the solver's prefix. Any option can still be overridden from the command line
(``-gf_fieldsplit_1_pc_type gamg``) or the scene's ``[petsc]`` table. The measurements behind
the choices below are in docs/solvers.md and docs/scaling.md.

"lu": GMRES on the Jacobian preconditioned by a MUMPS LU that is refreshed every few Newton
iterations (solver.reuse_preconditioner), or plain LU. Robust at every step size. "lu-blr":
the same with MUMPS's block-low-rank compression, a cheaper factorization in 2D.

"fieldsplit-amg": a block preconditioner from the structure of the DAE. The state is
y = (u, q | mu, aux): the differential blocks u, q (they carry a time derivative) and the
algebraic ones, mu ~ dE/dq and the curvature unknowns, whose rows are mass matrices,

    J = [ A  B ]   A = shift M + lambda d2E (u, q rows),   B = <mu, .> couplings,
        [ C  D ]   D = M (mu rows: <mu, s>),  C = -d2E/dq (u, q) (the mu rows' derivative).

PCFIELDSPLIT with a Schur complement on the algebraic blocks (split by index sets, so any
partition works): D^-1 is applied with Jacobi, and the Schur complement S = A - B D^-1 C (the
Jacobian of the primal flow, mu eliminated) is approximated by A - B diag(D)^-1 C (PETSc's
"selfp") and preconditioned by one V-cycle of algebraic multigrid (BoomerAMG from hypre, which
both Debian PETSc builds have, else GAMG). Each application costs O(N).

It holds for a field on a fixed surface (y = q | mu): B = lambda M and C = -d2E/dq2, so
S = shift M + lambda d2E/dq2 is symmetric positive and Laplace-like, and on the flat rectangle
one V-cycle keeps the GMRES iterations bounded under refinement: "auto" takes it there
(fieldsplit_wins). With surface motion S is the reduced Jacobian in (u, q): at small steps
shift M dominates and it works, but at large steps S is indefinite (material gauge) or
strongly non-symmetric (the others) -- ``python3 -m run.bench.schur_spectrum`` prints its
spectrum --, and no AMG cycle approximates such a matrix: with surface motion "lu" stays the
default and this solver is opt-in for runs with small steps. With P2 the Schur approximation
holds but one BoomerAMG cycle does not.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from gauges.registry import Registry

#: the blocks with a time derivative; mu and the auxiliary (curvature) blocks are algebraic
DIFFERENTIAL = ("u", "q", "f")


@dataclass(frozen=True)
class LinearSolver:
    name: str
    description: str
    options: Callable       # problem -> dict of PETSc options (under the prefix)
    reuse: int | None       # Newton iterations between preconditioner builds (None: keep)
    configure: Callable = None   # (stepper, pc) -> None, after the options are read
    #: why the solver is refused on a moving closed surface (None: it is not); the scene's
    #: checks say so before anything is built
    refuses_moving_closed: str | None = None


def _lu(problem) -> dict:
    return {}


#: relative tolerance of MUMPS's block-low-rank compression in "lu-blr": the factorization
#: is then a preconditioner accurate to about this, which GMRES corrects
BLR_TOLERANCE = 1e-5
#: from this many unknowns "auto" compresses the LU in 2D (below, it does not pay)
BLR_MIN_UNKNOWNS = 100_000


def _lu_blr(problem) -> dict:
    # ICNTL(35) = 2: BLR factorization, the compressed factors used in the solve; CNTL(7):
    # the dropping tolerance. Always inside GMRES: an inexact factorization is a
    # preconditioner, not a solver (with KSP preonly Newton would lose its quadratic rate)
    from run.process.petsc_options import lu_solver_type
    if lu_solver_type() != "mumps":
        return {}          # (another direct solver: plain "lu")
    return {"ksp_type": "gmres", "mat_mumps_icntl_35": 2, "mat_mumps_cntl_7": BLR_TOLERANCE}


def amg_type() -> str:
    from petsc4py import PETSc
    return "hypre" if PETSc.Sys.hasExternalPackage("hypre") else "gamg"


def split_fields(problem) -> tuple[list[int], list[int]]:
    """Component indices (within a node's block of bs entries) of the algebraic and of the
    differential blocks."""
    offsets = problem.flow.blocks.offsets
    alg, diff = [], []
    for name in problem.names:
        comps = list(range(offsets[name], offsets[name] + problem.sizes[name]))
        (diff if name in DIFFERENTIAL else alg).extend(comps)
    return alg, diff


def _fieldsplit(problem) -> dict:
    alg, diff = split_fields(problem)
    if not alg or not diff:
        # (one kind of block only: no Schur complement, AMG on the whole Jacobian)
        return {"ksp_type": "gmres", "pc_type": amg_type()}
    return {
        "ksp_type": "gmres",
        "ksp_gmres_restart": 100,
        "pc_type": "fieldsplit",
        "pc_fieldsplit_type": "schur",
        "pc_fieldsplit_schur_fact_type": "full",
        "pc_fieldsplit_schur_precondition": "selfp",
        "fieldsplit_0_ksp_type": "preonly",
        "fieldsplit_0_pc_type": "jacobi",
        "fieldsplit_1_ksp_type": "preonly",
        "fieldsplit_1_pc_type": amg_type(),
    }


def block_index_sets(problem):
    """(IS of the algebraic entries, IS of the differential entries): global indices of the
    owned entries of y, of mu and the auxiliary blocks against those of u and q."""
    from petsc4py import PETSc
    from run.process import compat
    start = compat.petsc_vec(problem.y).getOwnershipRange()[0]
    out = []
    for differential in (False, True):
        idx = problem.owned_entries(differential)
        has = any((n in DIFFERENTIAL) == differential for n in problem.names)
        out.append(PETSc.IS().createGeneral((idx + start).astype(PETSc.IntType),
                                            comm=problem.comm) if has else None)
    return tuple(out)


def _configure_fieldsplit(stepper, pc):
    """The splits by index set, algebraic first (its block D is the one inverted); by index
    set rather than by components of a block size, so that it holds on any partition."""
    if pc.getType() != "fieldsplit":
        return          # (overridden from the command line)
    is_alg, is_diff = block_index_sets(stepper.p)
    if is_alg is not None and is_diff is not None:
        pc.setFieldSplitIS(("0", is_alg), ("1", is_diff))


LINEAR = Registry("linear solver")
LINEAR.register(LinearSolver(
    "lu", "GMRES + reused MUMPS LU (plain LU in 1D): robust at every step", _lu, None))
LINEAR.register(LinearSolver(
    "lu-blr", f"GMRES + reused MUMPS block-low-rank LU (compression {BLR_TOLERANCE:g}): robust at "
    "every step, cheaper factorizations from 10^5 unknowns", _lu_blr, None))
LINEAR.register(LinearSolver(
    "fieldsplit-amg", "GMRES + Schur fieldsplit (algebraic | differential blocks), "
    "AMG on the Schur complement: O(N) per iteration; fixed surfaces (flat: scales), or small steps",
    _fieldsplit, 1, _configure_fieldsplit,
    # the algebraic block of a moving closed surface also holds the normal and curvature
    # unknowns, whose rows are not mass matrices: Jacobi/selfp do not approximate it
    refuses_moving_closed="its Schur approximation does not hold for the curvature blocks of a "
    "moving closed surface"))


def fixed_field_only(problem) -> bool:
    """The structure on which the fieldsplit's Schur approximation holds at every step size:
    a field on a fixed 2D surface, y = (q | mu). Its Schur complement S = A - B D^-1 C is
    then shift M + lambda d2E/dq2 (B = lambda M, D = M), spectrally close to selfp's Sp: on
    the flat rectangle a Laplace-like matrix for one AMG V-cycle. With surface motion (a u
    block) the reduced Jacobian in (u, q) is indefinite or non-symmetric at large steps and
    AMG does not apply."""
    return set(problem.names) == {"q", "mu"} and problem.surface.tdim == 2


#: below this many unknowns times ranks "auto" keeps LU (docs/scaling.md): one MUMPS rank
#: already runs its dense kernels on every core (OpenBLAS threads), so LU gains nothing from
#: a second rank while the fieldsplit does; the count is of unknowns x ranks
AUTO_MIN_UNKNOWNS = 300_000


def fieldsplit_wins(problem) -> bool:
    """Where "auto" takes the fieldsplit: fixed_field_only on the flat rectangle (m = 2), with
    P1 elements, from AUTO_MIN_UNKNOWNS / ranks unknowns. On the fixed sphere the Schur
    approximation holds but the AMG cycle on Sp degrades with refinement: the stiff part of
    Sp acts on the tangential components only, and its near-kernel, normal fields f n_h with
    any f, is not smooth in the Cartesian components AMG coarsens; there the fieldsplit is
    opt-in. With P2 the Schur approximation holds but one BoomerAMG cycle on it does not."""
    return (fixed_field_only(problem) and problem.degree == 1 and problem.m == 2
            and problem.describe()["dofs"] * problem.comm.size >= AUTO_MIN_UNKNOWNS)


def resolve(scene, problem) -> str:
    """The linear solver a run uses: "auto" is "fieldsplit-amg" for a P1 field on the fixed
    flat rectangle from AUTO_MIN_UNKNOWNS / ranks unknowns (fieldsplit_wins), "lu-blr" for
    other 2D problems from BLR_MIN_UNKNOWNS (cheaper factorizations and less memory), and "lu"
    otherwise (with surface motion the fieldsplit loses at the large steps of adaptive runs,
    and in 1D the banded LU costs O(N) already)."""
    name = scene.solver.linear
    if name != "auto":
        return name
    if fieldsplit_wins(problem):
        return "fieldsplit-amg"
    if problem.surface.tdim == 2 and problem.describe()["dofs"] >= BLR_MIN_UNKNOWNS:
        return "lu-blr"
    return "lu"
