"""Per-step checks of the time loop, as small objects (a new check is a new object, not a new
branch in run.evolve).

After every TS step the loop calls, in order, the *state checks* (``check(t, t_new, dt,
target)``; they raise RunStopped) and, once the energy of the new state is known, the
*energy checks* (``check(E_new, dt)``; they raise RunStopped or return ``RETRY`` to undo the
step and try again with half of it). ``diagnose`` explains a step that could not be taken.
"""
from __future__ import annotations

import math

from run.process.errors import RunStopped

RETRY = "retry"


class StepSize:
    """The step fell below time.dt_min before reaching the target time."""

    def __init__(self, run):
        self.run = run

    def check(self, t, t_new, dt, target):
        tm = self.run.scene.time
        if dt < tm.dt_min and t_new < target - self.run.eps:
            unstable = self.run.diagnosis.unstable(t_new, f"the step size fell to {dt:.3g}")
            if unstable is not None:
                raise unstable
            raise RunStopped("dt-underflow",
                             f"the step size fell to {dt:.3g} < time.dt_min = "
                             f"{tm.dt_min:g} at t={t_new:.6g}: the solution is "
                             "approaching a singularity (or time.dt_min is too large)", t_new)


class StateIsSound:
    """The accepted state is finite and not (nearly) folded (output.tangle_tol)."""

    def __init__(self, run):
        self.run = run

    def check(self, t, t_new, dt, target):
        try:
            # the smallest oriented area ratio goes into the step's row (orientation_min)
            self.run.omin = self.run.problem.check_state(t_new,
                                                         self.run.scene.output.tangle_tol)
        except RunStopped as stop:
            unstable = self.run.diagnosis.unstable(t_new, f"the surface folded ({stop})") \
                if stop.kind == "tangled" else None
            raise (unstable or stop) from None


class MeshQuality:
    """A moving closed surface whose total-Lagrangian mesh degenerates (output.min_angle):
    stop with the time, the place and the angle rather than go on with meaningless
    cells (the geometry and curvature of a sliver are not resolved)."""

    def __init__(self, run):
        self.run = run
        self.tol = run.scene.output.min_angle

    def check(self, t, t_new, dt, target):
        angle, at = self.run.problem.min_angle(where=True)
        if angle < self.tol:
            place = ", ".join(f"{v:.3g}" for v in at)
            raise RunStopped(
                "degenerate-mesh",
                f"the Lagrangian mesh degenerates at t={t_new:.6g}: its smallest angle fell to "
                f"{angle:.3g} degrees (< output.min_angle = {self.tol:g}) near the reference "
                f"point (x, y, z)=({place}); the material parameterization is dragged "
                "tangentially (no ALE remeshing yet): use smoother initial data, "
                "flow.motion = \"normal\", or lower output.min_angle to go on", t_new)


class WellPosed:
    """An inconsistent pair whose principal symbol is ill-posed at the state (run/stability)."""

    def __init__(self, run):
        from run.driver.stability import SymbolCheck
        self.run = run
        self.symbol = SymbolCheck(run.problem)

    def check(self, t, t_new, dt, target):
        w, where = self.symbol.worst()
        if w < -1e-8:
            f = self.run.scene.flow
            raise RunStopped(
                "ill-posed",
                f"flow.gauge = {f.gauge} with flow.time_derivative = {f.time_derivative} "
                f"is ill-posed at t={t_new:.6g}: the linearized flow grows short waves like "
                f"exp(lambda K k^4 c t) with c = {-w:.3g} |q|^2 > 0 near (y1, y2) = "
                f"({where[0]:.3g}, {where[1]:.3g}) ({self._why()}, "
                "run/stability.py), so the finer the mesh the sooner it blows up and no result "
                "could be trusted; use a consistent pair, or set flow.check_well_posed = false "
                "to watch the blow-up", t_new)


    def _why(self):
        k = self.run.problem.kind
        if k.order == 1:
            return "c = (q.n)^2 for a wave along n"
        if k.name == "qtensor":
            return ("on Q-tensors the upper-upper and lower-lower transports differ by the "
                    "area dilation, +-(div V) q, and their product feeds -|q|^2 back")
        return "the transport of the time derivative against the gauge's"


class MaxSteps:
    """limits.max_steps accepted steps."""

    def __init__(self, run):
        self.run = run
        self.n = 0

    def check(self, t, t_new, dt, target):
        self.n += 1
        limit = self.run.scene.limits.max_steps
        if self.n > limit:
            raise RunStopped("max-steps", f"{limit} steps were taken by t={t:.6g} "
                             f"(limits.max_steps = {limit}); raise limits.max_steps or "
                             "time.dt_max if the run really needs more", t)


