"""The well-posedness check on closed surfaces (run/driver/stability.py, issue 21 item 5):
the principal symbol C(n) = E^T B_Phi(n) B_Psi(n)^T E evaluated in the tangent plane at the
quadrature points, in a local orthonormal frame, is the flat symbol, so that the pairs the
README says are stopped at t = 0 are stopped on the sphere too, with the same reason."""
from __future__ import annotations

import numpy as np
import pytest

from conftest import ROOT
from forms.fields import KINDS
from forms.flow import FlowModel
from gauges import FAMILIES, consistent
from run import scene as scene_mod
from run.driver import checks
from run.driver.stability import min_real_eig, symbol, tangent_frames

FO_SPHERE = ROOT / "run/scenes/sphere_fo_helfrich.toml"
SMALL = ["surface.refinement=1", "time.t_end=2e-3", "output.vtk=false", "output.plots=false",
         "output.progress=1e9"]


def _pairs(kind):
    fam = FAMILIES[KINDS[kind].order]
    return [(g, t) for g in fam.GAUGES.values() for t in fam.TIME_DERIVATIVES.values()
            if not consistent(g, t)]


def _random_planes(rng, P):
    """Unit normals, a non-orthonormal tangent basis X_xi of each plane, and an orthonormal
    frame F0 of it chosen independently (rotated against tangent_frames' by a random angle)."""
    n = rng.normal(size=(P, 3))
    n /= np.linalg.norm(n, axis=1)[:, None]
    Pm = np.eye(3)[None] - np.einsum("pi,pj->pij", n, n)
    X_xi = np.einsum("pij,pjk->pik", Pm, rng.normal(size=(P, 3, 2)))
    e1 = np.einsum("pij,pj->pi", Pm, rng.normal(size=(P, 3)))
    e1 /= np.linalg.norm(e1, axis=1)[:, None]
    F0 = np.stack([e1, np.cross(n, e1)], axis=2)
    return n, X_xi, F0


def test_tangent_frames_are_orthonormal_oriented_and_tangent():
    rng = np.random.default_rng(0)
    n, X_xi, _ = _random_planes(rng, 50)
    F = tangent_frames(X_xi, 1.3 * n)      # n_h is not normalized
    assert np.allclose(np.einsum("pia,pib->pab", F, F), np.eye(2)[None], atol=1e-13)
    assert np.abs(np.einsum("pia,pi->pa", F, n)).max() < 1e-13
    assert np.allclose(np.cross(F[:, :, 0], F[:, :, 1]), n, atol=1e-13)


@pytest.mark.parametrize("kind", ["vector", "qtensor", "tensor"])
def test_the_symbol_in_a_tangent_plane_is_the_flat_symbol(kind):
    """A flat field and wave direction drawn in a tangent plane (frame F0) and read back in
    the check's own frame (tangent_frames): every pair's eigenvalues are the flat ones."""
    rng = np.random.default_rng(1)
    P = 40
    k = KINDS[kind]
    n, X_xi, F0 = _random_planes(rng, P)
    E = k.symbol_basis
    qf = (rng.normal(size=(P, E.shape[0])) @ E @ E.T).reshape((P,) + k.shape(2))
    a = rng.uniform(0, np.pi, P)
    nf = np.stack([np.cos(a), np.sin(a)], 1)
    if kind == "vector":
        q3 = np.einsum("pia,pa->pi", F0, qf)
    else:
        q3 = np.einsum("pia,pab,pjb->pij", F0, qf, F0)
    F = tangent_frames(X_xi, n)
    ql = k.in_frame(q3, F)
    nl = np.einsum("pia,pi->pa", F, np.einsum("pia,pa->pi", F0, nf))   # the same direction
    for g, t in _pairs(kind):
        flat = min_real_eig(symbol(k, g, t, qf, nf))
        local = min_real_eig(symbol(k, g, t, ql, nl))
        assert np.allclose(local, flat, atol=1e-12), (g.name, t.name)


