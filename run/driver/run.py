"""Run one scene: build the problem, step it to t_end, write everything as it goes.

The run's life cycle is here (set-up, the loop, the final writes); the time loop itself is
run.timeloop (a TS step, the per-step checks of run.checks, energy.csv, snapshots), the
synchronised stop and the final writes are run.stopping. Whatever stops a run -- a folded
surface, NaN, a solver that fails repeatedly, a signal, a full disk -- what was computed is
kept: energy.csv holds every accepted step, the
last good state is written for ParaView, and summary.json says why the run stopped. Every
rank leaves the loop at the same step boundary (``_sync``), so the final writes never wait
for a rank that is elsewhere.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

from mpi4py import MPI

from run.driver import checks
from run import outdir
from run.process import signals
from run.output import writers
from run.problem.compose import build_problem
from run.problem.initial import set_initial_state
from run.process.errors import InputError, RunStopped
from run.output.formats import EnergyLog
from run.solvers.linear import LINEAR, resolve as resolve_linear
from run.solvers.stepper import TimeStepper
from run.driver.stopping import Stopping
from run.driver.timeloop import TimeLoop
from run.process.watchdog import Watchdog

BASE_COLUMNS = ["t", "dt", "energy", "dissipation", "rate_predicted", "rate_measured",
                "rate_predicted_step", "gauge_rate"]
TAIL_COLUMNS = ["newton_iterations", "rejected_steps", "orientation_min"]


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


class Run(TimeLoop, Stopping):
    """One run of a scene; ``execute`` steps to the end or stops cleanly (RunStopped)."""

    def __init__(self, scene: dict, out_dir: Path, comm=MPI.COMM_WORLD, echo=print,
                 scene_path: str | None = None, overwrite: bool = False):
        self.scene, self.out, self.comm = scene, Path(out_dir), comm
        self.rank = comm.rank
        self.echo = _quiet_echo(echo) if self.rank == 0 else (lambda *a, **k: None)
        self.scene_path = scene_path
        self.overwrite = overwrite
        self.on_snapshot = None    # callable(t, problem), on every rank, at each snapshot
        self.wall = {"start": time.perf_counter()}
        self.status = "running"
        self.stop: RunStopped | None = None
        self.folder: outdir.OutputFolder | None = None
        self.log: EnergyLog | None = None
        self.stepper: TimeStepper | None = None
        self.linear_solver: str | None = None
        self.snapshots: writers.Snapshots | None = None
        self.last_row = None
        self.energy_rejections = 0
        self.warnings: list[str] = []
        self.t = 0.0
        self.E0 = None
        self.eps = 1e-12 * scene.time.t_end
        self.phase = "setup"

    # -- the run ----------------------------------------------------------------------------
    def execute(self):
        path = outdir.prepare(self.out, self.comm, self.overwrite)
        self.folder = outdir.OutputFolder(path, self.rank)
        self.summary_writer = writers.Summary(self)
        self.snapshots = writers.snapshots_for(self)
        watchdog = Watchdog(path) if self.rank == 0 else None
        self.summary = self.summary_writer.write()
        error = None
        signals.set_mode("setup")
        try:
            self._setup()
            signals.set_mode("stepping")
            signals.on_signal(self._signal_now)
            self.phase = "stepping"
            self._loop()
            self.status = "completed"
        except RunStopped as stop:
            self.status, self.stop = "stopped", stop
        except InputError as e:
            self.status, error = "failed", e
            self.stop = RunStopped("bad-input", str(e))
        except (signals.Interrupted, KeyboardInterrupt) as e:
            signum = getattr(e, "signum", 2)
            self.status, self.stop = "stopped", self._signal_stop(signum)
        except BaseException as e:
            # an internal error: the entry point logs the traceback; write what is known
            # without any collective (the other ranks may be elsewhere)
            self.status, error = "failed", e
            self.stop = RunStopped("internal-error", f"{type(e).__name__}: {e}",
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
        if self.stop is not None:
            raise self.stop
        return self.summary

    def _setup(self):
        sc = self.scene
        t0 = time.perf_counter()
        self.problem = p = build_problem(sc, self.comm)
        self.wall["build_and_compile"] = time.perf_counter() - t0
        self.wall["form_compilation"] = p.compile_time
        set_initial_state(p, sc)
        info = p.describe()
        self.echo(f"gaugeflow: {self._headline(p)}, P{p.degree}, {info['dofs']} dofs, "
                  f"{self.comm.size} rank(s)")
        self.echo("  unknowns: " + "; ".join(info["unknowns"]))
        for a in info["active_terms"]:
            self.echo("  term: " + a)
        self.echo(f"  forms compiled in {p.compile_time:.2f} s")
        columns = (BASE_COLUMNS + [f"E_{t.name}" for t in p.energy]
                   + [f"E_{c.name}" for c in p.constraints] + TAIL_COLUMNS
                   + (["tangency_rate"] if "tangency" in p._rates else [])
                   + list(p.geometry_measures()))
        self.log = EnergyLog(self.folder, columns)
        tm = sc.time
        linear = LINEAR[resolve_linear(sc, p)]
        self.linear_solver = linear.name
        self.echo(f"  linear solver: {linear.name} ({linear.description})")
        if linear.reuse is not None and sc.solver.reuse_preconditioner == 0:
            p.reuse = linear.reuse
        self.stepper = TimeStepper(p, sc.scheme, tm.dt, tm.adaptive, tm.rtol, tm.atol,
                                   tm.dt_min, tm.dt_max, matrix_free=sc.matrix_free,
                                   error_control=tm.error_control, linear=linear)
        self.state_checks = checks.state_checks(self)
        self.energy_checks = checks.energy_checks(self)
        self.diagnosis = checks.Diagnosis(self)
        self.summary_writer.collect()
        self.summary = self.summary_writer.write()

    def _headline(self, p) -> str:
        sc = self.scene
        f, s = sc.flow, sc.surface
        field = (f"{f.gauge} gauge, {f.time_derivative} time derivative"
                 if p.has("q") else "no field")
        if sc.flat:
            where = "1D reduction (y1-invariant)" if sc.reduced else "2D"
        else:
            surf = p.surface
            where = (f"{s.kind} (refinement {s.refinement}, P{surf.geometry_degree} "
                     f"geometry, h = {surf.h:.3g}), motion {f.motion}")
        return f"{field}, {where}"

    def _warn(self, msg: str):
        """A warning: kept in summary.json and printed once, on stderr."""
        self.warnings.append(msg)
        if self.rank == 0:
            try:
                print(f"gaugeflow: warning: {msg}", file=sys.stderr, flush=True)
            except (OSError, ValueError):
                pass

    def _unused_options(self):
        """PETSc options under the prefix that nothing read (typos): said, not ignored."""
        unused = self.stepper.unused_options()
        if unused:
            msg = (f"PETSc options not used by any solver: {', '.join(unused)} (a typo, or an "
                   "option of a solver type that is not in use; -gf_ts_view shows the solver)")
            self._warn(msg)