class EnergyDecreases:
    """time.energy_control: a consistent pair dissipates, so a step that raises E is too long:
    undo it and retry with half the step (as TS itself does for a failed Newton solve)."""

    def __init__(self, run):
        self.run = run
        # what counts as a rise: above the noise of the nonlinear solve. Newton on the
        # assembled Jacobian converges to round-off (1e-12 of E is noise); the matrix-free
        # operator (finite differences, Eisenstat-Walker) leaves ~1e-10 (a vesicle near its
        # equilibrium with stiff penalties "rose" by 1e-11 and was halved down to dt_min)
        self.noise = 1e-10 if run.stepper.matrix_free else 1e-12

    def check(self, E_new, dt):
        r = self.run
        E_prev = r.last_row["energy"]
        rise = E_new - E_prev
        # (relative to the larger of |E_prev|, |E0|: energies with Landau terms pass through
        # zero, where |E_prev| alone would make solver noise a rise)
        scale = max(abs(E_prev), abs(r.E0))
        if not (rise > self.noise * scale and rise > 1e-14 * abs(r.E0)):
            return None
        if dt / 2 < r.scene.time.dt_min:
            raise RunStopped("dt-underflow", f"the energy of this consistent pair rises "
                             f"at t={r.t:.6g} even with steps of {dt / 2:.3g} < "
                             f"time.dt_min: the discrete flow is not dissipative here", r.t)
        return RETRY


class FiniteEnergy:
    def __init__(self, run):
        self.run = run

    def check(self, E_new, dt):
        if not math.isfinite(E_new):
            t = self.run.stepper.ts.getTime()
            raise RunStopped("nan", f"the energy is not finite at t={t:.6g}", t)
        return None


def state_checks(run) -> list:
    """The state checks a scene calls for (the symbol only for inconsistent pairs)."""
    sc = run.scene
    checks = [StepSize(run), StateIsSound(run), MaxSteps(run)]
    if run.problem.geo.codim == 1 and run.problem.has("u") and sc.output.min_angle > 0:
        checks.append(MeshQuality(run))
    # the principal-symbol check is derived for the flat in-plane flow (run/stability.py)
    if sc.flow.check_well_posed and not sc.consistent and \
            run.problem.has("q") and run.problem.geo.codim == 0 and run.problem.has("u"):
        checks.append(WellPosed(run))
    return checks


def energy_checks(run) -> list:
    checks = []
    if run.scene.time.energy_control and run.scene.consistent:
        checks.append(EnergyDecreases(run))
    return checks + [FiniteEnergy(run)]


class Diagnosis:
    """Why a run got stuck: an inconsistent pair whose energy rose (unstable), a folding
    parameterization (tangled), or a solver that fails (diverged)."""

    def __init__(self, run):
        self.run = run

    def energy_rise(self):
        """(t0, E0, E1) if the energy rose over the recent accepted steps, else None."""
        rows = self.run.log.rows if self.run.log else []
        if len(rows) < 3:
            return None
        k = len(rows) - 1
        while k > 0 and rows[k]["energy"] > rows[k - 1]["energy"]:
            k -= 1
        if k == len(rows) - 1 or rows[-1]["energy"] < 1.05 * rows[k]["energy"]:
            return None
        return rows[k]["t"], rows[k]["energy"], rows[-1]["energy"]

    def unstable(self, t, what):
        """For an inconsistent pair whose energy rose before the run got stuck."""
        f = self.run.scene.flow
        rise = self.energy_rise()
        if self.run.scene.consistent or rise is None:
            return None
        last = self.run.last_row
        return RunStopped(
            "unstable",
            f"{what} at t={t:.6g} after the energy rose from {rise[1]:.4g} (t={rise[0]:.4g}) "
            f"to {rise[2]:.4g}: for this inconsistent pair ({f.gauge} gauge, "
            f"{f.time_derivative} time derivative) the extra term <dE/dq, (Phi - Psi) q> = "
            f"{last['gauge_rate']:.3g} outweighs the dissipation {last['dissipation']:.3g}; the "
            "flow is unstable from this state (ill-posed if it happens earlier on finer meshes: "
            "docs/hard_cases.md)", t)

    def failed_step(self, reason, t, dt, folded):
        """Raise the reason why no step could be taken after t."""
        unstable = self.unstable(t, "no step converged")
        if unstable is not None:
            raise unstable
        r = self.run
        tried = r.stepper.ts.getTimeStep()
        omin = r.last_row["orientation_min"] if r.last_row else 1.0
        if folded or omin < 1e-2:
            raise RunStopped(
                "tangled",
                f"the surface parameterization folds after t={t:.6g}: det(dX/dY) = {omin:.3g} "
                f"and no step (dt down to ~{tried:.3g}) converges "
                "without folding, i.e. the total-Lagrangian mesh tangles (material folding of "
                "this gauge/time-derivative model, see README)", t)
        raise RunStopped(
            "diverged",
            f"the nonlinear solve failed repeatedly at t={t:.6g} (PETSc TS reason {reason}, "
            f"last step tried {tried:.3g}); try a smaller time.dt, "
            "-gf_snes_linesearch_type bt, or -gf_snes_monitor to see the iterations", t)
