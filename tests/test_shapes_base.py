"""Tests of the Shape base API on every shape (jaxgpis.shapes.base), and the shared test cases.

The posed instances in ``ALL`` are shared by tests/test_shapes_primitives.py,
tests/test_shapes_bowl.py and tests/test_shapes_mesh.py (imported from here), so that each shape
compiles only a few programs per session. References are independent float64 numpy code.
"""

import dataclasses
import pickle

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from jaxgpis.shapes import Bowl, Box, Cylinder, Ellipsoid, Mesh, Sphere, Torus, numpy_rng

ROT = Rotation.from_euler("xyz", [0.3, -0.7, 1.1]).as_matrix()


POS = np.array([0.4, -0.2, 0.75])


POSE = dict(position=POS, rotation=ROT)


def body(X, shape):
    """World points (N, 3) to the body frame, written out independently of Shape.to_body."""
    return (np.asarray(X) - shape.position) @ shape.rotation


def query_points(shape, n, seed=0, margin=0.1):
    lo, hi = shape.bounds(margin)
    return np.random.default_rng(seed).uniform(lo, hi, size=(n, 3))


# Most checks use batches of N <= 128 points, which sdf_batch pads to one compiled size, and the
# shared module-level instances below, so that each shape compiles only a few programs.
N = 100
ALL = {
    "box": Box(size=(0.5, 0.4, 0.25), **POSE),
    "sphere": Sphere(radius=0.15, **POSE),
    "cylinder": Cylinder(radius=0.1, height=0.3, **POSE),
    "ellipsoid": Ellipsoid(radii=(0.2, 0.15, 0.1), **POSE),
    "torus": Torus(major_radius=0.15, minor_radius=0.05, **POSE),
    "bowl": Bowl(**POSE),
    "bowl_sphere": Bowl(profile="sphere", **POSE),
    "mesh": Mesh.from_trimesh(trimesh.creation.box(extents=(0.3, 0.2, 0.1)), **POSE),
}
ICO_TM = trimesh.creation.icosphere(subdivisions=2, radius=0.1)
ICO = Mesh.from_trimesh(ICO_TM, **POSE)  # 320 faces: sdf_batch runs in several chunks
BOX0, SPH0, ELL0 = Box(size=(0.5, 0.5, 0.25)), Sphere(radius=0.15), Ellipsoid()  # unposed
_GRAD = {}


def padded(fn, X):
    """fn on X (n <= 128, 3) padded to 128 rows, so that all small batches share one compile."""
    X = np.asarray(X)
    return np.asarray(fn(np.concatenate([X, np.zeros((128 - len(X), 3), X.dtype)])))[: len(X)]


def grad_batch(shape, X):
    """jax.vmap(jax.grad(shape.sdf)) on X (n <= 128, 3)."""
    if shape not in _GRAD:
        _GRAD[shape] = jax.jit(jax.vmap(jax.grad(shape.sdf)))
    return padded(_GRAD[shape], X)


def assert_fractions(labels, areas, n):
    """Each label's share of n samples matches its share of area within 4.5 binomial sigmas."""
    p = np.asarray(areas) / np.sum(areas)
    counts = np.bincount(labels, minlength=len(p))
    assert np.all(np.abs(counts - n * p) <= 4.5 * np.sqrt(n * p * (1 - p)) + 1)


@pytest.mark.parametrize("name", ALL)
def test_sdf_is_distance_to_dense_surface_sample(name):
    """|sdf| never exceeds the distance to any surface point and is close to the nearest one."""
    shape = ALL[name]
    S = shape.sample_surface(50_000, 7)
    tree = cKDTree(S)
    spacing = np.sqrt(np.mean(tree.query(S[:2000], k=2)[0][:, 1] ** 2))
    X = query_points(shape, N, seed=4)
    d_sample = tree.query(X)[0]
    d = np.abs(np.asarray(shape.sdf_batch(X)))
    assert np.all(d <= d_sample + 1e-12)
    assert np.all(d_sample - d <= 3 * spacing)


# ---- sampling ------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ALL)
def test_samples_lie_on_surface_and_in_bounds(name):
    shape = ALL[name]
    S = shape.sample_surface(3000, jax.random.PRNGKey(0))
    assert S.shape == (3000, 3) and S.dtype == np.float64
    assert np.max(np.abs(np.asarray(shape.sdf_batch(S[:128])))) < 1e-6
    lo, hi = shape.bounds()
    assert np.all(S >= lo - 1e-12) and np.all(S <= hi + 1e-12)
    np.testing.assert_allclose(S.min(0), lo, atol=0.03 * shape.characteristic_size)
    np.testing.assert_allclose(S.max(0), hi, atol=0.03 * shape.characteristic_size)


