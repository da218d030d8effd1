"""The observers on the flat scenes (docs/observers.md): the hard cases that the material
observer ends as ``tangled``, run again on the fixed grid (flow.observer = normal), with their
energies under mesh refinement; and the strong twist theta = (pi/2) sin^2(pi y),
|q| = 1 - 0.5 sin^2(pi y), whose material map folds, for the four consistent vector models.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from run.outdir import atomic_text
from run.output.formats import md_table, read_energy_csv

from .common import machine, run, scene
from .hard import HALF_TURN, SINGLE

STRONG = ["(1 - 0.5*sin(pi*y)**2)*cos(pi/2*sin(pi*y)**2)",
          "(1 - 0.5*sin(pi*y)**2)*sin(pi/2*sin(pi*y)**2)"]
#: the cases docs/hard_cases.md ends as tangled: (name, overrides, gauge, time derivative)
TANGLED = [("pair upper/material", [], "upper", "material"),
           ("pair upper/jaumann", [], "upper", "jaumann"),
           ("pair lower/material", [], "lower", "material")] + [
    (f"{name}, {g}", ov, g, g) for name, _, ov in SINGLE for g in ("material", "lower", "jaumann")
    if (name, g) in {("stiff potential omega=50", "material"), ("weak elasticity K=1e-3",
                                                                 "material"),
                     ("field through zero length", "material"),
                     ("field through zero length", "lower"),
                     ("field through zero length", "jaumann"),
                     ("cells compressed 10:1", "material"), ("cells compressed 10:1", "lower"),
                     ("cells compressed 10:1", "jaumann")}] + [
    ("mesh tangles", [f'field.initial=["{HALF_TURN[0]}", "{HALF_TURN[1]}"]'], "material",
     "material")]


def energy_at(e, t):
    return float(np.interp(t, e["t"], e["energy"])) if e["t"][-1] >= t - 1e-12 else float("nan")


def one(work: Path, tag: str, ov: list, ny: int):
    # dt_min 1e-8: an ill-posed pair that blows up stops as dt-underflow instead of crawling
    sc = scene("flat_twist_1d", ov + [f"surface.cells=[4, {ny}]", "time.dt_min=1e-8"])
    r = run(sc, work / tag)
    e = read_energy_csv(Path(r.out) / "energy.csv")
    dE = np.diff(e["energy"])
    return r, e, bool(np.all(dE <= 1e-12 * np.abs(e["energy"][:-1])))


def main(quick: bool, docs: Path, work: Path, echo=print):
    nys = (50, 100) if quick else (50, 100, 200)
    rows = []
    for name, ov, g, td in TANGLED:
        if name.startswith("cells compressed"):
            rows.append({"case": name, "outcome": "n/a: an initial displacement of the "
                         "material mesh; the fixed grid has none"})
            continue
        base = ov + [f"flow.gauge={g}", f"flow.time_derivative={td}", "flow.observer=normal"]
        E1 = []
        for ny in nys:
            r, e, mono = one(work, f"{name}-{ny}".replace(" ", "_").replace("/", "-"), base, ny)
            E1.append(energy_at(e, 1.0))
            if ny == 100:
                row = {"case": name, "outcome": r.status if r.stop is None else
                       f"stopped: {r.stop.kind}", "t_reached": float(e["t"][-1]),
                       "E(1)": E1[-1], "E_final": float(e["energy"][-1]), "monotone": mono,
                       "steps": len(e["t"]) - 1}
        row["E(1) at ny=" + ",".join(map(str, nys))] = ", ".join(f"{x:.6g}" for x in E1)
        rows.append(row)
        echo(f"  {name}: {row['outcome']}")
    twist = []
    for g in ("material", "upper", "lower", "jaumann"):
        for ny in nys:
            r, e, mono = one(work, f"strong-{g}-{ny}", [
                f'field.initial=["{STRONG[0]}", "{STRONG[1]}"]', f"flow.gauge={g}",
                "flow.observer=normal", "output.times=[0.0, 0.016, 1.0, 10.0]"], ny)
            twist.append({"gauge": g, "cells": ny, "outcome": r.status,
                          "E(0.016)": energy_at(e, 0.016), "E(1)": energy_at(e, 1.0),
                          "E(10)": energy_at(e, 10.0), "monotone": mono,
                          "steps": len(e["t"]) - 1})
        echo(f"  strong twist {g}: {twist[-1]['outcome']}")
    cols = ["case", "outcome", "t_reached", "E(1)", "E_final", "monotone", "steps",
            "E(1) at ny=" + ",".join(map(str, nys))]
    text = ("# Observers on the flat scenes\n\n"
            f"Machine: {machine()}.\n\n"
            "Produced by `python3 -m run.bench observers`. flow.observer = normal: on the flat "
            "rectangle a fixed grid (forms/observers.py); the scene is `run/scenes/"
            "flat_twist_1d.toml` (P1, 100 cells, implicit Euler, adaptive, t_end = 10) with "
            "each case's overrides.\n\n"
            "## The hard cases that the material observer ends as `tangled`\n\n"
            "Before: docs/hard_cases.md (material observer). After: the fixed grid.\n\n"
            + md_table(rows, cols) +
            "\n\n## The strong twist\n\ntheta = (pi/2) sin^2(pi y), |q| = 1 - 0.5 sin^2(pi y): "
            "the material map folds at t ~ 0.005-0.01 (design.md §1).\n\n"
            + md_table(twist, ["gauge", "cells", "outcome", "E(0.016)", "E(1)", "E(10)",
                               "monotone", "steps"], float_fmt=".6g") + "\n")
    atomic_text(docs / "observers.md", text)
