"""What is measured at a state of a gradient flow: the energy terms and the constraints'
penalties, area, volume and mesh angles, the rates of the semi-discrete energy law
(eq:dissipation, eq:dissipation_tensor), the oriented area ratio, finiteness and ranges.
The global constraints' multipliers c_i are refreshed from the state here."""
from __future__ import annotations

import numpy as np
from mpi4py import MPI
from dolfinx import fem

from forms.constraints import reduced_volume
from run.process import compat


class Measurements:
    """``compiled``: the compiled measurement forms of forms.system.ProblemForms
    (energy_terms, Q, area, volume, rates) and its expressions (orientation, vertices) or
    None; ``constraints`` with their multiplier Constants ``c``; ``state``: the StateBlocks."""

    def __init__(self, comm, state, compiled: dict, constraints, c, surface, mesh):
        self.comm, self.state = comm, state
        self.E_terms = compiled["energy_terms"]
        self.Q = compiled["Q"]
        self.area_form, self.volume_form = compiled["area"], compiled["volume"]
        self.rates = compiled["rates"]
        self.orientation_expr = compiled["orientation"]
        self.vertices_expr = compiled["vertices"]
        self.constraints, self.c = constraints, c
        self.surface, self.mesh = surface, mesh

    def scalar(self, a) -> float:
        """A compiled scalar form, summed over the ranks."""
        return self.comm.allreduce(fem.assemble_scalar(a), op=MPI.SUM)

    # -- energies and constraints --------------------------------------------------------------
    def quantities(self) -> list[float]:
        """The constrained quantities Q_i at the state."""
        return [self.scalar(Q) for Q in self.Q]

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
        E_ref = sum(self.scalar(a) for a in self.E_terms.values())
        for cst, Q in zip(self.constraints, self.quantities()):
            cst.calibrate(Q, E_ref)

    def energies(self) -> dict:
        out = {k: self.scalar(a) for k, a in self.E_terms.items()}
        for cst, Q in zip(self.constraints, self.quantities()):
            out[cst.name] = cst.value(Q)
        out["energy"] = sum(out.values())
        return out

    # -- the surface ---------------------------------------------------------------------------
    def geometry_measures(self) -> dict:
        """Area, enclosed volume, reduced volume, constraint multipliers and drifts, and the
        smallest mesh angle (curved surfaces; empty on flat ones)."""
        out = {}
        if self.area_form is None:
            return out
        A = self.scalar(self.area_form)
        out["area"] = A
        if self.volume_form is not None:
            Vol = self.scalar(self.volume_form)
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
        cells = self.state.cells
        x = np.asarray(compat.eval_expression(self.vertices_expr, self.mesh, cells))
        x = x.reshape(len(cells), 3, 3)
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

    def orientation_min(self):
        """(min over local quadrature points of the oriented area ratio, where) globally."""
        m = self.state.m
        if self.orientation_expr is None:
            return (1.0, tuple(np.full(m, np.nan)))
        cells = self.state.cells
        vals = compat.eval_expression(self.orientation_expr, self.mesh, cells)
        vals = np.asarray(vals).reshape(len(cells), -1)
        if vals.size:
            c = int(np.argmin(vals.min(axis=1)))
            local = (float(vals[c].min()), tuple(self.surface.Y0[c]))
        else:
            local = (np.inf, tuple(np.full(m, np.nan)))
        return min(self.comm.allgather(local), key=lambda p: p[0])

    # -- the energy law ------------------------------------------------------------------------
    def law_rates(self) -> dict:
        """V2 = <V, V>_M, mu2 = ||P_h mu||^2, extra = <mu, (Phi - Psi)[V] q>, tangency (the
        normal defect's rate) at the state whose V and ndot were solved for; 0 where the
        model has no such part."""
        return {k: self.scalar(self.rates[k]) if k in self.rates else 0.0
                for k in ("V2", "mu2", "extra", "tangency", "observer")}

    # -- the state ------------------------------------------------------------------------------
    def ranges(self) -> dict:
        """Global [min, max] of the material displacement components f^i (the u block of
        the material observer, the transported f of another) and of |q|."""
        st, out = self.state, {}
        name = "f" if st.has("f") else "u" if st.has("u") and not st.has("V") else None
        if name is not None:
            u = st.block(name)
            for i in range(st.m):
                lo = self.comm.allreduce(float(u[:, i].min(initial=np.inf)), op=MPI.MIN)
                hi = self.comm.allreduce(float(u[:, i].max(initial=-np.inf)), op=MPI.MAX)
                out[f"f{i + 1}_range"] = [lo, hi]
        if st.has("q"):
            qc = st.field_cartesian("q")
            ql = np.sqrt(np.sum(qc.reshape(len(qc), -1) ** 2, axis=1))
            out["q_length_range"] = [
                self.comm.allreduce(float(ql.min(initial=np.inf)), op=MPI.MIN),
                self.comm.allreduce(float(ql.max(initial=-np.inf)), op=MPI.MAX)]
        return out

    def finite(self) -> bool:
        ok = bool(np.all(np.isfinite(self.state.y.x.array)))
        return self.comm.allreduce(ok, op=MPI.LAND)
