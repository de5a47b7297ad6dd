"""The ``Shape`` base class and the helpers every shape uses.

``Shape`` places a solid in the world (``position`` (3,), ``rotation`` (3, 3) world_from_body)
and turns a subclass's body-frame SDF, support function and sampler into the public API: jitted
single-point and batched ``sdf`` / ``normal`` (batches padded to power-of-two buckets),
``sample_surface``, ``bounds`` and ``characteristic_size``; a point with a NaN coordinate gets
a NaN distance and a NaN normal (``nan_at_nan``). The host-side helpers here
(``check_positive``, ``frozen_array``, ``sample_mixture``, ``rejection_sample``, ``numpy_rng``)
are shared by the primitives, the bowl and the mesh.

Every shape is a pytree (each subclass is registered): the leaves are the arrays a subclass lists
in ``_host_leaves`` (a mesh's tables; none for the closed forms), as device arrays made once per
x64 mode; the static part is the instance's host state: equal by value for the closed forms
(two ``Box()`` share every compiled program) and by identity of the instance for anything with
tables or caches (a mesh). So a shape can be passed to a jitted function as an argument: a
mesh's tables are then inputs of the compiled program instead of constants in it, and the
program is compiled once per mesh instance, once per distinct closed form (shapes are still
hashable, by identity, and can be static arguments).
The jitted ``sdf`` / ``normal`` functions are shared by all shapes and take the shape as their
first argument.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from jaxgpis.numerics import float_dtype, safe_norm

__all__ = [
    "Shape",
    "check_positive",
    "frozen_array",
    "nan_at_nan",
    "numpy_rng",
    "rejection_sample",
    "sample_mixture",
]

_ORTHO_TOL = 1e-6
# per-instance caches, never pickled or copied: the pytree aux token, device copies of the leaves
# (per x64 mode), the leaves of an instance rebuilt from a pytree (tracers under jit)
_CACHES = ("_aux", "_device", "_leaves")


def numpy_rng(key: Any) -> np.random.Generator:
    """An int seed or a jax key -> numpy Generator, seeded deterministically.

    Args:
        key: a ``jax.random`` key (typed, or raw ``uint32`` data of any shape), an int seed, or
            None (seed 0).

    Returns:
        A ``np.random.Generator``; the same key always gives the same stream.
    """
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


def _bucketed(fn, shape: Shape, X: jax.Array) -> jax.Array:
    """Applies a jitted batch function ``fn(shape, X, batch)`` to X padded to a power of two.

    Eager calls with many different N then share a few compiled programs; traced inputs (inside
    a user's ``jit``) are passed through unpadded.
    """
    n = X.shape[0]
    if isinstance(X, jax.core.Tracer) or n == 0:
        return fn(shape, X, shape._batch_size(max(n, 1)))
    size = max(16, 1 << (n - 1).bit_length())
    X = jnp.concatenate([X, jnp.zeros((size - n, 3), X.dtype)])
    return fn(shape, X, shape._batch_size(size))[:n]


def _map_points(fn, X: jax.Array, batch: int | None) -> jax.Array:
    """``vmap(fn)(X)``, or ``lax.map`` over chunks of ``batch`` points (bounded temporaries)."""
    return jax.vmap(fn)(X) if batch is None else jax.lax.map(fn, X, batch_size=batch)


@jax.jit
def _sdf_one(shape: Shape, x: jax.Array) -> jax.Array:
    return shape._sdf_world(x)


@functools.partial(jax.jit, static_argnums=2)
def _sdf_many(shape: Shape, X: jax.Array, batch: int | None) -> jax.Array:
    return _map_points(shape._with_dtype(float_dtype(X))._sdf_world, X, batch)


@jax.jit
def _normal_one(shape: Shape, x: jax.Array) -> jax.Array:
    return shape._normal_world(x)


@functools.partial(jax.jit, static_argnums=2)
def _normal_many(shape: Shape, X: jax.Array, batch: int | None) -> jax.Array:
    return _map_points(shape._with_dtype(float_dtype(X))._normal_world, X, batch)


class _Aux:
    """The static half of a shape's pytree: the instance's host-side state.

    Two closed-form shapes with equal fields (``Box()`` and another ``Box()``) have equal auxes,
    so a jitted function traces and compiles once for both: a sweep that builds the same shape
    per run does not recompile every program of the run. A state with anything else (a mesh's
    tables, caches, more than :data:`_VALUE_KEY_MAX` numbers in an array) is equal only to
    itself (identity, as when shapes were static arguments). Every copy unflattened from the
    tree (under ``jit`` the tracer-holding instances) carries the same token.
    """

    __slots__ = ("state", "keys", "_key")

    def __init__(self, state: dict[str, Any], keys: tuple[str, ...]):
        self.state, self.keys = state, keys
        self._key = _value_key(state)

    def __eq__(self, other: object) -> bool:
        if self is other:
            return True
        if not isinstance(other, _Aux) or self._key is None or other._key is None:
            return False
        return self.keys == other.keys and self._key == other._key

    def __hash__(self) -> int:
        return id(self) if self._key is None else hash((self.keys, self._key))


#: the most numbers an array of a shape's state may hold for the shape to compare by value
_VALUE_KEY_MAX = 64


def _value_key(state: dict[str, Any]) -> tuple | None:
    """A hashable key of a small state of plain values (numbers, strings, small arrays), or
    None where any value is something else (then the shape compares by identity)."""
    key = []
    for name in sorted(state):
        v = state[name]
        if isinstance(v, np.ndarray):
            if v.size > _VALUE_KEY_MAX or v.dtype.hasobject:
                return None
            key.append((name, "a", v.dtype.str, v.shape, v.tobytes()))
        elif v is None or isinstance(v, (bool, int, float, complex, str)):
            key.append((name, type(v).__name__, v))
        elif isinstance(v, tuple) and all(isinstance(e, (bool, int, float, str)) for e in v):
            key.append((name, "t", tuple((type(e).__name__, e) for e in v)))
        else:
            return None
    return tuple(key)


def nan_at_nan(x: jax.Array, value: jax.Array) -> jax.Array:
    """``value`` where the point ``x`` (3,) is free of NaN, NaN (every entry) where it is not.

    The SDFs' safe norms and ``max``/``where`` branches would otherwise turn a NaN query into a
    plausible finite number (the box's ``max`` gave 0, the sphere's ``-radius``). The gradient
    through the unselected branch is zero, so gradients at finite points are unchanged.
    """
    bad = jnp.any(jnp.isnan(x))
    return jnp.where(bad, jnp.asarray(jnp.nan, value.dtype), value)


def check_positive(value: ArrayLike, name: str, shape: tuple[int, ...] = ()) -> np.ndarray:
    """A shape parameter as float64, checked to have ``shape`` and finite positive entries.

    Args:
        value: the parameter as given to the constructor.
        name: its name, for the error message.
        shape: the required array shape (``()`` for a scalar).

    Returns:
        ``value`` as a float64 array of ``shape``.

    Raises:
        ValueError: on a wrong shape or a non-finite or non-positive entry.
    """
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a finite positive number, got {value!r}") from None
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ValueError(f"{name} must be finite and positive, got {value!r}")
    return arr


def frozen_array(arr: np.ndarray) -> np.ndarray:
    """A read-only copy of ``arr`` (same dtype), for the fields of the frozen shape dataclasses."""
    arr = np.array(arr, dtype=arr.dtype)
    arr.setflags(write=False)
    return arr


def sample_mixture(
    rng: np.random.Generator,
    n: int,
    weights: list[float],
    samplers: list[Callable[[int], np.ndarray]],
) -> np.ndarray:
    """Draws ``n`` points from components chosen in proportion to ``weights`` (their areas).

    Args:
        rng: the numpy generator (consumed for the counts, the samplers and the shuffle).
        n: number of points.
        weights: (k,) non-negative component weights, e.g. the areas of the faces.
        samplers: k functions ``f(m) -> (m, 3)`` drawing ``m`` points of one component.

    Returns:
        (n, 3) points, the components shuffled together.
    """
    w = np.asarray(weights, dtype=np.float64)
    counts = rng.multinomial(n, w / w.sum())
    pts = np.concatenate([f(int(k)) for f, k in zip(samplers, counts, strict=True)], axis=0)
    return pts[rng.permutation(n)].reshape(n, 3)


def rejection_sample(
    rng: np.random.Generator,
    n: int,
    propose: Callable[[int], np.ndarray],
    accept_prob: Callable[[np.ndarray], np.ndarray],
) -> np.ndarray:
    """Rejection sampling: ``propose(m)`` gives params (m, k), kept with ``accept_prob(params)``.

    Args:
        rng: the numpy generator for the acceptance draws (``propose`` may use it too).
        n: number of accepted rows wanted.
        propose: ``m -> (m, k)`` candidate parameters (also called with ``m = 0``).
        accept_prob: ``(m, k) -> (m,)`` acceptance probabilities in [0, 1].

    Returns:
        (n, k) accepted parameters, in the order drawn.
    """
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
        object.__setattr__(self, "position", frozen_array(pos))
        object.__setattr__(self, "rotation", frozen_array(rot))
        self._validate()

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        jax.tree_util.register_pytree_node(cls, cls._tree_flatten, cls._tree_unflatten)

    def __getstate__(self) -> dict[str, Any]:
        # pickle / copy without the per-instance caches (rebuilt on first use)
        return {k: v for k, v in self.__dict__.items() if k not in _CACHES}

    # -- the pytree: array tables are leaves, everything else is static --------------------------
    def _host_leaves(self) -> dict[str, np.ndarray]:
        """The arrays that travel as pytree leaves (a mesh's tables); none for closed forms."""
        return {}

    def _device_leaves(self) -> dict[str, jax.Array]:
        """The leaves: the ones this instance was rebuilt with (tracers under ``jit``), or device
        copies of ``_host_leaves`` made once per x64 mode (float64 tables become float32 when
        x64 is off, as ``jnp.asarray`` makes them)."""
        if "_leaves" in self.__dict__:
            return self._leaves
        cache = self.__dict__.get("_device")
        if cache is None:
            cache = {}
            object.__setattr__(self, "_device", cache)
        x64 = bool(jax.config.jax_enable_x64)
        if x64 not in cache:
            # concrete device arrays even when first asked for inside a trace (a jitted function
            # closing over the shape): they are cached, so they must not be that trace's tracers
            with jax.ensure_compile_time_eval():
                cache[x64] = {k: jnp.asarray(v) for k, v in self._host_leaves().items()}
        return cache[x64]

    def _tree_flatten(self):
        leaves = self._device_leaves()
        aux = self.__dict__.get("_aux")
        if aux is None:
            state = {k: v for k, v in self.__dict__.items() if k not in _CACHES}
            aux = _Aux(state, tuple(sorted(leaves)))
            object.__setattr__(self, "_aux", aux)
        return tuple(leaves[k] for k in aux.keys), aux

    @classmethod
    def _tree_unflatten(cls, aux: _Aux, leaves) -> Shape:
        new = object.__new__(cls)
        new.__dict__.update(aux.state)
        new.__dict__["_aux"] = aux
        new.__dict__["_leaves"] = dict(zip(aux.keys, leaves, strict=True))
        return new

    def _with_dtype(self, dtype: Any) -> Shape:
        """This shape with its floating leaves cast to ``dtype`` (once per batch call, not per
        point); without leaves, the shape itself."""
        leaves = self._device_leaves()
        if not leaves:
            return self
        cast = {
            k: v.astype(dtype) if jnp.issubdtype(v.dtype, jnp.floating) else v
            for k, v in leaves.items()
        }
        _, aux = self._tree_flatten()
        return type(self)._tree_unflatten(aux, [cast[k] for k in aux.keys])

    def _batch_size(self, n: int) -> int | None:
        """Points per ``lax.map`` chunk of the batched functions, or None for one ``vmap``."""
        return None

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
        dt = float_dtype(x)
        d = x.astype(dt) - jnp.asarray(self.position, dt)
        # multiply-sums, not a matmul: a 3x3 dot is a library call on XLA:CPU (and unfused)
        return jnp.sum(d[..., :, None] * jnp.asarray(self.rotation, dt), axis=-2)

    def sdf(self, x: ArrayLike) -> jax.Array:
        """Signed distance at one world point.

        Eager calls run a jitted function of the shape (a pytree argument) and the point,
        compiled once per shape (closed forms: per value; meshes: per instance) and dtype;
        under an outer ``jit`` / ``vmap`` / ``grad`` it is traced along (pass the shape as an
        argument of the outer ``jit``: a closed-over mesh's tables become constants of its
        program).

        Args:
            x: (3,) world point (float32 or float64; integers are promoted).

        Returns:
            () signed distance, same dtype as ``x``; negative inside, positive outside; NaN
            when ``x`` has a NaN coordinate.
        """
        return _sdf_one(self, _point(x))

    def _sdf_world(self, x: jax.Array) -> jax.Array:
        x = x.astype(float_dtype(x))
        return nan_at_nan(x, self._sdf_local(self.to_body(x)).astype(x.dtype))

    def sdf_batch(self, X: ArrayLike) -> jax.Array:
        """Signed distances (N,) at world points ``X`` (N, 3) (a jitted ``vmap`` of ``sdf``).

        Eager calls pad N to a power of two (at least 16) so that varying batch sizes reuse a few
        compiled programs.
        """
        return _bucketed(_sdf_many, self, _points(X))

    def normal(self, x: ArrayLike) -> jax.Array:
        """Unit outward normal (3,) at ``x`` (3,): the normalised ``jax.grad`` of ``sdf``.

        Where the gradient vanishes (e.g. the centre of a sphere) the zero vector is returned;
        at a point with a NaN coordinate every component is NaN.
        """
        return _normal_one(self, _point(x))

    def _normal_world(self, x: jax.Array) -> jax.Array:
        x = x.astype(float_dtype(x))
        g = jax.grad(self._sdf_world)(x)
        n = safe_norm(g)
        return nan_at_nan(x, g / jnp.where(n > 0, n, 1))

    def normal_batch(self, X: ArrayLike) -> jax.Array:
        """Unit outward normals (N, 3) at world points ``X`` (N, 3)."""
        return _bucketed(_normal_many, self, _points(X))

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
        local = np.asarray(self._sample_local(n, numpy_rng(key)), dtype=np.float64)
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
