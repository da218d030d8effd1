"""Verification ladder for fields of order 0 and 2 (scalar, 2-tensor, Q-tensor):
registry algebra, the gauge identities through the public checks (run.api), the gauge stress
table, Taylor remainders of every new energy term, the residual against its Jacobian for all
36 tensor pairs, Q^2 S preserved along the flow, the ill-posed tensor pairs, the extrinsic
energy against its closed form on a sphere."""
from __future__ import annotations


import numpy as np
import pytest

from forms.energies import Energy, make_term
from gauges import FAMILIES, pairs
from gauges import tensor as tg
from run import api
from run.process import compat
from run.driver.stability import min_real_eig, tensor_symbol

from conftest import make_scene

TENSOR_GAUGES = list(tg.GAUGES)
rng = np.random.default_rng(5)


class _B(np.ndarray):
    @property
    def T(self):
        return np.swapaxes(np.asarray(self), -1, -2).view(_B)


def batched(a):
    return np.asarray(a).view(_B)


def random_q(P, m=2):
    th = rng.uniform(0, np.pi, P)
    d = np.zeros((P, m))
    d[:, 0], d[:, 1] = np.cos(th), np.sin(th)
    S = rng.uniform(0.2, 1.5, P)
    return S[:, None, None] * (np.einsum("pi,pj->pij", d, d) - 0.5 * np.eye(m)[None, :m, :m]
                               * (np.arange(m) < 2)[None, :, None] * (np.arange(m) < 2))


# -- the registry -----------------------------------------------------------------------------
def test_registry_by_order():
    assert list(FAMILIES) == [0, 1, 2]
    assert list(FAMILIES[2].GAUGES) == ["material", "upper-upper", "lower-lower",
                                        "upper-lower", "lower-upper", "jaumann"]
    assert list(FAMILIES[0].GAUGES) == ["material"]
    assert len(pairs(2)) == 36 and len(pairs(1)) == 16 and len(pairs(0)) == 1


def test_jaumann_is_both_averages():
    """eq:jaumann_deformation_derivativ_relation_to_convected_tensor, for general G, q."""
    G = batched(rng.standard_normal((50, 3, 3)))
    q = batched(rng.standard_normal((50, 3, 3)))
    T = {n: np.asarray(g.apply(G, q)) for n, g in tg.GAUGES.items() if n != "material"}
    assert np.abs(T["jaumann"] - 0.5 * (T["upper-upper"] + T["lower-lower"])).max() < 1e-14
    assert np.abs(T["jaumann"] - 0.5 * (T["upper-lower"] + T["lower-upper"])).max() < 1e-14


@pytest.mark.parametrize("name", TENSOR_GAUGES)
def test_which_transports_preserve_Q(name):
    """Symmetric trace-free q stay symmetric trace-free under material and Jaumann only; the
    Galerkin projection gives Pi_Q T = jaumann +- (tr G) q for the fully upper/lower
    transports and = jaumann for the mixed ones (gauges/tensor.py)."""
    G = batched(rng.standard_normal((200, 2, 2)))
    q = batched(random_q(200))
    T = tg.GAUGES[name].apply(G, q)
    T = np.zeros_like(np.asarray(q)) if T is None else np.asarray(T)
    sym_err = np.abs(T - np.swapaxes(T, 1, 2)).max()
    tr_err = np.abs(np.trace(T, axis1=1, axis2=2)).max()
    preserves = sym_err < 1e-12 and tr_err < 1e-12
    assert preserves == (name in tg.PRESERVE_Q), (name, sym_err, tr_err)
    S = 0.5 * (T + np.swapaxes(T, 1, 2))
    PiT = S - 0.5 * np.trace(S, axis1=1, axis2=2)[:, None, None] * np.eye(2)
    A = 0.5 * (np.asarray(G) - np.swapaxes(np.asarray(G), 1, 2))
    J = A @ np.asarray(q) - np.asarray(q) @ A
    divq = np.trace(np.asarray(G), axis1=1, axis2=2)[:, None, None] * np.asarray(q)
    expected = {"material": 0 * J, "jaumann": J, "upper-lower": J, "lower-upper": J,
                "upper-upper": J + divq, "lower-lower": J - divq}[name]
    assert np.abs(PiT - expected).max() < 1e-13


