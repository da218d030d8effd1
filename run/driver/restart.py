"""Checkpoints of a run and its restart (docs/checkpoint.md): what the driver writes into
checkpoint.npz (run.output.checkpoint) at a step boundary, and how a restarted run puts it
back -- the state y, the constraints' reference values, the stepper (run.solvers.stepper:
TS, scheme history, preconditioner), the time loop (run.driver.timeloop.LoopState),
energy.csv's rows and the snapshots so far -- so that the steps that follow are the ones
an uninterrupted run takes.

``Checkpoints`` belongs to one Run; every method is collective unless it says otherwise.
"""
from __future__ import annotations

import datetime
import time
from pathlib import Path

import numpy as np

from run.output import checkpoint as ckpt
from run.output.energy_log import read_rows
from run.process.errors import InputError

#: stops after which a checkpoint is written (the others are numerical: continuing would
#: meet the same stop)
STOPS = ("signal", "time-limit", "output-error", "max-steps")


def _mass_systems(problem) -> list:
    return [problem.mass, problem.mass_V, problem.mass_f]


class Checkpoints:
    """``run``: the run.driver.run.Run; ``restart``: (header, arrays) of the checkpoint it
    continues from, or None."""

    def __init__(self, run, restart=None):
        self.run = run
        self.restart = restart
        self.enabled = bool(run.scene.output.checkpoint)
        self.keys = None
        self.mesh_digest = None
        self.writes: list[dict] = []        # {t, seconds, bytes} of this process's writes

    # -- set-up ---------------------------------------------------------------------------------
    def prepare(self, problem):
        """After the problem exists: the node keys and the mesh's digest (checked against
        the checkpoint's on a restart)."""
        if not (self.enabled or self.restart):
            return
        if self.enabled:
            try:
                from run.solvers.tsshim import shim
                shim()
            except InputError as e:
                self.enabled = False
                self.run.warn(f"no checkpoints: {e}")
        self.keys = ckpt.node_keys(problem.W, problem.mesh, problem.degree)
        self.mesh_digest = ckpt.mesh_fingerprint(problem.mesh)

    def restore_problem(self, problem):
        """A restart: the state and the constraints' reference values of the checkpoint."""
        header, arrays = self.restart
        out = self.run.out
        if header["mesh_fingerprint"] != self.mesh_digest:
            raise InputError(f"--restart {out}: the mesh differs from the checkpoint's (mesh "
                             f"fingerprint {self.mesh_digest}, the checkpoint's "
                             f"{header['mesh_fingerprint']}); was the mesh file changed? "
                             "run the scene again")
        self.rows = ckpt.local_rows(arrays, self.keys, out)
        y = problem.y
        y.x.array[:] = self.rows["y"].reshape(-1)
        y.x.scatter_forward()
        for cst, (target, modulus) in zip(problem.constraints, header["constraints"]):
            cst.target, cst.modulus = target, modulus
        # a mass solve whose CG failed once is LU for the rest of the run
        for m, direct in zip(_mass_systems(problem), header.get("mass_direct", [])):
            if m is not None and direct and not m.direct:
                m.use_lu()
        # the velocities (V_m, the observer's V_o, the normal's rate) enter the residual with
        # the values of the last row's measurement (run.driver.timeloop: energy_law after
        # every accepted step): measure them again at the same state
        problem.energy_law()

    def energy_rows(self, columns) -> list[dict]:
        """energy.csv's rows up to the checkpoint (every rank: the loop and its checks read
        them), refused if the file does not hold them."""
        header, _ = self.restart
        r = self.run
        rows = read_rows(r.folder.path / "energy.csv", columns, header["rows"]) \
            if r.rank == 0 else None
        msg = None
        if r.rank == 0:
            if rows is None:
                msg = (f"--restart {r.out}: energy.csv does not hold the {header['rows']} "
                       "rows the checkpoint was written after (it was changed or replaced); "
                       "run the scene again")
            elif rows and repr(float(rows[-1]["t"])) != repr(float(header["t"])):
                msg = (f"--restart {r.out}: energy.csv's last row is at t={rows[-1]['t']}, "
                       f"the checkpoint's at t={header['t']}; run the scene again")
        msg, rows = r.comm.bcast((msg, rows), root=0)
        if msg:
            raise InputError(msg)
        return rows

    def loop_state(self) -> dict | None:
        """The time loop's state to continue from (None: no restart); with other output
        times or t_end than the checkpoint's, the snapshot times still to come are the
        scene's after t."""
        if not self.restart:
            return None
        header = self.restart[0]
        state = dict(header["loop"])
        from run import scene as scene_mod
        given, base = header["scene_given"]
        sc, old = self.run.scene, scene_mod.validate(given, base=base and Path(base))
        if sc.output.times != old.output.times or sc.time.t_end != old.time.t_end:
            eps = 1e-12 * sc.time.t_end
            state["snaps"] = sorted(s for s in set(float(x) for x in sc.output.times)
                                    if s > state["t"] + eps)
        return state

    def restore_stepper(self, stepper):
        header, arrays = self.restart
        from petsc4py import PETSc  # noqa: F401
        vecs = {}
        for name, vals in self.rows.items():
            v = stepper.x.duplicate()
            n = v.getLocalSize()
            v.setArray(np.ascontiguousarray(vals.reshape(-1)[:n]))
            vecs[name] = v
        stepper.resume(header["stepper"], vecs)

    def restore_snapshots(self, snapshots):
        """Rank 0: the earlier snapshots (their arrays) and surface.pvd's entries."""
        header, arrays = self.restart
        if self.run.rank != 0:
            return
        saved = []
        for i, sv in enumerate(header["snapshots"]):
            pre = f"snap.{i}."
            raw = {k[len(pre):]: v for k, v in arrays.items() if k.startswith(pre)}
            saved.append({"t": sv["t"], "energy": sv["energy"], "written": sv["written"],
                          "raw": raw})
        snapshots.resume(saved, header["pvd"])
        try:    # the last state of the stop this run continues from: no longer the last
            (self.run.folder.path / "surface_last.vtu").unlink()
        except OSError:
            pass

    # -- writing --------------------------------------------------------------------------------
    def write(self, rewind: bool = False) -> bool:
        """A checkpoint of the boundary the stepper marked last (``rewind``: a failed step
        came after it). Returns whether it was written (the same on every rank)."""
        r = self.run
        if not self.enabled or r.stepper is None or not r.stepper.marked:
            return False
        t0 = time.perf_counter()
        loop = r.loop
        st_header, vecs = r.stepper.boundary_state(rewind)
        header = {
            "format": ckpt.FORMAT, "format_version": ckpt.FORMAT_VERSION,
            "gaugeflow": ckpt.gaugeflow_version(), "written": datetime.datetime.now(
                datetime.timezone.utc).isoformat(timespec="seconds"),
            "scene": r.scene.as_dict(), "scene_file": r.record.scene_path,
            "scene_given": list(getattr(r.scene, "given", (r.scene.as_dict(), None))),
            "scene_fingerprint": ckpt.scene_fingerprint(r.scene),
            "mesh_fingerprint": self.mesh_digest, "ranks": r.comm.size,
            "t": loop.state.t, "steps": loop.state.nsteps, "rows": len(r.log.rows),
            "loop": loop.state.header(), "stepper": st_header,
            "constraints": [[c.target, c.modulus] for c in r.problem.constraints],
            "mass_direct": [m is not None and m.direct for m in _mass_systems(r.problem)],
            "warnings": list(r.warnings), "restarts": r.restarts,
        }
        extra = {}
        if r.rank == 0:
            saved = r.snapshots.saved()
            header["snapshots"] = [{k: s[k] for k in ("t", "energy", "written")}
                                   for s in saved]
            header["pvd"] = [list(e) for e in r.snapshots.pvd]
            for i, s in enumerate(saved):
                for k, v in s["raw"].items():
                    extra[f"snap.{i}.{k}"] = np.asarray(v)
            if r.log.rows and repr(r.log.last["t"]) != repr(loop.state.t):
                raise RuntimeError("the checkpoint's boundary is not energy.csv's last row")
        ok = ckpt.write(r.folder, r.comm, header, self.keys, vecs, r.problem.bs, extra)
        ok = r.comm.bcast(ok, root=0)
        if ok and r.rank == 0:
            size = (r.folder.path / ckpt.NAME).stat().st_size
            self.writes.append({"t": loop.state.t, "seconds": time.perf_counter() - t0,
                                "bytes": size})
        clock = getattr(loop.sync, "clock", None)
        if clock is not None:
            clock.written()
        return ok

    def summary(self) -> dict:
        """Rank 0: the checkpoints this process wrote (summary.json)."""
        w = self.writes
        if not w:
            return {"written": 0}
        return {"written": len(w), "last_t": w[-1]["t"], "bytes": w[-1]["bytes"],
                "seconds_total": sum(x["seconds"] for x in w),
                "seconds_max": max(x["seconds"] for x in w)}
