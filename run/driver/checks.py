"""Per-step checks of the time loop, as small objects (a new check is a new object, not a new
branch in the loop). A check receives what it checks and returns a verdict; it changes
nothing of the run.

After every TS step the loop measures the new state once (``Step``) and asks the *state
checks* (``check(step)`` -> a RunStopped to stop with, or None); once the energy of the new
state is known, the *energy checks* (``check(E_new, E_prev, E0, dt, t)`` -> RETRY to undo the
step and try again with half of it, a RunStopped, or None). ``Diagnosis`` explains a run that
got stuck (a step that could not be taken, a step size that collapsed).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from run.process.errors import InputError, RunStopped

RETRY = "retry"


@dataclass(frozen=True)
class Step:
    """An accepted step as the state checks see it: from t to t_new (dt), heading for
    ``target`` (the next snapshot or t_end), with the new state's facts measured once."""

    t: float
    t_new: float
    dt: float
    target: float
    finite: bool           # no NaN/inf in the state
    orientation: tuple     # (smallest oriented area ratio det(dX/dY), where)

    @classmethod
    def measured(cls, problem, t: float, t_new: float, target: float) -> "Step":
        """Collective: the facts of the problem's current state."""
        finite = problem.finite()
        orientation = problem.orientation_min() if finite else (float("nan"), ())
        return cls(t, t_new, t_new - t, target, finite, orientation)


class Diagnosis:
    """Why a run got stuck: an inconsistent pair whose energy rose (unstable), a folding
    parameterization (tangled), or a solver that fails (diverged). ``flow``: the scene's
    [flow] section, ``consistent``: the pair is consistent, ``rows``: energy.csv's rows so
    far (the run's EnergyLog.rows, read, not kept)."""

    def __init__(self, flow, consistent: bool, rows: list):
        self.flow, self.consistent, self.rows = flow, consistent, rows

    def energy_rise(self):
        """(t0, E0, E1) if the energy rose over the recent accepted steps, else None."""
        rows = self.rows
        if len(rows) < 3:
            return None
        k = len(rows) - 1
        while k > 0 and rows[k]["energy"] > rows[k - 1]["energy"]:
            k -= 1
        if k == len(rows) - 1 or rows[-1]["energy"] < 1.05 * rows[k]["energy"]:
            return None
        return rows[k]["t"], rows[k]["energy"], rows[-1]["energy"]

    def unstable(self, t, what) -> RunStopped | None:
        """For an inconsistent pair whose energy rose before the run got stuck."""
        rise = self.energy_rise()
        if self.consistent or rise is None:
            return None
        f, last = self.flow, self.rows[-1]
        return RunStopped(
            "unstable",
            f"{what} at t={t:.6g} after the energy rose from {rise[1]:.4g} (t={rise[0]:.4g}) "
            f"to {rise[2]:.4g}: for this inconsistent pair ({f.gauge} gauge, "
            f"{f.time_derivative} time derivative) the extra term <dE/dq, (Phi - Psi) q> = "
            f"{last['gauge_rate']:.3g} outweighs the dissipation {last['dissipation']:.3g}; the "
            "flow is unstable from this state (ill-posed if it happens earlier on finer meshes: "
            "docs/hard_cases.md)", t)

    def failed_step(self, reason, t, tried, folded) -> RunStopped:
        """Why no step could be taken after t (TS reason ``reason``, the last step tried
        ``tried``, ``folded``: a Newton iterate folded the surface)."""
        unstable = self.unstable(t, "no step converged")
        if unstable is not None:
            return unstable
        omin = self.rows[-1]["orientation_min"] if self.rows else 1.0
        if folded or omin < 1e-2:
            return RunStopped(
                "tangled",
                f"the surface parameterization folds after t={t:.6g}: det(dX/dY) = {omin:.3g} "
                f"and no step (dt down to ~{tried:.3g}) converges "
                "without folding, i.e. the total-Lagrangian mesh tangles (material folding of "
                "this gauge/time-derivative model, see README)", t)
        return RunStopped(
            "diverged",
            f"the nonlinear solve failed repeatedly at t={t:.6g} (PETSc TS reason {reason}, "
            f"last step tried {tried:.3g}); try a smaller time.dt, "
            "-gf_snes_linesearch_type bt, or -gf_snes_monitor to see the iterations", t)


# -- state checks ------------------------------------------------------------------------------
class StateCheck:
    """``at_start``: also asked about the initial state (a Step of length 0 at t = 0)."""

    at_start = False

    def check(self, step: Step) -> RunStopped | None:  # pragma: no cover - interface
        raise NotImplementedError


