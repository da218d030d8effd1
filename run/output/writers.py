"""What a run writes, as small objects the time loop calls: the ParaView snapshots, the
pictures and summary.json (energy.csv is run.output.EnergyLog, written row by row).

All of them write through the run's OutputFolder (atomic, failures recorded instead of raised
on rank 0 alone). Gathering data is collective and happens before rank 0 writes.
"""
from __future__ import annotations

import numpy as np

from run.process import compat
from run.output import defects
from run.output import fieldview
from run.output import formats as output
from run.process import signals


class Snapshots:
    """surface_NNNN.vtu + surface.pvd at the snapshot times, surface_last.vtu for a stopped
    run; keeps the gathered states for field.png."""

    def __init__(self, run):
        self.run = run
        self.states: list[dict] = []     # one per snapshot (rank 0)
        self.last: dict | None = None    # the last good state of a stopped run (rank 0)
        self.pvd: list[tuple[float, str]] = []
        self.flat_mesh = None

    def gather(self, t: float, energy: float | None):
        """Collective: the state of every rank on rank 0 (None elsewhere)."""
        p = self.run.problem
        pts, data = p.cell_values()
        P, D = output.gather_cells(p.comm, pts, data)
        if p.comm.rank != 0:
            return None
        surf = p.surface
        if self.flat_mesh is None:
            cell = "interval" if surf.tdim == 1 else "triangle"
            self.flat_mesh = output.FlatMesh(P, cell, p.degree, surf.size,
                                             extrude=surf.cells[0] if surf.reduced else 0)
        fm = self.flat_mesh
        # (a fixed surface, flow.motion = "none", has no displacement block)
        u = D["u"].reshape(-1, 2)[fm.first] if "u" in D else np.zeros_like(fm.Y)
        state = {"t": t, "energy": energy, "Y": fm.Y, "D": D, "u": u}
        if "q" in D:
            k = p.sizes["q"]
            state.update(fieldview.state_entries(p.kind, D["q"].reshape(-1, k)[fm.first], 2,
                                                 None))
        return state

    def write(self, state: dict | None, tag: str | None = None):
        """Rank 0: write one gathered state (tag None: the next snapshot; "last")."""
        if state is None:
            return
        if tag is None:
            self.states.append(state)
        else:
            self.last = state
        if not self.run.scene.output.vtk:
            return
        fm, D = self.flat_mesh, state["D"]
        Y = fm.reference_points()
        u = fm.point_values(D["u"]) if "u" in D else np.zeros_like(Y)
        pdata = {"displacement": output.pad3(u), "Y": output.pad3(Y)}
        if "q" in D:
            p = self.run.problem
            k = p.sizes["q"]
            for key in ("q", "mu"):
                vals = fm.point_values(D[key]).reshape(-1, k)
                view = fieldview.point_data(fieldview.state_entries(p.kind, vals, 2, None))
                pdata.update(view if key == "q" else fieldview.renamed_mu(view))
        name = f"surface_{len(self.pvd):04d}.vtu" if tag is None else f"surface_{tag}.vtu"
        text = output.vtu_text(output.pad3(Y + u), fm.cells, fm.vtk_type, pdata)
        folder = self.run.folder
        state["written"] = folder.write_text(name, text)
        if state["written"]:
            self.pvd.append((state["t"], name))
            folder.write_text("surface.pvd", output.pvd_text(self.pvd))

    def snapshot(self, t: float, energy: float | None):
        """Collective: a snapshot at t (the run's on_snapshot hook first, on every rank)."""
        if self.run.on_snapshot is not None:
            self.run.on_snapshot(t, self.run.problem)
        self.write(self.gather(t, energy))


