"""python3 -m run.bench {accuracy,hard,profile} [--quick] [--docs DIR] [--work DIR]

accuracy: error against wall time (docs/accuracy.{csv,png,md})
hard:     the hard cases (docs/hard_cases.{csv,md})
profile:  where the time goes (docs/performance.md)
--quick writes *_quick files (a small version, minutes instead of tens of minutes).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from run._bootstrap import ensure_system_python, init_petsc, split_petsc_args


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    ours, petsc = split_petsc_args(argv, {"--docs", "--work"})
    ap = argparse.ArgumentParser(prog="python3 -m run.bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("what", choices=["accuracy", "hard", "profile"])
    ap.add_argument("--quick", action="store_true", help="small version")
    ap.add_argument("--docs", default="docs", help="where the results go (default docs/)")
    ap.add_argument("--work", default=None, help="run folders (default results/bench_<what>)")
    a = ap.parse_args(ours)
    init_petsc("gaugeflow-bench", petsc)
    docs = Path(a.docs)
    work = Path(a.work) if a.work else Path("results") / f"bench_{a.what}"
    t0 = time.perf_counter()
    if a.what == "accuracy":
        from run.bench import accuracy as mod
    elif a.what == "hard":
        from run.bench import hard as mod
    else:
        from run.bench import profile as mod
    mod.main(a.quick, docs, work)
    print(f"gaugeflow bench {a.what}: done in {time.perf_counter() - t0:.0f} s; see {docs}/")
    return 0


if __name__ == "__main__":
    ensure_system_python("run.bench")
    sys.exit(main())
