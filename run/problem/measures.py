"""What is measured at a state of a gradient flow: the energy terms and constraints, area,
volume and mesh angles, the semi-discrete velocity and energy law (eq:dissipation,
eq:dissipation_tensor), the orientation and the ranges, the state checks. A mixin of
run.problem.GradientFlow."""
from __future__ import annotations

import numpy as np
from mpi4py import MPI
from dolfinx import fem

from forms.constraints import reduced_volume
from run.process import compat
from run.process.errors import RunStopped


class Measurements:
    """Measurements of GradientFlow at its current state."""

    # -- measurements at the current state -----------------------------------------------------
    def _scalar(self, a) -> float:
        return self.comm.allreduce(fem.assemble_scalar(a), op=MPI.SUM)

    def quantities(self) -> list[float]:
        """The constrained quantities Q_i at the state."""
        return [self._scalar(Q) for Q in self._Q]

    def update_constraints(self):
        """c_i = k_i (Q_i - Q0_i)/Q0_i at the state (before assembling F or J)."""
        if not self.constraints:
            return []
        Qs = self.quantities()
        for cst, c, Q in zip(self.constraints, self.c, Qs):
            c.value = cst.multiplier(Q)
        return Qs

    def set_constraint_targets(self):
        """Q0 and the penalty moduli from the initial state (forms.constraints)."""
        if not self.constraints:
            return
        E_ref = sum(self._scalar(a) for a in self._E_terms.values())
        for cst, Q in zip(self.constraints, self.quantities()):
            cst.calibrate(Q, E_ref)

    def energies(self) -> dict:
        out = {k: self._scalar(a) for k, a in self._E_terms.items()}
        for cst, Q in zip(self.constraints, self.quantities()):
            out[cst.name] = cst.value(Q)
        out["energy"] = sum(out.values())
        return out

    def geometry_measures(self) -> dict:
        """Area, enclosed volume, reduced volume, constraint multipliers and drifts, and the
        smallest mesh angle (curved surfaces; empty on flat ones)."""
        out = {}
        if self._area is None:
            return out
        A = self._scalar(self._area)
        out["area"] = A
        if self._volume is not None:
            Vol = self._scalar(self._volume)
            out["volume"] = Vol
            out["reduced_volume"] = reduced_volume(A, Vol) if A > 0 else float("nan")
        for cst, Q in zip(self.constraints, self.quantities()):
            out[f"{cst.quantity}_multiplier"] = cst.multiplier(Q)
            out[f"{cst.quantity}_drift"] = (Q - cst.target) / cst.target
        out["min_angle_deg"] = self.min_angle()
        return out

    def min_angle(self, where: bool = False):
        """Smallest interior angle (degrees) of the current mesh's vertex triangles; with
        ``where``, also the reference position (x, y, z) of that triangle's first node."""
        x = np.asarray(compat.eval_expression(self._vertices, self.mesh, self._cells))
        x = x.reshape(len(self._cells), 3, 3)
        worst, at = 180.0, (np.nan, np.nan, np.nan)
        if len(x):
            ang = []
            for i in range(3):
                a = x[:, (i + 1) % 3] - x[:, i]
                b = x[:, (i + 2) % 3] - x[:, i]
                c = np.einsum("ij,ij->i", a, b) / np.maximum(
                    np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-300)
                ang.append(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))
            per_cell = np.min(ang, axis=0)
            k = int(np.argmin(per_cell))
            worst, at = float(per_cell[k]), tuple(float(v) for v in self.surface.Y0[k])
        if not where:
            return self.comm.allreduce(worst, op=MPI.MIN)
        best = self.comm.allreduce((worst, self.comm.rank), op=MPI.MIN)
        return best[0], self.comm.bcast(at, root=best[1])

    def velocity(self):
        """V = -lambda grad_L2 E at the state (a mass solve in the flow's metric)."""
        if self.V is None:
            return None
        self.update_constraints()
        if self._MVmat is not None:
            self._mass_solve(self._L_V, self.V, self._forms["mass_V"], self._MVmat)
        else:
            self._mass_solve(self._L_V, self.V)
        if self.ndot is not None:
            self._mass_solve(self._forms["rhs_ndot"], self.ndot)
        return self.V

    def energy_law(self) -> dict:
        """Semi-discrete energy law at the state (eq:dissipation):
        dissipation = <V, V>_M/lambda + lambda ||P_h mu||^2 and
        rate_predicted = -dissipation + <mu, (Phi - Psi)[V] q> + tangency defect,
        with V = -lambda dE/dX."""
        self.velocity()
        lam = self.mobility_value
        V2 = self._scalar(self._rates["V2"]) if "V2" in self._rates else 0.0
        mu2 = self._scalar(self._rates["mu2"]) if "mu2" in self._rates else 0.0
        extra = self._scalar(self._rates["extra"]) if "extra" in self._rates else 0.0
        tang = self._scalar(self._rates["tangency"]) if "tangency" in self._rates else 0.0
        diss = V2 / lam + lam * mu2
        out = {"dissipation": diss, "gauge_rate": extra, "rate_predicted": -diss + extra + tang}
        if "tangency" in self._rates:
            out["tangency_rate"] = tang
        return out

    def orientation_min(self):
        """(min over local quadrature points of the oriented area ratio, where) globally."""
        if self._orient is None:
            return (1.0, tuple(np.full(self.m, np.nan)))
        vals = compat.eval_expression(self._orient, self.mesh, self._cells)
        vals = np.asarray(vals).reshape(len(self._cells), -1)
        if vals.size:
            c = int(np.argmin(vals.min(axis=1)))
            local = (float(vals[c].min()), tuple(self.surface.Y0[c]))
        else:
            local = (np.inf, tuple(np.full(self.m, np.nan)))
        allv = self.comm.allgather(local)
        return min(allv, key=lambda p: p[0])

    def ranges(self) -> dict:
        """Global [min, max] of the displacement components f^i and of |q|."""
        out = {}
        if "u" in self.names:
            u = self.block("u")
            for i in range(self.m):
                lo = self.comm.allreduce(float(u[:, i].min(initial=np.inf)), op=MPI.MIN)
                hi = self.comm.allreduce(float(u[:, i].max(initial=-np.inf)), op=MPI.MAX)
                out[f"f{i + 1}_range"] = [lo, hi]
        if "q" in self.names:
            qc = self.field_cartesian("q")
            ql = np.sqrt(np.sum(qc.reshape(len(qc), -1) ** 2, axis=1))
            out["q_length_range"] = [
                self.comm.allreduce(float(ql.min(initial=np.inf)), op=MPI.MIN),
                self.comm.allreduce(float(ql.max(initial=-np.inf)), op=MPI.MAX)]
        return out

    def finite(self) -> bool:
        ok = bool(np.all(np.isfinite(self.y.x.array)))
        return self.comm.allreduce(ok, op=MPI.LAND)

    def check_state(self, t: float, tangle_tol: float):
        """Raise RunStopped if the state is not finite or (nearly) folded; returns the
        smallest oriented area ratio."""
        if not self.finite():
            raise RunStopped("nan", f"the state contains NaN/inf at t={t:.6g}; the last "
                             "finite state is kept in the output", t)
        omin, where = self.orientation_min()
        if omin <= tangle_tol:
            at = ", ".join(f"{w:.3g}" for w in where)
            coords = "(y1, y2)" if len(where) == 2 else "(x, y, z)"
            if "q" in self.names:
                why = ("the total-Lagrangian mesh tangles here (physical material folding of "
                       "this gauge/time-derivative model, see README)")
            else:
                # no field: a geometric flow that shrinks the surface (MCF near extinction)
                # or compresses its parameterization
                why = (f"the surface has shrunk or its cells are compressed {1 / omin:.0f}:1 "
                       "here (a geometric flow near extinction, or tangential compression "
                       "of the mesh); lower output.tangle_tol to go further")
            raise RunStopped(
                "tangled",
                f"the surface parameterization {'folds' if 'q' in self.names else 'degenerates'}"
                f" at t={t:.6g}: the oriented area ratio det(dX/dY) reached {omin:.3g} <= "
                f"{tangle_tol:g} near {coords}=({at}); " + why, t)
        return omin
