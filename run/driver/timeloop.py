"""The time loop of a run (mixed into run.evolve.Run): take a TS step (run.stepper), run the
per-step checks (run.checks), log the accepted step (energy.csv) and write snapshots; and the
energy law of the whole run (eq:dissipation) that summary.json reports."""
from __future__ import annotations

import time

from run.driver import checks


def landing_step(dt_try: float, remaining: float) -> float:
    """The step to take with ``remaining`` time to the next snapshot or the end: land on it
    exactly, and split the last stretch into two equal steps rather than leave a tiny one."""
    if dt_try >= remaining * (1 - 1e-9) or remaining < 1.05 * dt_try:
        return remaining
    if remaining < 2 * dt_try:
        return remaining / 2
    return dt_try


class TimeLoop:
    """Needs of the host (Run): scene, problem, stepper, log, snapshots, state_checks,
    energy_checks, diagnosis, echo, wall, _sync, _warn, _unused_options."""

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
        tm, outp = sc.time, sc.output
        t_end, eps = tm.t_end, self.eps
        snaps = sorted(set(float(x) for x in outp.times))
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
        if tm.adaptive and law["rate_predicted"] < 0:
            # TSAdapt has no error estimate for the first step: start with a step over which
            # the energy changes by at most 1% (very fast initial transients, e.g. cells
            # compressed 10:1, would otherwise be stepped over blindly)
            dt0 = min(tm.dt, max(tm.dt_min, 1e-2 * abs(self.E0 / law["rate_predicted"])))
            ts.setTimeStep(dt0)
        t_loop = time.perf_counter()
        last_print = -1e9
        nsteps = 0
        prev_newton = prev_rej = 0
        nominal = tm.dt  # the prescribed step when adaptivity is off
        t = 0.0
        while t < t_end - eps:
            self._sync()
            dt_try = ts.getTimeStep() if tm.adaptive else nominal
            dt_try = min(dt_try, tm.dt_max)
            target = snaps[0] if snaps else t_end
            dt_try = landing_step(dt_try, target - t)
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
            nominal = min(nominal * tm.growth, tm.dt_max)
            if snaps and t >= snaps[0] - eps:
                self.snapshots.snapshot(snaps.pop(0), E_new["energy"])
            now = time.perf_counter()
            if now - last_print >= outp.progress or t >= t_end - eps:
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
