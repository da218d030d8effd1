r"""gaugeflow's public API for extension scripts and tests (kept small; README "Extension
scripts"). Nothing here imports dolfinx at import time, so a script can call ``main()``,
which starts PETSc (petsc4py.init with the command line) before dolfinx is loaded.

Energy terms
    EnergyTerm       base class: ``name``, ``formula``, ``coefficients`` (constructor
                     keywords), ``kinds`` (field kinds it applies to), ``needs``
                     ("field", "normal_field", "mean_curvature"), ``flat`` (defined on the
                     flat rectangle), and ``density(geo, q)`` -> a UFL scalar per unit area
    register_term    adds a term class to TERMS after checking its definition (one line
                     and exit 2 if it cannot be registered); a scene then asks for it with
                     [terms.NAME] coefficient = value (and --set terms.NAME.coefficient=v),
                     checked like [energy] keys: every coefficient without a constructor
                     default is required; a coefficient named like an [energy] key (L, K,
                     kappa, ...) has its bounds, others those of the class's ``bounds``
                     {name: (lo, hi)}, else any finite number; no term twice
    TERMS, make_term the registry and a constructor from numbers (checked the same way)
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
from forms.energies import Energy, EnergyTerm, TERMS                 # noqa: F401
from forms.energies import make_term as _make_term, register_term as _register_term
from forms.fields import KINDS                                    # noqa: F401
from gauges import FAMILIES, pairs                                 # noqa: F401
from run.verify import (gauge_identity, residual_jacobian_remainders, short_run,  # noqa: F401
                     taylor_rate, taylor_remainders)


def load_scene(path, overrides=()):
    from run import scene
    return scene.load(path, list(overrides))


def main(argv=None, prog: str | None = None, description: str | None = None):
    """Run a scene exactly as ``python3 -m run`` does (exit codes, one-line errors, output
    folder rules) and exit with its code; call it at the end of an extension script as
    ``main(prog=__file__)``: --help then names the script and shows ``description`` (default:
    the script's docstring) before what every run shares."""
    from run.process import cli
    from run.__main__ import main as run_main
    name = None
    if prog is not None:
        import os
        sys.argv[0] = os.path.basename(prog)
        rel = os.path.relpath(prog)
        name = "python3 " + (rel if not rel.startswith("..") else os.path.abspath(prog))
        if description is None:
            description = getattr(sys.modules.get("__main__"), "__doc__", None)
    cli.exit_after(run_main(argv, prog=name, description=description), teardown=True)


def register_term(cls):
    """forms.energies.register_term for an extension script: a definition that cannot be
    registered (forms.energies.check_definition) ends the script with one line, exit 2."""
    from forms.energies import TermDefinitionError
    try:
        return _register_term(cls)
    except TermDefinitionError as err:
        from run.process import cli
        from run.process.errors import InputError
        why = str(err)

        def fail(ctx):
            raise InputError(f"{sys.argv[0]}: cannot register the {why}")
        cli.exit_after(cli.guarded(fail, script=True))


def make_term(name: str, const=float, **values):
    """A registered term from numbers checked as a scene's [terms.NAME] table is
    (run.scene.terms.term_coefficients: required coefficients, bounds); an InputError says
    what is wrong."""
    from run.scene.terms import term_coefficients
    from run.process.errors import InputError
    if name not in TERMS:
        raise InputError(f"no energy term {name!r} is registered (known: {', '.join(TERMS)})")
    return _make_term(name, const, **term_coefficients(name, values))


def surfaces():
    from run.surfaces import SURFACES
    return SURFACES


__all__ = ["Energy", "EnergyTerm", "TERMS", "make_term", "register_term", "KINDS", "FAMILIES",
           "pairs", "gauge_identity", "residual_jacobian_remainders", "short_run", "taylor_rate",
           "taylor_remainders", "load_scene", "main", "surfaces"]
