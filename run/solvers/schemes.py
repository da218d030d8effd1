"""Time schemes by name, as PETSc TS settings (any of them can be overridden from the
command line with -gf_ts_type ..., the options prefix of the solver being ``gf_``).

Two kinds of step. The *fully implicit* schemes solve the step's nonlinear equations
F(t_{n+1}, y_{n+1}, (y_{n+1} - sum_j a_j y_{n-j}) / (beta tau)) = 0 with Newton to the SNES
tolerances. The *linearly implicit* ones (``iterations`` = m >= 1) take m iterations of the
simplified Newton method from TS's predictor y~ (y_n for Euler, the extrapolation of the last
k + 1 states for BDF-k) with the Jacobian J(y~) of that step, built once:

    J(y~) d_i = -F(y_i),   y_{i+1} = y_i + d_i,   i = 0 .. m-1,   y_0 = y~.

(That is the assembled operator, lagged. Under the matrix-free operator PETSc differences the
residual at the current iterate, so the iterations are Newton's with the preconditioner of
y~: the same order, another scheme.) m = 1 is the linearly implicit scheme of Dziuk, Barrett-Garcke-Nuernberg and Akrivis-Lubich
(geometry and coefficients at the predictor, one linear solve per step): the residual left is
F(y_1) = O(|y_1 - y~|^2) = O(tau^2) against the O(tau^{k+1}) local error for Euler, the order
k of the BDF when y~ has error O(tau^k). Every further iteration reuses the factorization and
multiplies that residual by another O(tau). With a stiff global penalty (the area and volume
constraints, modulus s E0/Q0 with s = 1e6) the one-iteration residual is that modulus times
the second variation of Q along the step: m = 2 removes it (on the FO-Helfrich sphere with
m = 1 the predicted dissipation rose to 800 against a measured rate of -0.9 by t = 0.08, the
energy law off by 5.7e4 % over the run; with m = 2 it holds as with Newton). Where they pay
and where not: docs/linear_implicit.md.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from gauges.registry import Registry


@dataclass(frozen=True)
class Scheme:
    name: str
    order: int
    description: str
    options: dict = field(default_factory=dict)
    #: simplified-Newton iterations of a linearly implicit step (0: Newton to convergence)
    iterations: int = 0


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

# Linearly implicit: one Jacobian per step, at the predictor, and m iterations on it
for _name, _k, _opts in (("euler", 1, {"ts_type": "beuler"}),
                         ("bdf2", 2, {"ts_type": "bdf", "ts_bdf_order": 2})):
    SCHEMES.register(Scheme(
        f"linear-{_name}", _k, f"linearly implicit {_name} (one Jacobian per step at TS's "
        "predictor, 2 simplified-Newton iterations on it)", dict(_opts), iterations=2))
