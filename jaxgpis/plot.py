"""Pictures (matplotlib, optional extra ``jaxgpis[plot]``): meshes coloured by variance, curves.

Pictures are written atomically (:func:`jaxgpis.io.atomic_write`): a failed or killed write
leaves no half-written image.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxgpis.io import atomic_write


def _plt():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as e:  # pragma: no cover - exercised only without the extra
        raise ImportError("plotting needs matplotlib: pip install 'jaxgpis[plot]'") from e
    return plt


def plot_mesh(mesh, path, title: str = "", paths=(), points=None, elev=25, azim=-60) -> Path:
    """Render a :class:`~jaxgpis.surface.SurfaceMesh` coloured by vertex variance (red high).

    Args:
        mesh: the mesh (with ``variance``).
        path: output image file (png/pdf/svg).
        title: figure title.
        paths: sequence of ``(T, 3)`` probe paths drawn on top.
        points: optional ``(n, 3)`` data points (contacts) drawn as dots.
    """
    plt = _plt()
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    fig = plt.figure(figsize=(6.4, 5.6))
    # draw in call order so the path stays visible on top of the surface
    ax = fig.add_subplot(projection="3d", computed_zorder=False)
    V, F = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    var = np.asarray(mesh.variance) if mesh.variance is not None else np.zeros(len(V))
    fv = var[F].mean(1)
    norm = plt.Normalize(vmin=float(var.min()), vmax=float(max(var.max(), var.min() + 1e-12)))
    cmap = plt.get_cmap("coolwarm")
    poly = Poly3DCollection(V[F], facecolors=cmap(norm(fv)), edgecolor="none", alpha=0.95)
    ax.add_collection3d(poly)
    for p in paths:
        p = np.asarray(p)
        ax.plot(p[:, 0], p[:, 1], p[:, 2], color="k", lw=1.0, zorder=5)
    if points is not None and len(points):
        P = np.asarray(points)
        ax.scatter(P[:, 0], P[:, 1], P[:, 2], s=2, color="k", alpha=0.4, zorder=6)
    lo, hi = V.min(0), V.max(0)
    c, r = (lo + hi) / 2, (hi - lo).max() / 2 * 1.1
    ax.set(xlim=(c[0] - r, c[0] + r), ylim=(c[1] - r, c[1] + r), zlim=(c[2] - r, c[2] + r))
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(elev=elev, azim=azim)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
    fig.colorbar(sm, ax=ax, shrink=0.6, label="GP variance")
    ax.set_title(title)
    fig.tight_layout()
    path = Path(path)
    try:
        atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=130))
    finally:
        plt.close(fig)
    return path


def plot_curves(curves: dict, path, xlabel: str, ylabel: str, title: str = "", logy=False) -> Path:
    """Line plot of ``{label: (x, y)}`` or ``{label: (x, y_median, y_lo, y_hi)}`` (shaded band)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4))
    for label, c in curves.items():
        x, y = np.asarray(c[0]), np.asarray(c[1])
        (line,) = ax.plot(x, y, label=label, lw=1.8)
        if len(c) == 4:
            ax.fill_between(x, c[2], c[3], color=line.get_color(), alpha=0.2, lw=0)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if logy:
        ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title(title)
    fig.tight_layout()
    path = Path(path)
    try:
        atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=130))
    finally:
        plt.close(fig)
    return path
