"""Why the Schur fieldsplit (solver.linear = "fieldsplit-amg") is robust on fixed surfaces and
not with surface motion: the spectrum of the Newton matrix's Schur complement at one step.

    python3 -m run.bench.schur_spectrum [--cells 16] [--dt 0.1] [--set flow.gauge=upper ...]

The Jacobian J = dF/dy + shift dF/dydot (shift = 1/dt) of the first implicit Euler step from
the initial state of the flat 2D twist on N x N cells is split as in run.solvers.linear,

    J = [ D  C ]   (algebraic rows: mu, whose block D is the mass matrix)
        [ B  A ]   (differential rows: u, q),

and, densely (keep N small), the exact Schur complement S = A - B D^-1 C -- the Jacobian of
the flow with mu eliminated, which the outer GMRES sees through the fieldsplit -- is compared
with selfp's Sp = A - B diag(D)^-1 C, which AMG is applied to. Printed: the number of negative
eigenvalues of the symmetric parts of S and Sp, their asymmetry max|S - S^T| / max|S|, and the
range of eig(Sp^-1 S) (GMRES converges fast when it is a positive cluster). One line per
quantity, on rank 0; a serial tool.
"""
from __future__ import annotations

import sys

import numpy as np

from run.process.bootstrap import ensure_system_python, split_petsc_args
from run.process import cli


def spectrum(J, is_alg, is_diff) -> dict:
    def dense(M):
        return M.convert("dense").getDenseArray().copy()
    Jd = dense(J.copy())
    ia, idf = is_alg.getIndices(), is_diff.getIndices()
    D, C = Jd[np.ix_(ia, ia)], Jd[np.ix_(ia, idf)]
    B, A = Jd[np.ix_(idf, ia)], Jd[np.ix_(idf, idf)]
    S = A - B @ np.linalg.solve(D, C)
    Sp = A - B @ (C / np.diag(D)[:, None])
    out = {"unknowns": Jd.shape[0], "schur_size": S.shape[0]}
    for name, M in (("S", S), ("Sp", Sp)):
        ev = np.linalg.eigvalsh(0.5 * (M + M.T))
        out[f"{name}_negative_eigenvalues"] = int((ev < 0).sum())
        out[f"{name}_asymmetry"] = float(np.abs(M - M.T).max() / np.abs(M).max())
    ew = np.linalg.eigvals(np.linalg.solve(Sp, S))
    out["eig_Sp_inv_S_real_range"] = (float(ew.real.min()), float(ew.real.max()))
    out["eig_Sp_inv_S_max_imag"] = float(np.abs(ew.imag).max())
    out["eig_Sp_inv_S_negative_real"] = int((ew.real < 0).sum())
    return out


def _main(ctx, argv):
    ours, petsc = split_petsc_args(argv, {"--cells", "--dt", "--set"})
    ap = cli.ArgumentParser(prog="python3 -m run.bench.schur_spectrum")
    ap.add_argument("--cells", type=int, default=16)
    ap.add_argument("--dt", type=float, default=0.1)
    ap.add_argument("--set", action="append", default=[])
    a = ap.parse_args(ours)
    from run.__main__ import start_petsc
    start_petsc("gaugeflow-spectrum", petsc)
    from mpi4py import MPI
    ctx.comm = MPI.COMM_WORLD
    from run.bench.common import scene
    from run.problem import build_problem, set_initial_state
    from run.solvers.linear import block_index_sets
    sc = scene("flat_twist_2d", [f"surface.cells=[{a.cells}, {a.cells}]"] + a.set)
    p = build_problem(sc, ctx.comm)
    set_initial_state(p, sc)
    p.ydot.x.array[:] = 0.0          # the first Newton iterate of implicit Euler from y(0)
    p.shift.value = 1.0 / a.dt
    J = p.create_jacobian()
    p.assemble_jacobian(J)
    is_alg, is_diff = block_index_sets(p)
    if is_alg is None or is_diff is None:
        raise SystemExit("gaugeflow: the scene has no algebraic and differential blocks to split")
    out = spectrum(J, is_alg, is_diff)
    if ctx.comm.rank == 0:
        print(f"scene: flat_twist_2d {a.cells}x{a.cells} cells, dt = {a.dt:g}, "
              f"{' '.join(a.set) or 'as shipped'}; blocks {', '.join(p.names)}")
        for k, v in out.items():
            print(f"  {k}: {v}")
    return 0


def main(argv=None):
    script = argv is None
    argv = sys.argv[1:] if argv is None else list(argv)
    return cli.guarded(lambda ctx: _main(ctx, argv), prog="gaugeflow schur_spectrum",
                       script=script)


if __name__ == "__main__":
    ensure_system_python("run.bench.schur_spectrum")
    cli.exit_after(main())
