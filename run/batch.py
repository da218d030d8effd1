"""python3 -m run.batch SWEEP.toml [--out DIR] [--overwrite] [--set key=value ...] [PETSc options]

Runs a sweep: one scene, a table of overrides for every member, and the Cartesian product of
the values to vary (sweep files live in run/sweeps/):

    scene = "../scenes/flat_twist_1d.toml"     # relative to the sweep file
    [set]                                      # applied to every member
    "output.vtk" = false
    [vary]                                     # every combination is one member
    "flow.gauge" = ["material", "upper", "lower", "jaumann"]
    "surface.cells" = [[25, 100], [25, 200]]

(``[vary.flow] gauge = [...]`` works too), or an explicit list of members,

    [[member]]
    name = "stiff"
    set = { "energy.omega" = 50.0 }

(combined with [vary], every listed member is crossed with every combination). Every member's
scene is checked before the first one runs: an unknown key, a bad value or a missing scene is
one error for the whole batch (exit 2). Each member runs in its own folder DIR/<name>/ (names
are letters, digits and _ . + = -, so nothing is written outside DIR); a member that fails
while running (a stopped run, a crash) is reported and the others go on; a signal (Ctrl-C,
SIGTERM) stops the whole batch: the member in progress is written as stopped, the rest are
marked "not run". DIR/batch.csv and DIR/batch.md summarize all members and DIR/energies.png
overlays their energy curves. --restart (with the same sweep and --out) continues a batch that
was stopped: completed members are kept, a member with a checkpoint.npz continues from it
(python3 -m run --restart), the others run from the start. Under mpirun every member uses all
ranks. --set overrides apply
to every member, after the sweep's own [set]. Exit code 0 if every member completed, 2 for a
bad sweep, 3 if a member did not complete, 128+n after signal n.
"""
from __future__ import annotations

import csv
import io
import sys
from pathlib import Path

from run.process.bootstrap import ensure_system_python, split_petsc_args
from run.process import cli
from run.scene.sweep import NAME, check_members, load_sweep  # noqa: F401  (run.batch.load_sweep)

def member_dir(out: Path, name: str) -> Path:
    d = out / name
    if d.resolve().parent != out.resolve() or not NAME.match(name):
        from run.process.errors import InputError
        raise InputError(f"member name {name!r} would leave the batch folder {out}")
    return d


def _resume(d: Path, sc, comm):
    """For ``--restart``: ("done", summary) for a completed member, ("restart", checkpoint)
    for one with a checkpoint, (None, None) to run it from the start."""
    import json
    from run.output import checkpoint as ckpt
    state = None
    if comm.rank == 0:
        try:
            s = json.loads((d / "summary.json").read_text())
        except (OSError, ValueError):
            s = None
        if s is not None and s.get("status") == "completed":
            state = ("done", s)
        elif (d / ckpt.NAME).is_file():
            state = ("restart", None)
    state = comm.bcast(state, root=0)
    if state is None:
        return None, None
    if state[0] == "done":
        return state
    header, arrays = ckpt.read(d)
    ckpt.check_compatible(header, sc, d)
    return "restart", (header, arrays)


def run_members(scene_path, scenes, members, out: Path, comm, echo=print, restart=False):
    """Run every member; returns a list of result dicts (one per member). ``restart``:
    keep the completed members, continue those with a checkpoint."""
    from run.process import signals
    from run.process.cli import crash_log, Context
    from run.process.errors import InputError, RunStopped
    from run.driver.run import Run

    results = []
    stop_signal = None
    for i, ((name, _), sc) in enumerate(zip(members, scenes)):
        d = member_dir(out, name)
        res = {"member": name, "status": "", "message": "", "dir": str(d)}
        if stop_signal is None and signals.requested():
            stop_signal = signals.requested()
        if stop_signal is not None:
            res.update(status="not run", message=f"the batch was stopped by "
                       f"{signals.name(stop_signal)}")
            results.append(res)
            continue
        r = None
        try:
            how, what = _resume(d, sc, comm) if restart else (None, None)
            if how == "done":
                res.update(status="completed", summary=what)
                echo(f"=== batch member {i + 1}/{len(members)}: {name}: completed before")
                results.append(res)
                continue
            echo(f"=== batch member {i + 1}/{len(members)}: {name}"
                 + (" (continued from its checkpoint)" if how else ""))
            r = Run(sc, d, comm, echo=echo, scene_path=str(scene_path), overwrite=True,
                    restart=what)
            r.execute()
            res["status"] = "completed"
            res["summary"] = r.summary
        except RunStopped as e:
            res.update(status=f"stopped ({e.kind})", message=str(e))
            res["summary"] = getattr(r, "summary", None)
            if e.kind == "signal":
                stop_signal = signals.requested() or 2
        except InputError as e:
            res.update(status="failed (input)", message=str(e))
            res["summary"] = getattr(r, "summary", None)
        except (signals.Interrupted, KeyboardInterrupt) as e:
            stop_signal = getattr(e, "signum", 2)
            res.update(status="stopped (signal)", message=f"stopped by "
                       f"{signals.name(stop_signal)}")
        except Exception as e:  # keep going: the other members are independent
            if comm.size > 1:
                raise   # a crash on one rank cannot be survived by the others
            ctx = Context()
            ctx.out = d
            res.update(status="failed (crash)",
                       message=f"{type(e).__name__}: {e} (traceback in {crash_log(ctx, e)})")
        if res["message"]:
            echo(f"    {name}: {res['status']}: {res['message']}")
        results.append(res)
    return results, stop_signal


