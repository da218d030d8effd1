"""The time loop of a run: take a TS step (run.solvers.stepper), measure the new state and run
the per-step checks (run.driver.checks), log the accepted step (energy.csv) and write the
snapshots, landing exactly on their times."""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

from run.driver import checks as checks_mod
from run.driver.checks import RETRY, Step
from run.driver.steady import SteadyWatch
from run.driver.stagnation import Stagnation

BASE_COLUMNS = ["t", "dt", "energy", "dissipation", "rate_predicted", "rate_measured",
                "rate_predicted_step", "gauge_rate"]
TAIL_COLUMNS = ["newton_iterations", "rejected_steps", "orientation_min"]


def columns(problem) -> list[str]:
    """energy.csv's columns for a problem: the energy law, one E_<term> per energy term and
    constraint, the step's counters, and what the problem measures besides."""
    return (BASE_COLUMNS + [f"E_{t.name}" for t in problem.energy]
            + [f"E_{c.name}" for c in problem.constraints] + TAIL_COLUMNS
            + (["tangency_rate"] if problem.has_tangency_rate else [])
            + (["observer_rate"] if problem.has_observer_rate else [])
            + list(problem.geometry_measures()))


def landing_step(dt_try: float, remaining: float) -> float:
    """The step to take with ``remaining`` time to the next snapshot or the end: land on it
    exactly, and split the last stretch into two equal steps rather than leave a tiny one."""
    if dt_try >= remaining * (1 - 1e-9) or remaining < 1.05 * dt_try:
        return remaining
    if remaining < 2 * dt_try:
        return remaining / 2
    return dt_try


@dataclass
class LoopState:
    """The time loop's own state at a step boundary (what a checkpoint holds of it): t, the
    prescribed step (``nominal``, without adaptivity), the steps taken, the stepper's
    counters at the last row, the snapshot times still to come, E0, the steps undone by
    the energy control, limits.max_steps's count and the stagnation and steady-state
    watchers' state."""

    t: float = 0.0
    nominal: float = 0.0
    nsteps: int = 0
    prev_newton: int = 0
    prev_rej: int = 0
    snaps: list = field(default_factory=list)
    E0: float | None = None
    energy_rejections: int = 0
    max_steps_count: int = 0
    #: the watchers' own state: run.driver.stagnation.Stagnation's and run.driver.steady's
    stagnation: dict | None = None
    steady_watch: dict | None = None

    def header(self) -> dict:
        return asdict(self)


