r"""gaugeflow's public API for extension scripts and tests (kept small; README "Extension
scripts"). Nothing here imports dolfinx at import time, so a script can call ``main()``,
which starts PETSc (petsc4py.init with the command line) before dolfinx is loaded.

Energy terms
    EnergyTerm       base class: ``name``, ``formula``, ``coefficients`` (constructor
                     keywords), ``kinds`` (field kinds it applies to), ``needs``
                     ("field", "normal_field", "mean_curvature"), ``flat`` (defined on the
                     flat rectangle), and ``density(geo, q)`` -> a UFL scalar per unit area
    register_term    adds a term class to TERMS; a scene then asks for it with
                     [terms.NAME] coefficient = value (and --set terms.NAME.coefficient=v)
    TERMS, make_term the registry and a constructor from numbers
    fields           forms.fields: ``fields.of(geo)`` is the field kind of the forms being
                     built (tangential(), gradient_norm2(), norm2(), value())
Geometry (in ``density``): geo.P_field, geo.n_field, geo.shape_operator(), geo.g_inv,
    geo.d_xi(), geo.grad_S(), geo.tangential(), geo.dA (see forms.geometry)
Running
    main(argv=None, prog=...)  the command line of ``python3 -m run`` (scene, --set, --out,
                     --overwrite, PETSc options -gf_...), with the script's terms registered
    load_scene(path, overrides)  a validated scene
Checks (run.verify)
    taylor_rate, taylor_remainders, gauge_identity, short_run,
    residual_jacobian_remainders (the residual against its compiled Jacobian)
Registries
    KINDS (field kinds), FAMILIES (gauges and time derivatives by tensor order), SURFACES
"""
from __future__ import annotations

import sys

from forms import fields                                           # noqa: F401
from forms.energies import (Energy, EnergyTerm, TERMS, make_term,  # noqa: F401
                            register_term)
from forms.fields import KINDS                                    # noqa: F401
from gauges import FAMILIES, pairs                                 # noqa: F401
from run.verify import (gauge_identity, residual_jacobian_remainders, short_run,  # noqa: F401
                     taylor_rate, taylor_remainders)


def load_scene(path, overrides=()):
    from run import scene
    return scene.load(path, list(overrides))


def main(argv=None, prog: str | None = None):
    """Run a scene exactly as ``python3 -m run`` does (exit codes, one-line errors, output
    folder rules) and exit with its code; call it at the end of an extension script."""
    from run.process import cli
    from run.__main__ import main as run_main
    if prog is not None:
        import os
        sys.argv[0] = os.path.basename(prog)
    cli.exit_after(run_main(argv), teardown=True)


def surfaces():
    from run.surfaces import SURFACES
    return SURFACES


__all__ = ["Energy", "EnergyTerm", "TERMS", "make_term", "register_term", "KINDS", "FAMILIES",
           "pairs", "gauge_identity", "residual_jacobian_remainders", "short_run", "taylor_rate",
           "taylor_remainders", "load_scene", "main", "surfaces"]
