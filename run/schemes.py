"""Time schemes by name, as PETSc TS settings (any of them can be overridden from the
command line with -gf_ts_type ..., the options prefix of the solver being ``gf_``)."""
from __future__ import annotations

from dataclasses import dataclass, field

from gauges.registry import Registry


@dataclass(frozen=True)
class Scheme:
    name: str
    order: int
    description: str
    options: dict = field(default_factory=dict)


SCHEMES = Registry("time scheme")
SCHEMES.register(Scheme("euler", 1, "implicit Euler (TSBEULER), the paper's scheme",
                        {"ts_type": "beuler"}))
SCHEMES.register(Scheme("bdf2", 2, "variable-step BDF2 (TSBDF, order 2)",
                        {"ts_type": "bdf", "ts_bdf_order": 2}))