@pytest.mark.parametrize("name", TENSOR_GAUGES)
def test_gauge_stress_table(name):
    """<mu, Psi_1[W] q + q Psi_2^T[W]> = <sigma, G[W]> with the gauge stress of the table
    after eq:L2Grad_strong_tensor (its weak form: -<div sigma, W> = <sigma, grad W>)."""
    mu, q, G = (batched(rng.standard_normal((40, 2, 2))) for _ in range(3))
    mT, qT = np.swapaxes(mu, 1, 2), np.swapaxes(q, 1, 2)
    s_uu = np.asarray(mu @ qT + mT @ q)
    s_ul = np.asarray(mu @ qT - qT @ mu)
    sigma = {"material": 0 * s_uu, "upper-upper": s_uu, "lower-lower": -np.swapaxes(s_uu, 1, 2),
             "upper-lower": s_ul, "lower-upper": -np.swapaxes(s_ul, 1, 2),
             "jaumann": 0.5 * (s_uu - np.swapaxes(s_uu, 1, 2))}[name]
    T = tg.GAUGES[name].apply(G, q)
    lhs = 0 if T is None else np.einsum("pij,pij->p", np.asarray(mu), np.asarray(T))
    rhs = np.einsum("pij,pij->p", sigma, np.asarray(G))
    assert np.abs(lhs - rhs).max() < 1e-13
    if name == "jaumann":
        s_jb = 0.5 * (s_ul - np.swapaxes(s_ul, 1, 2))
        assert np.abs(sigma - s_jb).max() < 1e-13


# -- gauge identities through the public check ---------------------------------------------------
ENERGIES = {
    "tensor": lambda: Energy([make_term("elastic", L=0.7), make_term("landau", a=-0.6, c=1.3)]),
    "qtensor": lambda: Energy([make_term("elastic", L=0.7), make_term("landau", a=-0.6, c=1.3)]),
    "vector": lambda: Energy([make_term("frank_oseen", K=0.7), make_term("double_well", omega=0.5)]),
    "scalar": lambda: Energy([make_term("gradient", K=0.7), make_term("double_well", omega=0.5)]),
}


@pytest.mark.mpi
@pytest.mark.parametrize("kind,gauge", [(k, g) for k in ENERGIES
                                        for g in FAMILIES[api.KINDS[k].order].GAUGES])
def test_gauge_identity(kind, gauge):
    """Carrying q with fixed contravariant (q^{ij}), covariant (q_{ij}) or mixed (q^i_j,
    q_i^j) components -- for vectors q^i, q_i -- changes E exactly by the partial variation
    plus the injected term of the registry's entry (round-off)."""
    err = api.gauge_identity(ENERGIES[kind](), kind, gauge)
    assert err < 1e-10, err


def test_gauge_identity_detects_a_wrong_entry(monkeypatch):
    """The check fails for a registry entry with the wrong sign (it is not vacuous)."""
    g = tg.GAUGES["upper-upper"]
    wrong = tg.TensorTransport(g.name, g.symbol, g.label, lambda G: -G, lambda G: G)
    monkeypatch.setitem(tg.GAUGES, "upper-upper", wrong)
    assert api.gauge_identity(ENERGIES["tensor"](), "tensor", "upper-upper") > 1e-3


# -- Taylor remainders of the new terms ---------------------------------------------------------
FLAT_TERMS = [("elastic", "tensor"), ("elastic", "qtensor"), ("landau", "tensor"),
              ("landau", "qtensor"), ("gradient", "scalar"), ("double_well", "scalar")]
CURVED_TERMS = [("elastic", "qtensor"), ("extrinsic", "qtensor"), ("landau", "qtensor"),
                ("elastic", "tensor"), ("extrinsic", "tensor"), ("gradient", "scalar"),
                ("double_well", "scalar")]


def _term(name):
    cls = api.TERMS[name]
    return make_term(name, **{k: 0.7 - 0.2 * i for i, k in enumerate(cls.coefficients)})


@pytest.mark.mpi
@pytest.mark.parametrize("block", ["u", "q"])
@pytest.mark.parametrize("name,kind", FLAT_TERMS)
def test_taylor_flat(name, kind, block):
    rate = api.taylor_rate(_term(name), block, kind, "flat", h0=1e-2)
    assert rate > 1.9, rate


@pytest.mark.parametrize("block", ["u", "q", "nh"])
@pytest.mark.parametrize("name,kind", CURVED_TERMS)
def test_taylor_curved(name, kind, block):
    rate = api.taylor_rate(_term(name), block, kind, "sphere")
    assert rate > 1.9, rate


# -- the extrinsic part against its closed form on a sphere ---------------------------------------
@pytest.mark.parametrize("kind", ["qtensor", "tensor"])
def test_extrinsic_on_sphere_closed_form(kind):
    """On a sphere of radius R, B = P/R: L/2 (|II q|^2 + |q II|^2) = L/R^2 |q|^2, so
    E_extrinsic = L/R^2 ||q||^2 (the curvature terms of L/2 ||grad_S q||^2 for a tangential
    2-tensor); the discrete value converges to it."""
    errs = []
    for level in (2, 3):
        sc = make_curved(kind, level, radius=1.5)
        p = api_problem(sc)
        E = p.energies()
        q2 = p.measures.scalar(compat.compile_form(
            p.kind.norm2(p.geo, p.kind.value(p.flow.blocks.split(p.y)["q"], 3)) * p.geo.dA))
        Lc = sc.energy.L
        errs.append(abs(E["extrinsic"] - Lc / 1.5 ** 2 * q2) / (Lc / 1.5 ** 2 * q2))
    assert errs[-1] < 0.02
    assert errs[0] / errs[1] > 2.5, errs


