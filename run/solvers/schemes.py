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
# Higher orders (docs/accuracy.md, work-precision): BDF3-5 are not A-stable but A(alpha)-stable
# with alpha = 86, 73 and 52 degrees, which contains the real spectrum of a gradient flow's
# linearization; like BDF2 they need one Newton solve per step of the full DAE (mu and the
# auxiliary blocks stay algebraic, index 1), and their step control ramps the order up from 1.
for _k, _alpha in ((3, 86), (4, 73), (5, 52)):
    SCHEMES.register(Scheme(f"bdf{_k}", _k, f"variable-step BDF{_k} (TSBDF, order {_k}; "
                            f"A(alpha)-stable, alpha = {_alpha} degrees)",
                            {"ts_type": "bdf", "ts_bdf_order": _k}))