class StepSize(StateCheck):
    """The step fell below time.dt_min before reaching the target time."""

    def __init__(self, dt_min: float, eps: float, diagnosis: Diagnosis):
        self.dt_min, self.eps, self.diagnosis = dt_min, eps, diagnosis

    def check(self, step):
        if step.dt < self.dt_min and step.t_new < step.target - self.eps:
            return self.diagnosis.unstable(step.t_new, f"the step size fell to {step.dt:.3g}") \
                or RunStopped("dt-underflow",
                              f"the step size fell to {step.dt:.3g} < time.dt_min = "
                              f"{self.dt_min:g} at t={step.t_new:.6g}: the solution is "
                              "approaching a singularity (or time.dt_min is too large)",
                              step.t_new)
        return None


class StateIsSound(StateCheck):
    """The accepted state is finite and not (nearly) folded (output.tangle_tol); ``field``:
    the problem has a field (a folding field model, not a shrinking geometric flow)."""

    def __init__(self, tangle_tol: float, field: bool, diagnosis: Diagnosis):
        self.tol, self.field, self.diagnosis = tangle_tol, field, diagnosis

    def check(self, step):
        t = step.t_new
        if not step.finite:
            return RunStopped("nan", f"the state contains NaN/inf at t={t:.6g}; the last "
                              "finite state is kept in the output", t)
        omin, where = step.orientation
        if omin > self.tol:
            return None
        at = ", ".join(f"{w:.3g}" for w in where)
        coords = "(y1, y2)" if len(where) == 2 else "(x, y, z)"
        if self.field:
            why = ("the total-Lagrangian mesh tangles here (physical material folding of "
                   "this gauge/time-derivative model, see README)")
        else:
            # a geometric flow that shrinks the surface (MCF near extinction) or compresses
            # its parameterization
            why = (f"the surface has shrunk or its cells are compressed {1 / omin:.0f}:1 "
                   "here (a geometric flow near extinction, or tangential compression "
                   "of the mesh); lower output.tangle_tol to go further")
        stop = RunStopped(
            "tangled",
            f"the surface parameterization {'folds' if self.field else 'degenerates'}"
            f" at t={t:.6g}: the oriented area ratio det(dX/dY) reached {omin:.3g} <= "
            f"{self.tol:g} near {coords}=({at}); " + why, t)
        return self.diagnosis.unstable(t, f"the surface folded ({stop})") or stop


class MaxSteps(StateCheck):
    """limits.max_steps accepted steps."""

    def __init__(self, limit: int):
        self.limit = limit
        self.n = 0

    def check(self, step):
        self.n += 1
        if self.n > self.limit:
            return RunStopped("max-steps", f"{self.limit} steps were taken by t={step.t:.6g} "
                              f"(limits.max_steps = {self.limit}); raise limits.max_steps or "
                              "time.dt_max if the run really needs more", step.t)
        return None


class MeshQuality(StateCheck):
    """A moving closed surface whose total-Lagrangian mesh degenerates (output.min_angle):
    stop with the time, the place and the angle rather than go on with meaningless cells
    (the geometry and curvature of a sliver are not resolved). Asked at t = 0 too: a mesh
    (with surface.displacement) that is already degenerate there is bad input, not something
    the flow did."""

    at_start = True

    def __init__(self, problem, min_angle: float):
        self.problem, self.tol = problem, min_angle

    def check(self, step):
        angle, at = self.problem.min_angle(where=True)
        if angle >= self.tol:
            return None
        place = ", ".join(f"{v:.3g}" for v in at)
        if step.t_new == 0.0 and step.dt == 0.0:
            raise InputError(
                f"the mesh is already degenerate at t = 0, before any step: its smallest "
                f"angle is {angle:.3g} degrees (< output.min_angle = {self.tol:g}) near the "
                f"reference point (x, y, z)=({place}); a moving surface stops there at once: "
                "use a mesh with better shaped triangles (or a milder surface.displacement), "
                "or lower output.min_angle")
        return RunStopped(
            "degenerate-mesh",
            f"the Lagrangian mesh degenerates at t={step.t_new:.6g}: its smallest angle fell "
            f"to {angle:.3g} degrees (< output.min_angle = {self.tol:g}) near the reference "
            f"point (x, y, z)=({place}); the material parameterization is dragged "
            "tangentially (no ALE remeshing yet): use smoother initial data, "
            "flow.motion = \"normal\", or lower output.min_angle to go on", step.t_new)


