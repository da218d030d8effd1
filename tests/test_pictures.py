"""field.png on a closed surface (run.output.plots.surface_plot) shows the surface from the
front and from the back, so that two antipodal defects (the +1/2 pairs of a nematic sphere,
the two +1 of a vector field) are both drawn: each in the one view it faces. With one view
(the picture before) one of them was always hidden."""
from __future__ import annotations

from types import SimpleNamespace

import matplotlib
import numpy as np
from scipy.spatial import ConvexHull

matplotlib.use("Agg")

from run.output import plots  # noqa: E402


def _sphere_state(poles):
    rng = np.random.default_rng(1)
    X = rng.normal(size=(400, 3))
    X /= np.linalg.norm(X, axis=1)[:, None]
    tris = ConvexHull(X).simplices
    glyphs = np.cross(X, [0.0, 0.0, 1.0])
    view = SimpleNamespace(colour=np.linalg.norm(glyphs, axis=1), glyphs=glyphs,
                           headless=False, label="|q|")
    defects = [{"x": p[0], "y": p[1], "z": p[2], "charge": 1} for p in poles]
    return {"t": 0.0, "X": X, "tris": tris, "normal": X.copy(), "view": view,
            "defects": defects}


def test_two_antipodal_defects_are_each_drawn_once(tmp_path):
    import matplotlib.pyplot as plt
    from matplotlib import cm, colors
    for axis in np.eye(3):
        for d in (axis, (axis + [0.3, -0.2, 0.1]) / np.linalg.norm(axis + [0.3, -0.2, 0.1])):
            s = _sphere_state([d, -d])
            drawn = []
            for _, elev, azim in plots.VIEWS:
                fig = plt.figure()
                ax = fig.add_subplot(projection="3d")
                drawn.append(plots._surface_panel(
                    ax, s, s["view"].colour, colors.Normalize(0, 1), cm.viridis,
                    np.arange(50), (np.zeros(3), 1.1), elev, azim, True))
                plt.close(fig)
            assert drawn == [1, 1], (d, drawn)
    plots.surface_plot(tmp_path / "field.png", [_sphere_state([[0, 0, 1], [0, 0, -1]])])
    assert (tmp_path / "field.png").stat().st_size > 10_000
