"""The time stepper's state at a step boundary, as a checkpoint holds it (docs/checkpoint.md).

What the steps after a boundary depend on, besides the solution y_n:

* PETSc TS: t_n, the next step size, t_{n-1} and t_{n-2} (ptime_prev, its rollback copy),
  the step number and the counters (Newton and Krylov iterations, rejections, failed
  solves: ``-ts_max_snes_failures`` counts over the run), the restart and rollback flags,
  TSAdapt's "step just decreased" counter;
* TSBDF: the order k reached, the number n of stored states, their times and the states
  themselves (``work[1..n]``; the scheme's predictor and error estimate use them);
* TSBEULER (TSTHETA): y_{n-1} and y_{n-2} (its error estimate for adaptive steps);
* the stepper's own: the state and shift at which the reused preconditioner P was last
  assembled (its factorization is rebuilt from them, so the Krylov iterates are the same),
  the Refresh counters, the last linear solve's iteration count, folded iterates.

``mark`` records the TS scalars at the top of every loop iteration (microseconds); a step
that fails because the run is stopping (a signal fails its solves on purpose) has already
rotated TSBDF's history and overwritten TSTHETA's X0: ``rewind`` puts them back, so that a
checkpoint written after it holds the boundary before that step.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from run.solvers.tsshim import shim


_FFI = []


def _ffi():
    if not _FFI:
        import cffi
        _FFI.append(cffi.FFI())
    return _FFI[0]


@dataclass
class TSMark:
    """The TS's scalars at a step boundary (process-local: ``bdf_ptrs`` are addresses)."""

    kind: str                                  # "bdf", "theta" or "plain"
    reals: list = field(default_factory=list)  # ptime, time_step, ptime_prev, ..._rollback
    ints: list = field(default_factory=list)   # steps, snes_its, ksp_its, reject, failures,
    #                                             steprestart, steprollback, just-decreased
    bdf_kn: list | None = None
    bdf_time: list | None = None
    bdf_ptrs: list | None = None

    def header(self) -> dict:
        return {"kind": self.kind, "reals": [float(r) for r in self.reals],
                "ints": [int(i) for i in self.ints], "bdf_kn": self.bdf_kn,
                "bdf_time": self.bdf_time}


def _kind(ts) -> str:
    t = ts.getType()
    if t == "bdf":
        return "bdf"
    if t in ("beuler", "theta", "cn"):
        return "theta"
    return "plain"


def mark(ts) -> TSMark:
    lib, ffi = shim(), _ffi()
    r, i = ffi.new("double[4]"), ffi.new("long long[8]")
    lib.gf_ts_get(ts.handle, r, i)
    m = TSMark(_kind(ts), list(r), list(i))
    if m.kind == "bdf":
        kn, tm, p = ffi.new("long long[2]"), ffi.new("double[8]"), ffi.new("intptr_t[8]")
        lib.gf_bdf_get(ts.handle, kn, tm)
        lib.gf_bdf_ptrs(ts.handle, p, 0)
        m.bdf_kn, m.bdf_time, m.bdf_ptrs = list(kn), list(tm), list(p)
    return m


def _set_scalars(ts, m: TSMark):
    lib, ffi = shim(), _ffi()
    lib.gf_ts_set(ts.handle, ffi.new("double[4]", m.reals), ffi.new("long long[8]", m.ints))
    if m.kind == "bdf":
        lib.gf_bdf_set(ts.handle, ffi.new("long long[2]", m.bdf_kn),
                       ffi.new("double[8]", m.bdf_time))


def rewind(ts, m: TSMark):
    """Undo what a failed step did to the TS since ``m`` (see the module doc)."""
    lib, ffi = shim(), _ffi()
    _set_scalars(ts, m)
    if m.kind == "bdf":
        lib.gf_bdf_ptrs(ts.handle, ffi.new("intptr_t[8]", m.bdf_ptrs), 1)
    elif m.kind == "theta" and not m.ints[6]:
        # the step began with vec_sol_prev := X0, X0 := y_n; y_{n-1} is in vec_sol_prev
        tmp = ts.getSolution().duplicate()
        if lib.gf_theta_vec(ts.handle, 1, tmp.handle, 0) == 0:
            lib.gf_theta_vec(ts.handle, 0, tmp.handle, 1)


def history(ts, m: TSMark) -> dict:
    """Copies of the scheme's stored states at the boundary ``m`` (after ``rewind``)."""
    lib = shim()
    x = ts.getSolution()
    out = {}
    if m.kind == "bdf":
        for j in range(1, min(int(m.bdf_kn[1]), 7) + 1):
            v = x.duplicate()
            if lib.gf_bdf_vec(ts.handle, j, v.handle, 0) == 0:
                out[f"bdf_work{j}"] = v
    elif m.kind == "theta":
        for which, name in ((0, "theta_X0"), (1, "theta_prev")):
            v = x.duplicate()
            if lib.gf_theta_vec(ts.handle, which, v.handle, 0) == 0:
                out[name] = v
    return out


