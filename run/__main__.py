"""python3 -m run SCENE.toml [--set key=value ...] [--out DIR] [--overwrite] [PETSc options]

Runs one scene (see run/scenes/ and the README). PETSc options go to the solver's options
prefix gf_, e.g. -gf_ts_type bdf -gf_snes_monitor. Exit codes: 0 completed, 1 internal error,
2 bad input, 3 the run stopped early (what was computed is in the output folder), 128+n
stopped by signal n (130 Ctrl-C, 143 SIGTERM).
"""
from __future__ import annotations

import sys
from pathlib import Path

from run.process.bootstrap import ensure_system_python, init_petsc, split_petsc_args
from run.process import cli

OUR_OPTIONS = {"--set", "--out"}


def parser(prog: str = "python3 -m run", description: str | None = None):
    """The command line; an extension script (run.api.main) gives its own ``prog`` and
    ``description`` (its docstring), followed by what every run shares."""
    shared = __doc__.split("\n\n")[1]
    description = shared if description is None else description.strip() + "\n\n" + shared
    ap = cli.ArgumentParser(prog=prog, description=description,
                            formatter_class=__import__("argparse").RawDescriptionHelpFormatter)
    ap.add_argument("scene", help="scene file (TOML), e.g. run/scenes/flat_twist_1d.toml")
    ap.add_argument("--set", dest="overrides", action="append", default=[],
                    metavar="KEY=VALUE", help="override a scene key (value parsed as TOML, "
                    "else a string), e.g. --set flow.gauge=jaumann; repeatable")
    ap.add_argument("--out", default=None, help="output folder (default results/<scene name>)")
    ap.add_argument("--overwrite", action="store_true",
                    help="replace the files of a previous run in the output folder")
    return ap


def start_petsc(prog: str, petsc_args: list[str]):
    """PETSc and dolfinx, signal handlers, and the check that every command-line option is
    one something will read."""
    from run.process import signals
    from run.process.errors import InputError
    init_petsc(prog, petsc_args)
    signals.install()
    from run.process import petsc_options
    bad = petsc_options.unprefixed_leftovers()
    if bad:
        raise InputError(f"unknown option {bad[0]}")


def _main(ctx, argv, prog=None, description=None):
    ours, petsc = split_petsc_args(argv, OUR_OPTIONS)
    args = (parser() if prog is None else parser(prog, description)).parse_args(ours)
    from run.outdir import out_argument
    out = out_argument(args.out, Path("results") / Path(args.scene).stem)
    from run import scene as scene_mod
    sc = scene_mod.load(args.scene, args.overrides)     # all checks before PETSc starts
    start_petsc("gaugeflow", petsc)
    from mpi4py import MPI
    from run.driver.run import Run
    ctx.comm = MPI.COMM_WORLD
    run = Run(sc, out, ctx.comm, scene_path=args.scene, overwrite=args.overwrite)
    try:
        run.execute()
    finally:
        if run.folder is not None:
            ctx.out = out
    if ctx.comm.rank == 0:
        steady = run.record.steady
        cli.quiet_print(f"gaugeflow: done{'' if steady is None else ': ' + steady.message};"
                        f" results in {out}/")
    return 0


def main(argv=None, prog: str | None = None, description: str | None = None):
    """``prog``, ``description``: an extension script's name and docstring for --help."""
    script = argv is None
    argv = sys.argv[1:] if argv is None else list(argv)
    return cli.guarded(lambda ctx: _main(ctx, argv, prog, description), script=script)


if __name__ == "__main__":
    ensure_system_python("run")
    cli.exit_after(main())