class WellPosed(StateCheck):
    """An inconsistent pair whose principal symbol is ill-posed at the state
    (run.driver.stability: on the flat rectangle and, in the tangent plane, on closed
    surfaces), checked from the initial state on."""

    at_start = True

    def __init__(self, problem, flow):
        from run.driver.stability import SymbolCheck
        self.symbol = SymbolCheck(problem)
        self.flow = flow
        self.reason = problem.kind.ill_posed_reason

    def check(self, step):
        w, where = self.symbol.worst()
        if w >= -1e-8:
            return None
        f, mob = self.flow, self.symbol.mobility
        coords = "(x, y, z)" if len(where) == 3 else "(y1, y2)"
        at = ", ".join(f"{x:.3g}" for x in where)
        slow = "" if mob == 1.0 else (
            f" (times {mob:.3g}, the tangential mobility of flow.motion = \"{f.motion}\": "
            "slower, not bounded)")
        return RunStopped(
            "ill-posed",
            f"flow.gauge = {f.gauge} with flow.time_derivative = {f.time_derivative} "
            f"is ill-posed at t={step.t_new:.6g}: the linearized flow grows short waves like "
            f"exp(lambda K k^4 c t) with c = {-w:.3g} |q|^2 > 0{slow} near {coords} = "
            f"({at}) ({self.reason}, run/driver/stability.py), so "
            "the finer the mesh the sooner it blows up and no result could be trusted; use a "
            "consistent pair, or set flow.check_well_posed = false to watch the blow-up",
            step.t_new)


class NotJudged(StateCheck):
    """An inconsistent pair whose principal symbol cannot be evaluated here: stop at t = 0
    and say so (never run it unchecked without a word)."""

    at_start = True

    def __init__(self, flow, why: str):
        self.flow, self.why = flow, why

    def check(self, step):
        f = self.flow
        return RunStopped(
            "not-judged",
            f"the well-posedness of flow.gauge = {f.gauge} with flow.time_derivative = "
            f"{f.time_derivative} (an inconsistent pair) cannot be judged here: {self.why}; "
            "use a consistent pair, or set flow.check_well_posed = false to run it unchecked",
            step.t_new)


def well_posedness_check(problem, flow) -> StateCheck:
    """WellPosed, or NotJudged where the symbol cannot be evaluated."""
    try:
        return WellPosed(problem, flow)
    except NotImplementedError as err:
        return NotJudged(flow, str(err))


def state_checks(scene, problem, diagnosis: Diagnosis, eps: float) -> list[StateCheck]:
    """The state checks a scene calls for (the symbol only for inconsistent pairs on a
    moving surface: on a fixed one no velocity carries the pair)."""
    checks = [StepSize(scene.time.dt_min, eps, diagnosis),
              StateIsSound(scene.output.tangle_tol, problem.has("q"), diagnosis),
              MaxSteps(scene.limits.max_steps)]
    moving = problem.has("u")
    if problem.geo.codim == 1 and moving and scene.output.min_angle > 0:
        checks.append(MeshQuality(problem, scene.output.min_angle))
    if scene.flow.check_well_posed and not scene.consistent and problem.has("q") and \
            scene.moving:
        checks.append(well_posedness_check(problem, scene.flow))
    return checks


# -- energy checks -----------------------------------------------------------------------------
class EnergyDecreases:
    """time.energy_control: a consistent pair dissipates, so a step that raises E is too long:
    undo it and retry with half the step (as TS itself does for a failed Newton solve).

    What counts as a rise is above the noise of the nonlinear solve: Newton on the assembled
    Jacobian converges to round-off (1e-12 of E); the matrix-free operator (finite
    differences, Eisenstat-Walker tolerances) leaves ~1e-10."""

    def __init__(self, dt_min: float, matrix_free: bool):
        self.dt_min = dt_min
        self.noise = 1e-10 if matrix_free else 1e-12

    def check(self, E_new, E_prev, E0, dt, t):
        rise = E_new - E_prev
        # (relative to the larger of |E_prev|, |E0|: energies with Landau terms pass through
        # zero, where |E_prev| alone would make solver noise a rise)
        scale = max(abs(E_prev), abs(E0))
        if not (rise > self.noise * scale and rise > 1e-14 * abs(E0)):
            return None
        if dt / 2 < self.dt_min:
            return RunStopped("dt-underflow", f"the energy of this consistent pair rises "
                              f"at t={t:.6g} even with steps of {dt / 2:.3g} < "
                              f"time.dt_min: the discrete flow is not dissipative here", t)
        return RETRY


class FiniteEnergy:
    def check(self, E_new, E_prev, E0, dt, t):
        if not math.isfinite(E_new):
            return RunStopped("nan", f"the energy is not finite at t={t + dt:.6g}", t + dt)
        return None


def energy_checks(scene, matrix_free: bool) -> list:
    checks = []
    if scene.time.energy_control and scene.consistent:
        checks.append(EnergyDecreases(scene.time.dt_min, matrix_free))
    return checks + [FiniteEnergy()]