def make_curved(kind, level, **surface):
    from run import scene as scene_mod
    field = {"kind": kind}
    if kind == "qtensor":
        field.update(director=["-y", "x + 0.3*z", "0.2*x"], order="1 + 0.2*z")
    else:
        field["initial"] = ["y*y", "-x*y", "0", "-x*y", "x*x", "0.3", "0", "0", "0.1"]
    return scene_mod.validate({
        "surface": {"kind": "sphere", "refinement": level, **surface}, "field": field,
        "energy": {"L": 0.1, "a": -1.0, "c": 2.0}, "flow": {"motion": "none"},
        "time": {"t_end": 0.01, "dt": 1e-3, "adaptive": False},
        "output": {"times": [], "vtk": False, "plots": False, "progress": 1e9}})


def api_problem(sc):
    from run.problem import build_problem, set_initial_state
    p = build_problem(sc)
    set_initial_state(p, sc)
    return p


# -- the residual against the Jacobian, all 36 pairs ----------------------------------------------
def qtensor_scene(**sections):
    base = {"field": {"kind": "qtensor", "initial": [],
                      "director": ["cos(pi/8*sin(pi*y)**2)", "sin(pi/8*sin(pi*y)**2)"],
                      "order": "1 - sin(pi*y)**2/4"},
            "energy": {"L": 0.1, "a": -0.5, "c": 1.0}}
    for k, v in sections.items():
        base.setdefault(k, {}).update(v)
    return make_scene(**base)


@pytest.mark.parametrize("gauge,td", pairs(2))
def test_flow_residual_jacobian_taylor_tensor(gauge, td):
    """F(y + h d, ydot + shift h d) - F - h J d = O(h^2) for the 2D Q-tensor flow, all 36
    pairs (the Jacobian TS assembles)."""
    from run.problem import build_problem, set_initial_state
    sc = qtensor_scene(flow={"gauge": gauge, "time_derivative": td},
                       surface={"symmetry": "none", "cells": [4, 4],
                                "displacement": ["0.05*sin(2*pi*y)", "0.02*cos(2*pi*x)"]},
                       field={"director": ["cos(pi/8*sin(pi*y)**2+0.3*sin(2*pi*x))",
                                           "sin(pi/8*sin(pi*y)**2+0.3*sin(2*pi*x))"]})
    p = build_problem(sc)
    set_initial_state(p, sc)
    rem = api.residual_jacobian_remainders(p, (1e-3, 5e-4, 2.5e-4))
    assert min(np.log2(np.array(rem[:-1]) / rem[1:])) > 1.9, rem


# -- the flow: Q^2 S, energy law, ill-posed pairs ------------------------------------------------
def test_qtensor_stays_in_Q_on_a_moving_sphere(tmp_path):
    """Q-tensor on a sphere that moves (normal motion): the Cartesian matrix is symmetric and
    trace-free to round-off (the unknowns parameterize Sym_0) and tangential, |q n| / |q| =
    O(h) (the continuous normal field)."""
    from run.driver.run import Run
    from run import scene as scene_mod
    sc = scene_mod.with_changes(make_curved("qtensor", 2), {"flow": {"motion": "normal"},
                                                            "energy": {"kappa": 0.5}})
    r = Run(sc, tmp_path / "r", echo=lambda *a, **k: None)
    r.execute()
    p = r.problem
    Q = p.field_cartesian("q")
    n = p.blocks.nodal_normals()
    assert np.abs(Q - np.swapaxes(Q, 1, 2)).max() < 1e-14
    assert np.abs(np.trace(Q, axis1=1, axis2=2)).max() < 1e-14
    qn = np.linalg.norm(np.einsum("pij,pj->pi", Q, n), axis=1) / np.linalg.norm(
        Q.reshape(len(Q), -1), axis=1)
    assert qn.max() < 0.05, qn.max()


def test_symbol_of_the_Q_pairs():
    """On Q-tensors exactly (upper-upper, lower-lower) and (lower-lower, upper-upper) have a
    negative symbol, with eigenvalue -|q|^2 (the dilation terms +-(div V) q multiply); every
    other pair is well-posed (the mixed transports project onto Jaumann)."""
    P = 300
    ang = rng.uniform(0, np.pi, P)
    n = np.stack([np.cos(ang), np.sin(ang)], 1)
    q = random_q(P)
    q2 = np.sum(q.reshape(P, -1) ** 2, axis=1)
    bad = {}
    for g, t in pairs(2):
        w = min_real_eig(tensor_symbol(tg.GAUGES[g], tg.TIME_DERIVATIVES[t], q, n)) / q2
        if w.min() < -1e-12:
            bad[(g, t)] = w.min()
    assert set(bad) == {("upper-upper", "lower-lower"), ("lower-lower", "upper-upper")}
    assert all(abs(v + 1.0) < 1e-10 for v in bad.values()), bad
