"""The ParaView snapshots of a run: surface_NNNN.vtu + surface.pvd at the snapshot times and
surface_last.vtu for a stopped run, with the states they were made from kept on rank 0 (for
field.png and summary.json); on closed surfaces also the field's defects (defects.csv).

Gathering is collective; rank 0 writes through the run's OutputFolder. What is shown of the
field (point data, colour, glyphs, the field the defect finder winds around) is the field
kind's view (forms.fields: ``kind.view``).
"""
from __future__ import annotations

import numpy as np

from run.output import defects
from run.output import formats


class SnapshotSeries:
    """What both surface families share: the gathered states, the .vtu/.pvd series, the
    run's hook on every snapshot.

    ``problem`` is the run's GradientFlow, ``folder`` its OutputFolder, ``vtk`` whether the
    ParaView files are written (output.vtk), ``on_snapshot(t, problem)`` an optional hook
    called on every rank at each snapshot."""

    def __init__(self, problem, folder, vtk: bool = True, on_snapshot=None):
        self.problem = problem
        self.folder = folder
        self.vtk = vtk
        self.on_snapshot = on_snapshot
        self.states: list[dict] = []     # one per snapshot (rank 0)
        self.last: dict | None = None    # the last good state of a stopped run (rank 0)
        self.pvd: list[tuple[float, str]] = []
        self.defects: list[dict] = []     # per snapshot with defects (rank 0)

    def gather(self, t: float, energy: float | None) -> dict | None:
        """Collective: the state of every rank on rank 0 (None elsewhere)."""
        raise NotImplementedError

    def vtu(self, state: dict) -> str:
        raise NotImplementedError

    def write(self, state: dict | None, tag: str | None = None):
        """Rank 0: write one gathered state (tag None: the next snapshot; "last")."""
        if state is None:
            return
        if tag is None:
            self.states.append(state)
            self._record(state)
        else:
            self.last = state
        if not self.vtk:
            return
        name = f"surface_{len(self.pvd):04d}.vtu" if tag is None else f"surface_{tag}.vtu"
        state["written"] = self.folder.write_text(name, self.vtu(state))
        if state["written"]:
            self.pvd.append((state["t"], name))
            self.folder.write_text("surface.pvd", formats.pvd_text(self.pvd))

    def _record(self, state: dict, write: bool = True):
        """What a snapshot adds besides its .vtu (defects.csv on closed surfaces)."""

    def resume(self, saved: list[dict], pvd: list):
        """Rank 0, after a restart: the earlier snapshots (``saved``: t, energy, written and
        the raw arrays of each) and the .pvd entries already on disk."""
        for sv in saved:
            state = self.state(sv["t"], sv["energy"], sv["raw"])
            state["written"] = sv["written"]
            self.states.append(state)
            self._record(state, write=False)
        self.pvd = [(float(t), str(n)) for t, n in pvd]

    def saved(self) -> list[dict]:
        """Rank 0: what ``resume`` needs of the snapshots so far (for a checkpoint)."""
        return [{"t": s["t"], "energy": s["energy"], "written": s.get("written", True),
                 "raw": s["raw"]} for s in self.states]

    def snapshot(self, t: float, energy: float | None):
        """Collective: a snapshot at t (the hook first, on every rank)."""
        if self.on_snapshot is not None:
            self.on_snapshot(t, self.problem)
        self.write(self.gather(t, energy))

    def last_written_at(self, t: float) -> bool:
        """Rank 0: the last snapshot is the state at t and is on disk."""
        return bool(self.states) and abs(self.states[-1]["t"] - t) < 1e-14 and \
            self.states[-1].get("written", True)


