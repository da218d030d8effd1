"""python3 -m run.compare RUN_DIR ... [--out DIR]: one energy plot for several runs (like the
paper's fig:experiment, top right) and a table of the energy at the snapshot times, final
displacement ranges and wall times, printed and written to DIR/energies.png and
DIR/compare.md (DIR: results/compare unless given). DIR may not be a run's folder, a batch's
folder (its own energies.png) or one of the compared runs, and an empty --out is refused
(run.outdir.check_compare_out, out_argument)."""
from __future__ import annotations

import json
import sys
from pathlib import Path

from run.process.bootstrap import ensure_system_python
from run.outdir import atomic_text


def load(run_dir: Path):
    from run.process.errors import InputError
    from run.output.formats import read_energy_csv
    try:
        s = json.loads((run_dir / "summary.json").read_text())
        if not isinstance(s, dict) or "scene" not in s:
            raise ValueError("not a gaugeflow summary")
        label(s)
        return s, read_energy_csv(run_dir / "energy.csv")
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise InputError(f"{run_dir} is not a finished gaugeflow run folder (summary.json, "
                         f"energy.csv): {getattr(e, 'strerror', None) or e}") from None


def label(s):
    """The model of a recorded run: the gauge of a consistent pair, else gauge/time
    derivative (from the scene summary.json records, read as a run.scene.Scene)."""
    from run.scene import Scene
    sc = Scene.recorded(s["scene"])
    f = sc.flow
    return f.gauge if sc.consistent else f"{f.gauge}/{f.time_derivative}"


def table(runs) -> str:
    from run.output.formats import md_table, snapshot_energies
    times = sorted({t for s, _ in runs for t in snapshot_energies(s)})
    head = ["model", "status"] + [f"E(t={t:g})" for t in times] + \
        ["f1 range", "f2 range", "steps", "compile [s]", "stepping [s]"]
    rows = []
    for s, _ in runs:
        snaps = snapshot_energies(s)
        fin = s.get("final", {})
        rng = lambda k: (f"[{fin[k][0]:.4f}, {fin[k][1]:.4f}]" if k in fin else "-")  # noqa: E731
        w = s.get("wall_time_s", {})
        row = [label(s), s["status"]] + [
            f"{snaps[t]:.6g}" if snaps.get(t) is not None else "-" for t in times] + [
            rng("f1_range"), rng("f2_range"), str(s.get("counters", {}).get("steps", "-")),
            f"{w.get('form_compilation', float('nan')):.2f}",
            f"{w.get('time_stepping', float('nan')):.2f}"]
        rows.append(dict(zip(head, row)))
    return md_table(rows, head)


def _main(ctx, argv):
    from run.process import cli
    ap = cli.ArgumentParser(prog="python3 -m run.compare")
    ap.add_argument("runs", nargs="+", help="run output folders")
    ap.add_argument("--out", default=None, help="where energies.png and compare.md go "
                    "(default results/compare; not a run's or a batch's folder)")
    a = ap.parse_args(argv)
    from mpi4py import MPI
    from run import outdir
    from run.output import plots
    out = outdir.out_argument(a.out, Path("results") / "compare")
    runs = [load(Path(r)) for r in a.runs]
    outdir.check_compare_out(out, a.runs)
    out = outdir.prepare(out, MPI.COMM_SELF, overwrite=True, patterns=())
    ctx.out = out
    plots.energy_plot(out / "energies.png", {label(s): e for s, e in runs},
                      title="energy along the flow")
    md = table(runs)
    atomic_text(out / "compare.md", md + "\n")
    cli.quiet_print(md)
    cli.quiet_print(f"gaugeflow: wrote {out / 'energies.png'} and {out / 'compare.md'}")
    return 0


def main(argv=None):
    from run.process import cli
    script = argv is None
    argv = sys.argv[1:] if argv is None else list(argv)
    return cli.guarded(lambda ctx: _main(ctx, argv), script=script)


if __name__ == "__main__":
    ensure_system_python("run.compare")
    from run.process import cli
    cli.exit_after(main())
