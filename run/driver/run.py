"""Run one scene: build the problem, step it to t_end, write everything as it goes.

The run's life cycle is here: set-up (the problem and its initial state, energy.csv, the
stepper with the scene's linear solver and scheme, the snapshots, the time loop), the loop
(run.driver.timeloop), and the final writes. Whatever stops a run -- a folded surface, NaN, a
solver that fails repeatedly, a signal, a full disk -- what was computed is kept: energy.csv
holds every accepted step, the last good state is written for ParaView, and summary.json says
why the run stopped. Every rank leaves the loop at the same step boundary
(run.driver.stopping.Synchronizer), so the final writes never wait for a rank that is
elsewhere.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

from mpi4py import MPI

from run import outdir
from run.driver.checks import Diagnosis
from run.driver.restart import STOPS as CHECKPOINT_STOPS, Checkpoints
from run.driver.stopping import Clock, Synchronizer, output_stop, signal_stop
from run.driver.timeloop import TimeLoop, columns
from run.output.energy_log import EnergyLog
from run.output.pictures import Pictures
from run.output.snapshots import snapshots_for
from run.output.summary import RunRecord, Summary
from run.problem import build_problem, set_initial_state
from run.process import signals
from run.process.errors import InputError, RunStopped
from run.process.watchdog import Watchdog
from run.solvers.jacobian import reuse_interval
from run.solvers.linear import LINEAR, resolve as resolve_linear
from run.solvers.stepper import TimeStepper


def _quiet_echo(echo):
    """``echo`` that survives a closed stdout (``python3 -m run ... | head``)."""
    state = {"ok": True}

    def out(*a, **k):
        if not state["ok"]:
            return
        try:
            echo(*a, **k, flush=True)      # batch logs are files: show progress as it comes
        except (BrokenPipeError, OSError):
            state["ok"] = False
    return out


class Run:
    """One run of a scene (a run.scene.Scene) into ``out_dir``; ``execute`` steps to the end
    or stops cleanly (RunStopped). ``on_snapshot(t, problem)``, if set before ``execute``, is
    called on every rank at each snapshot."""

    def __init__(self, scene, out_dir: Path, comm=MPI.COMM_WORLD, echo=print,
                 scene_path: str | None = None, overwrite: bool = False, restart=None):
        """``restart``: (header, arrays) of the checkpoint.npz in ``out_dir`` to continue
        from (run.output.checkpoint.read, checked against the scene by the caller)."""
        self.scene, self.out, self.comm = scene, Path(out_dir), comm
        self.rank = comm.rank
        self.echo = _quiet_echo(echo) if self.rank == 0 else (lambda *a, **k: None)
        self.overwrite = overwrite
        self.on_snapshot = None
        self.record = RunRecord(scene, scene_path, comm.size)
        self.folder: outdir.OutputFolder | None = None
        self.summary_writer: Summary | None = None
        self.summary: dict | None = None
        self.problem = self.log = self.stepper = self.snapshots = self.loop = None
        self.phase = "setup"
        self.ckpts = Checkpoints(self, restart)
        self.restarts = list(restart[0].get("restarts", [])) + [
            {"t": restart[0]["t"], "steps": restart[0]["steps"], "ranks": comm.size}] \
            if restart else []
        if restart:
            self.record.warnings.extend(restart[0].get("warnings", []))

    # -- how it stands ------------------------------------------------------------------------
    @property
    def status(self) -> str:
        return self.record.status

    @property
    def stop(self) -> RunStopped | None:
        return self.record.stop

    @property
    def wall(self) -> dict:
        return self.record.wall

    @property
    def warnings(self) -> list:
        return self.record.warnings

    @property
    def last_row(self) -> dict | None:
        return self.log.last if self.log is not None else None

    # -- the run ----------------------------------------------------------------------------
    def execute(self):
        rec = self.record
        path = self.out if self.ckpts.restart else \
            outdir.prepare(self.out, self.comm, self.overwrite)
        self.folder = outdir.OutputFolder(path, self.rank)
        self.summary_writer = Summary(rec, self.folder, self.rank)
        watchdog = Watchdog(path) if self.rank == 0 else None
        self.summary = self.summary_writer.write()
        error = None
        signals.set_mode("setup")
        try:
            self._setup()
            signals.set_mode("stepping")
            signals.on_signal(self._signal_now)
            self.phase = "stepping"
            try:
                self.loop.run(resume=self.ckpts.loop_state(),
                              checkpoint=self.ckpts.write)
            finally:
                if self.loop.elapsed is not None:
                    self.wall["time_stepping"] = self.loop.elapsed
            rec.status = "completed"
            rec.steady = self.loop.steady
            self.ckpts.write()     # (a finished run can be continued to a later t_end)
        except RunStopped as stop:
            rec.status, rec.stop = "stopped", stop
        except InputError as e:
            rec.status, error = "failed", e
            rec.stop = RunStopped("bad-input", str(e))
        except (signals.Interrupted, KeyboardInterrupt) as e:
            signum = getattr(e, "signum", 2)
            rec.status, rec.stop = "stopped", self._signal_stop(signum)
        except BaseException as e:
            # an internal error: the entry point logs the traceback; write what is known
            # without any collective (the other ranks may be elsewhere)
            rec.status, error = "failed", e
            rec.stop = RunStopped("internal-error", f"{type(e).__name__}: {e}",
                                  self.last_row["t"] if self.last_row else None)
            self.phase = "broken"
        finally:
            signals.set_mode("final")
            signals.remove_callback(self._signal_now)
            try:
                self._finish()
            finally:
                if watchdog is not None:
                    watchdog.done()
        if error is not None:
            raise error
        if rec.stop is not None:
            raise rec.stop
        return self.summary

    def _setup(self):
        sc = self.scene
        t0 = time.perf_counter()
        self.problem = p = build_problem(sc, self.comm)
        self.wall["build_and_compile"] = time.perf_counter() - t0
        self.wall["form_compilation"] = p.compile_time
        ck = self.ckpts
        ck.prepare(p)
        if ck.restart:
            ck.restore_problem(p)
        else:
            set_initial_state(p, sc)
        info = p.describe()
        self.echo(f"gaugeflow: {self._headline(p)}, P{p.degree}, {info['dofs']} dofs, "
                  f"{self.comm.size} rank(s)")
        self.echo("  unknowns: " + "; ".join(info["unknowns"]))
        for a in info["active_terms"]:
            self.echo("  term: " + a)
        self.echo(f"  forms compiled in {p.compile_time:.2f} s")
        self.log = EnergyLog(self.folder, columns(p),
                             resume=ck.energy_rows(columns(p)) if ck.restart else None)
        tm = sc.time
        linear = LINEAR[resolve_linear(sc, p)]
        self.record.linear_solver = linear.name
        self.echo(f"  linear solver: {linear.name} ({linear.description})")
        reuse = reuse_interval(sc.solver.reuse_preconditioner, linear, p.surface.tdim)
        self.stepper = TimeStepper(p, sc.scheme, tm.dt, tm.adaptive, tm.rtol, tm.atol,
                                   tm.dt_min, tm.dt_max, matrix_free=sc.matrix_free,
                                   error_control=sc.error_control, linear=linear, reuse=reuse,
                                   petsc_table=sc.petsc_options)
        used = self.record.scheme = self.stepper.scheme_used
        if not used["as_scene"]:
            order = f" of order {used['order']}" if used["order"] else ""
            self._warn(f"the PETSc options override time.scheme = \"{sc.time.scheme}\": PETSc "
                       f"steps with TS type {used['ts_type']}{order} (summary.json: scheme)")
        self.stepper.checkpointing = ck.enabled or ck.restart is not None
        if ck.restart:
            ck.restore_stepper(self.stepper)
        self.snapshots = snapshots_for(sc, p, self.folder, self.on_snapshot)
        if ck.restart:
            ck.restore_snapshots(self.snapshots)
        diagnosis = Diagnosis(sc.flow, sc.consistent, self.log.rows)
        o = sc.output
        clock = Clock(tm.limit, o.checkpoint_every if ck.enabled else 0,
                      o.checkpoint_minutes if ck.enabled else 0.0)
        self.loop = TimeLoop(sc, p, self.stepper, self.log, self.snapshots, diagnosis,
                             Synchronizer(self.comm, self.folder, self.log, clock), self.echo,
                             self._warn)
        self.summary_writer.follow(self.log, self.snapshots)
        self._collect()
        self.summary = self.summary_writer.write()

    def _collect(self):
        """Collective: the summary's parts that need every rank."""
        self.summary_writer.collect(self.problem, self.stepper,
                                    self.loop.energy_rejections if self.loop else 0)

    def _headline(self, p) -> str:
        sc = self.scene
        f, s = sc.flow, sc.surface
        field = (f"{f.gauge} gauge, {f.time_derivative} time derivative"
                 if p.has("q") else "no field")
        if sc.flat:
            where = "1D reduction (y1-invariant)" if sc.reduced else "2D"
        else:
            where = (f"{s.kind} (refinement {s.refinement}, P{p.surface.geometry_degree} "
                     f"geometry, h = {p.surface.h:.3g}), motion {f.motion}")
        return f"{field}, {where}"

    def warn(self, msg: str):
        """A warning (for the run's collaborators): see _warn."""
        self._warn(msg)

    def _warn(self, msg: str):
        """A warning: kept in summary.json and printed once, on stderr."""
        self.warnings.append(msg)
        if self.rank == 0:
            try:
                print(f"gaugeflow: warning: {msg}", file=sys.stderr, flush=True)
            except (OSError, ValueError):
                pass

    # -- how it stops -----------------------------------------------------------------------
    def _signal_stop(self, signum) -> RunStopped:
        t = self.last_row["t"] if self.last_row else None
        return signal_stop(signum, t, stepping=self.phase == "stepping")

    def _signal_now(self, signum):
        """From the signal handler (rank 0 writes; nothing collective): summary.json says
        stopped at once, in case the process is killed before the final writes."""
        if self.rank != 0 or self.folder is None:
            return
        rec = self.record
        status, stop = rec.status, rec.stop
        rec.status, rec.stop = "stopped", self._signal_stop(signum)
        try:
            self.summary_writer.write()
        finally:
            rec.status, rec.stop = status, stop

    def _finish(self):
        """Collective part first (last state, ranges, counters), then rank 0 writes: the last
        good state, the plots, summary.json. A further signal skips the optional writes."""
        rec, folder = self.record, self.folder
        t1 = time.perf_counter()
        if self.stepper is not None:
            self.stepper.release_options()
        if self.log is not None and self.rank == 0:
            self.log.check()
            self.log.close()
        lost = self.rank == 0 and folder.failure is not None and folder.failure.lost
        if lost and folder.recreate():
            # the folder disappeared during the run: write what was computed again
            folder.write_text("energy.csv", self.log.text() if self.log else "")
            if self.snapshots is not None:
                self.snapshots.pvd.clear()   # the snapshot files went with the folder
        last = None
        if self.phase == "stepping" and rec.stop is not None and self.last_row is not None:
            if rec.stop.kind in CHECKPOINT_STOPS and not self.comm.bcast(lost, root=0) \
                    and self.ckpts.write(rewind=True):
                # (the same exception, so its signal and exit code stay)
                rec.stop.args = (f"{rec.stop}; checkpoint.npz is written: continue with "
                                 f"--restart {self.out}",)
            self.stepper.restore()
            # the last state is already on disk if it was the last snapshot (rank 0 knows;
            # every rank must take the same decision, since gathering is collective)
            done = self.comm.bcast(self.snapshots.last_written_at(self.last_row["t"]), root=0)
            if not done:
                last = self.snapshots.gather(self.last_row["t"], self.last_row["energy"])
        if self.phase != "broken" and self.problem is not None:
            self._collect()
        rec.checkpoints = self.ckpts.summary() if self.rank == 0 else None
        rec.restarts = self.restarts
        if rec.stop is not None and rec.stop.kind == "output-error":
            rec.stop = output_stop(rec.stop, self.comm, folder, self.log, lost)
        if self.rank == 0:
            if self.snapshots is not None:
                try:
                    with signals.optional():
                        self.snapshots.write(last, tag="last")
                except signals.SkipOutput:
                    folder.skipped.append("surface_last.vtu")
            # the complete summary before the pictures (which take longest): a run killed
            # now (mpirun sends SIGKILL ~1 s after SIGTERM) still has it
            self.summary_writer.write()
            if self.snapshots is not None:
                try:
                    Pictures(self.scene, folder).write(self.log.rows, self.snapshots,
                                                       self.problem, rec.stop)
                except signals.SkipOutput:
                    folder.skipped += ["energy.png", "field.png"]
        self.wall["output_plots"] = time.perf_counter() - t1
        self.wall["total"] = time.perf_counter() - self.wall["start"]
        self.summary = self.summary_writer.write()
