"""Run one scene: build the problem, step it to t_end, write everything as it goes.

The time loop is small: it takes a TS step (run.stepper), runs the per-step checks
(run.checks), logs the accepted step (energy.csv, run.output.EnergyLog) and writes snapshots
(run.writers). Whatever stops a run -- a folded surface, NaN, a solver that fails repeatedly,
a signal, a full disk -- what was computed is kept: energy.csv holds every accepted step, the
last good state is written for ParaView, and summary.json says why the run stopped. Every
rank leaves the loop at the same step boundary (``_sync``), so the final writes never wait
for a rank that is elsewhere.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
from mpi4py import MPI

from . import checks, outdir, signals, writers
from .compose import build_problem, matrix_free, set_initial_state
from .errors import InputError, RunStopped
from .output import EnergyLog
from .linear import LINEAR, linear_solver
from .schemes import SCHEMES
from .stepper import TimeStepper
from .watchdog import Watchdog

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


class Run:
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
        self.snapshots: writers.Snapshots | None = None
        self.last_row = None
        self.energy_rejections = 0
        self.warnings: list[str] = []
        self.t = 0.0
        self.E0 = None
        self.eps = 1e-12 * scene["time"]["t_end"]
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
        tm = sc["time"]
        linear = LINEAR[linear_solver(sc)]
        if linear.reuse is not None and sc["solver"]["reuse_preconditioner"] == 0:
            p.reuse = linear.reuse
        self.stepper = TimeStepper(p, SCHEMES[tm["scheme"]], tm["dt"], tm["adaptive"],
                                   tm["rtol"], tm["atol"], tm["dt_min"], tm["dt_max"],
                                   matrix_free=matrix_free(sc),
                                   error_control=tm["error_control"], linear=linear)
        self.state_checks = checks.state_checks(self)
        self.energy_checks = checks.energy_checks(self)
        self.diagnosis = checks.Diagnosis(self)
        self.summary_writer.collect()
        self.summary = self.summary_writer.write()

    def _headline(self, p) -> str:
        sc = self.scene
        f, s = sc["flow"], sc["surface"]
        field = (f"{f['gauge']} gauge, {f['time_derivative']} time derivative"
                 if p.has("q") else "no field")
        if s["kind"] == "periodic-rectangle":
            where = "1D reduction (y1-invariant)" if s["symmetry"] == "y1" else "2D"
        else:
            surf = p.surface
            where = (f"{s['kind']} (refinement {s['refinement']}, P{surf.geometry_degree} "
                     f"geometry, h = {surf.h:.3g}), motion {f['motion']}")
        return f"{field}, {where}"

    def _signal_now(self, signum):
        """From the signal handler (rank 0 writes; nothing collective): summary.json says
        stopped at once, in case the process is killed before the final writes."""
        if self.rank != 0 or self.folder is None:
            return
        status, stop = self.status, self.stop
        self.status, self.stop = "stopped", self._signal_stop(signum)
        try:
            self.summary_writer.write()
        finally:
            self.status, self.stop = status, stop

    def _signal_stop(self, signum) -> RunStopped:
        t = self.last_row["t"] if self.last_row else None
        name = signals.name(signum)
        if t is None or self.phase != "stepping":
            text = f"stopped by {name} during set-up, before the first step"
        else:
            text = (f"stopped by {name} at t={t:.6g}; every accepted step is in energy.csv "
                    "and the last good state is kept")
        stop = RunStopped("signal", text, t)
        stop.collective_safe = self.phase == "stepping"
        stop.signal = name
        stop.exit_code = signals.exit_code(signum)
        return stop

    # -- synchronisation of all ranks at step boundaries --------------------------------------
    def _sync(self):
        """One collective per step: a signal on any rank, or a failed write on rank 0, stops
        every rank here, together."""
        if self.log is not None and self.rank == 0:
            self.log.check()
        failed = self.rank == 0 and self.folder.failure is not None
        flags = np.array([signals.requested() or 0, int(failed)], dtype=np.int64)
        if self.comm.size > 1:
            self.comm.Allreduce(MPI.IN_PLACE, flags, op=MPI.MAX)
        sig, failed = int(flags[0]), int(flags[1])
        if sig:
            raise self._signal_stop(sig)
        if failed:
            msg = self.comm.bcast(self.folder.failure.describe() if self.rank == 0 else None,
                                  root=0)
            t = self.last_row["t"] if self.last_row else 0.0
            raise RunStopped("output-error", f"{msg} at t={t:.6g}", t)

    # -- the time loop ------------------------------------------------------------------------
    def _row(self, t, dt, E, law, prev, newton, rejected, omin):
        row = {"t": t, "dt": dt, "energy": E["energy"], "dissipation": law["dissipation"],
               "rate_predicted": law["rate_predicted"], "gauge_rate": law["gauge_rate"],
               "newton_iterations": newton, "rejected_steps": rejected, "orientation_min": omin}
        if "tangency_rate" in law:
            row["tangency_rate"] = law["tangency_rate"]
        row.update(self.problem.geometry_measures())
        if prev is not None and dt > 0:
            row["rate_measured"] = (E["energy"] - prev["energy"]) / dt
            row["rate_predicted_step"] = 0.5 * (law["rate_predicted"] + prev["rate_predicted"])
        for k, v in E.items():
            if k != "energy":
                row[f"E_{k}"] = v
        return row

    def _accept(self, row):
        self.log.add(row)
        self.last_row = row
        self.stepper.remember()

    def _loop(self):
        sc, p, st = self.scene, self.problem, self.stepper
        tm, outp = sc["time"], sc["output"]
        t_end, eps = tm["t_end"], self.eps
        snaps = sorted(set(float(x) for x in outp["times"]))
        ts = st.ts
        E = p.energies()
        law = p.energy_law()
        self.omin = p.orientation_min()[0]
        self._accept(self._row(0.0, 0.0, E, law, None, 0, 0, self.omin))
        for c in self.state_checks:
            if isinstance(c, checks.WellPosed):
                c.check(0.0, 0.0, 0.0, 0.0)
        if snaps and snaps[0] <= eps:
            self.snapshots.snapshot(0.0, E["energy"])
            snaps.pop(0)
        self.E0 = E["energy"]
        if tm["adaptive"] and law["rate_predicted"] < 0:
            # TSAdapt has no error estimate for the first step: start with a step over which
            # the energy changes by at most 1% (very fast initial transients, e.g. cells
            # compressed 10:1, would otherwise be stepped over blindly)
            dt0 = min(tm["dt"], max(tm["dt_min"], 1e-2 * abs(self.E0 / law["rate_predicted"])))
            ts.setTimeStep(dt0)
        t_loop = time.perf_counter()
        last_print = -1e9
        nsteps = 0
        prev_newton = prev_rej = 0
        nominal = tm["dt"]  # the prescribed step when adaptivity is off
        t = 0.0
        while t < t_end - eps:
            self._sync()
            dt_try = ts.getTimeStep() if tm["adaptive"] else nominal
            dt_try = min(dt_try, tm["dt_max"])
            target = snaps[0] if snaps else t_end
            remaining = target - t
            if dt_try >= remaining * (1 - 1e-9) or remaining < 1.05 * dt_try:
                dt_try = remaining          # land exactly on the snapshot / final time
            elif remaining < 2 * dt_try:
                dt_try = remaining / 2      # two equal steps rather than one tiny one
            ts.setTimeStep(dt_try)
            folded_before = st.tangled_iterates
            reason = st.step(t)
            if reason < 0:
                self._sync()   # a signal fails the step on purpose: stop for it, not "diverged"
                self.diagnosis.failed_step(reason, t, dt_try, st.tangled_iterates > folded_before)
            t_new = ts.getTime()
            dt = t_new - t
            for c in self.state_checks:
                c.check(t, t_new, dt, target)
            E_new = p.energies()
            if any(c.check(E_new["energy"], dt) == checks.RETRY for c in self.energy_checks):
                ts.rollBack()
                st.restore()
                self.energy_rejections += 1
                nominal = dt / 2
                ts.setTimeStep(dt / 2)
                continue
            c = st.counters()
            law = p.energy_law()
            row = self._row(t_new, dt, E_new, law, self.last_row,
                            c["newton_iterations"] - prev_newton,
                            c["rejected_steps"] - prev_rej, self.omin)
            prev_newton, prev_rej = c["newton_iterations"], c["rejected_steps"]
            self._accept(row)
            t = self.t = t_new
            nsteps += 1
            if nsteps == 1:
                self._unused_options()
            nominal = min(nominal * tm["growth"], tm["dt_max"])
            if snaps and t >= snaps[0] - eps:
                self.snapshots.snapshot(snaps.pop(0), E_new["energy"])
            now = time.perf_counter()
            if now - last_print >= outp["progress"] or t >= t_end - eps:
                last_print = now
                self.echo(f"  t={t:<10.5g} dt={dt:<9.3g} E={E_new['energy']:<12.6g} "
                          f"dE/dt={row['rate_measured']:<11.4g} pred={law['rate_predicted']:<11.4g}"
                          f" steps={nsteps} newton={c['newton_iterations']} "
                          f"wall={now - t_loop:.1f}s")
        self.wall["time_stepping"] = time.perf_counter() - t_loop
        self._sync()
        law = self.energy_law_check()
        if law["energy_balance_error"] > 0.05:
            msg = (f"the energy law holds only to {100 * law['energy_balance_error']:.0f}% over "
                   "the run (E(end) - E(0) against the integrated predicted rate): the steps are "
                   "too large for the dynamics; the result is not accurate in time (use "
                   "time.adaptive = true or smaller steps)")
            self._warn(msg)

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

    def energy_law_check(self) -> dict:
        """How well the run satisfies its energy law (eq:dissipation):
        worst_rate_mismatch = max_n |rate_measured - rate_predicted_step| / max |rate|, and
        energy_balance_error = |E_end - E_0 - sum_n tau_n rate_predicted_step| / E_ref with
        E_ref = max(|E_0|, |E_end|, |E_end - E_0|) (energies with Landau terms are negative and
        may pass through 0, where |E_0| alone would be no scale)."""
        rows = self.log.rows if self.log else []
        if len(rows) < 2:
            return {"worst_rate_mismatch": 0.0, "energy_balance_error": 0.0}
        scale = max(abs(r["rate_predicted"]) for r in rows) or 1.0
        worst = max(abs(r["rate_measured"] - r["rate_predicted_step"]) for r in rows[1:])
        pred = sum(r["dt"] * r["rate_predicted_step"] for r in rows[1:])
        E0, E1 = rows[0]["energy"], rows[-1]["energy"]
        E_ref = max(abs(E0), abs(E1), abs(E1 - E0))
        return {"worst_rate_mismatch": worst / scale,
                "energy_balance_error": abs(E1 - E0 - pred) / E_ref if E_ref else 0.0}

    # -- the final writes ---------------------------------------------------------------------
    def _finish(self):
        """Collective part first (last state, ranges, counters), then rank 0 writes: the last
        good state, the plots, summary.json. A further signal skips the optional writes."""
        t1 = time.perf_counter()
        if self.stepper is not None:
            self.stepper.release_options()
        if self.log is not None and self.rank == 0:
            self.log.check()
            self.log.close()
        folder = self.folder
        lost = self.rank == 0 and folder.failure is not None and folder.failure.lost
        if lost and folder.recreate():
            # the folder disappeared during the run: write what was computed again
            folder.write_text("energy.csv", self.log.text() if self.log else "")
            self.snapshots.pvd.clear()   # the snapshot files went with the folder
        last = None
        if self.phase == "stepping" and self.stop is not None and self.last_row is not None:
            self.stepper.restore()
            # the last state is already on disk if it was the last snapshot (written: rank 0
            # knows; every rank must take the same decision, since gathering is collective)
            states = self.snapshots.states
            done = bool(states) and abs(states[-1]["t"] - self.last_row["t"]) < 1e-14 and \
                states[-1].get("written", True)
            done = self.comm.bcast(done, root=0)
            if not done:
                last = self.snapshots.gather(self.last_row["t"], self.last_row["energy"])
        if self.phase != "broken" and getattr(self, "problem", None) is not None:
            self.summary_writer.collect()
        if self.stop is not None and self.stop.kind == "output-error":
            self.stop = self._output_stop(lost)
        if self.rank == 0:
            try:
                with signals.optional():
                    self.snapshots.write(last, tag="last")
            except signals.SkipOutput:
                folder.skipped.append("surface_last.vtu")
            # the complete summary before the pictures (which take longest): a run killed
            # now (mpirun sends SIGKILL ~1 s after SIGTERM) still has it
            self.summary_writer.write()
            try:
                writers.Plots(self).write(self.snapshots)
            except signals.SkipOutput:
                folder.skipped += ["energy.png", "field.png"]
        self.wall["output_plots"] = time.perf_counter() - t1
        self.wall["total"] = time.perf_counter() - self.wall["start"]
        self.summary = self.summary_writer.write()

    def _output_stop(self, lost: bool) -> RunStopped:
        """The one line for a run stopped by its output: what failed, what was kept."""
        n = len(self.log.rows) if self.log else 0
        msg = str(self.stop)
        if self.rank == 0:
            skipped = sorted(set(self.folder.skipped) - {"energy.csv"})
            on_disk = self.log.written if self.log else 0
            if lost:
                msg += (f"; energy.csv was written again with what had been computed "
                        f"({n} rows), with the last state and summary.json")
            elif on_disk == n:
                msg += f"; kept: energy.csv with every accepted step ({n} row{'s' * (n != 1)})"
            else:
                msg += f"; kept: energy.csv with {on_disk} of the {n} rows"
            if skipped:
                msg += f"; not written: {', '.join(skipped)}"
            msg += ("; keep the output folder to one run while it writes into it" if lost else
                    "; make room on the disk and run again")
        return RunStopped("output-error", self.comm.bcast(msg, root=0), self.stop.t)
