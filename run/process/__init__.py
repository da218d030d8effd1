"""Process plumbing: what every entry point needs around the physics.

The errors that reach the user as one line and an exit code (errors, cli), the system Python
and the PETSc command line (bootstrap), signals and the watchdog of a killed run, the JIT
cache that an interruption cannot break, PETSc options under the solver's prefix, and every
DOLFINx 0.5 <-> 0.9 difference (compat). Nothing here knows scenes, forms or the flow.

Importing this package imports nothing heavy: entry points use ``bootstrap`` before PETSc
and dolfinx are loaded.
"""