def test_the_ill_posed_pairs_are_the_flat_ones_on_a_sphere_with_the_same_eigenvalue():
    """The pairs the README names: (upper, lower), (lower, upper) for vectors with
    -(q.n)^2, (upper-upper, lower-lower) and back for Q-tensors with -|q|^2 for every n."""
    rng = np.random.default_rng(2)
    P = 200
    x = rng.normal(size=(P, 3))
    x /= np.linalg.norm(x, axis=1)[:, None]
    Pm = np.eye(3)[None] - np.einsum("pi,pj->pij", x, x)
    F = tangent_frames(np.einsum("pij,pjk->pik", Pm, rng.normal(size=(P, 3, 2))), x)
    d = np.einsum("pij,pj->pi", Pm, np.stack([-x[:, 1], x[:, 0], 0.3 + 0 * x[:, 0]], 1))
    d /= np.linalg.norm(d, axis=1)[:, None]
    fields = {"vector": d, "qtensor": np.einsum("pi,pj->pij", d, d) - 0.5 * Pm}
    ill = {"vector": {("upper", "lower"), ("lower", "upper")},
           "qtensor": {("upper-upper", "lower-lower"), ("lower-lower", "upper-upper")}}
    ang = np.pi * np.arange(36) / 36
    for kind, q3 in fields.items():
        k = KINDS[kind]
        q = k.in_frame(q3, F)
        q2 = np.sum(q.reshape(P, -1) ** 2, axis=1)
        for g, t in _pairs(kind):
            w = np.min([min_real_eig(symbol(k, g, t, q, np.tile([np.cos(a), np.sin(a)], (P, 1))))
                        for a in ang], axis=0) / q2
            if (g.name, t.name) in ill[kind]:
                # Q: -|q|^2 for every n; vectors: -(q.n)^2, at best among the 36 sampled
                # directions -cos^2(2.5 deg)
                tol = 1e-12 if kind == "qtensor" else 1 - np.cos(np.pi / 72) ** 2 + 1e-12
                assert w.min() >= -1 - 1e-12 and w.max() <= -1 + tol, (g.name, t.name)
            else:
                assert w.min() > -1e-12, (g.name, t.name, w.min())


def test_the_tangential_mobility_of_each_motion():
    m = {mo: FlowModel(energy=None, motion=mo).tangential_mobility for mo in
         ("full", "normal", "none")}
    assert m["full"] == 1.0 and m["none"] == 0.0
    assert m["normal"] == pytest.approx(1 / (1 + FlowModel.normal_penalty))


def _sphere(pair, extra=()):
    return scene_mod.load(str(FO_SPHERE), [f"flow.gauge={pair[0]}",
                                           f"flow.time_derivative={pair[1]}"] + SMALL
                          + list(extra))


@pytest.mark.parametrize("motion", ["full", "normal"])
def test_upper_lower_on_the_moving_sphere_is_judged_like_the_flat_pair(motion, tmp_path):
    """Built on the real problem: the check is on (it was skipped on closed surfaces), its
    symbol is evaluated at the quadrature points in the tangent plane and gives the flat
    eigenvalue -(q.n)^2 / |q|^2 = -1 (36 directions: to cos^2(2.5 deg)); the run stops at
    t = 0 as ill-posed."""
    from run.driver.run import Run
    from run.driver.stability import SymbolCheck
    from run.problem import build_problem, set_initial_state
    from run.process.errors import RunStopped
    sc = _sphere(("upper", "lower"), [f"flow.motion={motion}"])
    p = build_problem(sc)
    set_initial_state(p, sc)
    sym = SymbolCheck(p)
    assert sym.closed
    w, where = sym.worst()
    assert -1.0 <= w < -0.99 and len(where) == 3
    assert sym.mobility == (1.0 if motion == "full" else pytest.approx(1e-4, rel=1e-3))
    found = [c for c in checks.state_checks(sc, p, None, 0.0) if isinstance(c, checks.WellPosed)]
    assert len(found) == 1
    with pytest.raises(RunStopped) as e:
        Run(sc, tmp_path / "r", echo=lambda *a, **k: None).execute()
    assert e.value.kind == "ill-posed" and e.value.t == 0.0
    assert "(x, y, z)" in str(e.value) and "(q.n)^2" in str(e.value)
    assert ("tangential mobility" in str(e.value)) == (motion == "normal")


def test_a_consistent_and_a_well_posed_inconsistent_pair_on_the_sphere_are_not_stopped():
    from run.driver.stability import SymbolCheck
    from run.problem import build_problem, set_initial_state
    sc = _sphere(("lower", "jaumann"))
    p = build_problem(sc)
    set_initial_state(p, sc)
    w, _ = SymbolCheck(p).worst()
    assert w > -1e-8
    stop = checks.WellPosed(p, sc.flow).check(checks.Step(0, 0, 0, 0, True, (1.0, ())))
    assert stop is None


def test_a_pair_that_cannot_be_judged_stops_and_says_so(monkeypatch):
    """Never silence: where the symbol cannot be evaluated, the check stops at t = 0 with
    the reason (the check's fallback, exercised by making the symbol unavailable)."""
    import run.driver.stability as stability

    def unavailable(problem):
        raise NotImplementedError("no symbol for this test")
    monkeypatch.setattr(stability, "SymbolCheck", unavailable)
    sc = _sphere(("upper", "lower"))
    c = checks.well_posedness_check(object(), sc.flow)
    assert isinstance(c, checks.NotJudged) and c.at_start
    stop = c.check(checks.Step(0.0, 0.0, 0.0, 0.0, True, (1.0, ())))
    assert stop.kind == "not-judged" and "cannot be judged" in str(stop)
    assert "no symbol for this test" in str(stop) and "check_well_posed = false" in str(stop)