def test_sampling_is_deterministic_given_key():
    shape = ALL["torus"]
    a = shape.sample_surface(100, jax.random.PRNGKey(3))
    np.testing.assert_array_equal(a, shape.sample_surface(100, jax.random.PRNGKey(3)))
    np.testing.assert_array_equal(a, shape.sample_surface(100, jax.random.key(3)))
    assert not np.allclose(a, shape.sample_surface(100, jax.random.PRNGKey(4)))
    assert shape.sample_surface(0, 0).shape == (0, 3)
    for other in ALL.values():  # tiny n leaves some mixture components empty
        for n in (1, 2, 5):
            assert other.sample_surface(n, n).shape == (n, 3)


def test_numpy_rng_from_seed_key_or_none():
    """numpy_rng: an int seed or a jax key (typed or raw) -> a deterministic numpy Generator."""
    draw = lambda key: numpy_rng(key).uniform(size=4)
    np.testing.assert_array_equal(draw(3), np.random.default_rng(3).uniform(size=4))
    np.testing.assert_array_equal(draw(None), draw(0))
    np.testing.assert_array_equal(draw(jax.random.key(3)), draw(jax.random.PRNGKey(3)))
    assert not np.allclose(draw(jax.random.PRNGKey(3)), draw(jax.random.PRNGKey(4)))


# ---- gradients and normals -----------------------------------------------------------------------
# (outward offset, inward offset) within the reach of each surface; 0 = skip (edges reach it)
OFFSETS = {
    "box": (0.02, 0.0),
    "sphere": (0.02, 0.05),
    "cylinder": (0.02, 0.0),
    "ellipsoid": (0.02, 0.01),
    "torus": (0.02, 0.02),
    "bowl": (0.005, 0.001),
    "bowl_sphere": (0.005, 0.001),
    "mesh": (0.02, 0.0),
}


@pytest.mark.parametrize("name", ALL)
def test_gradient_is_unit_normal_and_matches_finite_differences(name):
    shape = ALL[name]
    P = shape.sample_surface(N, 8)
    normals = grad_batch(shape, P)  # on the surface itself (normal_batch is tested below)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1, atol=1e-12)
    outward, inward = OFFSETS[name]
    for delta in [outward] + ([-inward] if inward else []):
        X = P + delta * normals  # sdf(p + delta n) = delta within the reach of the surface
        np.testing.assert_allclose(shape.sdf_batch(X), delta, atol=1e-12)
        G = grad_batch(shape, X)
        np.testing.assert_allclose(G, normals, atol=1e-9)
        h = 1e-6
        fd = [
            (shape.sdf_batch(X + h * e) - shape.sdf_batch(X - h * e)) / (2 * h) for e in np.eye(3)
        ]
        np.testing.assert_allclose(G, np.stack(fd, axis=1), atol=1e-7)


def test_normals_against_analytic():
    sph = ALL["sphere"]
    S = sph.sample_surface(N, 0)
    np.testing.assert_allclose(sph.normal_batch(S), (S - POS) / 0.15, atol=1e-12)
    mesh = ALL["mesh"]
    S = mesh.sample_surface(N, 1)
    q = body(S, mesh) / np.array([0.15, 0.1, 0.05])
    axis = np.argmax(np.abs(q), axis=1)
    n_body = np.eye(3)[axis] * np.sign(q[np.arange(N), axis])[:, None]
    np.testing.assert_allclose(mesh.normal_batch(S), n_body @ ROT.T, atol=1e-9)


SINGULAR = {
    "box0": (BOX0, [(0.25, 0.25, 0.0), (0.25, -0.25, 0.125), (0.0, 0.0, 0.0), (0.1, 0.0, 0.0)]),
    "sphere0": (SPH0, [(0.0, 0.0, 0.0)]),
    "ellipsoid0": (ELL0, [(0.0, 0.0, 0.0), (0.05, 0.02, 0.0), (0.0, 0.0, 0.1), (0.1, 0.0, 0.0)]),
    **{k: (ALL[k], [POS]) for k in ("cylinder", "torus", "ellipsoid", "bowl", "mesh")},
    # on the axis: the ellipse's centre and the bottom's centre of curvature (an end of the
    # medial axis, where the Newton step's second derivative vanishes); on the mid-surface
    "bowl_axis": (ALL["bowl"], [POS + z * ROT[:, 2] for z in (0.09, 0.003 + 0.147**2 / 0.087)]),
    "bowl_mid": (ALL["bowl"], [POS + 0.003 * ROT[:, 2], POS + ROT @ [0.147, 0.0, 0.09]]),
    "on_axis": (ALL["cylinder"], [POS + 0.5 * ROT[:, 2], POS + 0.15 * ROT[:, 2]]),
    "torus_axis": (ALL["torus"], [POS + 0.2 * ROT[:, 2], POS + 0.15 * ROT[:, 0]]),
    "bowl_centre": (ALL["bowl_sphere"], [POS + ALL["bowl_sphere"].sphere_radius * ROT[:, 2]]),
    "mesh_vertex": (ALL["mesh"], [ALL["mesh"].vertices[0] @ ROT.T + POS]),
}