class TimeLoop:
    """Steps one problem from t = 0 to time.t_end.

    ``scene``: the run's Scene (its [time] and [output] settings), ``problem``, ``stepper``,
    ``log`` (EnergyLog), ``snapshots`` (run.output.snapshots) and ``diagnosis`` are the run's;
    ``sync()`` is called at every step boundary (it raises to stop every rank together),
    ``echo`` prints progress, ``warn`` records a warning. ``t``, ``E0``,
    ``energy_rejections`` and ``elapsed`` (the wall time of the stepping, once it is done)
    tell how far it got; ``steady`` is the SteadyState (run.driver.steady) at which a run
    with time.steady_tol > 0 ended before t_end, else None."""

    def __init__(self, scene, problem, stepper, log, snapshots, diagnosis, sync, echo, warn):
        self.scene, self.problem, self.stepper = scene, problem, stepper
        self.log, self.snapshots, self.diagnosis = log, snapshots, diagnosis
        self.sync, self.echo, self.warn = sync, echo, warn
        self.eps = 1e-12 * scene.time.t_end
        self.state_checks = checks_mod.state_checks(scene, problem, diagnosis, self.eps)
        if scene.time.adaptive:     # (fixed steps are the user's schedule)
            self.state_checks.append(Stagnation(scene.time, scene.error_control,
                                                scene.limits.max_steps_ahead))
        self.energy_checks = checks_mod.energy_checks(scene, stepper.matrix_free)
        self.t = 0.0
        self.E0 = None
        self.energy_rejections = 0
        self.elapsed: float | None = None
        self.steady = None
        self._steady_watch = SteadyWatch(scene.time.steady_tol) \
            if scene.time.steady_tol > 0 else None

    def _row(self, t, dt, E, law, prev, newton, rejected, omin):
        row = {"t": t, "dt": dt, "energy": E["energy"], "dissipation": law["dissipation"],
               "rate_predicted": law["rate_predicted"], "gauge_rate": law["gauge_rate"],
               "newton_iterations": newton, "rejected_steps": rejected, "orientation_min": omin}
        for k in ("tangency_rate", "observer_rate"):
            if k in law:
                row[k] = law[k]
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
        self.stepper.remember()

    def _start(self, snaps: list) -> dict:
        """The initial row, the checks that look at the initial state, the t = 0 snapshot,
        the first step."""
        p, tm = self.problem, self.scene.time
        E = p.energies()
        law = p.energy_law()
        start = Step.measured(p, 0.0, 0.0, 0.0)
        self._accept(self._row(0.0, 0.0, E, law, None, 0, 0, start.orientation[0]))
        for c in self.state_checks:
            if c.at_start:
                stop = c.check(start)
                if stop is not None:
                    raise stop
        if snaps and snaps[0] <= self.eps:
            self.snapshots.snapshot(0.0, E["energy"])
            snaps.pop(0)
        self.E0 = E["energy"]
        if tm.adaptive and law["rate_predicted"] < 0:
            # TSAdapt has no error estimate for implicit Euler's first step: start with a step
            # over which the energy changes by at most 1% (very fast initial transients, e.g.
            # cells compressed 10:1, would otherwise be stepped over blindly), and by at most
            # 10 rtol: the first step's error in E is ~ (its energy change)^2 E E''/(2 E'^2),
            # and E E''/E'^2 is large where a fast transient relaxes from t = 0 (~ 70 for the
            # faceted ellipsoid's Willmore flow); the steps after it are estimated and grow
            change = min(1e-2, 10 * tm.rtol)
            dt0 = min(tm.dt, max(tm.dt_min, change * abs(self.E0 / law["rate_predicted"])))
            self.stepper.ts.setTimeStep(dt0)
        return law

    def _check_step(self, t, target):
        """The state checks of the step just taken (raises the first stop)."""
        step = Step.measured(self.problem, t, self.stepper.ts.getTime(), target)
        for c in self.state_checks:
            stop = c.check(step)
            if stop is not None:
                raise stop
        return step

    def _energy_verdict(self, E_new, dt, t):
        prev = self.log.last["energy"]
        for c in self.energy_checks:
            verdict = c.check(E_new, prev, self.E0, dt, t)
            if verdict is not None:
                return verdict
        return None

    def run(self, resume: dict | None = None, checkpoint=None):
        """Step to t_end (raises the RunStopped of a check, a signal or a failed write).
        ``resume``: a LoopState's header to continue from (a restart); ``checkpoint()``
        writes a checkpoint at the boundary marked last (called when one is due)."""
        sc, p, st = self.scene, self.problem, self.stepper
        tm, outp = sc.time, sc.output
        t_end, eps = tm.t_end, self.eps
        ts = st.ts
        self._maxsteps = next((c for c in self.state_checks
                               if isinstance(c, checks_mod.MaxSteps)), None)
        self._stagnation = next((c for c in self.state_checks if isinstance(c, Stagnation)),
                                None)
        if resume is None:
            snaps = sorted(set(float(x) for x in outp.times))
            self._start(snaps)
            ls = LoopState(nominal=tm.dt, snaps=snaps, E0=self.E0)  # nominal: the
            # prescribed step when adaptivity is off
        else:
            ls = LoopState(**resume)
            self.E0, self.energy_rejections, self.t = ls.E0, ls.energy_rejections, ls.t
            self._resume_watchers(ls)
        self.state = ls
        st.mark()
        t_loop = time.perf_counter()
        last_print = -1e9
        snaps = ls.snaps
        while ls.t < t_end - eps:
            t = ls.t
            if self.sync() and checkpoint is not None:
                checkpoint()
            dt_try = ts.getTimeStep() if tm.adaptive else ls.nominal
            dt_try = min(dt_try, tm.dt_max)
            target = snaps[0] if snaps else t_end
            dt_try = landing_step(dt_try, target - t)
            ts.setTimeStep(dt_try)
            folded_before = st.tangled_iterates
            reason = st.step(t)
            if reason < 0:
                self.sync()   # a signal fails the step on purpose: stop for it, not "diverged"
                raise self.diagnosis.failed_step(reason, t, ts.getTimeStep(),
                                                 st.tangled_iterates > folded_before)
            step = self._check_step(t, target)
            dt = step.dt
            E_new = p.energies()
            verdict = self._energy_verdict(E_new["energy"], dt, t)
            if verdict == RETRY:
                ts.rollBack()
                st.restore()
                self.energy_rejections += 1
                ls.energy_rejections = self.energy_rejections
                ls.nominal = dt / 2
                ts.setTimeStep(dt / 2)
                self._keep(ls)
                st.mark()
                continue
            if verdict is not None:
                raise verdict
            c = st.counters()
            law = p.energy_law()
            row = self._row(step.t_new, dt, E_new, law, self.log.last,
                            c["newton_iterations"] - ls.prev_newton,
                            c["rejected_steps"] - ls.prev_rej, step.orientation[0])
            ls.prev_newton, ls.prev_rej = c["newton_iterations"], c["rejected_steps"]
            self._accept(row)
            t = ls.t = self.t = step.t_new
            ls.nsteps += 1
            if ls.nsteps == 1:
                self._unused_options()
            ls.nominal = min(ls.nominal * tm.growth, tm.dt_max)
            steady = self._steady_watch.see(row, self.E0) if self._steady_watch else None
            if snaps and t >= snaps[0] - eps:
                self.snapshots.snapshot(snaps.pop(0), E_new["energy"])
            elif steady is not None:
                self.snapshots.snapshot(t, E_new["energy"])   # (the final state, as at t_end)
            self._keep(ls)
            st.mark()
            clock = getattr(self.sync, "clock", None)
            if clock is not None:
                clock.steps += 1
            now = time.perf_counter()
            if now - last_print >= outp.progress or t >= t_end - eps or steady is not None:
                last_print = now
                self.echo(f"  t={t:<10.5g} dt={dt:<9.3g} E={E_new['energy']:<12.6g} "
                          f"dE/dt={row['rate_measured']:<11.4g} pred={law['rate_predicted']:<11.4g}"
                          f" steps={ls.nsteps} newton={c['newton_iterations']} "
                          f"wall={now - t_loop:.1f}s")
            if steady is not None:
                self.steady = steady      # (the entry point's last line says it)
                break
        self.elapsed = time.perf_counter() - t_loop
        self.sync()
        law = self.log.energy_law()
        if law["energy_balance_error"] > 0.05:
            self.warn(f"the energy law holds only to {100 * law['energy_balance_error']:.0f}% "
                      "over the run (E(end) - E(0) against the integrated predicted rate): the "
                      "steps are too large for the dynamics; the result is not accurate in "
                      "time (use time.adaptive = true or smaller steps)")

    def _keep(self, ls: LoopState):
        """The watchers' state into ``ls`` at a step boundary (a checkpoint written at the
        next one holds it, so that a restart stops where the uninterrupted run would)."""
        if self._maxsteps is not None:
            ls.max_steps_count = self._maxsteps.n
        if self._stagnation is not None:
            ls.stagnation = self._stagnation.state()
        if self._steady_watch is not None:
            ls.steady_watch = self._steady_watch.state()

    def _resume_watchers(self, ls: LoopState):
        if self._maxsteps is not None:
            self._maxsteps.n = ls.max_steps_count
        if self._stagnation is not None and ls.stagnation is not None:
            self._stagnation.restore(ls.stagnation)
        if self._steady_watch is not None and ls.steady_watch is not None:
            self._steady_watch.restore(ls.steady_watch)

    def _unused_options(self):
        """PETSc options under the prefix that nothing read (typos): said, not ignored."""
        unused = self.stepper.unused_options()
        if unused:
            self.warn(f"PETSc options not used by any solver: {', '.join(unused)} (a typo, or "
                      "an option of a solver type that is not in use; -gf_ts_view shows the "
                      "solver)")
