"""The pictures of a run (rank 0): energy.png -- energy, step sizes and the energy-law check
against time, as in the paper's fig:experiment -- and field.png, the deformed surface with its
field at the snapshot times (run.output.plots draws them; matplotlib is imported only here,
when a run writes its pictures)."""
from __future__ import annotations

import numpy as np

from run.process import signals


class Pictures:
    """``scene``: the run's Scene (its output.plots, the model's label), ``folder``: its
    OutputFolder."""

    def __init__(self, scene, folder):
        self.scene = scene
        self.folder = folder

    def title(self, problem, stop) -> tuple[str, str]:
        """(the curve's label, the pictures' title)."""
        sc = self.scene
        f, s = sc.flow, sc.surface
        label = f"{f.gauge}/{f.time_derivative}" if problem.has("q") else s.kind
        where = f"{list(s.cells)} cells" if sc.flat else f"{s.kind}, refinement {s.refinement}"
        title = f"{label}: P{problem.degree}, {where}"
        if stop is not None and stop.t is not None:
            title += f" (stopped: {stop.kind} at t={stop.t:.4g})"
        return label, title

    def write(self, rows: list[dict], snapshots, problem, stop=None):
        """energy.png from energy.csv's rows, field.png from the snapshots' states (and the
        last state of a stopped run); nothing without rows or with output.plots = false."""
        if not self.scene.output.plots or not rows:
            return
        from run.output import plots   # (matplotlib costs 0.2-0.3 s: only when plotting)
        cols = {k: np.array([plots.finite_or_nan(row.get(k)) for row in rows], dtype=float)
                for k in ("t", "dt", "energy", "rate_measured", "rate_predicted",
                          "rate_predicted_step")}
        label, title = self.title(problem, stop)
        save = lambda name: (lambda fig: self.folder.savefig(name, fig, dpi=130))  # noqa: E731
        with signals.optional():
            plots.energy_plot(save("energy.png"), {label: cols}, title=title)
        states = list(snapshots.states)
        if stop is not None and snapshots.last is not None:
            states.append(snapshots.last)
        surf = problem.surface
        with signals.optional():
            if self.scene.flat:
                plots.field_plot(save("field.png"), states, surf.size, surf.cells,
                                 surf.reduced, title=title)
            else:
                plots.surface_plot(save("field.png"), states, title=title)
