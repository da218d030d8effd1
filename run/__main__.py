"""python3 -m run SCENE.toml [--set key=value ...] [--out DIR] [PETSc options]

Runs one scene (see run/scenes/ and the README). PETSc options go to the solver's options
prefix gf_, e.g. -gf_ts_type bdf -gf_snes_monitor. Exit codes: 0 completed, 2 bad input,
3 the run stopped early (what was computed is in the output folder).
"""
from __future__ import annotations

import argparse
import sys
import traceback
from pathlib import Path

from run._bootstrap import ensure_system_python, init_petsc, split_petsc_args


def parser():
    ap = argparse.ArgumentParser(prog="python3 -m run", description=__doc__.split("\n\n")[1],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scene", help="scene file (TOML), e.g. run/scenes/flat_twist_1d.toml")
    ap.add_argument("--set", dest="overrides", action="append", default=[],
                    metavar="KEY=VALUE", help="override a scene key (value parsed as TOML, "
                    "else a string), e.g. --set flow.gauge=jaumann; repeatable")
    ap.add_argument("--out", default=None, help="output folder (default results/<scene name>)")
    return ap


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    ours, petsc = split_petsc_args(argv, {"--set", "--out"})
    args = parser().parse_args(ours)
    init_petsc("gaugeflow", petsc)
    from mpi4py import MPI
    from run import scene as scene_mod
    from run.errors import GaugeflowError
    from run.evolve import Run

    comm = MPI.COMM_WORLD
    try:
        sc = scene_mod.load(args.scene, args.overrides)
        out = Path(args.out) if args.out else Path("results") / Path(args.scene).stem
        Run(sc, out, comm, scene_path=args.scene).execute()
        if comm.rank == 0:
            print(f"gaugeflow: done; results in {out}/")
        return 0
    except GaugeflowError as e:
        if comm.rank == 0:
            print(f"gaugeflow: error: {e}", file=sys.stderr)
        return e.exit_code
    except Exception:
        traceback.print_exc()
        if comm.size > 1:
            comm.Abort(1)
        return 1


if __name__ == "__main__":
    ensure_system_python("run")
    sys.exit(main())