def restore(ts, header: dict, vectors: dict):
    """Put a boundary's scalars (``TSMark.header``) and stored states back into a TS that
    was set up like the one that wrote them."""
    lib = shim()
    kind = _kind(ts)
    if kind != header["kind"]:
        raise ValueError(f"the time scheme is {kind}, the checkpoint's {header['kind']}")
    m = TSMark(kind, header["reals"], header["ints"], header.get("bdf_kn"),
               header.get("bdf_time"))
    _set_scalars(ts, m)
    if kind == "bdf":
        for name, v in vectors.items():
            if name.startswith("bdf_work"):
                lib.gf_bdf_vec(ts.handle, int(name[8:]), v.handle, 1)
    elif kind == "theta":
        for which, name in ((0, "theta_X0"), (1, "theta_prev")):
            if name in vectors:
                lib.gf_theta_vec(ts.handle, which, vectors[name].handle, 1)


class Checkpointable:
    """The time stepper's part of a checkpoint (run.solvers.stepper.TimeStepper inherits
    it): marking boundaries, the boundary's state, continuing from one, and where the
    preconditioner was assembled."""

    def init_boundary(self):
        self._mark = None           # TSMark at the loop's boundary
        self._stepped = False       # a step was tried since the mark
        self.checkpointing = False  # set by the run: mark the boundaries
        self._P_at = None           # (x, xdot, shift) of the last assembly of P
        self._P_first = None        # (x, xdot, shift) of the first factored matrix

    def _P_built(self, x, xdot, shift):
        """Keep where P was assembled: a restart assembles it there again (stepstate)."""
        if self._P_first is None:
            self._P_first = (x.copy(), xdot.copy(), float(shift))
        if self._P_at is None:
            self._P_at = (x.duplicate(), xdot.duplicate(), 0.0)
        x.copy(self._P_at[0])
        xdot.copy(self._P_at[1])
        self._P_at = (self._P_at[0], self._P_at[1], float(shift))

    # -- checkpoints (run.solvers.stepstate) -------------------------------------------------
    @property
    def marked(self) -> bool:
        """A boundary has been marked (there is a state to checkpoint)."""
        return self._mark is not None

    def mark(self):
        """At the top of the time loop (a step boundary): what a checkpoint would hold."""
        if not self.checkpointing:
            return
        self._stepped = False
        self._mark = mark(self.ts)
        self._mark_its = self.ts.getSNES().getKSP().getIterationNumber()
        self._mark_tangled = self.tangled_iterates

    def boundary_state(self, undo: bool) -> tuple[dict, dict]:
        """(header, vectors) of the last marked boundary; ``undo``: a failed step came
        after it (the run is stopping), undo what it did to the TS first (rewind)."""
        m = self._mark
        if undo and self._stepped:
            rewind(self.ts, m)
            self._stepped = False
        self.restore()
        vecs = history(self.ts, m)
        vecs["y"] = self.x
        header = {"ts": m.header(), "refresh": self.refresh.state(self._mark_its),
                  "tangled_iterates": self._mark_tangled, "P_shift": None}
        if self._P_at is not None:
            vecs["P_x"], vecs["P_xdot"] = self._P_at[0], self._P_at[1]
            header["P_shift"] = self._P_at[2]
        header["P_first_shift"] = None
        if self._P_first is not None:
            vecs["P_first_x"], vecs["P_first_xdot"] = self._P_first[0], self._P_first[1]
            header["P_first_shift"] = self._P_first[2]
        return header, vecs

    def resume(self, header: dict, vecs: dict):
        """Continue from a boundary written by ``boundary_state`` (same scene and scheme)."""
        vecs["y"].copy(self.x)
        restore(self.ts, header["ts"], vecs)
        self.refresh.set_state(list(header["refresh"]))
        self.tangled_iterates = int(header["tangled_iterates"])
        if header.get("P_first_shift") is not None:
            self._replay_analysis(vecs["P_first_x"], vecs["P_first_xdot"],
                                  header["P_first_shift"])
        if header["P_shift"] is not None and self.P_mat is not None:
            self._assemble_at(self.P_mat, vecs["P_x"], vecs["P_xdot"], header["P_shift"])
            self._P_built(vecs["P_x"], vecs["P_xdot"], header["P_shift"])
        self._load(self.x)
        self.remember()

    def _assemble_at(self, M, x, xdot, shift):
        self._load(x, xdot)
        self.p.shift.value = shift
        self.p.update_constraints()
        self.p.assemble_jacobian(M)

    def _replay_analysis(self, x, xdot, shift):
        """Factor the first factored matrix again: a direct solver's analysis (MUMPS: the
        ordering, and the permutation and scaling it computes from the values) is done at
        the first factorization and kept for the run; every later factorization of the
        same pattern is numerical only. Without this the restarted run's analysis would be
        of another matrix, and its factors differ at round-off."""
        M = self.P_mat if self.P_mat is not None else self.J_mat
        self._assemble_at(M, x, xdot, shift)
        self._P_first = (x.copy(), xdot.copy(), float(shift))
        pc = self.woodbury.inner if self.woodbury is not None else \
            self.ts.getSNES().getKSP().getPC()
        if pc.getType() not in ("lu", "cholesky"):
            return
        pc.setOperators(M, M)
        pc.setUp()