@pytest.mark.parametrize("case", SINGULAR)
def test_no_nan_gradient_at_singular_points(case):
    shape, points = SINGULAR[case]
    X = np.asarray(points, dtype=np.float64)
    assert np.all(np.isfinite(grad_batch(shape, X)))  # so normal = grad / |grad| (or 0) is too
    assert np.all(np.isfinite(padded(shape.sdf_batch, X)))


# ---- dtypes, jit, bounds -------------------------------------------------------------------------
@pytest.mark.parametrize("name", ALL)
def test_dtype_is_preserved(name, dtype, tol):
    shape = ALL[name]
    X = query_points(shape, N, seed=9)
    ref = np.asarray(shape.sdf_batch(X))
    got = shape.sdf_batch(X.astype(dtype))
    assert got.dtype == dtype
    np.testing.assert_allclose(np.asarray(got, np.float64), ref, rtol=tol[0], atol=tol[1])
    if name == "sphere":
        assert shape.normal_batch(X.astype(dtype)).dtype == dtype
    if name == "ellipsoid":
        assert shape.sdf(jnp.asarray(X[0], dtype)).dtype == dtype


def test_jit_and_vmap_agree_with_eager():
    shape = ALL["torus"]
    X = query_points(shape, 5)
    eager = np.array([float(shape.sdf(x)) for x in X])
    np.testing.assert_allclose(jax.jit(shape.sdf)(X[0]), eager[0], atol=1e-15)
    np.testing.assert_allclose(jax.vmap(shape.sdf)(X), eager, atol=1e-15)
    np.testing.assert_allclose(shape.sdf_batch(X), eager, atol=1e-15)


def test_bounds_and_size():
    np.testing.assert_allclose(BOX0.bounds(), [[-0.25, -0.25, -0.125], [0.25, 0.25, 0.125]])
    np.testing.assert_allclose(BOX0.bounds(0.1), [[-0.35, -0.35, -0.225], [0.35, 0.35, 0.225]])
    np.testing.assert_allclose(BOX0.size, [0.5, 0.5, 0.25])  # Box.size is the extents
    assert BOX0.characteristic_size == pytest.approx(0.75)
    assert Sphere(radius=0.1, **POSE).size == pytest.approx(0.2 * np.sqrt(3))
    corners = np.array(np.meshgrid(*[[-1, 1]] * 3)).reshape(3, -1).T * [0.25, 0.2, 0.125]
    world = corners @ ROT.T + POS
    np.testing.assert_allclose(ALL["box"].bounds(), [world.min(0), world.max(0)], atol=1e-14)


def test_pickle_round_trip_after_compiling():
    bowl = ALL["bowl"]
    X = query_points(bowl, N, seed=17)
    before = np.asarray(bowl.sdf_batch(X))
    back = pickle.loads(pickle.dumps(bowl))
    np.testing.assert_array_equal(back.rotation, bowl.rotation)
    np.testing.assert_allclose(back.sdf_batch(X), before, atol=1e-15)
    with pytest.raises(dataclasses.FrozenInstanceError):
        back.position = np.zeros(3)
    mesh = pickle.loads(pickle.dumps(ALL["mesh"]))  # private precomputed arrays travel too
    for k, v in ALL["mesh"]._geom.items():
        np.testing.assert_array_equal(mesh._geom[k], v)


def test_batch_and_point_methods_reject_bad_shapes():
    with pytest.raises(ValueError, match="shape"):
        SPH0.sdf(jnp.zeros((2, 3)))
    with pytest.raises(ValueError, match="shape"):
        SPH0.normal(jnp.zeros(2))
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        SPH0.sdf_batch(jnp.zeros((4, 2)))


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: Sphere(position=(0.0, 1.0)), "position"),
        (lambda: Sphere(rotation=np.diag([1.0, 1.0, -1.0])), "det"),
        (lambda: Sphere(rotation=2 * np.eye(3)), "orthonormal"),
        (lambda: Sphere(rotation=np.eye(2)), r"\(3, 3\)"),
    ],
)
def test_invalid_pose_raises(make, match):
    with pytest.raises(ValueError, match=match):
        make()
