"""MJCF of the ground-truth objects: one static body at ``shape.position`` / ``shape.rotation``.

Box, Sphere, Ellipsoid and Cylinder are MuJoCo primitives; a Torus is a ring of capsules along its
centre circle (:func:`torus_capsules`); a Bowl is rings of thin boxes tiling its shell along the
meridian (:func:`bowl_pieces`, 93 pieces by default); a Mesh is a mesh geom, which MuJoCo and MJX
collide as its convex hull (a warning is issued for a non-convex mesh). For objects made of many
pieces MJX's broad phase keeps only the ``max_geom_pairs`` nearest pieces per collision function
(C MuJoCo checks all).
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from jaxgpis import shapes
from jaxgpis.sim.physics.mjcf import COLLIDE, fmt, frame_to_quat, mat2quat

__all__ = ["SUPPORTED_SHAPES", "bowl_pieces", "object_xml", "torus_capsules"]

#: Shape types :func:`object_xml` (and so ``make_scene``) can build.
SUPPORTED_SHAPES = (
    shapes.Box,
    shapes.Sphere,
    shapes.Ellipsoid,
    shapes.Cylinder,
    shapes.Torus,
    shapes.Bowl,
    shapes.Mesh,
)


def torus_capsules(major_radius: float, n: int) -> np.ndarray:
    """(n, 2, 3) body-frame capsule end points approximating a torus centre circle.

    The polygon's vertices lie at radius ``2 R / (1 + cos(pi / n))``, so vertices and chord
    midpoints straddle the circle: the radial error is at most ``R (1 - cos(pi / n)) / 2`` per side
    (0.65 mm for R = 0.15 m, n = 24).
    """
    rv = 2 * major_radius / (1 + np.cos(np.pi / n))
    t = 2 * np.pi * np.arange(n + 1) / n
    p = np.stack([rv * np.cos(t), rv * np.sin(t), np.zeros_like(t)], axis=1)
    return np.stack([p[:-1], p[1:]], axis=1)


def bowl_pieces(bowl: Any, rings: int = 5) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Thin boxes tiling a Bowl's shell (body frame), for any wall profile.

    A square pole piece plus ``rings`` rings of boxes (staggered) along the mid-surface meridian
    (``bowl.meridian``). The rings are spaced in arc length with density ``sqrt(kappa)``,
    ``kappa`` the larger principal curvature, so the flat boxes' sagitta is about even (uniform
    for the spherical cap; ~2x narrower near the ellipse's vertical rim than at its bottom); the
    pole piece takes half a ring's share. A ring of meridian length ``ds`` holds
    ``round(pi / arctan(w / rho_max))`` pieces of half width ``w = ds sqrt(kappa_m / kappa_p) / 2``
    at its widest radius ``rho_max`` (``kappa_m`` and ``kappa_p = n_rho / rho`` the meridian and
    parallel curvatures: even sagitta both ways). Each box is ``thickness`` thick, tangent to the
    mid-surface at the ring's arc midpoint and moved inwards by half its sagitta, so its flat
    faces stay within about ``+-sagitta / 2`` of the curved faces; neighbours overlap slightly to
    close the seams.

    Returns:
        (centres (k, 3), quaternions (k, 4), half sizes (k, 3)).
    """
    tau = bowl.thickness / 2
    pts, nrm, kap_m = bowl.meridian(np.linspace(0.0, 1.0, 4097))
    arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))]
    rho = pts[:, 0]
    kap_p = np.where(rho > 1e-12, nrm[:, 0] / np.where(rho > 1e-12, rho, 1.0), kap_m)
    kap_p[0] = kap_m[0]  # the pole is an umbilic
    dens = np.sqrt(np.maximum(kap_m, kap_p))
    warp = np.r_[0.0, np.cumsum(0.5 * (dens[1:] + dens[:-1]) * np.diff(arc))]
    edges = np.interp(np.r_[0.0, np.arange(rings + 1) + 0.5] / (rings + 0.5), warp / warp[-1], arc)

    def at(s: float) -> tuple[np.ndarray, ...]:
        """Mid point, outward normal (rho, z) and both curvatures at arc length s."""
        p = np.array([np.interp(s, arc, pts[:, i]) for i in range(2)])
        n = np.array([np.interp(s, arc, nrm[:, i]) for i in range(2)])
        return p, n / np.linalg.norm(n), np.interp(s, arc, kap_m), np.interp(s, arc, kap_p)

    def turn(s0: float, s1: float) -> float:  # angle between the normals at two arc lengths
        return float(np.arccos(np.clip(at(s0)[1] @ at(s1)[1], -1.0, 1.0)))

    pos, quat, size = [], [], []

    def add(s: float, theta: float, hx: float, hy: float) -> None:
        (r, z), (n_r, n_z), km, kp = at(s)
        ct, st = np.cos(theta), np.sin(theta)
        normal = np.array([n_r * ct, n_r * st, n_z])  # outward
        e_s = np.array([-n_z * ct, -n_z * st, n_r])  # meridian, towards the rim
        e_theta = np.array([-st, ct, 0.0])
        sag = (km * hx * hx + kp * hy * hy) / 2
        pos.append(np.array([r * ct, r * st, z]) - sag / 2 * normal)
        quat.append(frame_to_quat(e_s, e_theta))
        size.append([hx, hy, tau])

    h = edges[1] + 0.0005 + 2 * tau * turn(0.0, edges[1])
    add(0.0, 0.0, h, h)
    for k in range(1, rings + 1):
        s0, s1 = edges[k], edges[k + 1]
        overlap = 0.0005 + tau * turn(s0, s1)
        _, _, km, kp = at(0.5 * (s0 + s1))
        half_width = (s1 - s0) / 2 * np.sqrt(km / kp)  # even sagitta along both directions
        inside = rho[(arc >= s0) & (arc <= s1)]
        rho_max = float(np.max(np.r_[at(s0)[0][0], at(s1)[0][0], inside]))  # widest edge
        n = max(3, int(round(np.pi / np.arctan(half_width / rho_max))))
        hy = rho_max * np.tan(np.pi / n) + overlap
        for j in range(n):
            add(0.5 * (s0 + s1), 2 * np.pi * (j + 0.5 * (k % 2)) / n, (s1 - s0) / 2 + overlap, hy)
    return np.array(pos), np.array(quat), np.array(size)