class FlatSnapshots(SnapshotSeries):
    """The flat rectangle: a seam-duplicated picture mesh of the reference rectangle whose
    points are the Lagrange dof points, placed at X = Y + u; the 1D reduction drawn as the
    strip it represents (extruded along y1)."""

    def __init__(self, problem, folder, vtk: bool = True, on_snapshot=None):
        super().__init__(problem, folder, vtk, on_snapshot)
        self.flat_mesh = None

    def gather(self, t, energy):
        p = self.problem
        pts, data = p.cell_values()
        P, D = formats.gather_cells(p.comm, pts, data)
        if p.comm.rank != 0:
            return None
        return self.state(t, energy, {"P": P, **{f"D.{k}": v for k, v in D.items()}})

    def state(self, t, energy, raw: dict) -> dict:
        """Rank 0: the state of a snapshot from its gathered arrays ``raw`` (kept with the
        state, and in a checkpoint, so that a restarted run draws the earlier snapshots)."""
        p = self.problem
        P = raw["P"]
        D = {k[2:]: v for k, v in raw.items() if k.startswith("D.")}
        surf = p.surface
        if self.flat_mesh is None:
            cell = "interval" if surf.tdim == 1 else "triangle"
            self.flat_mesh = formats.FlatMesh(P, cell, p.degree, surf.size,
                                              extrude=surf.cells[0] if surf.reduced else 0)
        fm = self.flat_mesh
        # (a fixed surface, flow.motion = "none", has no displacement block)
        u = D["u"].reshape(-1, 2)[fm.first] if "u" in D else np.zeros_like(fm.Y)
        state = {"t": t, "energy": energy, "Y": fm.Y, "D": D, "u": u, "raw": raw}
        if "q" in D:
            state["view"] = p.kind.view(D["q"].reshape(-1, p.sizes["q"])[fm.first], 2)
        return state

    def vtu(self, state):
        fm, D = self.flat_mesh, state["D"]
        Y = fm.reference_points()
        u = fm.point_values(D["u"]) if "u" in D else np.zeros_like(Y)
        pdata = {"displacement": formats.pad3(u), "Y": formats.pad3(Y)}
        if "q" in D:
            p = self.problem
            k = p.sizes["q"]
            pdata.update(p.kind.view(fm.point_values(D["q"]).reshape(-1, k), 2).point_data())
            pdata.update(p.kind.view(fm.point_values(D["mu"]).reshape(-1, k), 2)
                         .molecular_point_data())
        return formats.vtu_text(formats.pad3(Y + u), fm.cells, fm.vtk_type, pdata)


class SurfaceSnapshots(SnapshotSeries):
    """Closed surfaces: the deformed surface X = Y + u with the displacement, the normal and
    the mean curvature H, the field and mu; the defects of the field (run.output.defects) at
    every snapshot, kept for defects.csv and summary.json."""

    def __init__(self, problem, folder, vtk: bool = True, on_snapshot=None):
        super().__init__(problem, folder, vtk, on_snapshot)
        self.tris = None

    def gather(self, t, energy):
        p = self.problem
        n, H = p.normal_and_curvature()
        data = p.gather_surface({"normal": n, "H": H[:, None]})
        if data is None:
            return None
        return self.state(t, energy, data)

    def state(self, t, energy, data: dict) -> dict:
        """Rank 0: the state of a snapshot from its gathered arrays (see FlatSnapshots)."""
        p = self.problem
        if self.tris is None:
            sub = formats.SUBCELLS[("triangle", p.degree)]
            self.tris = np.concatenate([data["cells"][:, list(c)] for c in sub])
        u = data.get("u", np.zeros_like(data["Y"]))
        state = {"t": t, "energy": energy, "Y": data["Y"], "X": data["Y"] + u, "u": u,
                 "normal": data["normal"], "H": data["H"][:, 0], "tris": self.tris,
                 "raw": data}
        if "q" in data:
            view = state["view"] = p.kind.view(data["q"], 3, state["normal"])
            state["mu_view"] = p.kind.view(data["mu"], 3, state["normal"])
            if view.defect_field is not None:
                state["defects"] = defects.find(state["X"], self.tris, view.defect_field,
                                                state["normal"])
        return state

    def _record(self, state, write: bool = True):
        if "defects" in state:
            self.defects.append({"t": state["t"], **defects.summarize(state["defects"])})
            rows = ["t,x,y,z,charge,q_min\n"]
            for st in self.states:
                for d in st.get("defects", []):
                    rows.append(f"{st['t']!r},{d['x']!r},{d['y']!r},{d['z']!r},"
                                f"{d['charge']},{d['q_min']!r}\n")
            if write:
                self.folder.write_text("defects.csv", "".join(rows))

    def vtu(self, state):
        pdata = {"displacement": state["u"], "normal": state["normal"], "H": state["H"],
                 "Y": state["Y"]}
        if "view" in state:
            pdata.update(state["view"].point_data())
            pdata.update(state["mu_view"].molecular_point_data())
        return formats.vtu_text(state["X"], self.tris, formats.VTK_TRIANGLE, pdata)


def snapshots_for(scene, problem, folder, on_snapshot=None) -> SnapshotSeries:
    """The snapshot writer of the scene's surface."""
    cls = FlatSnapshots if scene.flat else SurfaceSnapshots
    return cls(problem, folder, scene.output.vtk, on_snapshot)
