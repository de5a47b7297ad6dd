"""Ground-truth objects as signed distance functions (SDFs), with surface samplers.

Every shape is a frozen dataclass placed in the world by ``position`` (3,) and ``rotation`` (3, 3),
a rotation matrix *world_from_body*; a world point ``x`` maps to the body frame as
``R.T @ (x - position)``. Conventions shared by all shapes:

* ``sdf(x)`` takes one point (3,) and returns a scalar of the same floating dtype; it is pure
  ``jax.numpy`` (works under ``jit``, ``vmap`` and ``grad``), negative inside the material, zero on
  the surface and positive outside. Norms are "safe" (zero gradient instead of NaN where a norm
  vanishes), so ``jax.grad(sdf)`` is finite everywhere.
* ``sdf`` is the exact Euclidean signed distance for ``Box``, ``Sphere``, ``Cylinder``, ``Torus``,
  ``Bowl`` (its elliptic profile's closest point by a polyline search and Newton steps),
  ``Ellipsoid`` (closest point by bisection on the Lagrange multiplier, exact to rounding) and
  ``Mesh`` (exact point-triangle distances, sign from the generalised winding number).
* ``sample_surface(n, key)`` runs on the host (numpy) and returns world points (n, 3), float64,
  uniformly distributed by area and deterministic given the key.
* ``bounds(margin)`` is the exact world axis-aligned bounding box (2, 3); ``characteristic_size``
  is the diagonal of the body-frame axis-aligned bounding box (independent of the pose).

``Box.size`` is the box's full extents (3,) (a constructor argument); every other shape exposes
``size`` as an alias of ``characteristic_size``.
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

__all__ = ["Shape", "Box", "Sphere", "Cylinder", "Ellipsoid", "Torus", "Bowl", "Mesh"]

_ORTHO_TOL = 1e-6
_COMPILED = ("_sdf_jit", "_sdf_batch_fn", "_normal_jit", "_normal_batch_fn")


def _safe_norm(v: jax.Array, axis: int = -1) -> jax.Array:
    """Euclidean norm along ``axis`` with a zero (not NaN) gradient at the origin."""
    s = jnp.sum(v * v, axis=axis)
    pos = s > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, s, 1)), 0)


def _safe_sqrt(s: jax.Array) -> jax.Array:
    pos = s > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, s, 1)), 0)


def _nonpositive(m: jax.Array) -> jax.Array:
    """min(m, 0), with the full (not a halved) derivative at m == 0: a unit gradient on faces."""
    return jnp.where(m <= 0, m, 0)


def _float_dtype(x: jax.Array) -> Any:
    return x.dtype if jnp.issubdtype(x.dtype, jnp.floating) else jnp.result_type(float)


def _numpy_rng(key: Any) -> np.random.Generator:
    """A numpy generator seeded deterministically from a ``jax.random`` key (or an int, or None)."""
    if key is None:
        return np.random.default_rng(0)
    if isinstance(key, (int, np.integer)):
        return np.random.default_rng(int(key))
    if jnp.issubdtype(jnp.asarray(key).dtype, jax.dtypes.prng_key):
        key = jax.random.key_data(key)
    data = np.asarray(key).astype(np.uint64).ravel()
    return np.random.default_rng([int(v) for v in data])


def _point(x: ArrayLike) -> jax.Array:
    x = jnp.asarray(x)
    if x.shape != (3,):
        raise ValueError(
            f"expected one point of shape (3,), got {x.shape}; use the *_batch methods"
        )
    return x


def _points(X: ArrayLike) -> jax.Array:
    X = jnp.asarray(X)
    if X.ndim != 2 or X.shape[1] != 3:
        raise ValueError(f"expected points of shape (N, 3), got {X.shape}")
    return X


def _bucketed(fn, X: jax.Array) -> jax.Array:
    """Applies a jitted batch function to concrete X padded to a power-of-two length.

    Eager calls with many different N then share a few compiled programs; traced inputs (inside
    a user's ``jit``) are passed through unpadded.
    """
    n = X.shape[0]
    if isinstance(X, jax.core.Tracer) or n == 0:
        return fn(X)
    size = max(16, 1 << (n - 1).bit_length())
    return fn(jnp.concatenate([X, jnp.zeros((size - n, 3), X.dtype)]))[:n]


def _positive(value: ArrayLike, name: str, shape: tuple[int, ...] = ()) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ValueError(f"{name} must be finite and positive, got {value!r}")
    return arr


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr = np.array(arr, dtype=arr.dtype)
    arr.setflags(write=False)
    return arr


def _unit_sphere(n: int, rng: np.random.Generator) -> np.ndarray:
    u = rng.normal(size=(n, 3))
    return u / np.linalg.norm(u, axis=1, keepdims=True)


def _mixture(rng: np.random.Generator, n: int, weights: list[float], samplers: list) -> np.ndarray:
    """Draws ``n`` points from components chosen in proportion to ``weights`` (their areas)."""
    w = np.asarray(weights, dtype=np.float64)
    counts = rng.multinomial(n, w / w.sum())
    pts = np.concatenate([f(int(k)) for f, k in zip(samplers, counts, strict=True)], axis=0)
    return pts[rng.permutation(n)].reshape(n, 3)


def _rejection(rng: np.random.Generator, n: int, propose, accept_prob) -> np.ndarray:
    """Rejection sampling: ``propose(m)`` gives params (m, k), kept with ``accept_prob(params)``."""
    out, have = [propose(0)], 0
    while have < n:
        m = max(2 * (n - have), 16)
        params = propose(m)
        params = params[rng.uniform(size=m) < accept_prob(params)]
        out.append(params)
        have += len(params)
    return np.concatenate(out, axis=0)[:n]


@dataclasses.dataclass(frozen=True, eq=False)
class Shape:
    """Base class: a rigid solid placed by ``position`` (3,) and ``rotation`` (3, 3).

    Subclasses implement ``_validate`` (convert and check their fields), ``_sdf_local`` (the SDF in
    the body frame), ``_support_local`` (the support function ``max_{y in shape} d . y`` in the body
    frame) and ``_sample_local`` (area-uniform body-frame surface samples).
    """

    position: ArrayLike = dataclasses.field(default=(0.0, 0.0, 0.0), kw_only=True)
    rotation: ArrayLike | None = dataclasses.field(default=None, kw_only=True)

    def __post_init__(self) -> None:
        pos = np.asarray(self.position, dtype=np.float64)
        if pos.shape != (3,) or not np.all(np.isfinite(pos)):
            raise ValueError(f"position must be a finite (3,) vector, got {self.position!r}")
        if self.rotation is None:
            rot = np.eye(3)
        else:
            rot = np.asarray(self.rotation, dtype=np.float64)
            if rot.shape != (3, 3) or not np.all(np.isfinite(rot)):
                raise ValueError(f"rotation must be a finite (3, 3) matrix, got shape {rot.shape}")
            if not np.allclose(rot.T @ rot, np.eye(3), atol=_ORTHO_TOL):
                raise ValueError("rotation must be orthonormal (R.T @ R == I)")
            if np.linalg.det(rot) < 0:
                raise ValueError("rotation must be a proper rotation (det +1), got a reflection")
        object.__setattr__(self, "position", _frozen(pos))
        object.__setattr__(self, "rotation", _frozen(rot))
        self._validate()

    def __getstate__(self) -> dict[str, Any]:
        # pickle / copy without the per-instance compiled functions (rebuilt on first use)
        return {k: v for k, v in self.__dict__.items() if k not in _COMPILED}

    # -- to be provided by subclasses -------------------------------------------------------------
    def _validate(self) -> None:
        raise NotImplementedError

    def _sdf_local(self, q: jax.Array) -> jax.Array:
        raise NotImplementedError

    def _support_local(self, d: np.ndarray) -> float:
        raise NotImplementedError

    def _sample_local(self, n: int, rng: np.random.Generator) -> np.ndarray:
        raise NotImplementedError

    # -- public API -------------------------------------------------------------------------------
    def to_body(self, x: ArrayLike) -> jax.Array:
        """World points (..., 3) to body-frame points (..., 3): ``R.T @ (x - position)``."""
        x = jnp.asarray(x)
        dt = _float_dtype(x)
        return (x.astype(dt) - jnp.asarray(self.position, dt)) @ jnp.asarray(self.rotation, dt)

    def sdf(self, x: ArrayLike) -> jax.Array:
        """Signed distance at one world point.

        Eager calls run a per-instance jitted function (compiled once per dtype); under an outer
        ``jit`` / ``vmap`` / ``grad`` it is inlined.

        Args:
            x: (3,) world point (float32 or float64; integers are promoted).

        Returns:
            () signed distance, same dtype as ``x``; negative inside, positive outside.
        """
        return self._sdf_jit(_point(x))

    def _sdf_world(self, x: jax.Array) -> jax.Array:
        x = x.astype(_float_dtype(x))
        return self._sdf_local(self.to_body(x)).astype(x.dtype)

    @functools.cached_property
    def _sdf_jit(self):
        return jax.jit(self._sdf_world)

    def sdf_batch(self, X: ArrayLike) -> jax.Array:
        """Signed distances (N,) at world points ``X`` (N, 3) (a jitted ``vmap`` of ``sdf``).

        Eager calls pad N to a power of two (at least 16) so that varying batch sizes reuse a few
        compiled programs.
        """
        return _bucketed(self._sdf_batch_fn, _points(X))

    @functools.cached_property
    def _sdf_batch_fn(self):
        return jax.jit(jax.vmap(self._sdf_world))

    def normal(self, x: ArrayLike) -> jax.Array:
        """Unit outward normal (3,) at ``x`` (3,): the normalised ``jax.grad`` of ``sdf``.

        Where the gradient vanishes (e.g. the centre of a sphere) the zero vector is returned.
        """
        return self._normal_jit(_point(x))

    def _normal_world(self, x: jax.Array) -> jax.Array:
        g = jax.grad(self._sdf_world)(x.astype(_float_dtype(x)))
        n = _safe_norm(g)
        return g / jnp.where(n > 0, n, 1)

    @functools.cached_property
    def _normal_jit(self):
        return jax.jit(self._normal_world)

    def normal_batch(self, X: ArrayLike) -> jax.Array:
        """Unit outward normals (N, 3) at world points ``X`` (N, 3)."""
        return _bucketed(self._normal_batch_fn, _points(X))

    @functools.cached_property
    def _normal_batch_fn(self):
        return jax.jit(jax.vmap(self._normal_world))

    def sample_surface(self, n: int, key: Any = None) -> np.ndarray:
        """Points on the surface, uniform by area, deterministic given the key (host-side numpy).

        Args:
            n: number of points.
            key: a ``jax.random`` key (typed or raw uint32), an int seed, or None (seed 0).

        Returns:
            (n, 3) float64 world points.
        """
        n = int(n)
        if n < 0:
            raise ValueError(f"n must be non-negative, got {n}")
        if n == 0:
            return np.zeros((0, 3))
        local = np.asarray(self._sample_local(n, _numpy_rng(key)), dtype=np.float64)
        return local @ self.rotation.T + self.position

    def bounds(self, margin: float = 0.0) -> np.ndarray:
        """Exact world axis-aligned bounding box, enlarged by ``margin`` on every side.

        Returns:
            (2, 3) array: row 0 the minimum corner, row 1 the maximum corner.
        """
        R = self.rotation
        hi = np.array([self._support_local(R[i]) for i in range(3)])
        lo = np.array([-self._support_local(-R[i]) for i in range(3)])
        return np.stack([self.position + lo - margin, self.position + hi + margin])

    def body_bounds(self) -> np.ndarray:
        """Axis-aligned bounding box (2, 3) in the body frame."""
        eye = np.eye(3)
        hi = np.array([self._support_local(eye[i]) for i in range(3)])
        lo = np.array([-self._support_local(-eye[i]) for i in range(3)])
        return np.stack([lo, hi])

    @property
    def characteristic_size(self) -> float:
        """Diagonal length of the body-frame axis-aligned bounding box (pose independent)."""
        lo, hi = self.body_bounds()
        return float(np.linalg.norm(hi - lo))

    @property
    def size(self) -> float:
        """Alias of ``characteristic_size`` (``Box`` overrides ``size`` with its extents)."""
        return self.characteristic_size


@dataclasses.dataclass(frozen=True, eq=False)
class Box(Shape):
    """Rectangular box centred at ``position``.

    Attributes:
        size: (3,) full extents along the body axes (the paper's box is 0.5 x 0.5 x 0.25 m).
    """

    size: ArrayLike = (0.5, 0.5, 0.25)

    def _validate(self) -> None:
        object.__setattr__(self, "size", _frozen(_positive(self.size, "size", (3,))))

    def _sdf_local(self, q):
        d = jnp.abs(q) - jnp.asarray(self.size / 2, q.dtype)
        return _safe_norm(jnp.maximum(d, 0)) + _nonpositive(jnp.max(d))

    def _support_local(self, d):
        return float(np.sum(np.abs(d) * self.size / 2))

    def _sample_local(self, n, rng):
        h = self.size / 2
        areas = [4 * h[1] * h[2], 4 * h[0] * h[2], 4 * h[0] * h[1]] * 2  # +x,+y,+z,-x,-y,-z

        def face(k: int):
            return lambda m: _box_face(rng, m, h, k % 3, 1.0 if k < 3 else -1.0)

        return _mixture(rng, n, areas, [face(k) for k in range(6)])


def _box_face(rng, m, h, axis, sign):
    p = rng.uniform(-h, h, size=(m, 3))
    p[:, axis] = sign * h[axis]
    return p


@dataclasses.dataclass(frozen=True, eq=False)
class Sphere(Shape):
    """Solid ball of the given ``radius`` centred at ``position``."""

    radius: float = 0.15

    def _validate(self) -> None:
        object.__setattr__(self, "radius", float(_positive(self.radius, "radius")))

    def _sdf_local(self, q):
        return _safe_norm(q) - jnp.asarray(self.radius, q.dtype)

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
        object.__setattr__(self, "radius", float(_positive(self.radius, "radius")))
        object.__setattr__(self, "height", float(_positive(self.height, "height")))

    def _sdf_local(self, q):
        dt = q.dtype
        d = jnp.stack(
            [_safe_norm(q[:2]) - jnp.asarray(self.radius, dt), jnp.abs(q[2]) - self.height / 2]
        )
        return _safe_norm(jnp.maximum(d, 0)) + _nonpositive(jnp.max(d))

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
        return _mixture(rng, n, [2 * np.pi * r * 2 * h, disc, disc], [side, cap(1.0), cap(-1.0)])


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
        object.__setattr__(self, "radii", _frozen(_positive(self.radii, "radii", (3,))))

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
            0, 64 if dt == jnp.float64 else 32, step, (lo, lo + _safe_norm(e * y))
        )
        t = 0.5 * (lo + hi)
        x_formula = e2 * y / jnp.maximum(t + e2, tiny)
        # deep inside (t near -rmin^2) the smallest-axis block comes from the surface constraint
        x_free = jnp.where(tied, 0, x_formula)
        rem = jnp.maximum(1 - jnp.sum((x_free / e) ** 2), 0)
        y_tied = jnp.where(tied, y, 0)
        ny = _safe_norm(y_tied)
        u = jnp.where(ny > 0, y_tied / jnp.where(ny > 0, ny, 1), jnp.asarray(first, dt))
        x_constrained = x_free + u * jnp.sqrt(rem / jnp.sum(u * u / e2))
        x = jnp.where(t > -0.5 * rmin2, x_formula, x_constrained)
        dist = _safe_norm(y - x)
        value = jnp.where(jnp.sum((y / e) ** 2) < 1, -dist, dist)
        grad = x / e2
        grad = grad / _safe_norm(grad)
        # value unchanged; gradient = outward unit normal at the closest point (envelope theorem)
        lin = jnp.dot(grad, y_traced)
        return jax.lax.stop_gradient(value - lin) + lin

    def _support_local(self, d):
        return float(np.linalg.norm(self.radii * d))

    def _sample_local(self, n, rng):
        r = self.radii
        # the area element of x = r * u on the unit sphere is prod(r) * |u / r| dOmega
        u = _rejection(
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
        R = float(_positive(self.major_radius, "major_radius"))
        r = float(_positive(self.minor_radius, "minor_radius"))
        if r >= R:
            raise ValueError(f"minor_radius ({r}) must be smaller than major_radius ({R})")
        object.__setattr__(self, "major_radius", R)
        object.__setattr__(self, "minor_radius", r)

    def _sdf_local(self, q):
        dt = q.dtype
        v = jnp.stack([_safe_norm(q[:2]) - jnp.asarray(self.major_radius, dt), q[2]])
        return _safe_norm(v) - jnp.asarray(self.minor_radius, dt)

    def _support_local(self, d):
        return self.major_radius * float(np.hypot(d[0], d[1])) + self.minor_radius * float(
            np.linalg.norm(d)
        )

    def _sample_local(self, n, rng):
        R, r = self.major_radius, self.minor_radius
        phi = _rejection(
            rng,
            n,
            lambda m: rng.uniform(-np.pi, np.pi, (m, 1)),
            lambda p: (R + r * np.cos(p[:, 0])) / (R + r),
        )[:, 0]
        theta = rng.uniform(0, 2 * np.pi, n)
        rho = R + r * np.cos(phi)
        return np.stack([rho * np.cos(theta), rho * np.sin(theta), r * np.sin(phi)], axis=1)


_BOWL_PROFILES = ("ellipse", "sphere")
_BOWL_SEGMENTS = 256  # polyline segments of the coarse nearest-point search (ellipse profile)
_BOWL_NEWTON = 4  # Newton steps refining it (quadratic: 3e-3 rad -> rounding in 3)


def _lip_sampler(rng, m, rim, e_t, e_r, tau):
    """(m, 3) area-uniform points on a rounded lip: the half-torus of tube radius ``tau`` about
    the rim circle through the meridian point ``rim`` (rho, z), bulging along the meridian
    tangent ``e_t`` (2,) between the outward (``e_r``) and inward (``-e_r``) wall normals."""

    def meridian(psi):
        return rim[:, None] + tau * (np.cos(psi) * e_t[:, None] + np.sin(psi) * e_r[:, None])

    psi = _rejection(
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
        a = float(_positive(self.diameter, "diameter")) / 2
        h = float(_positive(self.height, "height"))
        t = float(_positive(self.thickness, "thickness"))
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
        p = jnp.stack([_safe_norm(q[:2]), q[2]])
        t = self._ellipse_foot(jax.lax.stop_gradient(p))
        A, C = self.mid_semi_axes
        m = jnp.stack([A * jnp.cos(t), self.height + C * jnp.sin(t)])
        # t is a minimiser (or a clamped end), so d|p - m(t)|/dt = 0: the gradient is the unit
        # vector from the nearest mid-surface point
        return _safe_norm(p - m) - jnp.asarray(self.thickness / 2, dt)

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
        rho, z = _safe_norm(c[:2]), c[2]
        rim = hc * rho < w * z  # above the ray from the centre through the rim: nearest is the rim
        d_rim = _safe_norm(jnp.stack([rho - w, z - hc]))
        d_arc = jnp.abs(_safe_norm(c) - r)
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
                t = _rejection(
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
        return _mixture(rng, n, areas, [wall(1.0), wall(-1.0), lip])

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
        return _mixture(rng, n, areas, [zone(r + tau), zone(r - tau), rim])


def _import_trimesh():
    try:
        import trimesh
    except ImportError as err:  # pragma: no cover - trimesh is in the [mesh] extra
        raise ImportError("Mesh files need trimesh: pip install 'jaxgpis[mesh]'") from err
    return trimesh


def _dot(u: jax.Array, v: jax.Array) -> jax.Array:
    """Row-wise dot product of component-major (3, F) arrays -> (F,)."""
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


def _tri_dist2(p: jax.Array, g: dict[str, jax.Array]) -> jax.Array:
    """Squared exact distances (F,) from a point (3,) to each triangle (after I. Quilez).

    The triangle data in ``g`` is component-major, (3, F), so that every operation runs on
    contiguous (F,) vectors (about 20x faster on XLA:CPU than (F, 3) with reductions over 3).
    """
    p = p[:, None]
    pa, pb, pc = p - g["a"], p - g["b"], p - g["c"]
    inside = jnp.sign(_dot(g["cba"], pa)) + jnp.sign(_dot(g["ccb"], pb))
    inside = inside + jnp.sign(_dot(g["cac"], pc))

    def seg(e, pe, inv):
        v = e * jnp.clip(_dot(e, pe) * inv, 0, 1) - pe
        return _dot(v, v)

    edge = jnp.minimum(
        jnp.minimum(seg(g["ba"], pa, g["iba"]), seg(g["cb"], pb, g["icb"])),
        seg(g["ac"], pc, g["iac"]),
    )
    plane = _dot(g["nor"], pa) ** 2 * g["inor"]
    return jnp.where(inside < 2, edge, plane)


def _closest_offset(p: jax.Array, g: dict[str, jax.Array]) -> jax.Array:
    """Vector (3,) from p (3,) to the closest point of the one triangle in ``g`` ((3, 1) arrays)."""
    p = p[:, None]
    pa, pb, pc = p - g["a"], p - g["b"], p - g["c"]
    inside = jnp.sign(_dot(g["cba"], pa)) + jnp.sign(_dot(g["ccb"], pb))
    inside = inside + jnp.sign(_dot(g["cac"], pc))

    def seg(e, pe, inv):
        return e * jnp.clip(_dot(e, pe) * inv, 0, 1) - pe

    va, vb, vc = seg(g["ba"], pa, g["iba"]), seg(g["cb"], pb, g["icb"]), seg(g["ac"], pc, g["iac"])
    da, db, dc = _dot(va, va), _dot(vb, vb), _dot(vc, vc)
    edge = jnp.where((da <= db) & (da <= dc), va, jnp.where(db <= dc, vb, vc))
    plane = -(_dot(g["nor"], pa) * g["inor"]) * g["nor"]
    return jnp.where(inside < 2, edge, plane)[:, 0]


def _winding_number(p: jax.Array, g: dict[str, jax.Array]) -> jax.Array:
    """Generalised winding number at p (3,): solid angles (Van Oosterom-Strackee) over 4 pi."""
    p = p[:, None]
    A, B, C = g["a"] - p, g["b"] - p, g["c"] - p
    la, lb, lc = (jnp.sqrt(_dot(v, v)) for v in (A, B, C))
    BxC = jnp.stack(
        [B[1] * C[2] - B[2] * C[1], B[2] * C[0] - B[0] * C[2], B[0] * C[1] - B[1] * C[0]]
    )
    den = la * lb * lc + _dot(A, B) * lc + _dot(A, C) * lb + _dot(B, C) * la
    return jnp.sum(jnp.arctan2(_dot(A, BxC), den)) / (2 * jnp.pi)


@dataclasses.dataclass(frozen=True, eq=False, repr=False)
class Mesh(Shape):
    """A closed (watertight, consistently oriented) triangle mesh.

    The SDF is the exact distance to the nearest triangle (vectorised over all F faces, O(F) per
    query) with the sign from the generalised winding number; faces are re-oriented outwards on
    construction if the mesh has negative volume. The gradient is the unit vector from the
    closest surface point (the outward normal of the distance field); within ``100 eps * size``
    of the surface, where that direction is ill-conditioned, it is the nearest face's normal.

    Attributes:
        vertices: (V, 3) float64 body-frame vertices.
        faces: (F, 3) int64 vertex indices, counter-clockwise seen from outside.
    """

    vertices: ArrayLike
    faces: ArrayLike

    def _validate(self) -> None:
        V = np.asarray(self.vertices, dtype=np.float64)
        if V.ndim != 2 or V.shape[1] != 3 or len(V) < 4:
            raise ValueError(f"vertices must have shape (V >= 4, 3), got {V.shape}")
        if not np.all(np.isfinite(V)):
            raise ValueError("vertices must be finite")
        F = np.asarray(self.faces)
        if F.ndim != 2 or F.shape[1] != 3 or len(F) < 4:
            raise ValueError(f"faces must have shape (F >= 4, 3), got {F.shape}")
        if not np.issubdtype(F.dtype, np.integer):
            if not np.issubdtype(F.dtype, np.floating) or np.any(F != np.round(F)):
                raise ValueError(f"faces must hold integer vertex indices, got dtype {F.dtype}")
        F = F.astype(np.int64)
        if F.min() < 0 or F.max() >= len(V):
            raise ValueError(f"face indices must lie in [0, {len(V)}), got [{F.min()}, {F.max()}]")
        tri = V[F]
        area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        scale = float(np.ptp(V, axis=0).max())
        if np.any(area2 <= 1e-14 * scale**2):
            raise ValueError(f"mesh has {int(np.sum(area2 <= 1e-14 * scale**2))} degenerate faces")
        _check_closed(F, len(V))
        if np.sum(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2]))) < 0:
            F = F[:, ::-1].copy()  # inward-facing: flip to outward
            tri = V[F]
        object.__setattr__(self, "vertices", _frozen(V))
        object.__setattr__(self, "faces", _frozen(F))
        a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
        ba, cb, ac = b - a, c - b, a - c
        nor = np.cross(ba, ac)
        geom = dict(
            a=a, b=b, c=c, ba=ba, cb=cb, ac=ac, nor=nor,
            cba=np.cross(ba, nor), ccb=np.cross(cb, nor), cac=np.cross(ac, nor),
            iba=1 / np.sum(ba * ba, 1), icb=1 / np.sum(cb * cb, 1), iac=1 / np.sum(ac * ac, 1),
            inor=1 / np.sum(nor * nor, 1),
            unit=-nor / np.linalg.norm(nor, axis=1, keepdims=True),
        )  # fmt: skip
        # component-major (3, F) copies for the jnp kernels
        geom = {k: np.ascontiguousarray(v.T) if v.ndim == 2 else v for k, v in geom.items()}
        object.__setattr__(self, "_geom", {k: _frozen(v) for k, v in geom.items()})
        object.__setattr__(self, "_area", _frozen(0.5 * area2))

    def __repr__(self) -> str:
        return (
            f"Mesh(n_vertices={len(self.vertices)}, n_faces={len(self.faces)}, "
            f"position={self.position.tolist()}, rotation={self.rotation.tolist()})"
        )

    def _g(self, dt) -> dict[str, jax.Array]:
        return {k: jnp.asarray(v, dt) for k, v in self._geom.items()}

    def _sdf_local(self, q):
        dt = q.dtype
        g = self._g(dt)
        q0 = jax.lax.stop_gradient(q)
        d2 = _tri_dist2(q0, g)
        j = jnp.argmin(d2)
        dist = _safe_sqrt(d2[j])
        sign = jnp.where(_winding_number(q0, g) > 0.5, -1, 1).astype(dt)
        # gradient, written out (autodiff through the O(F) kernel compiles slowly): the unit
        # vector from the closest point, or the nearest face's normal on the surface itself
        away = -_closest_offset(q0, {k: v[..., j, None] for k, v in g.items()})
        near = dist <= 100 * jnp.finfo(dt).eps * self.characteristic_size
        grad = jnp.where(near, g["unit"][:, j], sign * away / jnp.where(near, 1, _safe_norm(away)))
        lin = jnp.dot(jax.lax.stop_gradient(grad), q)
        return jax.lax.stop_gradient(sign * dist - lin) + lin

    @functools.cached_property
    def _sdf_batch_fn(self):
        run = jax.jit(
            lambda X, bs: jax.lax.map(self._sdf_world, X, batch_size=bs), static_argnums=1
        )
        # a power of two bounding the (chunk, 3, F) temporaries: it divides the padded batch sizes
        per_chunk = 1 << max(0, (2**16 // len(self.faces)).bit_length() - 1)
        return lambda X: run(X, max(1, min(X.shape[0], per_chunk)))

    def _support_local(self, d):
        return float(np.max(self.vertices @ d))

    def _sample_local(self, n, rng):
        idx = rng.choice(len(self._area), size=n, p=self._area / self._area.sum())
        u, v = rng.uniform(size=n), rng.uniform(size=n)
        flip = u + v > 1
        u, v = np.where(flip, 1 - u, u), np.where(flip, 1 - v, v)
        a, b, c = (self.vertices[self.faces[idx, k]] for k in range(3))
        return a + u[:, None] * (b - a) + v[:, None] * (c - a)

    @functools.cached_property
    def is_convex(self) -> bool:
        """True if every vertex lies on the inner side of every face plane (to 1e-9 * size)."""
        V, a, unit = self.vertices, self._geom["a"].T, self._geom["unit"].T
        tol = 1e-9 * self.characteristic_size
        step = max(1, 2**22 // len(V))
        for s in range(0, len(a), step):
            u = unit[s : s + step]
            off = u @ V.T - np.sum(u * a[s : s + step], 1, keepdims=True)
            if np.any(off > tol):
                return False
        return True

    @property
    def area(self) -> float:
        """Total surface area."""
        return float(np.sum(self._area))

    @classmethod
    def from_trimesh(cls, mesh: Any, **pose: Any) -> Mesh:
        """Builds a ``Mesh`` from a ``trimesh.Trimesh`` (its vertices and faces)."""
        return cls(np.asarray(mesh.vertices), np.asarray(mesh.faces), **pose)

    @classmethod
    def from_file(cls, path: str | Path, **pose: Any) -> Mesh:
        """Loads a mesh file (OBJ, STL, PLY, OFF, GLB, ...) with trimesh.

        Duplicate vertices are merged on load (STL stores each triangle's corners separately),
        and a multi-part file is concatenated into one mesh.

        Args:
            path: the file.
            **pose: ``position`` and ``rotation``.
        """
        trimesh = _import_trimesh()
        path = Path(path)
        if not path.is_file():
            raise ValueError(f"no such mesh file: {path}")
        loaded = trimesh.load(str(path), force="mesh", process=True)
        if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
            raise ValueError(f"{path} holds no triangle mesh")
        return cls.from_trimesh(loaded, **pose)

    def to_trimesh(self, world: bool = True) -> Any:
        """The mesh as a ``trimesh.Trimesh``, in world coordinates unless ``world=False``."""
        V = self.vertices @ self.rotation.T + self.position if world else self.vertices
        return _import_trimesh().Trimesh(V, self.faces, process=False)


def _check_closed(F: np.ndarray, n_vertices: int) -> None:
    """Raises ValueError unless every edge is shared by exactly two consistently oriented faces."""
    i, j = F.reshape(-1), np.roll(F, -1, axis=1).reshape(-1)
    undirected = np.minimum(i, j) * n_vertices + np.maximum(i, j)
    _, counts = np.unique(undirected, return_counts=True)
    if np.any(counts == 1):
        raise ValueError(
            f"mesh is open: {int(np.sum(counts == 1))} boundary edges (Mesh needs a closed surface;"
            " unmerged duplicate vertices also leave it open)"
        )
    if np.any(counts > 2):
        raise ValueError(f"mesh is non-manifold: {int(np.sum(counts > 2))} edges with > 2 faces")
    directed = i * n_vertices + j
    if len(np.unique(directed)) != len(directed):
        raise ValueError("mesh faces are not consistently oriented (winding order)")
