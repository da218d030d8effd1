"""Run one scene: build the problem, step it to t_end, write everything as it goes.

Whatever stops a run (a folded surface, NaN, a solver that fails repeatedly, Ctrl-C), what
was computed is kept: energy.csv is flushed row by row, the last accepted state is written
for ParaView, and summary.json and the plots are written with the reason for the stop.
"""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
from mpi4py import MPI

from forms.energies import DoubleWell, FrankOseenElastic
from gauges.vector import GAUGES, TIME_DERIVATIVES
from . import compat, output, plots, surfaces
from .errors import InputError, RunStopped
from .expr import Expression
from .schemes import SCHEMES
from .solver import GradientFlow

BASE_COLUMNS = ["t", "dt", "energy", "dissipation", "rate_predicted", "rate_measured",
                "rate_predicted_step", "gauge_rate"]
TAIL_COLUMNS = ["newton_iterations", "rejected_steps", "orientation_min"]


def build_energy(scene: dict):
    """The total energy from the scene: only terms with a coefficient are built."""
    e = scene["energy"]
    return FrankOseenElastic(e["K"]) + DoubleWell(e["omega"])


def build_problem(scene: dict, comm=MPI.COMM_WORLD, petsc_prefix: str = "gf_"):
    s, d, f = scene["surface"], scene["discretization"], scene["flow"]
    surface = surfaces.periodic_rectangle(comm, s["size"], s["cells"], s["symmetry"])
    from dolfinx import fem
    from petsc4py import PETSc
    energy = build_energy(scene)
    # Coefficients as Constants: changing K or omega does not recompile the forms.
    for term in energy:
        for k, v in list(term.coefficients.items()):
            c = fem.Constant(surface.mesh, PETSc.ScalarType(v))
            term.coefficients[k] = c
            setattr(term, k, c)
    qdeg = d["quadrature_degree"] or 2 * d["degree"] + 2
    problem = GradientFlow(surface, energy, GAUGES[f["gauge"]],
                           TIME_DERIVATIVES[f["time_derivative"]], d["degree"], qdeg,
                           f["mobility"], petsc_options=scene.get("petsc"),
                           prefix=petsc_prefix,
                           reuse_preconditioner=scene["solver"]["reuse_preconditioner"])
    return problem


def set_initial_state(problem: GradientFlow, scene: dict):
    """u0, q0 from the scene's expressions, mu0 = projection of dE/dq (a consistent DAE
    start). Non-periodic, non-finite or tangling initial data are InputErrors."""
    Lx, Ly = scene["surface"]["size"]
    for block, key in (("u", ("surface", "displacement")), ("q", ("field", "initial"))):
        exprs = [Expression(e) for e in scene[key[0]][key[1]]]

        def fn(p, exprs=exprs):
            return np.column_stack([e(p[:, 0], p[:, 1], Lx, Ly) for e in exprs])

        mismatch = problem.set_block_from_points(block, fn)
        name = ".".join(key)
        if not problem.finite():
            raise InputError(f"{name} = {scene[key[0]][key[1]]!r} evaluates to NaN or inf on "
                             "the mesh")
        scale = max(1.0, float(problem.comm.allreduce(
            np.max(np.abs(problem.block(block)), initial=0.0), op=MPI.MAX)))
        if mismatch > 1e-9 * scale:
            raise InputError(f"{name} = {scene[key[0]][key[1]]!r} is not periodic on the "
                             f"{Lx:g} x {Ly:g} rectangle (values differ by {mismatch:.3g} "
                             "across the identified sides)")
    omin, where = problem.orientation_min()
    if omin <= 0:
        raise InputError(f"surface.displacement folds the initial surface: det(dX/dY) = "
                         f"{omin:.3g} near (y1, y2) = ({where[0]:.3g}, {where[1]:.3g})")
    problem.project_mu()


