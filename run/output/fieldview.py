r"""How a field of any kind (forms.fields) is shown: ParaView point data, what the pictures
draw, and the field the defect finder winds around.

    scalar   f                          coloured by f, no arrows
    vector   q, |q|                     arrows q, coloured by |q|; defects of charge k
    tensor   q (9 components), the director d and the order S of its symmetric
    qtensor  trace-free tangential part: d the unit eigenvector of the largest eigenvalue,
             S = 2 lambda_max (so that Q = S (d (x) d - P/2) has order S and director d);
             |q| the Frobenius norm. Pictures draw headless director lines of length ~ S,
             coloured by S; defects are those of the line field d, of charge k/2.
"""
from __future__ import annotations

import numpy as np

from forms.fields import director_and_order
from run.output import formats as output


def cartesian(kind, block: np.ndarray, m: int) -> np.ndarray:
    return kind.to_cartesian(block, m)


def state_entries(kind, block: np.ndarray, m: int, normals) -> dict:
    """Entries of a gathered state (rank 0) for the field's nodal block values."""
    T = kind.to_cartesian(block, m)
    if kind.order == 0:
        return {"f": T}
    if kind.order == 1:
        return {"q": T}
    d, S = director_and_order(T, normals)
    return {"Q": T, "director": d, "order": S}


def point_data(state: dict, prefix: str = "") -> dict:
    """ParaView point data of the field entries of a state (3 components for vectors, 9
    for tensors)."""
    out = {}
    if "f" in state:
        out["f"] = state["f"]
    if "q" in state:
        out["q"] = output.pad3(state["q"])
        out["q_length"] = np.linalg.norm(state["q"], axis=1)
    if "Q" in state:
        Q = state["Q"]
        m = Q.shape[1]
        Q3 = np.zeros((len(Q), 3, 3))
        Q3[:, :m, :m] = Q
        out["Q"] = Q3.reshape(len(Q), 9)
        out["director"] = output.pad3(state["director"])
        out["order"] = state["order"]
        out["q_norm"] = np.sqrt(np.sum(Q.reshape(len(Q), -1) ** 2, axis=1))
    return out


def colour(state: dict):
    """(values per node, label) the pictures colour the surface with."""
    if "order" in state:
        return state["order"], "order S"
    if "q" in state:
        return np.linalg.norm(state["q"], axis=1), "|q|"
    if "f" in state:
        return state["f"], "f"
    return None, ""


def lines(state: dict):
    """(vectors per node, headless) of the field's glyphs, or (None, False)."""
    if "director" in state:
        return state["director"] * np.maximum(state["order"], 0.0)[:, None], True
    if "q" in state:
        return state["q"], False
    return None, False


def has_field(state: dict) -> bool:
    return any(k in state for k in ("f", "q", "Q"))


def renamed_mu(view: dict) -> dict:
    """The molecular field's point data: "mu" for scalars and vectors, "mu_Q" for tensors."""
    return {("mu" if k in ("f", "q") else "mu_" + k): v for k, v in view.items()
            if k in ("f", "q", "Q")}
