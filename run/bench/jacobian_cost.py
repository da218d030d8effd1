"""What a Jacobian costs in residuals on a scene (the README's "about 25 residuals" on closed
surfaces; it decides solver.jacobian = "auto"):

    python3 -m run.bench.jacobian_cost run/scenes/sphere_fo_helfrich.toml [--set KEY=VALUE ...]

At the scene's initial state perturbed by 1e-3 standard normal noise in y and ydot (a generic
state: the symmetric initial state has far more zero entries) and shift 1e3, it assembles the
residual 20 times and the Jacobian 9 times, both in the matrix of
GradientFlow.create_jacobian (the pattern inserted, zero values skipped) and in a plain
dolfinx matrix that inserts every entry, after one warm-up each, and prints the medians, their
ratio to the residual, the time to create the matrix (the pattern insertion) and ||A - B||
(0 on one rank: the two matrices are the same). Serial or under mpirun."""
from __future__ import annotations

import json
import sys
import time

from run.process.bootstrap import ensure_system_python, split_petsc_args
from run.process import cli

RESIDUALS, JACOBIANS = 20, 9


def _main(ctx, argv):
    ours, petsc = split_petsc_args(argv, {"--set"})
    ap = cli.ArgumentParser(prog="python3 -m run.bench.jacobian_cost")
    ap.add_argument("scene")
    ap.add_argument("--set", action="append", default=[])
    a = ap.parse_args(ours)
    from run.__main__ import start_petsc
    start_petsc("gaugeflow-jacobian-cost", petsc)
    import numpy as np
    import dolfinx.fem.petsc as fem_petsc
    from mpi4py import MPI
    from run.api import load_scene
    from run.problem import set_initial_state
    from run.problem.compose import build_problem
    comm = ctx.comm = MPI.COMM_WORLD
    sc = load_scene(a.scene, a.set)
    p = build_problem(sc)
    set_initial_state(p, sc)
    rng = np.random.default_rng(1 + comm.rank)
    for f in (p.y, p.ydot):
        f.x.array[:] += 1e-3 * rng.standard_normal(f.x.array.shape)
        f.x.scatter_forward()
    p.shift.value = 1e3
    F = fem_petsc.create_vector(p.F)

    def timed(fn, n):
        fn()                                   # (warm-up)
        ts = []
        for _ in range(n):
            comm.barrier()
            t = time.perf_counter()
            fn()
            ts.append(comm.allreduce(time.perf_counter() - t, op=MPI.MAX))
        return float(np.median(ts))

    def residual():
        with F.localForm() as f:
            f.set(0.0)
        fem_petsc.assemble_vector(F, p.F)

    t_F = timed(residual, RESIDUALS)
    t0 = time.perf_counter()
    A = p.create_jacobian()
    t_create = comm.allreduce(time.perf_counter() - t0, op=MPI.MAX)
    t_skip = timed(lambda: p.assemble_jacobian(A), JACOBIANS)
    B = fem_petsc.create_matrix(p.J_parts[0])
    t_full = timed(lambda: p.assemble_jacobian(B), JACOBIANS)
    D = A.copy()
    D.axpy(-1.0, B)
    out = {"scene": a.scene, "dofs": p.describe()["dofs"], "ranks": comm.size,
           "residual_ms": 1e3 * t_F, "jacobian_skipping_zeros_ms": 1e3 * t_skip,
           "jacobian_every_entry_ms": 1e3 * t_full,
           "jacobian_in_residuals": t_skip / t_F, "every_entry_in_residuals": t_full / t_F,
           "create_matrix_ms": 1e3 * t_create, "difference_norm": D.norm(),
           "matrix_norm": B.norm()}
    if comm.rank == 0:
        print(f"{out['dofs']} unknowns on {comm.size} rank(s): residual {out['residual_ms']:.1f} "
              f"ms; Jacobian {out['jacobian_skipping_zeros_ms']:.0f} ms skipping zeros "
              f"({out['jacobian_in_residuals']:.0f} residuals), "
              f"{out['jacobian_every_entry_ms']:.0f} ms inserting every entry "
              f"({out['every_entry_in_residuals']:.0f} residuals); creating the matrix "
              f"{out['create_matrix_ms']:.0f} ms; |A - B| = {out['difference_norm']:.1e} "
              f"(|B| = {out['matrix_norm']:.3e})")
        print("JACOBIAN_COST " + json.dumps(out), flush=True)
    return 0


def main(argv=None):
    script = argv is None
    argv = sys.argv[1:] if argv is None else list(argv)
    return cli.guarded(lambda ctx: _main(ctx, argv), prog="gaugeflow jacobian-cost",
                       script=script)


if __name__ == "__main__":
    ensure_system_python("run.bench.jacobian_cost")
    cli.exit_after(main())
