"""Ground-truth objects as signed distance functions (SDFs), with surface samplers.

Every shape is a frozen dataclass placed in the world by ``position`` (3,) and ``rotation`` (3, 3),
a rotation matrix *world_from_body*; a world point ``x`` maps to the body frame as
``R.T @ (x - position)``. Conventions shared by all shapes:

* ``sdf(x)`` takes one point (3,) and returns a scalar of the same floating dtype; it is pure
  ``jax.numpy`` (works under ``jit``, ``vmap`` and ``grad``), negative inside the material, zero on
  the surface and positive outside. Norms are "safe" (zero gradient instead of NaN where a norm
  vanishes), so ``jax.grad(sdf)`` is finite everywhere. A point with a NaN coordinate gets a NaN
  distance and a NaN normal (never a plausible number).
* Constructors refuse non-finite, non-positive or wrongly shaped dimensions with a
  ``ValueError`` naming the argument; ``Mesh`` also refuses open, non-manifold, inconsistently
  oriented, degenerate or zero-volume meshes (``Mesh.repaired`` / ``repair_mesh`` fix the
  common defects with trimesh).
* ``sdf`` is the exact Euclidean signed distance for ``Box``, ``Sphere``, ``Cylinder``, ``Torus``,
  ``Bowl`` (its elliptic profile's closest point by a polyline search and Newton steps),
  ``Ellipsoid`` (closest point by bisection on the Lagrange multiplier, exact to rounding) and
  ``Mesh`` (exact point-triangle distances, sign from the generalised winding number; on large
  meshes exact within ``band`` of the surface and grid-interpolated farther away).
* every shape is a pytree: a mesh's tables are its leaves (device arrays), everything else is
  static (closed forms equal by value, meshes by identity of the instance), so jitted
  functions take shapes as arguments without compiling the tables into their programs
  (``jaxgpis.sim`` does).
* ``sample_surface(n, key)`` runs on the host (numpy) and returns world points (n, 3), float64,
  uniformly distributed by area and deterministic given the key.
* ``bounds(margin)`` is the exact world axis-aligned bounding box (2, 3); ``characteristic_size``
  is the diagonal of the body-frame axis-aligned bounding box (independent of the pose).

``Box.size`` is the box's full extents (3,) (a constructor argument); every other shape exposes
``size`` as an alias of ``characteristic_size``.

The package: ``base`` (the ``Shape`` base class, host-side sampling helpers, ``numpy_rng``),
``primitives`` (Box, Sphere, Cylinder, Ellipsoid, Torus), ``bowl`` (Bowl), ``mesh`` (Mesh: exact
brute force for small meshes, a distance grid with exact refinement near the surface for large
ones), ``mesh_grid`` (that grid: octrees of candidate faces, its build and disk cache),
``triangles`` (point-triangle kernels) and ``ycb`` (``ycb(name)``: YCB objects as meshes, the
optional ``[ycb]`` extra).
"""

from jaxgpis.shapes.base import Shape, numpy_rng
from jaxgpis.shapes.bowl import Bowl
from jaxgpis.shapes.mesh import Mesh
from jaxgpis.shapes.primitives import Box, Cylinder, Ellipsoid, Sphere, Torus
from jaxgpis.shapes.ycb import YCB_BENCHMARK, ycb

__all__ = [
    "Shape",
    "Box",
    "Sphere",
    "Cylinder",
    "Ellipsoid",
    "Torus",
    "Bowl",
    "Mesh",
    "numpy_rng",
    "ycb",
    "YCB_BENCHMARK",
]