def write_report(results, out: Path, title: str):
    from run.output import plots
    from run.outdir import atomic_text
    from run.output.formats import md_table, read_energy_csv, snapshot_energies
    times = sorted({t for r in results if r.get("summary")
                    for t in snapshot_energies(r["summary"])})
    cols = ["member", "status"] + [f"E(t={t:g})" for t in times] + [
        "final_t", "final_energy", "steps", "newton_iterations", "compile_s", "stepping_s",
        "message"]
    rows = []
    for r in results:
        s = r.get("summary") or {}
        snaps = snapshot_energies(s)
        c, w, f = s.get("counters", {}), s.get("wall_time_s", {}), s.get("final", {})
        row = {"member": r["member"], "status": r["status"], "message": r["message"],
               "final_t": f.get("t"), "final_energy": f.get("energy"),
               "steps": c.get("steps"), "newton_iterations": c.get("newton_iterations"),
               "compile_s": w.get("form_compilation"), "stepping_s": w.get("time_stepping")}
        for t in times:
            row[f"E(t={t:g})"] = snaps.get(t)
        rows.append(row)
    buf = io.StringIO()
    wr = csv.DictWriter(buf, fieldnames=cols)
    wr.writeheader()
    wr.writerows(rows)
    atomic_text(out / "batch.csv", buf.getvalue())

    md = [f"# {title}", "", md_table(rows, cols[:-1], float_fmt=".6g")]
    failed = [row for row in rows if row["message"]]
    if failed:
        md += ["", "Members that did not complete:", ""]
        md += [f"- `{row['member']}`: {row['status']}: {row['message']}" for row in failed]
    atomic_text(out / "batch.md", "\n".join(md) + "\n")
    curves = {}
    for r in results:
        p = Path(r["dir"]) / "energy.csv"
        if p.exists():
            e = read_energy_csv(p)
            if e and len(e["t"]) > 1:
                curves[r["member"]] = e
    if curves:
        plots.energy_plot(out / "energies.png", curves, title=title)
    return rows


def _main(ctx, argv):
    ours, petsc = split_petsc_args(argv, {"--set", "--out"})
    ap = cli.ArgumentParser(prog="python3 -m run.batch",
                            description=__doc__.split("\n\n")[1])
    ap.add_argument("sweep")
    ap.add_argument("--out", default=None)
    ap.add_argument("--overwrite", action="store_true",
                    help="replace the files of a previous batch in the output folder")
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--restart", action="store_true",
                    help="continue the batch in --out: keep completed members, continue "
                    "stopped ones from their checkpoints")
    a = ap.parse_args(ours)
    sweep = Path(a.sweep)
    scene_path, common, members = load_sweep(sweep)
    scenes = check_members(sweep, scene_path, common, members, a.overrides)
    from run.outdir import out_argument
    out = out_argument(a.out, Path("results") / sweep.stem)
    if a.restart and (a.overwrite or not out.is_dir()):
        from run.process.errors import InputError
        raise InputError(f"--restart continues the batch in {out}: "
                         + ("it is not a folder" if not out.is_dir() else
                            "give no --overwrite with it"))
    from run.__main__ import start_petsc
    start_petsc("gaugeflow-batch", petsc)
    from mpi4py import MPI
    from run import outdir
    from run.process import signals
    ctx.comm = comm = MPI.COMM_WORLD
    if not a.restart:
        outdir.prepare(out, comm, a.overwrite, outdir.BATCH_FILES, subruns=True)
    ctx.out = out
    echo = cli.quiet_print if comm.rank == 0 else (lambda *x, **k: None)
    results, stop_signal = run_members(scene_path, scenes, members, out, comm, echo,
                                       restart=a.restart)
    if comm.rank == 0:
        write_report(results, out, f"sweep {sweep.stem}")
        n_ok = sum(r["status"] == "completed" for r in results)
        echo(f"gaugeflow: batch done: {n_ok}/{len(results)} completed; see {out}/batch.md")
    if stop_signal is not None:
        cli.say(ctx, f"gaugeflow: stopped: the batch was stopped by "
                f"{signals.name(stop_signal)}; see {out}/batch.md")
        return signals.exit_code(stop_signal)
    return 0 if all(r["status"] == "completed" for r in results) else 3


def main(argv=None):
    script = argv is None
    argv = sys.argv[1:] if argv is None else list(argv)
    return cli.guarded(lambda ctx: _main(ctx, argv), script=script)


if __name__ == "__main__":
    ensure_system_python("run.batch")
    cli.exit_after(main())
