"""The PETSc options of a time stepper, under the solver's prefix: gaugeflow's defaults for
the DAE (run.process.petsc_options.DEFAULT_PETSC), the linear solver's preset
(run.solvers.linear), the time scheme's (run.solvers.schemes), and what the Jacobian's
structure asks for. The scene's [petsc] table and the command line win over all of them."""
from __future__ import annotations

from run.process import petsc_options

#: the linearly implicit steps (run.solvers.schemes, ``iterations``): the Jacobian once per
#: step (a lag above any iteration count; the lag restarts at every nonlinear solve), full
#: steps (the iterations are the scheme, not a globalization) and accurate linear solves
#: (the forcing terms of inexact Newton would be the scheme's error here)
LINEARLY_IMPLICIT = {"snes_lag_jacobian": 1000, "snes_linesearch_type": "basic",
                     "snes_ksp_ew": "false", "ksp_rtol": 1e-5,
                     "ksp_atol": 1e-11}


def stepper_options(problem, scheme, adaptive: bool, dt_min: float, dt_max: float, linear,
                    matrix_free: bool, plain_lu: bool, petsc_table: dict):
    """(options set for the TS's set-up, options that stay in the database for the run).

    ``plain_lu``: a fresh factorization at every Newton iteration without a rank-one shell
    (KSP preonly); ``petsc_table``: the scene's [petsc] entries (their pc_type decides
    whether the factorization options apply)."""
    defaults = dict(petsc_options.DEFAULT_PETSC)
    persistent = {}
    if plain_lu:
        defaults["ksp_type"] = "preonly"
    preset = linear.options(problem) if linear is not None else {}
    defaults.update(preset)
    if problem.constraints:
        # a stiff penalty dominates the residual norm: the first Newton step raises it on its
        # way to the solution, and backtracking on that norm crawls; full Newton steps, and
        # the time step control retries with a smaller step if Newton fails
        defaults["snes_linesearch_type"] = "basic"
    solver = petsc_options.lu_solver_type()
    chosen_pc = petsc_options.command_line_options().get(
        problem.prefix + "pc_type", petsc_table.get("pc_type", preset.get("pc_type", "lu")))
    if solver and chosen_pc in ("lu", "cholesky"):
        defaults["pc_factor_mat_solver_type"] = solver
        if solver == "mumps":
            # MUMPS sizes its workspace from the analysis; numerical pivoting on strongly
            # compressed cells can need more (INFOG(1) = -9, then DIVERGED_LINEAR_SOLVE):
            # allow 200 % more than estimated instead of MUMPS's default 20-35 %
            persistent["mat_mumps_icntl_14"] = 200
    if matrix_free:
        defaults["snes_mf_operator"] = "true"
        # Eisenstat-Walker forcing terms: a finite-difference operator is accurate to ~1e-8
        # relative, and GMRES asked for 1e-8 breaks down near convergence
        defaults["snes_ksp_ew"] = "true"
        # with inexact (EW) linear solves a small Newton update does not mean convergence:
        # judge by the residual only
        defaults["snes_stol"] = 1e-15
    # the sub-solvers of a fieldsplit preconditioner read their options when it is first set
    # up, at the first linear solve, and MUMPS reads its controls at every factorization:
    # those stay in the database for the run
    for k in [k for k in defaults if k.startswith(("fieldsplit_", "mat_mumps_"))]:
        persistent[k] = defaults.pop(k)
    defaults.update(scheme.options)
    if scheme.iterations:
        defaults.update(LINEARLY_IMPLICIT)
    defaults["ts_adapt_type"] = "basic" if adaptive else "none"
    defaults["ts_adapt_dt_min"] = dt_min
    defaults["ts_adapt_dt_max"] = dt_max
    return defaults, persistent


#: TS options whose effect gaugeflow decides itself -- the time loop calls TSStep (not
#: TSSolve), sets every step's size and lands on the snapshots and t_end
#: (run.driver.timeloop), and the tolerances and step bounds come from the scene -- so that
#: given under the prefix they would change nothing, or only half of what they say: refused,
#: with what to set instead
_LOOP = "gaugeflow's time loop steps the TS itself"
OVERRIDDEN = {
    "ts_max_time": f"{_LOOP} to time.t_end: set time.t_end",
    "ts_max_steps": f"{_LOOP}: set limits.max_steps",
    "ts_exact_final_time": f"{_LOOP} and lands exactly on every snapshot and on time.t_end",
    "ts_init_time": f"{_LOOP} from t = 0",
    "ts_dt": f"{_LOOP} and sets its steps: set time.dt",
    "ts_rtol": "the tolerances are the scene's (per block, time.error_control): set time.rtol",
    "ts_atol": "the tolerances are the scene's (per block, time.error_control): set time.atol",
    "ts_adapt_dt_min": "the run's own step check reads time.dt_min: set time.dt_min",
    "ts_adapt_dt_max": f"{_LOOP} and caps every step at time.dt_max: set time.dt_max",
}
#: ... and for a linearly implicit scheme (its SNES convergence test is the scheme)
OVERRIDDEN_LINEARLY_IMPLICIT = {
    "snes_convergence_test": "the linearly implicit scheme sets its own test (its fixed "
                             "iteration count): use time.scheme = \"euler\" or \"bdf2\" for "
                             "Newton to convergence",
}


def overridden_option(prefix: str, petsc_table: dict, scheme) -> str | None:
    """The one line for the first option the user gave (command line or the scene's [petsc]
    table) that gaugeflow overrides (OVERRIDDEN), or None."""
    given = {k[len(prefix):]: f"-{k}" for k in petsc_options.command_line_options()
             if k.startswith(prefix)}
    given.update({k: f"[petsc] {k}" for k in petsc_table if k not in given})
    table = dict(OVERRIDDEN, **(OVERRIDDEN_LINEARLY_IMPLICIT if scheme.iterations else {}))
    for name, where in given.items():
        if name in table:
            return (f"{where} would have no effect: {table[name]} "
                    "(run/solvers/options.py, OVERRIDDEN)")
    return None


def scheme_used(ts, prefix: str, scene_scheme) -> dict:
    """What PETSc really steps with after TSSetFromOptions (the scene's time.scheme, or a
    -gf_ts_type / -gf_ts_bdf_order override): summary.json's ``scheme``. Call while the
    options are in the database (TSBDF's order is read from it: petsc4py has no getter;
    PETSc's default order is 2)."""
    from petsc4py import PETSc
    kind = ts.getType()
    order = {"beuler": 1, "cn": 2, "theta": 1}.get(kind)
    if kind == PETSc.TS.Type.BDF:
        order = PETSc.Options().getInt(prefix + "ts_bdf_order", 2)
    used = {"ts_type": kind, "order": order,
            "adapt": PETSc.Options().getString(prefix + "ts_adapt_type", "basic"),
            "scene_scheme": scene_scheme.name}
    expected = (scene_scheme.options.get("ts_type"), scene_scheme.options.get("ts_bdf_order",
                                                                              order))
    used["as_scene"] = (kind, order) == expected
    return used
