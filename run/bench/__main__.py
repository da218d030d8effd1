"""python3 -m run.bench {accuracy,schemes,hard,profile,scaling,curved,tensor,compile,observers,steps} [--quick] [--docs DIR] [--work DIR]

accuracy: error against wall time (docs/accuracy.{csv,png,md})
schemes:  time schemes' work-precision on the paper's 1D scene, start-up (docs/schemes.{json,png,md})
hard:     the hard cases (docs/hard_cases.{csv,md})
profile:  where the time goes (docs/performance.md)
scaling:  time per step against unknowns, LU and the fieldsplit, 1 and 2 ranks (docs/scaling.{md,json})
curved:   closed surfaces: accuracy against cost, hard cases, time per step (docs/curved.md)
tensor:   scalar, 2-tensor and Q-tensor fields, the LdG-Helfrich sphere (docs/tensor.md)
compile:  form compilation per scene family, first, second and third process on one cache (docs/compile.{md,json})
observers: the fixed grid (flow.observer = normal) on the hard cases and the strong twist (docs/observers.md)
steps:    the moving FO-Helfrich sphere: fully against linearly implicit steps by mesh level (docs/linear_implicit.{md,json})
--quick writes *_quick files (a small version, minutes instead of tens of minutes).
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

from run.process.bootstrap import ensure_system_python, split_petsc_args
from run.process import cli


#: benchmark name -> module of run.bench (each has main(quick, docs, work))
BENCHES = {"accuracy": "accuracy", "schemes": "schemes", "hard": "hard", "profile": "profile",
           "scaling": "scaling", "curved": "curved", "tensor": "tensor", "compile": "compile",
           "observers": "observers", "steps": "steps"}


def _main(ctx, argv):
    ours, petsc = split_petsc_args(argv, {"--docs", "--work"})
    ap = cli.ArgumentParser(prog="python3 -m run.bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("what", choices=list(BENCHES))
    ap.add_argument("--quick", action="store_true", help="small version")
    ap.add_argument("--docs", default="docs", help="where the results go (default docs/)")
    ap.add_argument("--work", default=None, help="run folders (default results/bench_<what>)")
    a = ap.parse_args(ours)
    from run.__main__ import start_petsc
    start_petsc("gaugeflow-bench", petsc)
    from mpi4py import MPI
    from run import outdir
    ctx.comm = MPI.COMM_WORLD
    docs = Path(a.docs)
    work = Path(a.work) if a.work else Path("results") / f"bench_{a.what}"
    # both folders may hold other files: the benchmark replaces only its own run folders in
    # --work (each with --overwrite) and its own result files in --docs (atomically)
    outdir.prepare(docs, ctx.comm, overwrite=True, patterns=(), what="--docs")
    outdir.prepare(work, ctx.comm, overwrite=True, patterns=(), what="--work")
    ctx.out = work
    t0 = time.perf_counter()
    import importlib
    mod = importlib.import_module(f"run.bench.{BENCHES[a.what]}")
    mod.main(a.quick, docs, work)
    cli.quiet_print(f"gaugeflow bench {a.what}: done in {time.perf_counter() - t0:.0f} s; "
                    f"see {docs}/")
    return 0


def main(argv=None):
    script = argv is None
    argv = sys.argv[1:] if argv is None else list(argv)
    return cli.guarded(lambda ctx: _main(ctx, argv), prog="gaugeflow bench", script=script)


if __name__ == "__main__":
    ensure_system_python("run.bench")
    cli.exit_after(main())
