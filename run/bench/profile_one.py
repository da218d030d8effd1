"""One profiling measurement (run by run.bench.profile in a fresh process; prints a line
"PROFILE {json}" on rank 0). The scene is a shipped one (--scene, default flat_twist_2d):
--cells N sets an N x N rectangle (0: the scene's own mesh), --refinement L the level of a
sphere or torus. Linear solver: "linear" in the output (solver.linear after "auto")."""
from __future__ import annotations

import json
import os
import sys
import time

from run.process.bootstrap import ensure_system_python, split_petsc_args
from run.process import cli


def _main(ctx, argv):
    ours, petsc = split_petsc_args(argv, {"--cells", "--steps", "--dt", "--t-end", "--set",
                                             "--scene", "--refinement"})
    ap = cli.ArgumentParser(prog="python3 -m run.bench.profile_one")
    ap.add_argument("--scene", default="flat_twist_2d")
    ap.add_argument("--cells", type=int, default=0)
    ap.add_argument("--refinement", type=int, default=None)
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--dt", type=float, default=1e-4)
    ap.add_argument("--t-end", type=float, default=None)
    ap.add_argument("--set", action="append", default=[])
    a = ap.parse_args(ours)
    from run.__main__ import start_petsc
    start_petsc("gaugeflow-profile", petsc)
    from mpi4py import MPI
    from petsc4py import PETSc
    PETSc.Log.begin()
    from run.bench.common import run, scene
    comm = ctx.comm = MPI.COMM_WORLD
    ov = []
    if a.cells:
        ov.append(f"surface.cells=[{a.cells}, {a.cells}]")
    if a.refinement is not None:
        ov.append(f"surface.refinement={a.refinement}")
    if a.t_end is None:
        ov += [f"time.dt={a.dt!r}", "time.adaptive=false", f"time.t_end={a.steps * a.dt!r}",
               "output.times=[]"]
    else:
        ov += [f"time.t_end={a.t_end!r}"]
    sc = scene(a.scene, ov + a.set)
    t0 = time.perf_counter()
    r = run(sc, f"/tmp/gaugeflow-profile-{comm.rank}-{a.cells}")
    total = time.perf_counter() - t0
    p = r.problem
    # TS step time = assembly (our callbacks) + linear solver (factorization, Krylov) + the
    # small SNES/TS overhead; the rest of a step is our own measurements and output
    tsstep = PETSc.Log.Event("TSStep").getPerfInfo()["time"]
    factor = PETSc.Log.Event("MatLUFactorNum").getPerfInfo()["time"]
    # the rest of the linear solve: the symbolic factorization (ordering, once per pattern),
    # the triangular solves (one per Krylov iteration) and GMRES's orthogonalization
    symbolic = PETSc.Log.Event("MatLUFactorSym").getPerfInfo()["time"]
    solves = PETSc.Log.Event("MatSolve").getPerfInfo()["time"]
    s = r.summary
    c = s.get("counters", {})
    stepping = s["wall_time_s"].get("time_stepping", float("nan"))
    asm = r.stepper.timings["assemble_F"] + r.stepper.timings["assemble_J"]
    # the slowest rank sets the pace
    stepping, asm, tsstep, factor, symbolic, solves = (
        comm.allreduce(v, op=MPI.MAX) for v in (stepping, asm, tsstep, factor, symbolic, solves))
    ksp = tsstep - asm
    n = max(c.get("steps", 1), 1)
    out = {"status": r.status, "dofs": p.describe()["dofs"], "steps": c.get("steps"),
           "newton": c.get("newton_iterations"), "krylov": c.get("linear_iterations"),
           "stepping_s": stepping, "per_step_s": stepping / n, "assembly_s": asm,
           "linear_solve_s": ksp, "factorization_s": factor,
           "symbolic_s": symbolic, "triangular_solves_s": solves, "other_s": stepping - tsstep,
           "compile_s": p.compile_time, "total_s": total,
           "energy": s.get("final", {}).get("energy"), "linear": s.get("linear_solver"),
           "scene": a.scene}
    import resource
    rss = comm.allreduce(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, op=MPI.SUM)
    out["peak_rss_mb"] = rss / 1024.0      # (kB on Linux) summed over the ranks
    # (a second busy process on a 2-core machine makes the times upper bounds: say so)
    out["load_1min"] = os.getloadavg()[0]
    from run.bench.common import blas_threads
    out["blas_threads"] = comm.allreduce(blas_threads() or 0, op=MPI.MAX) or None
    if comm.rank == 0:
        print("PROFILE " + json.dumps(out), flush=True)
    return 0


def main(argv=None):
    script = argv is None
    argv = sys.argv[1:] if argv is None else list(argv)
    return cli.guarded(lambda ctx: _main(ctx, argv), prog="gaugeflow profile", script=script)


if __name__ == "__main__":
    ensure_system_python("run.bench.profile_one")
    cli.exit_after(main())