class Run:
    """State of one run; ``execute`` steps to the end or stops cleanly."""

    def __init__(self, scene: dict, out_dir: Path, comm=MPI.COMM_WORLD, echo=print,
                 scene_path: str | None = None):
        self.scene, self.out, self.comm = scene, Path(out_dir), comm
        self.on_snapshot = None    # callable(t, problem), on every rank, at each snapshot
        self.energy_rejections = 0
        self.rank = comm.rank
        self.echo = echo if self.rank == 0 else (lambda *a, **k: None)
        self.scene_path = scene_path
        self.wall = {"start": time.perf_counter()}
        self.snapshots: list[dict] = []
        self.log = None
        self._last_state = None
        self.pvd: list[tuple[float, str]] = []
        self.status = "running"
        self.stop: RunStopped | None = None
        self.flat_mesh = None
        self.last_row = None

    # -- output helpers ---------------------------------------------------------------------
    def _snapshot(self, t: float, tag: str | None = None, energy: float | None = None):
        """Gather the current state; write it for ParaView; keep it for field.png."""
        if self.on_snapshot is not None and tag is None:
            self.on_snapshot(t, self.problem)
        pts, data = self.problem.cell_values()
        P, D = output.gather_cells(self.comm, pts, data)
        if self.rank != 0:
            return None
        surf = self.problem.surface
        if self.flat_mesh is None:
            cell = "interval" if surf.tdim == 1 else "triangle"
            self.flat_mesh = output.FlatMesh(P, cell, self.problem.degree, surf.size,
                                             extrude=surf.cells[0] if surf.reduced else 0)
        fm = self.flat_mesh
        snap = {"t": t, "energy": energy, "Y": fm.Y,
                "u": D["u"].reshape(-1, 2)[fm.first], "q": D["q"].reshape(-1, 2)[fm.first]}
        if tag is None:
            self.snapshots.append(snap)
        if self.scene["output"]["vtk"]:
            Y = fm.reference_points()
            u, q, mu = (fm.point_values(D[k]) for k in ("u", "q", "mu"))
            name = f"surface_{len(self.pvd):04d}.vtu" if tag is None else f"surface_{tag}.vtu"
            output.write_vtu(self.out / name, output.pad3(Y + u), fm.cells, fm.vtk_type, {
                "displacement": output.pad3(u), "q": output.pad3(q), "mu": output.pad3(mu),
                "q_length": np.linalg.norm(q, axis=1), "Y": output.pad3(Y)})
            self.pvd.append((t, name))
            output.write_pvd(self.out / "surface.pvd", self.pvd)
        return snap

    def _summary(self, extra: dict | None = None):
        p = self.problem if hasattr(self, "problem") else None
        s = {
            "status": self.status,
            "scene_file": self.scene_path,
            "scene": self.scene,
            "versions": compat.versions(),
            "mpi_ranks": self.comm.size,
            "wall_time_s": {k: v for k, v in self.wall.items() if k != "start"},
        }
        if self.stop is not None:
            s["stop"] = {"kind": self.stop.kind, "message": str(self.stop), "t": self.stop.t}
        if p is not None:
            s.update(p.describe())
            s["compile_time_s"] = p.compile_time
            s["quadrature_degree"] = p.quadrature_degree
            if p.ts is not None:
                s["counters"] = p.counters()
                s["counters"]["energy_rejections"] = self.energy_rejections
        if self.last_row is not None:
            s["energy_law"] = self.energy_law_check()
            s["final"] = {k: self.last_row[k] for k in ("t", "energy")}
            if p is not None:
                s["final"].update(p.ranges())
        s["snapshots"] = [{"t": sn["t"], "energy": sn.get("energy")} for sn in self.snapshots]
        if extra:
            s.update(extra)
        if self.rank == 0:
            output.write_json(self.out / "summary.json", s)
        return s

    def _plots(self):
        if self.rank != 0 or not self.scene["output"]["plots"] or self.log is None:
            return
        rows = self.log.rows
        if len(rows) < 1:
            return
        cols = {k: np.array([plots.finite_or_nan(r.get(k)) for r in rows], dtype=float)
                for k in ("t", "dt", "energy", "rate_measured", "rate_predicted",
                          "rate_predicted_step")}
        f = self.scene["flow"]
        label = f"{f['gauge']}/{f['time_derivative']}"
        title = f"{label}: P{self.problem.degree}, {self.scene['surface']['cells']} cells"
        if self.stop is not None:
            title += f" (stopped: {self.stop.kind} at t={self.stop.t:.4g})"
        plots.energy_plot(self.out / "energy.png", {label: cols}, title=title)
        snaps = list(self.snapshots)
        if self.stop is not None and self._last_state is not None:
            snaps.append(self._last_state)
        surf = self.problem.surface
        plots.field_plot(self.out / "field.png", snaps, surf.size, surf.cells, surf.reduced,
                         title=title)

    # -- the run ----------------------------------------------------------------------------
    def execute(self):
        sc = self.scene
        if self.rank == 0:
            self.out.mkdir(parents=True, exist_ok=True)
        self.comm.barrier()
        t0 = time.perf_counter()
        self.problem = p = build_problem(sc, self.comm)
        self.wall["build_and_compile"] = time.perf_counter() - t0
        self.wall["form_compilation"] = p.compile_time
        set_initial_state(p, sc)
        info = p.describe()
        f, tm = sc["flow"], sc["time"]
        self.echo(f"gaugeflow: {f['gauge']} gauge, {f['time_derivative']} time derivative, "
                  f"{'1D reduction (y1-invariant)' if sc['surface']['symmetry'] == 'y1' else '2D'}"
                  f", P{p.degree}, {info['dofs']} dofs, {self.comm.size} rank(s)")
        self.echo("  unknowns: " + "; ".join(info["unknowns"]))
        for a in info["active_terms"]:
            self.echo("  term: " + a)
        self.echo(f"  forms compiled in {p.compile_time:.2f} s")
        columns = BASE_COLUMNS + [f"E_{t.name}" for t in p.energy] + TAIL_COLUMNS
        self.log = output.EnergyLog(self.out / "energy.csv", columns, self.rank)
        self._summary()
        try:
            self._loop()
            self.status = "completed"
        except RunStopped as stop:
            self.status = "stopped"
            self.stop = stop
            self.echo(f"gaugeflow: stopped: {stop}")
            self._write_last()
        except KeyboardInterrupt:
            self.status = "interrupted"
            self.stop = RunStopped("interrupted", "interrupted by the user",
                                   self.last_row["t"] if self.last_row else 0.0)
            self._write_last()
        finally:
            self.log.close()
            t1 = time.perf_counter()
            try:
                self._plots()
            finally:
                self.wall["output_plots"] = time.perf_counter() - t1
                self.wall["total"] = time.perf_counter() - self.wall["start"]
                self.summary = self._summary()
        if self.stop is not None:
            raise self.stop
        return self.summary

    def _write_last(self):
        """Write the last good accepted state for ParaView and the plots."""
        if self.last_row is None:
            return
        t = self.last_row["t"]
        self.problem.restore()
        if self.snapshots and abs(self.snapshots[-1]["t"] - t) < 1e-14:
            return
        self._last_state = self._snapshot(t, tag="last", energy=self.last_row["energy"])

    def _row(self, t, dt, E, law, prev, newton, rejected, omin):
        row = {"t": t, "dt": dt, "energy": E["energy"], "dissipation": law["dissipation"],
               "rate_predicted": law["rate_predicted"], "gauge_rate": law["gauge_rate"],
               "newton_iterations": newton, "rejected_steps": rejected, "orientation_min": omin}
        if prev is not None and dt > 0:
            row["rate_measured"] = (E["energy"] - prev["energy"]) / dt
            row["rate_predicted_step"] = 0.5 * (law["rate_predicted"] + prev["rate_predicted"])
        for k, v in E.items():
            if k != "energy":
                row[f"E_{k}"] = v
        return row

    def _loop(self):
        sc, p = self.scene, self.problem
        tm, outp = sc["time"], sc["output"]
        t_end = tm["t_end"]
        eps = 1e-12 * t_end
        snaps = sorted(set(float(x) for x in outp["times"]))
        scheme = SCHEMES[tm["scheme"]]
        ts = p.make_ts(scheme, tm["dt"], tm["adaptive"], tm["rtol"], tm["atol"],
                       tm["dt_min"], tm["dt_max"])
        t = 0.0
        f = sc["flow"]
        symbol = None
        if f["check_well_posed"] and f["gauge"] != f["time_derivative"]:
            from .stability import SymbolCheck
            symbol = SymbolCheck(p)
        E = p.energies()
        law = p.energy_law()
        omin = p.orientation_min()[0]
        row = self._row(0.0, 0.0, E, law, None, 0, 0, omin)
        self.log.add(row)
        self.last_row = row
        p.remember()
        if symbol is not None:
            self._check_symbol(symbol, 0.0)
        if snaps and snaps[0] <= eps:
            self._snapshot(0.0, energy=E["energy"])
            snaps.pop(0)
        control = tm["energy_control"] and f["gauge"] == f["time_derivative"]
        E0 = E["energy"]
        if tm["adaptive"] and law["rate_predicted"] < 0:
            # TSAdapt has no error estimate for the first step: start with a step over which
            # the energy changes by at most 1% (very fast initial transients, e.g. cells
            # compressed 10:1, would otherwise be stepped over blindly)
            dt0 = min(tm["dt"], max(tm["dt_min"], 1e-2 * abs(E0 / law["rate_predicted"])))
            ts.setTimeStep(dt0)
        t_loop = time.perf_counter()
        last_print = -1e9
        nsteps = 0
        prev_newton = prev_rej = 0
        nominal = tm["dt"]  # the prescribed step when adaptivity is off
        while t < t_end - eps:
            dt_try = ts.getTimeStep() if tm["adaptive"] else nominal
            dt_try = min(dt_try, tm["dt_max"])
            target = snaps[0] if snaps else t_end
            remaining = target - t
            if dt_try >= remaining * (1 - 1e-9) or remaining < 1.05 * dt_try:
                dt_try = remaining          # land exactly on the snapshot / final time
            elif remaining < 2 * dt_try:
                dt_try = remaining / 2      # two equal steps rather than one tiny one
            ts.setTimeStep(dt_try)
            folded_before = p.tangled_iterates
            reason = p.step()
            if reason < 0:
                self._diagnose(reason, t, dt_try, p.tangled_iterates > folded_before)
            t_new = ts.getTime()
            dt = t_new - t
            if dt < tm["dt_min"] and t_new < target - eps:
                unstable = self._unstable(t_new, f"the step size fell to {dt:.3g}")
                if unstable is not None:
                    raise unstable
                raise RunStopped("dt-underflow",
                                 f"the step size fell to {dt:.3g} < time.dt_min = "
                                 f"{tm['dt_min']:g} at t={t_new:.6g}: the solution is "
                                 "approaching a singularity (or time.dt_min is too large)",
                                 t_new)
            try:
                omin = p.check_state(t_new, outp["tangle_tol"])
            except RunStopped as stop:
                unstable = self._unstable(t_new, f"the surface folded ({stop})") \
                    if stop.kind == "tangled" else None
                raise (unstable or stop) from None
            if symbol is not None:
                self._check_symbol(symbol, t_new)
            E_new = p.energies()
            if control and self._rejects_energy_rise(E_new["energy"], E0):
                # A consistent pair dissipates: a step that raises E is too long. Undo it and
                # retry with half the step (as TS itself does for a failed Newton solve).
                ts.rollBack()
                p.restore()
                self.energy_rejections += 1
                nominal = dt / 2
                ts.setTimeStep(dt / 2)
                if dt / 2 < tm["dt_min"]:
                    raise RunStopped("dt-underflow", f"the energy of this consistent pair rises "
                                     f"at t={t:.6g} even with steps of {dt / 2:.3g} < "
                                     f"time.dt_min: the discrete flow is not dissipative here",
                                     t)
                continue
            c = p.counters()
            law = p.energy_law()
            row = self._row(t_new, dt, E_new, law, self.last_row,
                            c["newton_iterations"] - prev_newton,
                            c["rejected_steps"] - prev_rej, omin)
            prev_newton, prev_rej = c["newton_iterations"], c["rejected_steps"]
            if not math.isfinite(E_new["energy"]):
                raise RunStopped("nan", f"the energy is not finite at t={t_new:.6g}", t_new)
            self.log.add(row)
            self.last_row = row
            p.remember()
            t = t_new
            nsteps += 1
            nominal = min(nominal * tm["growth"], tm["dt_max"])
            if snaps and t >= snaps[0] - eps:
                self._snapshot(snaps.pop(0), energy=E_new["energy"])
            now = time.perf_counter()
            if now - last_print >= outp["progress"] or t >= t_end - eps:
                last_print = now
                self.echo(f"  t={t:<10.5g} dt={dt:<9.3g} E={E_new['energy']:<12.6g} "
                          f"dE/dt={row['rate_measured']:<11.4g} pred={law['rate_predicted']:<11.4g}"
                          f" steps={nsteps} newton={c['newton_iterations']} "
                          f"wall={now - t_loop:.1f}s")
        self.wall["time_stepping"] = time.perf_counter() - t_loop
        law = self.energy_law_check()
        if law["energy_balance_error"] > 0.05:
            self.echo(f"gaugeflow: warning: the energy law holds only to "
                      f"{100 * law['energy_balance_error']:.0f}% over the run (E(end) - E(0) "
                      "against the integrated predicted rate): the steps are too large for the "
                      "dynamics; the result is not accurate in time (use time.adaptive = true "
                      "or smaller steps)")

    def energy_law_check(self) -> dict:
        """How well the run satisfies its energy law (eq:dissipation):
        worst_rate_mismatch = max_n |rate_measured - rate_predicted_step| / max |rate|, and
        energy_balance_error = |E_end - E_0 - sum_n tau_n rate_predicted_step| / E_0."""
        rows = self.log.rows if self.log else []
        if len(rows) < 2:
            return {"worst_rate_mismatch": 0.0, "energy_balance_error": 0.0}
        scale = max(abs(r["rate_predicted"]) for r in rows) or 1.0
        worst = max(abs(r["rate_measured"] - r["rate_predicted_step"]) for r in rows[1:])
        pred = sum(r["dt"] * r["rate_predicted_step"] for r in rows[1:])
        E0, E1 = rows[0]["energy"], rows[-1]["energy"]
        return {"worst_rate_mismatch": worst / scale,
                "energy_balance_error": abs(E1 - E0 - pred) / abs(E0) if E0 else 0.0}

    def _rejects_energy_rise(self, E_new, E0):
        """E rose by more than round-off over the step just taken."""
        E_prev = self.last_row["energy"]
        rise = E_new - E_prev
        return rise > 1e-12 * abs(E_prev) and rise > 1e-14 * abs(E0)

    def _check_symbol(self, symbol, t):
        w, where = symbol.worst()
        if w < -1e-8:
            f = self.scene["flow"]
            raise RunStopped(
                "ill-posed",
                f"flow.gauge = {f['gauge']} with flow.time_derivative = {f['time_derivative']} "
                f"is ill-posed at t={t:.6g}: the linearized flow grows short waves like "
                f"exp(lambda K k^4 c t) with c = {-w:.3g} |q|^2 > 0 near (y1, y2) = "
                f"({where[0]:.3g}, {where[1]:.3g}) (c = (q.n)^2 for a wave along n, "
                "run/stability.py), so the finer the mesh the sooner it blows up and no result "
                "could be trusted; use a consistent pair, or set flow.check_well_posed = false "
                "to watch the blow-up", t)

    def _energy_rise(self):
        """(t0, E0, E1) if the energy rose over the recent accepted steps, else None."""
        rows = self.log.rows if self.log else []
        if len(rows) < 3:
            return None
        k = len(rows) - 1
        while k > 0 and rows[k]["energy"] > rows[k - 1]["energy"]:
            k -= 1
        if k == len(rows) - 1 or rows[-1]["energy"] < 1.05 * rows[k]["energy"]:
            return None
        return rows[k]["t"], rows[k]["energy"], rows[-1]["energy"]

    def _unstable(self, t, what):
        """For an inconsistent pair whose energy rose before the run got stuck."""
        f = self.scene["flow"]
        rise = self._energy_rise()
        if f["gauge"] == f["time_derivative"] or rise is None:
            return None
        last = self.last_row
        return RunStopped(
            "unstable",
            f"{what} at t={t:.6g} after the energy rose from {rise[1]:.4g} (t={rise[0]:.4g}) "
            f"to {rise[2]:.4g}: for this inconsistent pair ({f['gauge']} gauge, "
            f"{f['time_derivative']} time derivative) the extra term <dE/dq, (Phi - Psi) q> = "
            f"{last['gauge_rate']:.3g} outweighs the dissipation {last['dissipation']:.3g}; the "
            "flow is unstable from this state (ill-posed if it happens earlier on finer meshes: "
            "docs/hard_cases.md)", t)

    def _diagnose(self, reason, t, dt, folded):
        unstable = self._unstable(t, "no step converged")
        if unstable is not None:
            raise unstable
        omin = self.last_row["orientation_min"] if self.last_row else 1.0
        if folded or omin < 1e-2:
            raise RunStopped(
                "tangled",
                f"the surface parameterization folds after t={t:.6g}: det(dX/dY) = {omin:.3g} "
                f"and no step (dt down to ~{self.problem.ts.getTimeStep():.3g}) converges "
                "without folding, i.e. the total-Lagrangian mesh tangles (material folding of "
                "this gauge/time-derivative model, see README)", t)
        raise RunStopped(
            "diverged",
            f"the nonlinear solve failed repeatedly at t={t:.6g} (PETSc TS reason {reason}, "
            f"last step tried {self.problem.ts.getTimeStep():.3g}); try a smaller time.dt, "
            "-gf_snes_linesearch_type bt, or -gf_snes_monitor to see the iterations", t)
