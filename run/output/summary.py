"""summary.json: the scene as run, versions, unknowns and terms, counters, wall times, the
energy at the snapshots, final values, status and the reason for a stop.

The driver keeps a ``RunRecord`` (status, stop, wall times, warnings, the solver it chose) up
to date; ``Summary.collect`` (collective) refreshes what needs every rank -- the problem's
description and ranges, the stepper's counters -- and ``Summary.write`` (rank 0) writes from
what was collected last, so that it can be called from a signal handler.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

from run.process import compat
from run.output import formats


@dataclass
class RunRecord:
    """What a run is and how it stands: the scene (a run.scene.Scene) and where it came from,
    the number of ranks, the status (running, completed, stopped, failed) and the reason of a
    stop (a RunStopped), wall times (``start``: perf_counter at the start), warnings, the
    linear solver the run uses, ``steady`` (run.driver.steady.SteadyState) for a run that
    completed at its steady state before t_end (time.steady_tol), and ``scheme``: the time
    scheme PETSc really uses (run.solvers.stepper.TimeStepper.scheme_used)."""

    scene: object
    scene_path: str | None = None
    ranks: int = 1
    status: str = "running"
    stop: object = None
    wall: dict = field(default_factory=lambda: {"start": time.perf_counter()})
    warnings: list = field(default_factory=list)
    linear_solver: str | None = None
    steady: object = None
    scheme: dict | None = None
    checkpoints: dict | None = None      # what this process wrote (run.driver.restart)
    restarts: list = field(default_factory=list)   # the checkpoints the run continued from


class Summary:
    """summary.json of one run. ``folder``: its OutputFolder (rank 0 writes); ``log``,
    ``snapshots``: the run's EnergyLog and snapshot writer once they exist (None before)."""

    def __init__(self, record: RunRecord, folder, rank: int):
        self.record = record
        self.folder = folder
        self.rank = rank
        self.log = None
        self.snapshots = None
        self.collected: dict = {}
        self._versions = compat.versions()

    def follow(self, log, snapshots):
        """The run's EnergyLog and snapshots, once its set-up has made them."""
        self.log, self.snapshots = log, snapshots

    def collect(self, problem=None, stepper=None, energy_rejections: int = 0):
        """Collective: the problem's unknowns, terms and final ranges, the counters."""
        c = {}
        if problem is not None:
            c.update(problem.describe())
            c["compile_time_s"] = problem.compile_time
            c["quadrature_degree"] = problem.quadrature_degree
            if self.log is not None and self.log.rows:
                c["final_ranges"] = problem.ranges()
        if stepper is not None:
            c["linear_solver"] = self.record.linear_solver
            c["counters"] = stepper.counters()
            c["counters"]["energy_rejections"] = energy_rejections
        self.collected = c

    def data(self) -> dict:
        r, c = self.record, self.collected
        s = {
            "status": r.status,
            "scene_file": r.scene_path,
            "scene": r.scene.as_dict(),
            "versions": self._versions,
            "mpi_ranks": r.ranks,
            "wall_time_s": {k: v for k, v in r.wall.items() if k != "start"},
        }
        if r.stop is not None:
            s["stop"] = {"kind": r.stop.kind, "message": str(r.stop), "t": r.stop.t}
            if getattr(r.stop, "signal", None):
                s["stop"]["signal"] = r.stop.signal
        elif r.steady is not None:
            # completed before t_end at its steady state (time.steady_tol)
            s["stop"] = {"kind": "steady", "message": r.steady.message, "t": r.steady.t}
            s["steady"] = r.steady.as_dict()
        if r.scheme is not None:
            s["scheme"] = dict(r.scheme)
        for k in ("unknowns", "dofs", "active_terms", "energy_terms", "compile_time_s",
                  "quadrature_degree", "linear_solver", "counters"):
            if k in c:
                s[k] = c[k]
        last = self.log.last if self.log is not None else None
        if last is not None:
            s["energy_law"] = self.log.energy_law()
            s["final"] = {k: last[k] for k in ("t", "energy")}
            for k in ("area", "volume", "reduced_volume", "area_drift", "volume_drift",
                      "min_angle_deg"):
                if k in last:
                    s["final"][k] = last[k]
            s["final"].update(c.get("final_ranges", {}))
        if self.snapshots is not None and self.snapshots.defects:
            s["defects"] = self.snapshots.defects
        s["snapshots"] = [{"t": sn["t"], "energy": sn.get("energy")}
                          for sn in self.snapshots.states] if self.snapshots else []
        if r.checkpoints is not None:
            s["checkpoints"] = r.checkpoints
        if r.restarts:
            s["restarts"] = list(r.restarts)
        if r.warnings:
            s["warnings"] = list(r.warnings)
        if self.folder is not None and self.folder.skipped:
            s["not_written"] = sorted(set(self.folder.skipped))
        return s

    def write(self) -> dict:
        s = self.data()
        if self.rank == 0 and self.folder is not None:
            minimal = {k: s[k] for k in ("status", "stop", "final", "not_written") if k in s}
            self.folder.write_vital("summary.json", formats.json_text(s),
                                    formats.json_text(minimal))
        return s
