"""How the DAE F(t, y, ydot) = 0 is stepped: PETSc TS driven one step at a time
(stepper), the time schemes by name (schemes: fully and linearly implicit) and the linear
solvers of the Newton steps by name (linear), as PETSc options under the solver's prefix;
jacobian (reuse, the constraints' rank-one part) and woodbury (that part in the LU).

The registries here are what a scene names (time.scheme, solver.linear), so they sit below
the scene wing; the stepper works on any problem with the residual/Jacobian interface of
run.problem.GradientFlow. Importing ``schemes`` or ``linear`` does not start PETSc.
"""
