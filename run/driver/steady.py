"""The steady-state stop (time.steady_tol): a run ends, as completed with stop kind
``steady``, once the dissipation per unit energy has stayed below the tolerance.

The measure of an accepted step n (energy.csv's columns) is a rate, in units of 1/time:

    r_n = max(|rate_measured_n|, |rate_predicted_n|) / max(|E_n|, |E_0|),

rate_measured = (E_n - E_{n-1}) / dt_n the energy's change over the step and rate_predicted
= dE/dt of the energy law at the new state (minus the dissipation, plus the gauge term of an
inconsistent pair): both must be small. The scale is max(|E|, |E_0|), not |E| alone and not
E - E_min: E_min is not known during the run, energies with Landau terms pass through zero
(where |dE/dt| / |E| is unbounded) and relaxations towards E = 0 (the flat twist: a uniform
unit field) have |dE/dt| / |E| -> 2 lambda_1, the slowest decay rate, which never falls
below a tolerance. 1 / r is the time in which the energy would change by its own scale at
the present rate.

The window: r_n < steady_tol at every accepted step of [t/2, t] (the latest half of the run,
a window that grows with t as an adaptive step does) and at at least ``STEPS`` of them, so
one quiet step, or a pause of a transient that is short against the run so far, is not a
steady state. Off by default (steady_tol = 0): a state that starts near a saddle also has a
small rate, and only the user can say that the plateau is what they want.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

#: accepted steps below the tolerance before a steady stop
STEPS = 10


@dataclass(frozen=True)
class SteadyState:
    """A steady stop: at ``t`` the rate ``rate`` (r_n above) had stayed below ``tol`` since
    ``since`` over ``steps`` accepted steps. ``as_dict`` is what summary.json records."""

    t: float
    rate: float
    tol: float
    since: float
    steps: int

    @property
    def message(self) -> str:
        return (f"steady state at t={self.t:.6g}: the dissipation per unit energy "
                f"max(|dE/dt|)/max(|E|, |E(0)|) stayed below time.steady_tol = {self.tol:g} "
                f"since t={self.since:.6g} ({self.steps} steps; now {self.rate:.3g})")

    def as_dict(self) -> dict:
        return {"t": self.t, "rate": self.rate, "tol": self.tol, "since": self.since,
                "steps": self.steps}


def relative_rate(row: dict, E0: float) -> float:
    """r_n of an energy.csv row (inf where the row has no measured rate: the initial row)."""
    measured = row.get("rate_measured")
    predicted = row.get("rate_predicted")
    if measured is None or predicted is None:
        return math.inf
    scale = max(abs(row["energy"]), abs(E0))
    if scale == 0.0:
        return 0.0 if measured == 0.0 and predicted == 0.0 else math.inf
    r = max(abs(measured), abs(predicted)) / scale
    return r if math.isfinite(r) else math.inf


class SteadyWatch:
    """Follows the accepted rows of a run with time.steady_tol = ``tol`` > 0; ``see(row,
    E0)`` returns the SteadyState once it is reached, else None."""

    def __init__(self, tol: float):
        self.tol = tol
        self.above = 0.0        # the last time at which the rate was at or above tol
        self.quiet = []         # times of the steps below tol since then

    def state(self) -> dict:
        """What a checkpoint keeps."""
        return {"above": self.above, "quiet": list(self.quiet)}

    def restore(self, state: dict):
        self.above, self.quiet = state["above"], list(state["quiet"])

    def see(self, row: dict, E0: float) -> SteadyState | None:
        t = row["t"]
        r = relative_rate(row, E0)
        if not r < self.tol:
            self.above, self.quiet = t, []
            return None
        self.quiet.append(t)
        window = [s for s in self.quiet if s >= t / 2]
        if len(window) >= STEPS and self.above <= t / 2:
            return SteadyState(t, r, self.tol, self.quiet[0], len(self.quiet))
        return None
