"""Closed-form solids: Box, Sphere, Cylinder, Ellipsoid, Torus (exact Euclidean SDFs).

The box is the paper's test object (0.5 x 0.5 x 0.25 m, sec. VII); the others are smooth or
edged variants for tests and sweeps. Each implements the body-frame SDF, support function and
area-uniform sampler that ``Shape`` turns into the public API.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from jaxgpis.numerics import safe_norm
from jaxgpis.shapes.base import (
    Shape,
    check_positive,
    frozen_array,
    rejection_sample,
    sample_mixture,
)

__all__ = ["Box", "Sphere", "Cylinder", "Ellipsoid", "Torus"]


def _nonpositive(m: jax.Array) -> jax.Array:
    """min(m, 0), with the full (not a halved) derivative at m == 0: a unit gradient on faces."""
    return jnp.where(m <= 0, m, 0)


def _unit_sphere(n: int, rng: np.random.Generator) -> np.ndarray:
    u = rng.normal(size=(n, 3))
    return u / np.linalg.norm(u, axis=1, keepdims=True)


@dataclasses.dataclass(frozen=True, eq=False)
class Box(Shape):
    """Rectangular box centred at ``position``.

    Attributes:
        size: (3,) full extents along the body axes (the paper's box is 0.5 x 0.5 x 0.25 m).
    """

    size: ArrayLike = (0.5, 0.5, 0.25)

    def _validate(self) -> None:
        object.__setattr__(self, "size", frozen_array(check_positive(self.size, "size", (3,))))

    def _sdf_local(self, q):
        d = jnp.abs(q) - jnp.asarray(self.size / 2, q.dtype)
        return safe_norm(jnp.maximum(d, 0)) + _nonpositive(jnp.max(d))

    def _support_local(self, d):
        return float(np.sum(np.abs(d) * self.size / 2))

    def _sample_local(self, n, rng):
        h = self.size / 2
        areas = [4 * h[1] * h[2], 4 * h[0] * h[2], 4 * h[0] * h[1]] * 2  # +x,+y,+z,-x,-y,-z

        def face(k: int):
            return lambda m: _box_face(rng, m, h, k % 3, 1.0 if k < 3 else -1.0)

        return sample_mixture(rng, n, areas, [face(k) for k in range(6)])


def _box_face(rng, m, h, axis, sign):
    p = rng.uniform(-h, h, size=(m, 3))
    p[:, axis] = sign * h[axis]
    return p


@dataclasses.dataclass(frozen=True, eq=False)
class Sphere(Shape):
    """Solid ball of the given ``radius`` centred at ``position``."""

    radius: float = 0.15

    def _validate(self) -> None:
        object.__setattr__(self, "radius", float(check_positive(self.radius, "radius")))

    def _sdf_local(self, q):
        return safe_norm(q) - jnp.asarray(self.radius, q.dtype)

    def _support_local(self, d):
        return self.radius * float(np.linalg.norm(d))

    def _sample_local(self, n, rng):
        return self.radius * _unit_sphere(n, rng)


@dataclasses.dataclass(frozen=True, eq=False)
class Cylinder(Shape):
    """Solid cylinder with axis along body z, centred at ``position``; ``height`` is full length."""

    radius: float = 0.1
    height: float = 0.2

    def _validate(self) -> None:
        object.__setattr__(self, "radius", float(check_positive(self.radius, "radius")))
        object.__setattr__(self, "height", float(check_positive(self.height, "height")))

    def _sdf_local(self, q):
        dt = q.dtype
        d = jnp.stack(
            [safe_norm(q[:2]) - jnp.asarray(self.radius, dt), jnp.abs(q[2]) - self.height / 2]
        )
        return safe_norm(jnp.maximum(d, 0)) + _nonpositive(jnp.max(d))

    def _support_local(self, d):
        return self.height / 2 * abs(d[2]) + self.radius * float(np.hypot(d[0], d[1]))

    def _sample_local(self, n, rng):
        r, h = self.radius, self.height / 2

        def side(m):
            t = rng.uniform(0, 2 * np.pi, m)
            return np.stack([r * np.cos(t), r * np.sin(t), rng.uniform(-h, h, m)], axis=1)

        def cap(sign):
            def f(m):
                rho, t = r * np.sqrt(rng.uniform(size=m)), rng.uniform(0, 2 * np.pi, m)
                return np.stack([rho * np.cos(t), rho * np.sin(t), np.full(m, sign * h)], axis=1)

            return f

        disc = np.pi * r**2
        return sample_mixture(
            rng, n, [2 * np.pi * r * 2 * h, disc, disc], [side, cap(1.0), cap(-1.0)]
        )


@dataclasses.dataclass(frozen=True, eq=False)
class Ellipsoid(Shape):
    """Solid ellipsoid with semi-axes ``radii`` (3,) along the body axes.

    The SDF is the exact Euclidean distance: the closest surface point solves the Lagrange condition
    ``x_i = r_i^2 y_i / (t + r_i^2)`` (in the positive octant, ``y = |q|``), found by bisection on
    ``t`` (Eberly, "Distance from a point to an ellipse, an ellipsoid, or a hyperellipsoid"; 64
    steps in float64, 32 in float32). Deep inside, where ``t`` nears ``-min(r)^2`` and the formula
    loses accuracy (the near-medial case), the components along the smallest semi-axis come from
    the surface constraint instead. The gradient is the outward unit normal at the closest point
    (finite and unit even on the surface). Exact up to rounding, except that radii equal to within
    a relative ``eps**(2/3)`` are treated as equal, which costs accuracy of that order.
    """

    radii: ArrayLike = (0.2, 0.15, 0.1)

    def _validate(self) -> None:
        object.__setattr__(self, "radii", frozen_array(check_positive(self.radii, "radii", (3,))))

    def _sdf_local(self, q):
        dt = q.dtype
        eps = float(jnp.finfo(dt).eps)
        r_np = self.radii
        rmin2 = float(np.min(r_np)) ** 2
        tied = r_np**2 - rmin2 <= eps ** (2 / 3) * rmin2  # static: "smallest-axis" block
        first = np.zeros(3)
        first[int(np.argmax(tied))] = 1.0
        e = jnp.asarray(r_np, dt)
        e2 = e * e
        y_traced = jnp.abs(q)
        y = jax.lax.stop_gradient(y_traced)
        tiny = jnp.asarray(jnp.finfo(dt).tiny, dt)

        def excess(t):  # F(t) = sum (r_i y_i / (t + r_i^2))^2 - 1, decreasing on (-rmin^2, inf)
            return jnp.sum((e * y / jnp.maximum(t + e2, tiny)) ** 2) - 1

        def step(_, bracket):
            lo, hi = bracket
            mid = 0.5 * (lo + hi)
            pos = excess(mid) > 0
            return jnp.where(pos, mid, lo), jnp.where(pos, hi, mid)

        lo = jnp.asarray(-rmin2, dt)
        lo, hi = jax.lax.fori_loop(
            0, 64 if dt == jnp.float64 else 32, step, (lo, lo + safe_norm(e * y))
        )
        t = 0.5 * (lo + hi)
        x_formula = e2 * y / jnp.maximum(t + e2, tiny)
        # deep inside (t near -rmin^2) the smallest-axis block comes from the surface constraint
        x_free = jnp.where(tied, 0, x_formula)
        rem = jnp.maximum(1 - jnp.sum((x_free / e) ** 2), 0)
        y_tied = jnp.where(tied, y, 0)
        ny = safe_norm(y_tied)
        u = jnp.where(ny > 0, y_tied / jnp.where(ny > 0, ny, 1), jnp.asarray(first, dt))
        x_constrained = x_free + u * jnp.sqrt(rem / jnp.sum(u * u / e2))
        x = jnp.where(t > -0.5 * rmin2, x_formula, x_constrained)
        dist = safe_norm(y - x)
        value = jnp.where(jnp.sum((y / e) ** 2) < 1, -dist, dist)
        grad = x / e2
        grad = grad / safe_norm(grad)
        # value unchanged; gradient = outward unit normal at the closest point (envelope theorem)
        lin = jnp.dot(grad, y_traced)
        return jax.lax.stop_gradient(value - lin) + lin

    def _support_local(self, d):
        return float(np.linalg.norm(self.radii * d))

    def _sample_local(self, n, rng):
        r = self.radii
        # the area element of x = r * u on the unit sphere is prod(r) * |u / r| dOmega
        u = rejection_sample(
            rng,
            n,
            lambda m: _unit_sphere(m, rng),
            lambda u: np.linalg.norm(u / r, axis=1) * r.min(),
        )
        return u * r


@dataclasses.dataclass(frozen=True, eq=False)
class Torus(Shape):
    """Solid ring torus about body z: a ``minor_radius`` tube around a ``major_radius`` circle."""

    major_radius: float = 0.15
    minor_radius: float = 0.05

    def _validate(self) -> None:
        R = float(check_positive(self.major_radius, "major_radius"))
        r = float(check_positive(self.minor_radius, "minor_radius"))
        if r >= R:
            raise ValueError(f"minor_radius ({r}) must be smaller than major_radius ({R})")
        object.__setattr__(self, "major_radius", R)
        object.__setattr__(self, "minor_radius", r)

    def _sdf_local(self, q):
        dt = q.dtype
        v = jnp.stack([safe_norm(q[:2]) - jnp.asarray(self.major_radius, dt), q[2]])
        return safe_norm(v) - jnp.asarray(self.minor_radius, dt)

    def _support_local(self, d):
        return self.major_radius * float(np.hypot(d[0], d[1])) + self.minor_radius * float(
            np.linalg.norm(d)
        )

    def _sample_local(self, n, rng):
        R, r = self.major_radius, self.minor_radius
        phi = rejection_sample(
            rng,
            n,
            lambda m: rng.uniform(-np.pi, np.pi, (m, 1)),
            lambda p: (R + r * np.cos(p[:, 0])) / (R + r),
        )[:, 0]
        theta = rng.uniform(0, 2 * np.pi, n)
        rho = R + r * np.cos(phi)
        return np.stack([rho * np.cos(theta), rho * np.sin(theta), r * np.sin(phi)], axis=1)
