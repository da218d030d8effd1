"""python3 -m run.batch SWEEP.toml [--out DIR] [--set key=value ...] [PETSc options]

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

(combined with [vary], every listed member is crossed with every combination). Each member runs in its own folder DIR/<name>/; a
member that fails (bad input, a stopped run, a crash) is reported and the others go on.
DIR/batch.csv and DIR/batch.md summarize all members and DIR/energies.png overlays their
energy curves. Under mpirun every member uses all ranks. --set overrides apply to every
member, after the sweep's own [set]. Exit code 0 if every member completed, 3 otherwise.
"""
from __future__ import annotations

import argparse
import csv
import itertools
import re
import sys
import tomllib
import traceback
from pathlib import Path

from run._bootstrap import ensure_system_python, init_petsc, split_petsc_args


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            out.update(_flatten(v, key))
        else:
            out[key] = v
    return out


def _toml_value(v) -> str:
    """A Python value back to TOML text for scene.apply_override."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


def _slug(key: str, v) -> str:
    name = key.split(".")[-1]
    if isinstance(v, list):
        v = "x".join(str(x) for x in v)
    return re.sub(r"[^A-Za-z0-9_.+=-]", "-", f"{name}={v}")


def load_sweep(path: Path):
    """(scene path, common overrides, [(member name, overrides)])."""
    from run.errors import InputError
    try:
        data = tomllib.loads(path.read_text())
    except OSError as e:
        raise InputError(f"cannot read sweep {str(path)!r}: {e.strerror}") from None
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"{path}: malformed TOML: {e}") from None
    unknown = set(data) - {"scene", "set", "vary", "description", "member"}
    # (the consistent pairs of a gauge x time-derivative product are run like any member)
    if unknown:
        raise InputError(f"{path}: unknown sweep keys {sorted(unknown)} (allowed: scene, set, "
                         "vary, description)")
    if not isinstance(data.get("scene"), str):
        raise InputError(f"{path}: 'scene' must name a scene file (relative to the sweep)")
    scene = (path.parent / data["scene"]).resolve()
    common = [f"{k}={_toml_value(v)}" for k, v in _flatten(data.get("set", {})).items()]
    vary = _flatten(data.get("vary", {}))
    for k, vals in vary.items():
        if not isinstance(vals, list) or not vals:
            raise InputError(f"{path}: vary.{k} must be a non-empty list of values")
    keys = list(vary)
    listed = data.get("member", [{}])
    if not isinstance(listed, list) or not all(isinstance(m, dict) for m in listed):
        raise InputError(f"{path}: [[member]] entries must be tables with name and set")
    members, seen = [], set()
    for m in listed:
        extra = set(m) - {"name", "set"}
        if extra:
            raise InputError(f"{path}: unknown keys {sorted(extra)} in a [[member]] (allowed: "
                             "name, set)")
        base = [f"{k}={_toml_value(v)}" for k, v in _flatten(m.get("set", {})).items()]
        for combo in itertools.product(*(vary[k] for k in keys)):
            parts = ([m["name"]] if "name" in m else []) + [_slug(k, v) for k, v in
                                                            zip(keys, combo)]
            name = "_".join(parts) or "run"
            if name in seen:
                raise InputError(f"{path}: two members are both named {name!r}")
            seen.add(name)
            members.append((name, base + [f"{k}={_toml_value(v)}" for k, v in zip(keys, combo)]))
    return scene, common, members


def run_members(scene_path, common, members, extra, out: Path, comm, echo=print):
    """Run every member; returns a list of result dicts (one per member)."""
    from run import scene as scene_mod
    from run.errors import GaugeflowError, RunStopped
    from run.evolve import Run

    results = []
    for i, (name, overrides) in enumerate(members):
        echo(f"=== batch member {i + 1}/{len(members)}: {name}")
        res = {"member": name, "status": "", "message": "", "dir": str(out / name)}
        r = None
        try:
            sc = scene_mod.load(scene_path, common + overrides + extra)
            r = Run(sc, out / name, comm, echo=echo, scene_path=str(scene_path))
            r.execute()
            res["status"] = "completed"
            res["summary"] = r.summary
        except RunStopped as e:
            res.update(status=f"stopped ({e.kind})", message=str(e))
            res["summary"] = getattr(r, "summary", None)
        except GaugeflowError as e:
            res.update(status="failed (input)", message=str(e))
        except Exception as e:  # keep going: the other members are independent
            res.update(status="failed (crash)", message=f"{type(e).__name__}: {e}")
            if comm.rank == 0:
                traceback.print_exc()
        if res["message"]:
            echo(f"    {name}: {res['status']}: {res['message']}")
        results.append(res)
    return results


def write_report(results, out: Path, title: str):
    from run import plots
    from run.output import md_table, read_energy_csv, snapshot_energies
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
    with open(out / "batch.csv", "w", newline="") as fh:
        wr = csv.DictWriter(fh, fieldnames=cols)
        wr.writeheader()
        wr.writerows(rows)

    md = [f"# {title}", "", md_table(rows, cols[:-1], float_fmt=".6g")]
    failed = [row for row in rows if row["message"]]
    if failed:
        md += ["", "Members that did not complete:", ""]
        md += [f"- `{row['member']}`: {row['status']}: {row['message']}" for row in failed]
    (out / "batch.md").write_text("\n".join(md) + "\n")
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


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    ours, petsc = split_petsc_args(argv, {"--set", "--out"})
    ap = argparse.ArgumentParser(prog="python3 -m run.batch", description=__doc__.split("\n\n")[1])
    ap.add_argument("sweep")
    ap.add_argument("--out", default=None)
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    a = ap.parse_args(ours)
    init_petsc("gaugeflow-batch", petsc)
    from mpi4py import MPI
    from run.errors import GaugeflowError
    comm = MPI.COMM_WORLD
    echo = print if comm.rank == 0 else (lambda *x, **k: None)
    try:
        sweep = Path(a.sweep)
        scene_path, common, members = load_sweep(sweep)
        out = Path(a.out) if a.out else Path("results") / sweep.stem
        if comm.rank == 0:
            out.mkdir(parents=True, exist_ok=True)
        comm.barrier()
        results = run_members(scene_path, common, members, a.overrides, out, comm, echo)
    except GaugeflowError as e:
        if comm.rank == 0:
            print(f"gaugeflow: error: {e}", file=sys.stderr)
        return e.exit_code
    if comm.rank == 0:
        write_report(results, out, f"sweep {sweep.stem}")
        n_ok = sum(r["status"] == "completed" for r in results)
        print(f"gaugeflow: batch done: {n_ok}/{len(results)} completed; see {out}/batch.md")
    return 0 if all(r["status"] == "completed" for r in results) else 3


if __name__ == "__main__":
    ensure_system_python("run.batch")
    sys.exit(main())
