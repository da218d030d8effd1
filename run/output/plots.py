"""Pictures: energy against time (log time axis, like the paper's fig:experiment) and the
deformed surface with its grid lines and the field at the snapshot times."""
from __future__ import annotations

import math

import numpy as np

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

def save(fig, path):
    """Write a figure: ``path`` is a file name (written atomically) or a callable
    ``path(fig)`` (e.g. an OutputFolder's recording writer)."""
    try:
        if callable(path):
            path(fig)
        else:
            from run.outdir import atomic_write
            atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=130), binary=True)
    finally:
        plt.close(fig)


COLORS = {"material": "tab:green", "upper": "tab:red", "lower": "tab:blue",
          "jaumann": "tab:orange"}


def energy_plot(path, curves: dict[str, dict], title: str = ""):
    """curves: label -> energy.csv columns (t, dt, energy, rate_measured, rate_predicted...).

    Top: E(t) on a log time axis with the accepted steps as dots; middle: step sizes;
    bottom: the energy-law check |measured - predicted| / |predicted| per step.
    """
    fig, axes = plt.subplots(3, 1, figsize=(7, 9), sharex=True,
                             gridspec_kw={"height_ratios": [3, 1.3, 1.3]})
    stepped = [c for c in curves.values() if np.any(c["t"] > 0)]
    for label, c in curves.items():
        t, E = c["t"], c["energy"]
        sel = t > 0
        color = COLORS.get(label.split()[0].split("/")[0], None)
        if not sel.any():   # only the initial state: a point at t = 0 on a linear axis
            axes[0].plot(t[:1], E[:1], "o", color=color, label=f"{label} (no step after t=0)")
            continue
        axes[0].plot(t[sel], E[sel], "-", color=color, label=label)
        axes[0].plot(t[sel], E[sel], ".", color="gray", alpha=0.35, ms=3)
        axes[1].loglog(t[sel], c["dt"][sel], ".-", color=color, ms=2, lw=0.8)
        pred = c.get("rate_predicted_step")
        if pred is None:
            pred = c["rate_predicted"]
        mism = np.abs(c["rate_measured"] - pred) / np.maximum(np.abs(pred), 1e-300)
        ok = sel & np.isfinite(mism) & (mism > 0)
        if ok.any():
            axes[2].loglog(t[ok], mism[ok], ".", color=color, ms=2)
    if stepped:
        axes[0].set_xscale("log")
        if all((c["energy"][c["t"] > 0] > 0).all() for c in stepped):
            axes[0].set_yscale("log")
    axes[0].set_ylabel("energy E")
    axes[0].legend(fontsize=8)
    axes[0].grid(True, which="both", alpha=0.3)
    axes[0].set_title(title or "energy")
    axes[1].set_ylabel("step size")
    axes[1].grid(True, which="both", alpha=0.3)
    axes[2].set_ylabel("|rate meas. - pred.| / |pred.|")
    axes[2].set_xlabel("time t")
    axes[2].grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    save(fig, path)


