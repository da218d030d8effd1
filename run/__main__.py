"""python3 -m run SCENE.toml [--set key=value ...] [--out DIR] [--overwrite] [PETSc options]
       python3 -m run --restart OUT [--set time.t_end=...] [PETSc options]

Runs one scene (see run/scenes/ and the README). PETSc options go to the solver's options
prefix gf_, e.g. -gf_ts_type bdf -gf_snes_monitor. Exit codes: 0 completed, 1 internal error,
2 bad input, 3 the run stopped early (what was computed is in the output folder), 128+n
stopped by signal n (130 Ctrl-C, 143 SIGTERM). --restart OUT continues the run in OUT from
its checkpoint.npz (docs/checkpoint.md); --set may then change only time.t_end, time.limit,
output.times, output.plots, output.progress, the checkpoint settings and limits.max_steps.
"""
from __future__ import annotations

import sys
from pathlib import Path

from run.process.bootstrap import ensure_system_python, init_petsc, split_petsc_args
from run.process import cli

OUR_OPTIONS = {"--set", "--out", "--restart"}


def parser(prog: str = "python3 -m run", description: str | None = None):
    """The command line; an extension script (run.api.main) gives its own ``prog`` and
    ``description`` (its docstring), followed by what every run shares."""
    shared = __doc__.split("\n\n")[1]
    description = shared if description is None else description.strip() + "\n\n" + shared
    ap = cli.ArgumentParser(prog=prog, description=description,
                            formatter_class=__import__("argparse").RawDescriptionHelpFormatter)
    ap.add_argument("scene", nargs="?", default=None,
                    help="scene file (TOML), e.g. run/scenes/flat_twist_1d.toml (with "
                    "--restart: optional, checked against the checkpoint's)")
    ap.add_argument("--set", dest="overrides", action="append", default=[],
                    metavar="KEY=VALUE", help="override a scene key (value parsed as TOML, "
                    "else a string), e.g. --set flow.gauge=jaumann; repeatable")
    ap.add_argument("--out", default=None, help="output folder (default results/<scene name>)")
    ap.add_argument("--overwrite", action="store_true",
                    help="replace the files of a previous run in the output folder")
    ap.add_argument("--restart", default=None, metavar="OUT",
                    help="continue the run in the output folder OUT from its checkpoint")
    return ap


def restart_scene(out: Path, scene_path, overrides):
    """(scene, (header, arrays), scene path) of a restart: the checkpoint's scene (or the
    given file's) with the overrides, refused with one line if it is another scene or the
    checkpoint another version's."""
    import copy
    from run import scene as scene_mod
    from run.output import checkpoint as ckpt
    header, arrays = ckpt.read(out)
    if scene_path is not None:
        sc = scene_mod.load(scene_path, overrides)
    else:
        data, base = copy.deepcopy(header["scene_given"])
        for a in overrides:
            scene_mod.apply_override(data, a)
        sc = scene_mod.validate(data, base=Path(base) if base else None)
        scene_path = header.get("scene_file")
    ckpt.check_compatible(header, sc, out)
    return sc, (header, arrays), scene_path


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
    from run import scene as scene_mod
    from run.outdir import out_argument
    from run.process.errors import InputError
    restart = None
    if args.restart is not None:
        if not args.restart.strip():
            raise InputError(f"--restart is empty ({args.restart!r}); give the folder of the "
                             "run to continue")
        given = None if args.out is None else out_argument(args.out, Path(args.restart))
        if args.overwrite or (given is not None and given != Path(args.restart)):
            raise InputError("--restart OUT continues the run in OUT: give no --out or "
                             "--overwrite with it")
        out = Path(args.restart)
        sc, restart, args.scene = restart_scene(out, args.scene, args.overrides)
    elif args.scene is None:
        raise InputError("the following arguments are required: scene (a scene file, or "
                         "--restart OUT to continue a run; see python3 -m run --help)")
    else:
        out = out_argument(args.out, Path("results") / Path(args.scene).stem)
        sc = scene_mod.load(args.scene, args.overrides)     # all checks before PETSc starts
    start_petsc("gaugeflow", petsc)
    from mpi4py import MPI
    from run.driver.run import Run
    ctx.comm = MPI.COMM_WORLD
    run = Run(sc, out, ctx.comm, scene_path=args.scene, overwrite=args.overwrite,
              restart=restart)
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
