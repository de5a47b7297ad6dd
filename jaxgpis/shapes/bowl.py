"""The paper's salad bowl (sec. VII-B.2): a thin shell of revolution with a rounded lip.

The wall profile (half-ellipsoid with vertical rim walls, or a spherical cap), its exact SDF
(nearest point on the mid-surface meridian), the public ``meridian`` curve used by the MuJoCo
scene pieces, and area-uniform sampling of the walls and the lip.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from jaxgpis.numerics import safe_norm
from jaxgpis.shapes.base import Shape, check_positive, rejection_sample, sample_mixture

__all__ = ["Bowl"]

_BOWL_PROFILES = ("ellipse", "sphere")
_BOWL_SEGMENTS = 256  # polyline segments of the coarse nearest-point search (ellipse profile)
_BOWL_NEWTON = 4  # Newton steps refining it (quadratic: 3e-3 rad -> rounding in 3)


def _lip_sampler(rng, m, rim, e_t, e_r, tau):
    """(m, 3) area-uniform points on a rounded lip: the half-torus of tube radius ``tau`` about
    the rim circle through the meridian point ``rim`` (rho, z), bulging along the meridian
    tangent ``e_t`` (2,) between the outward (``e_r``) and inward (``-e_r``) wall normals."""

    def meridian(psi):
        return rim[:, None] + tau * (np.cos(psi) * e_t[:, None] + np.sin(psi) * e_r[:, None])

    psi = rejection_sample(
        rng,
        m,
        lambda j: rng.uniform(-np.pi / 2, np.pi / 2, (j, 1)),
        lambda p: meridian(p[:, 0])[0] / (rim[0] + tau),
    )[:, 0]
    rho, z = meridian(psi)
    th = rng.uniform(0, 2 * np.pi, m)
    return np.stack([rho * np.cos(th), rho * np.sin(th), z], axis=1)


@dataclasses.dataclass(frozen=True, eq=False)
class Bowl(Shape):
    """The paper's salad bowl: a thin shell of revolution about body z, opening towards body +z.

    The material is everything within ``thickness / 2`` of a mid-surface of revolution whose
    meridian runs from the bottom pole to the rim; the rim is closed by a rounded lip (a
    half-torus of tube radius ``thickness / 2``). The outer surface passes through the lowest
    outer point, the body origin, and through the outer rim circle of radius ``diameter / 2`` at
    body height ``height``. Two wall profiles:

    * ``"ellipse"`` (default): the mid-surface is the lower half of the ellipsoid of revolution
      centred at ``(0, 0, height)`` with horizontal and vertical semi-axes ``(A, C) =
      (diameter / 2 - thickness / 2, height - thickness / 2)`` (``mid_semi_axes``), cut at its
      equator: a shell of uniform thickness whose walls are exactly vertical at the rim (as on a
      real salad bowl), so the outer wall's normal takes every elevation from -90 to 0 degrees
      and the inner wall's from 90 to 0. The lip's top is at ``height + thickness / 2``. On the
      default bowl the paper's ``n_d = (0, -1, 0.1) / |.|`` (sec. VII-B.2) is the true normal of
      the inner wall on the ``+y`` side 4.8 mm below the rim (and of the lip 0.3 mm above the
      rim: inside at ``+y``, outside at ``-y``); the outer wall's normal is within 6 degrees of
      it at the ``-y`` rim and within 26 degrees (cosine 0.9) down to 2 cm below it.
    * ``"sphere"``: a spherical cap; the outer surface is the sphere of radius ``sphere_radius``
      centred at ``sphere_center`` through the origin and the outer rim circle, the mid-surface
      the concentric sphere of radius ``sphere_radius - thickness / 2``, ending on the ray from
      the centre through the outer rim point; the lip's top lies less than ``thickness`` above
      ``height``. At the default size the walls are 28 degrees short of vertical at the rim
      (normal z-components -0.47 outside, +0.47 inside), so ``n_d`` exists only on the lip.

    The SDF is exact: the distance, in the meridian half-plane ``(rho, z) = (|q_xy|, q_z)``, to
    the mid-surface curve minus ``thickness / 2``. For the sphere that distance is closed-form;
    for the ellipse the nearest point is found on a 256-segment polyline of the arc and refined by
    4 clamped Newton steps on the ellipse parameter: exact to rounding, except that where two
    parts of the arc are equidistant to within ~1e-6 m (near the medial axis, deep in the cavity)
    the polyline may pick the farther one, an error below ~1e-6 m. The gradient is the unit
    vector from the nearest mid-surface point (the envelope theorem), so ``|grad sdf| = 1`` off
    the mid-surface (zero on it).

    Attributes:
        diameter: outer rim diameter (m).
        height: depth from the lowest outer point to the rim (m).
        thickness: wall thickness (m), smaller than ``height``.
        profile: ``"ellipse"`` or ``"sphere"``.
    """

    diameter: float = 0.30
    height: float = 0.09
    thickness: float = 0.006
    profile: str = "ellipse"

    def _validate(self) -> None:
        if self.profile not in _BOWL_PROFILES:
            raise ValueError(f"profile must be one of {_BOWL_PROFILES}, got {self.profile!r}")
        a = float(check_positive(self.diameter, "diameter")) / 2
        h = float(check_positive(self.height, "height"))
        t = float(check_positive(self.thickness, "thickness"))
        if t >= h:
            raise ValueError(f"thickness ({t}) must be smaller than height ({h})")
        object.__setattr__(self, "diameter", 2 * a)
        object.__setattr__(self, "height", h)
        object.__setattr__(self, "thickness", t)
        tau = t / 2
        if self.profile == "sphere":
            R = self.sphere_radius
            if t >= R:
                raise ValueError(
                    f"thickness ({t}) must be smaller than the sphere radius ({R:.6g})"
                )
            if a * (R - tau) / R <= tau:
                raise ValueError(f"thickness ({t}) is too large for the rim diameter ({2 * a})")
        else:
            if a <= t:
                raise ValueError(f"thickness ({t}) is too large for the rim diameter ({2 * a})")
            A, C = self.mid_semi_axes
            r_min = min(A * A / C, C * C / A)  # smallest radius of curvature of the mid arc
            if tau >= r_min:
                raise ValueError(
                    f"thickness ({t}) must be below twice the mid-surface's smallest radius of "
                    f"curvature ({2 * r_min:.6g})"
                )

    # -- geometry ---------------------------------------------------------------------------------
    def _require(self, profile: str, name: str) -> None:
        if self.profile != profile:
            raise AttributeError(f"Bowl.{name} is defined for profile={profile!r} only")

    @property
    def sphere_radius(self) -> float:
        """Outer sphere radius ``(a^2 + h^2) / (2 h)``, ``a = diameter / 2`` (profile "sphere")."""
        self._require("sphere", "sphere_radius")
        return ((self.diameter / 2) ** 2 + self.height**2) / (2 * self.height)

    @property
    def sphere_center(self) -> np.ndarray:
        """(3,) centre of the spheres in the body frame, ``(0, 0, sphere_radius)`` ("sphere")."""
        return np.array([0.0, 0.0, self.sphere_radius])

    @property
    def mid_semi_axes(self) -> tuple[float, float]:
        """Horizontal and vertical semi-axes ``(A, C)`` of the mid-surface ellipse ("ellipse")."""
        self._require("ellipse", "mid_semi_axes")
        tau = self.thickness / 2
        return self.diameter / 2 - tau, self.height - tau

    def _arc(self) -> tuple[float, float, float, float]:
        """Sphere: mid-surface radius, half thickness, and the mid rim point about the centre."""
        R, tau = self.sphere_radius, self.thickness / 2
        r = R - tau
        return r, tau, self.diameter / 2 * r / R, (self.height - R) * r / R

    def _ellipse_frame(self, t: np.ndarray) -> tuple[np.ndarray, ...]:
        """Mid ellipse at parameters t (k,) in [-pi/2, 0]: points (k, 2), unit outward normals
        (k, 2), speed |dM/dt| (k,) and curvature (k,)."""
        A, C = self.mid_semi_axes
        c, s = np.cos(t), np.sin(t)
        speed = np.hypot(A * s, C * c)
        pts = np.stack([A * c, self.height + C * s], axis=1)
        nrm = np.stack([C * c, A * s], axis=1) / speed[:, None]
        return pts, nrm, speed, A * C / speed**3

    def meridian(self, u: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The mid-surface's meridian curve, from the bottom pole (u = 0) to the rim (u = 1).

        ``u`` is proportional to the polar angle about the sphere centre ("sphere") or to the
        ellipse parameter ``t = pi / 2 (u - 1)`` with points ``(A cos t, height + C sin t)``.

        Args:
            u: (k,) curve parameters in [0, 1].

        Returns:
            (points (k, 2) as (rho, z) in the body frame, unit outward normals (k, 2) (pointing
            out of the convex side: down at the pole, horizontal-out at a vertical rim), meridian
            curvatures (k,) (positive, 1 / radius of curvature)).
        """
        u = np.asarray(u, dtype=np.float64).reshape(-1)
        if self.profile == "sphere":
            r, _, w, hc = self._arc()
            phi = u * np.arctan2(w, -hc)
            nrm = np.stack([np.sin(phi), -np.cos(phi)], axis=1)
            pts = np.array([0.0, self.sphere_radius]) + r * nrm
            return pts, nrm, np.full(len(u), 1 / r)
        pts, nrm, _, kappa = self._ellipse_frame(np.pi / 2 * (u - 1))
        return pts, nrm, kappa

    # -- SDF --------------------------------------------------------------------------------------
    def _sdf_local(self, q):
        if self.profile == "sphere":
            return self._sdf_sphere(q)
        dt = q.dtype
        p = jnp.stack([safe_norm(q[:2]), q[2]])
        t = self._ellipse_foot(jax.lax.stop_gradient(p))
        A, C = self.mid_semi_axes
        m = jnp.stack([A * jnp.cos(t), self.height + C * jnp.sin(t)])
        # t is a minimiser (or a clamped end), so d|p - m(t)|/dt = 0: the gradient is the unit
        # vector from the nearest mid-surface point
        return safe_norm(p - m) - jnp.asarray(self.thickness / 2, dt)

    def _ellipse_foot(self, p: jax.Array) -> jax.Array:
        """Parameter t in [-pi/2, 0] of the mid-arc point nearest to p = (rho, z) (no gradient)."""
        dt = p.dtype
        A, C = self.mid_semi_axes
        h = self.height
        ts = np.linspace(-np.pi / 2, 0.0, _BOWL_SEGMENTS + 1)
        nodes = np.stack([A * np.cos(ts), h + C * np.sin(ts)])  # (2, K + 1), component-major
        e = np.diff(nodes, axis=1)
        inv = 1 / np.sum(e * e, axis=0)
        w0 = p[0] - jnp.asarray(nodes[0, :-1], dt)
        w1 = p[1] - jnp.asarray(nodes[1, :-1], dt)
        e0, e1 = jnp.asarray(e[0], dt), jnp.asarray(e[1], dt)
        s = jnp.clip((w0 * e0 + w1 * e1) * jnp.asarray(inv, dt), 0, 1)
        j = jnp.argmin((w0 - s * e0) ** 2 + (w1 - s * e1) ** 2)
        t0 = jnp.asarray(ts[:-1], dt)[j] + s[j] * (np.pi / 2 / _BOWL_SEGMENTS)

        def f(t):  # half the squared distance and its first two derivatives in t
            c, sn = jnp.cos(t), jnp.sin(t)
            r0, r1 = p[0] - A * c, p[1] - h - C * sn
            f1 = r0 * A * sn - r1 * C * c
            f2 = (A * sn) ** 2 + (C * c) ** 2 + r0 * A * c + r1 * C * sn
            return 0.5 * (r0 * r0 + r1 * r1), f1, f2

        def newton(_, t):
            _, f1, f2 = f(t)
            step = jnp.where(f2 > 0, f1 / jnp.where(f2 > 0, f2, 1), 0)
            return jnp.clip(t - step, -np.pi / 2, 0.0).astype(dt)

        t1 = jax.lax.fori_loop(0, _BOWL_NEWTON, newton, t0)
        return jnp.where(f(t1)[0] <= f(t0)[0], t1, t0)  # never worse than the polyline

    def _sdf_sphere(self, q):
        dt = q.dtype
        r, tau, w, hc = self._arc()
        c = q - jnp.asarray(self.sphere_center, dt)
        rho, z = safe_norm(c[:2]), c[2]
        rim = hc * rho < w * z  # above the ray from the centre through the rim: nearest is the rim
        d_rim = safe_norm(jnp.stack([rho - w, z - hc]))
        d_arc = jnp.abs(safe_norm(c) - r)
        return jnp.where(rim, d_rim, d_arc) - jnp.asarray(tau, dt)

    # -- support and sampling ---------------------------------------------------------------------
    def _support_local(self, d):
        dn = float(np.linalg.norm(d))
        if dn == 0:
            return 0.0
        tau = self.thickness / 2
        if self.profile == "ellipse":
            # max over the arc (A cos t, h + C sin t), t in [-pi/2, 0], of rho |d_xy| + z d_z
            A, C = self.mid_semi_axes
            dh = float(np.hypot(d[0], d[1]))
            arc = A * dh if d[2] >= 0 else float(np.hypot(A * dh, C * d[2]))
            return self.height * float(d[2]) + arc + tau * dn
        r, tau, _, hc = self._arc()
        k, dz = hc / r, d[2] / dn
        s = 1.0 if dz <= k else k * dz + np.sqrt(1 - k * k) * np.sqrt(max(0.0, 1 - dz * dz))
        return float(self.sphere_center @ d) + dn * (r * s + tau)

    def _sample_local(self, n, rng):
        if self.profile == "sphere":
            return self._sample_sphere(n, rng)
        tau = self.thickness / 2
        A, _ = self.mid_semi_axes
        grid = np.linspace(-np.pi / 2, 0.0, 4097)

        def density(t, sign):  # area per unit t and azimuth of the wall M(t) + sign tau N(t)
            pts, nrm, speed, kappa = self._ellipse_frame(t)
            return (pts[:, 0] + sign * tau * nrm[:, 0]) * speed * (1 + sign * tau * kappa)

        def wall(sign):
            top = 1.001 * density(grid, sign).max()

            def f(m):
                t = rejection_sample(
                    rng,
                    m,
                    lambda j: rng.uniform(-np.pi / 2, 0.0, (j, 1)),
                    lambda p: density(p[:, 0], sign) / top,
                )[:, 0]
                pts, nrm, _, _ = self._ellipse_frame(t)
                rz = pts + sign * tau * nrm
                th = rng.uniform(0, 2 * np.pi, m)
                return np.stack([rz[:, 0] * np.cos(th), rz[:, 0] * np.sin(th), rz[:, 1]], axis=1)

            return f

        def lip(m):
            rim = np.array([A, self.height])
            return _lip_sampler(rng, m, rim, np.array([0.0, 1.0]), np.array([1.0, 0.0]), tau)

        dg = grid[1] - grid[0]
        simpson = np.r_[1, np.tile([4, 2], 2047), 4, 1] * dg / 3  # 4097 nodes
        areas = [
            2 * np.pi * float(simpson @ density(grid, 1.0)),
            2 * np.pi * float(simpson @ density(grid, -1.0)),
            2 * np.pi * tau * np.pi * A,
        ]
        return sample_mixture(rng, n, areas, [wall(1.0), wall(-1.0), lip])

    def _sample_sphere(self, n, rng):
        r, tau, w, hc = self._arc()
        k = hc / r
        c0 = self.sphere_center
        e_r, e_t = np.array([w, hc]) / r, np.array([-hc, w]) / r  # meridian (rho, z) directions

        def zone(radius):
            def f(m):
                uz, th = rng.uniform(-1, k, m), rng.uniform(0, 2 * np.pi, m)
                s = np.sqrt(1 - uz**2)
                return c0 + radius * np.stack([s * np.cos(th), s * np.sin(th), uz], axis=1)

            return f

        def rim(m):
            return c0 + _lip_sampler(rng, m, np.array([w, hc]), e_t, e_r, tau)

        areas = [
            2 * np.pi * (r + tau) ** 2 * (k + 1),
            2 * np.pi * (r - tau) ** 2 * (k + 1),
            2 * np.pi * tau * (np.pi * w + 2 * tau * e_t[0]),
        ]
        return sample_mixture(rng, n, areas, [zone(r + tau), zone(r - tau), rim])
