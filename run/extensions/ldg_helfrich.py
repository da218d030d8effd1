r"""Landau-de Gennes-Helfrich: a surface Q-tensor on a moving vesicle, as an extension script.

    python3 run/extensions/ldg_helfrich.py run/scenes/sphere_ldg_helfrich.toml [--set ...]
    mpirun -n 2 /usr/bin/python3 run/extensions/ldg_helfrich.py run/scenes/sphere_ldg_helfrich.toml

Written only against gaugeflow's public API (run.api): it defines the curvature coupling of
the thin-film surface Landau-de Gennes energy as a new energy term in UFL, registers it, and
runs a scene through gaugeflow's own command line. The energy of the scene is

    E = L/2 ||grad_S q||^2 + a/2 tr q^2 + c/4 (tr q^2)^2 + kappa/2 ||H||^2        (package)
        - 3 L beta <B^2, q> + 9/4 L beta^2 ||B||^2                              (this file)

The surface Q-tensor energy is the thin-film limit of Nitschke, Nestler, Praetorius, Loewen,
Voigt, Proc. R. Soc. A 474 (2018) 20170686, as used with Helfrich bending in Nitschke,
Reuther, Voigt, Proc. R. Soc. A 476 (2020) 20200313 (paper §sec:example_tensor). Its
distortion part is F_d = L/2 \int ||nabla q||^2 + 2 ||B q||^2 - 6 beta <B^2, q>
+ 9/2 beta^2 ||B||^2, beta the normal-normal eigenvalue of the 3D Q-tensor (anchoring): the
first two terms are gaugeflow's ``elastic`` and ``extrinsic`` (L/2 (|II q|^2 + |q II|^2) =
L |B q|^2 for symmetric q), the last two are ``LdGCurvatureCoupling`` below. (We took these
terms from the 2018 derivation; the equation numbers of the published papers could not be
checked from this offline machine. The beta-dependence of the thermotropic part only shifts
a, which the scene's energy.a already is.)
"""
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2]))   # the gaugeflow checkout
import run  # noqa: E402

run.bootstrap_script(__file__)
from run import api  # noqa: E402
import ufl  # noqa: E402


@api.register_term
class LdGCurvatureCoupling(api.EnergyTerm):
    r"""-3 L beta <B^2, q> + 9/4 L beta^2 |B|^2 per unit area, B the shape operator
    (api: geo.shape_operator(), from the continuous normal n_h). <B^2, q> couples the
    director to the direction of larger curvature; on a sphere B^2 = P/R^2 and
    <B^2, q> = tr q / R^2 = 0, so only a deformed shape feels it."""

    name = "ldg_coupling"
    formula = "-3 L beta <B^2, q> + 9/4 L beta^2 |B|^2"
    coefficients = ("L", "beta")
    kinds = ("qtensor",)
    needs = ("field", "normal_field")
    flat = False
    # L is energy.L's elastic constant (its bounds); beta, the normal-normal eigenvalue of the
    # 3D Q-tensor, is of the order of the scalar order S (-S/3 for a uniaxial in-plane
    # director): |beta| > 10 would make the coupling outweigh the elastic energy 100-fold
    bounds = {"beta": (-10.0, 10.0)}

    def __init__(self, L, beta):
        super().__init__(L=L, beta=beta)
        self.L, self.beta = L, beta

    def density(self, geo, q):
        B = geo.shape_operator()
        qt = api.fields.of(geo).tangential(geo, q)
        return (-3.0 * self.L * self.beta * ufl.inner(B * B, qt)
                + 2.25 * self.L * self.beta ** 2 * ufl.inner(B, B))


if __name__ == "__main__":
    api.main(prog=__file__)       # --help shows this file's docstring