class SurfaceSnapshots:
    """Closed surfaces: surface_NNNN.vtu + surface.pvd with the displacement, q, |q|, mu, the
    normal and the mean curvature H on the deformed surface X = Y + u; the defects of q
    (run.defects) at every snapshot, kept for defects.csv and summary.json."""

    def __init__(self, run):
        self.run = run
        self.states: list[dict] = []
        self.last: dict | None = None
        self.pvd: list[tuple[float, str]] = []
        self.tris = None
        self.defects: list[dict] = []     # one entry per snapshot (rank 0)

    def gather(self, t: float, energy: float | None):
        p = self.run.problem
        n, H = p.normal_and_curvature()
        data = p.gather_surface({"normal": n, "H": H[:, None]})
        if data is None:
            return None
        if self.tris is None:
            deg = p.degree
            sub = output.SUBCELLS[("triangle", deg)]
            self.tris = np.concatenate([data["cells"][:, list(c)] for c in sub])
        u = data.get("u", np.zeros_like(data["Y"]))
        state = {"t": t, "energy": energy, "Y": data["Y"], "X": data["Y"] + u, "u": u,
                 "normal": data["normal"], "H": data["H"][:, 0], "tris": self.tris}
        if "q" in data:
            state.update(fieldview.state_entries(p.kind, data["q"], 3, state["normal"]))
            state["mu_view"] = fieldview.state_entries(p.kind, data["mu"], 3, state["normal"])
            if p.kind.order == 1:
                state["defects"] = defects.find(state["X"], self.tris, state["q"],
                                                state["normal"])
            elif p.kind.order == 2:
                state["defects"] = defects.find(state["X"], self.tris, state["Q"],
                                                state["normal"])
        return state

    def write(self, state: dict | None, tag: str | None = None):
        if state is None:
            return
        if tag is None:
            self.states.append(state)
            if "defects" in state:
                self.defects.append({"t": state["t"], **defects.summarize(state["defects"])})
                self._write_defects()
        else:
            self.last = state
        if not self.run.scene.output.vtk:
            return
        pdata = {"displacement": state["u"], "normal": state["normal"], "H": state["H"],
                 "Y": state["Y"]}
        pdata.update(fieldview.point_data(state))
        if "mu_view" in state:
            pdata.update(fieldview.renamed_mu(fieldview.point_data(state["mu_view"])))
        name = f"surface_{len(self.pvd):04d}.vtu" if tag is None else f"surface_{tag}.vtu"
        text = output.vtu_text(state["X"], self.tris, output.VTK_TRIANGLE, pdata)
        folder = self.run.folder
        state["written"] = folder.write_text(name, text)
        if state["written"]:
            self.pvd.append((state["t"], name))
            folder.write_text("surface.pvd", output.pvd_text(self.pvd))

    def _write_defects(self):
        rows = ["t,x,y,z,charge,q_min\n"]
        for st in self.states:
            for d in st.get("defects", []):
                rows.append(f"{st['t']!r},{d['x']!r},{d['y']!r},{d['z']!r},{d['charge']},"
                            f"{d['q_min']!r}\n")
        self.run.folder.write_text("defects.csv", "".join(rows))

    def snapshot(self, t: float, energy: float | None):
        if self.run.on_snapshot is not None:
            self.run.on_snapshot(t, self.run.problem)
        self.write(self.gather(t, energy))


def snapshots_for(run):
    """The snapshot writer of the run's surface kind."""
    return Snapshots(run) if run.scene.flat else SurfaceSnapshots(run)