def object_xml(shape: Any, torus_n: int, bowl_rings: int) -> tuple[str, str]:
    """MJCF (asset, body) for the object: geoms named ``obj_<i>`` in body ``object``.

    Args:
        shape: one of :data:`SUPPORTED_SHAPES`.
        torus_n: capsules in a Torus.
        bowl_rings: rings of boxes along a Bowl's meridian.

    Raises:
        ValueError: for an unsupported shape type.
    """
    g = f'class="env" {COLLIDE} rgba="0.8 0.6 0.3 1"'
    asset, geoms = "", []
    if isinstance(shape, shapes.Box):
        geoms.append(f'type="box" size="{fmt(np.asarray(shape.size) / 2)}"')
    elif isinstance(shape, shapes.Sphere):
        geoms.append(f'type="sphere" size="{shape.radius:.10g}"')
    elif isinstance(shape, shapes.Ellipsoid):
        geoms.append(f'type="ellipsoid" size="{fmt(shape.radii)}"')
    elif isinstance(shape, shapes.Cylinder):
        geoms.append(f'type="cylinder" size="{shape.radius:.10g} {shape.height / 2:.10g}"')
    elif isinstance(shape, shapes.Torus):
        for a, b in torus_capsules(shape.major_radius, torus_n):
            geoms.append(
                f'type="capsule" size="{shape.minor_radius:.10g}" fromto="{fmt(a)} {fmt(b)}"'
            )
    elif isinstance(shape, shapes.Bowl):
        for p, q, s in zip(*bowl_pieces(shape, bowl_rings), strict=True):
            geoms.append(f'type="box" size="{fmt(s)}" pos="{fmt(p)}" quat="{fmt(q)}"')
    elif isinstance(shape, shapes.Mesh):
        if not shape.is_convex:
            warnings.warn(
                "Mesh is not convex: MuJoCo and MJX collide meshes as their convex hull, so the "
                "simulated object is the hull, not the mesh (split it into convex parts instead)",
                stacklevel=3,
            )
        faces = " ".join(str(int(i)) for i in np.ravel(shape.faces))
        asset = (
            f'<asset><mesh name="object_mesh" vertex="{fmt(shape.vertices)}" face="{faces}"/>'
            "</asset>"
        )
        geoms.append('type="mesh" mesh="object_mesh"')
    else:
        raise ValueError(f"unsupported shape type {type(shape).__name__}")
    body = "\n".join(f'      <geom name="obj_{i}" {s} {g}/>' for i, s in enumerate(geoms))
    pos, quat = fmt(shape.position), fmt(mat2quat(shape.rotation))
    return asset, f'    <body name="object" pos="{pos}" quat="{quat}">\n{body}\n    </body>'