def _grid_lines(ax, Y, X, size, cells, every: int, reduced: bool):
    """Images of the reference grid lines y1 = const and y2 = const under X."""
    Lx, Ly = size
    nx, ny = cells
    if reduced:
        # X(y1, y2) = (y1 + f1(y2), y2 + f2(y2)); Y, X sorted by y2 along the interval.
        for j in range(0, ny + 1, every):
            y2 = j * Ly / ny
            k = np.argmin(np.abs(Y[:, 1] - y2))
            ax.plot([X[k, 0], X[k, 0] + Lx], [X[k, 1], X[k, 1]], color="0.6", lw=0.5)
        for i in range(0, nx + 1, max(1, nx // 6)):
            y1 = i * Lx / nx
            ax.plot(X[:, 0] + y1, X[:, 1], color="0.6", lw=0.5)
        return
    import matplotlib.tri as mtri
    tri = mtri.Triangulation(Y[:, 0], Y[:, 1])
    interp = [mtri.LinearTriInterpolator(tri, X[:, k]) for k in range(2)]
    s = np.linspace(0, 1, 200)
    for j in range(0, ny + 1, every):
        yy = np.full_like(s, j * Ly / ny)
        xx = s * Lx
        ax.plot(interp[0](xx, yy), interp[1](xx, yy), color="0.6", lw=0.5)
    for i in range(0, nx + 1, max(1, every * nx // max(ny, 1))):
        xx = np.full_like(s, i * Lx / nx)
        yy = s * Ly
        ax.plot(interp[0](xx, yy), interp[1](xx, yy), color="0.6", lw=0.5)


def field_plot(path, snapshots: list[dict], size, cells, reduced: bool, title: str = "",
               every: int = 4, arrows: int = 25):
    """One panel per snapshot: deformed grid (every 4th line, as in the paper) and the field
    drawn on the diagonal y1 = (Lx/Ly) y2 of the reference rectangle (paper: 'plotted on a
    diagonal without loss of information' for the y1-invariant scene)."""
    n = len(snapshots)
    if n == 0:
        return
    fig, axes = plt.subplots(1, n, figsize=(3.2 * n, 3.6), squeeze=False)
    Lx, Ly = size
    for ax, snap in zip(axes[0], snapshots):
        Y, u = snap["Y"], snap["u"]
        view = snap.get("view")
        q = view.glyphs if view is not None else None
        headless = view is not None and view.headless
        if q is None:      # no field, or a scalar field: its values as colour
            q = np.zeros_like(Y)
        X = Y + u
        order = np.argsort(Y[:, 1]) if reduced else slice(None)
        Ys, Xs, qs = Y[order], X[order], q[order]
        _grid_lines(ax, Ys, Xs, size, cells, every, reduced)
        s = (np.arange(arrows) + 0.5) / arrows
        y2 = s * Ly
        if reduced:
            f = [np.interp(y2, Ys[:, 1], Xs[:, k] - Ys[:, k], period=Ly) for k in range(2)]
            qq = [np.interp(y2, Ys[:, 1], qs[:, k], period=Ly) for k in range(2)]
            px, py = s * Lx + f[0], y2 + f[1]
        else:
            import matplotlib.tri as mtri
            tri = mtri.Triangulation(Y[:, 0], Y[:, 1])
            y1 = s * Lx
            px = mtri.LinearTriInterpolator(tri, X[:, 0])(y1, y2)
            py = mtri.LinearTriInterpolator(tri, X[:, 1])(y1, y2)
            qq = [mtri.LinearTriInterpolator(tri, q[:, k])(y1, y2) for k in range(2)]
        # arrows of length ~ the spacing along the diagonal for |q| = 1
        scale = 0.9 * np.hypot(Lx, Ly) / arrows
        if view is not None and view.scalar is not None:
            f = view.scalar
            if reduced:
                ax.scatter(px, py, c=np.interp(y2, Ys[:, 1], f[order], period=Ly),
                           cmap="coolwarm", s=25, zorder=3)
            else:
                ax.tricontourf(X[:, 0], X[:, 1], f, levels=20, cmap="coolwarm")
        else:
            heads = {} if not headless else {"headwidth": 0, "headlength": 0,
                                             "headaxislength": 0}
            ax.quiver(px, py, np.asarray(qq[0]) * scale, np.asarray(qq[1]) * scale,
                      angles="xy", scale_units="xy", scale=1, color="k", width=0.004,
                      **({"headwidth": 3, "headlength": 4, "headaxislength": 3.5} | heads),
                      pivot="mid")
        ax.set_aspect("equal")
        ax.set_title(f"t = {snap['t']:.4g}", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    save(fig, path)


def finite_or_nan(x):
    return x if x is not None and math.isfinite(x) else math.nan


#: the two views of a closed surface in field.png: (elevation, azimuth) in degrees, the second
#: looking from the opposite direction, so that every point of the surface faces one of them
#: (two antipodal defects on a sphere are both seen)
VIEWS = (("front", 30.0, -60.0), ("back", -30.0, 120.0))


def _direction(elev: float, azim: float) -> np.ndarray:
    el, az = np.radians(elev), np.radians(azim)
    return np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])


def _surface_panel(ax, s, v, norm, cmap, sub, box, elev, azim, field: bool):
    """One view of one state: the surface coloured by ``v``, the arrows at the nodes ``sub``
    that face the viewer, and the defects on its side (each defect is drawn in the view it
    faces most, so in exactly one of the two)."""
    X, tris = s["X"], s["tris"]
    coll = ax.plot_trisurf(X[:, 0], X[:, 1], X[:, 2], triangles=tris, linewidth=0.0,
                           antialiased=False, shade=False)
    coll.set_facecolor(cmap(norm(v[tris].mean(axis=1))))
    ax.view_init(elev=elev, azim=azim)
    # matplotlib does not sort depth between a surface and arrows: draw only what faces
    # the viewer, lifted slightly off the surface, on top of it (its own depth order put
    # the surface over a defect at the bottom of the back view)
    ax.computed_zorder = False
    view = _direction(elev, azim)
    span = np.ptp(X, axis=0).max()
    front = sub[s["normal"][sub] @ view > 0.15]
    lift = 0.015 * span
    glyphs = s["view"].glyphs if field else None
    if glyphs is not None:
        q = glyphs[front]
        L = 0.07 * span / max(float(np.max(np.linalg.norm(glyphs, axis=1))), 1e-12)
        P = X[front] + lift * s["normal"][front] - 0.5 * L * q
        ax.quiver(*P.T, *(L * q).T, color="k", linewidth=0.7, zorder=2,
                  arrow_length_ratio=0.0 if s["view"].headless else 0.35)
    shown = 0
    for d in s.get("defects", []):
        p = np.array([d["x"], d["y"], d["z"]])
        nrm = p - X.mean(axis=0)
        if nrm @ view > 0 or (nrm @ view == 0 and elev > 0):
            p = p + 2 * lift * nrm / max(np.linalg.norm(nrm), 1e-12)
            ax.scatter([p[0]], [p[1]], [p[2]], s=45, depthshade=False, zorder=3,
                       color="red" if d["charge"] > 0 else "blue")
            shown += 1
    c, r = box
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_zlim(c[2] - r, c[2] + r)
    ax.set_box_aspect((1, 1, 1))
    ax.set_axis_off()
    return shown


def surface_plot(path, states: list[dict], title: str = "", max_panels: int = 4,
                 arrows: int = 250):
    """Two 3D panels per snapshot (at most ``max_panels`` snapshots, spread over the run),
    the surface seen from the front and from the back (VIEWS): the deformed surface coloured
    by |q| (by the mean curvature H without a field), the field drawn as arrows on a subset
    of the nodes (the same nodes in every panel), defects marked (+ red, - blue), each in
    the view it faces."""
    if not states:
        return
    from mpl_toolkits.mplot3d import Axes3D  # noqa: F401  (registers the 3d projection)
    from matplotlib import cm, colors
    if len(states) > max_panels:
        pick = np.unique(np.linspace(0, len(states) - 1, max_panels).round().astype(int))
        states = [states[i] for i in pick]
    n = len(states)
    fig = plt.figure(figsize=(3.6 * n + 1.0, 7.6))
    field = "view" in states[0]
    label = states[0]["view"].label if field else "mean curvature H"
    vals = [s["view"].colour if field else s["H"] for s in states]
    lo = min(float(np.min(v)) for v in vals)
    hi = max(float(np.max(v)) for v in vals)
    if hi - lo < 1e-12:
        hi = lo + 1e-12
    norm = colors.Normalize(lo, hi)
    cmap = cm.viridis
    X0 = states[0]["X"]
    rng = np.random.default_rng(0)
    sub = rng.choice(len(X0), size=min(arrows, len(X0)), replace=False)
    # the same box in every panel: the motion shows
    box = (X0.mean(axis=0), 0.55 * max(np.ptp(st["X"], axis=0).max() for st in states))
    for row, (side, elev, azim) in enumerate(VIEWS):
        for k, (s, v) in enumerate(zip(states, vals)):
            ax = fig.add_subplot(len(VIEWS), n, row * n + k + 1, projection="3d")
            shown = _surface_panel(ax, s, v, norm, cmap, sub, box, elev, azim, field)
            nd = len(s.get("defects", []))
            ax.set_title(f"{side}, t = {s['t']:.4g}"
                         + (f", {shown} of {nd} defects" if "defects" in s else ""), fontsize=9)
    fig.subplots_adjust(left=0.0, right=0.9, bottom=0.0, top=0.92, wspace=0.0, hspace=0.05)
    sm = cm.ScalarMappable(norm=norm, cmap=cmap)
    fig.colorbar(sm, ax=fig.axes, shrink=0.6, label=label)
    if title:
        fig.suptitle(title, fontsize=10)
    save(fig, path)