class Plots:
    """energy.png (energy, steps and energy-law check against time) and field.png."""

    def __init__(self, run):
        self.run = run

    def write(self, snapshots: Snapshots):
        r = self.run
        if r.rank != 0 or not r.scene.output.plots or r.log is None or not r.log.rows:
            return
        from run.output import plots  # (matplotlib costs 0.2-0.3 s of start-up: only when plotting)
        rows = r.log.rows
        cols = {k: np.array([plots.finite_or_nan(row.get(k)) for row in rows], dtype=float)
                for k in ("t", "dt", "energy", "rate_measured", "rate_predicted",
                          "rate_predicted_step")}
        f, sc = r.scene.flow, r.scene.surface
        label = f"{f.gauge}/{f.time_derivative}" if r.problem.has("q") else sc.kind
        where = f"{list(sc.cells)} cells" if r.scene.flat else \
            f"{sc.kind}, refinement {sc.refinement}"
        title = f"{label}: P{r.problem.degree}, {where}"
        if r.stop is not None and r.stop.t is not None:
            title += f" (stopped: {r.stop.kind} at t={r.stop.t:.4g})"
        save = lambda name: (lambda fig: r.folder.savefig(name, fig, dpi=130))  # noqa: E731
        with signals.optional():
            plots.energy_plot(save("energy.png"), {label: cols}, title=title)
        states = list(snapshots.states)
        if r.stop is not None and snapshots.last is not None:
            states.append(snapshots.last)
        surf = r.problem.surface
        with signals.optional():
            if isinstance(snapshots, SurfaceSnapshots):
                plots.surface_plot(save("field.png"), states, title=title)
            else:
                plots.field_plot(save("field.png"), states, surf.size, surf.cells,
                                 surf.reduced, title=title)


class Summary:
    """summary.json: the scene as run, versions, unknowns and terms, counters, wall times, the
    energy at the snapshots, final values, status and the reason for a stop.

    ``collect`` (collective) refreshes the parts that need every rank; ``write`` (rank 0)
    writes from what was collected last, so it can be called from a signal handler."""

    def __init__(self, run):
        self.run = run
        self.collected: dict = {}
        self._versions = compat.versions()

    def collect(self):
        r = self.run
        c = {}
        p = getattr(r, "problem", None)
        if p is not None:
            c.update(p.describe())
            c["compile_time_s"] = p.compile_time
            c["quadrature_degree"] = p.quadrature_degree
            if r.last_row is not None:
                c["final_ranges"] = p.ranges()
        if getattr(r, "stepper", None) is not None:
            c["linear_solver"] = r.linear_solver
            c["counters"] = r.stepper.counters()
            c["counters"]["energy_rejections"] = r.energy_rejections
        self.collected = c

    def data(self) -> dict:
        r = self.run
        c = self.collected
        s = {
            "status": r.status,
            "scene_file": r.scene_path,
            "scene": r.scene.as_dict(),
            "versions": self._versions,
            "mpi_ranks": r.comm.size,
            "wall_time_s": {k: v for k, v in r.wall.items() if k != "start"},
        }
        if r.stop is not None:
            s["stop"] = {"kind": r.stop.kind, "message": str(r.stop), "t": r.stop.t}
            if getattr(r.stop, "signal", None):
                s["stop"]["signal"] = r.stop.signal
        for k in ("unknowns", "dofs", "active_terms", "energy_terms", "compile_time_s",
                  "quadrature_degree", "linear_solver", "counters"):
            if k in c:
                s[k] = c[k]
        if r.last_row is not None:
            s["energy_law"] = r.energy_law_check()
            s["final"] = {k: r.last_row[k] for k in ("t", "energy")}
            for k in ("area", "volume", "reduced_volume", "area_drift", "volume_drift",
                      "min_angle_deg"):
                if k in r.last_row:
                    s["final"][k] = r.last_row[k]
            s["final"].update(c.get("final_ranges", {}))
        if getattr(r.snapshots, "defects", None):
            s["defects"] = r.snapshots.defects
        s["snapshots"] = [{"t": sn["t"], "energy": sn.get("energy")}
                          for sn in r.snapshots.states] if r.snapshots else []
        if r.warnings:
            s["warnings"] = list(r.warnings)
        if r.folder is not None and r.folder.skipped:
            s["not_written"] = sorted(set(r.folder.skipped))
        return s

    def write(self) -> dict:
        s = self.data()
        r = self.run
        if r.rank == 0 and r.folder is not None:
            minimal = {k: s[k] for k in ("status", "stop", "final", "not_written") if k in s}
            r.folder.write_vital("summary.json", output.json_text(s), output.json_text(minimal))
        return s
