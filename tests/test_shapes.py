"""Tests for jaxgpis.shapes against independent float64 numpy references written here."""

import dataclasses
import pickle

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh
from scipy.optimize import brentq
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from jaxgpis.shapes import Bowl, Box, Cylinder, Ellipsoid, Mesh, Sphere, Torus

ROT = Rotation.from_euler("xyz", [0.3, -0.7, 1.1]).as_matrix()
POS = np.array([0.4, -0.2, 0.75])
POSE = dict(position=POS, rotation=ROT)


def body(X, shape):
    """World points (N, 3) to the body frame, written out independently of Shape.to_body."""
    return (np.asarray(X) - shape.position) @ shape.rotation


def query_points(shape, n, seed=0, margin=0.1):
    lo, hi = shape.bounds(margin)
    return np.random.default_rng(seed).uniform(lo, hi, size=(n, 3))


# ---- closed-form references (body frame, float64 numpy) -----------------------------------------
def ref_box(q, size):
    h = np.asarray(size) / 2
    outside = np.linalg.norm(q - np.clip(q, -h, h), axis=1)
    return np.where(outside > 0, outside, -np.min(h - np.abs(q), axis=1))


def ref_sphere(q, r):
    return np.linalg.norm(q, axis=1) - r


def ref_cylinder(q, r, height):
    rho, z, h = np.hypot(q[:, 0], q[:, 1]), q[:, 2], height / 2
    outside = np.hypot(rho - np.minimum(rho, r), z - np.clip(z, -h, h))
    return np.where(outside > 0, outside, -np.minimum(r - rho, h - np.abs(z)))


def ref_torus(q, R, r):
    return np.hypot(np.hypot(q[:, 0], q[:, 1]) - R, q[:, 2]) - r


def ref_ellipsoid(q, radii):
    """Eberly's Lagrange root by Brent's method (points with all coordinates nonzero)."""
    e = np.asarray(radii)
    out = []
    for y in np.abs(q):
        F = lambda t, y=y: np.sum((e * y / (t + e**2)) ** 2) - 1
        t = brentq(F, -(e.min() ** 2) + 1e-13, np.linalg.norm(e * y), xtol=1e-17, maxiter=500)
        d = np.linalg.norm(y - e**2 * y / (t + e**2))
        out.append(d if np.sum((y / e) ** 2) > 1 else -d)
    return np.array(out)


def bowl_mid_arc(diameter, height, thickness, profile, n=400001):
    """(n, 2) dense (rho, z) samples of a bowl's mid-surface meridian, bottom pole to rim."""
    a, h, tau = diameter / 2, height, thickness / 2
    if profile == "sphere":  # concentric with the outer sphere through (0, 0) and (a, h)
        R = (a * a + h * h) / (2 * h)
        alpha = np.linspace(0, np.arctan2(a, R - h), n)  # polar angle from the bottom
        return np.stack([(R - tau) * np.sin(alpha), R - (R - tau) * np.cos(alpha)], axis=1)
    t = np.linspace(-np.pi / 2, 0, n)  # lower half of the ellipse centred at (0, h)
    return np.stack([(a - tau) * np.cos(t), h + (h - tau) * np.sin(t)], axis=1)


def ref_bowl(q, profile, diameter=0.30, height=0.09, thickness=0.006):
    """Distance to a densely sampled mid-surface meridian arc, minus half the thickness."""
    arc = bowl_mid_arc(diameter, height, thickness, profile)
    meridian = np.stack([np.hypot(q[:, 0], q[:, 1]), q[:, 2]], axis=1)
    return cKDTree(arc).query(meridian)[0] - thickness / 2


# Most checks use batches of N <= 128 points, which sdf_batch pads to one compiled size, and the
# shared module-level instances below, so that each shape compiles only a few programs.
N = 100
SHAPES = {
    "box": (Box(size=(0.5, 0.4, 0.25), **POSE), lambda q: ref_box(q, (0.5, 0.4, 0.25))),
    "sphere": (Sphere(radius=0.15, **POSE), lambda q: ref_sphere(q, 0.15)),
    "cylinder": (Cylinder(radius=0.1, height=0.3, **POSE), lambda q: ref_cylinder(q, 0.1, 0.3)),
    "ellipsoid": (
        Ellipsoid(radii=(0.2, 0.15, 0.1), **POSE),
        lambda q: ref_ellipsoid(q, (0.2, 0.15, 0.1)),
    ),
    "torus": (
        Torus(major_radius=0.15, minor_radius=0.05, **POSE),
        lambda q: ref_torus(q, 0.15, 0.05),
    ),
    "bowl": (Bowl(**POSE), lambda q: ref_bowl(q, "ellipse")),
    "bowl_sphere": (Bowl(profile="sphere", **POSE), lambda q: ref_bowl(q, "sphere")),
}
ALL = {
    **{k: v[0] for k, v in SHAPES.items()},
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


@pytest.mark.parametrize("name", SHAPES)
def test_sdf_matches_closed_form_posed(name):
    shape, ref = SHAPES[name]
    X = np.concatenate([query_points(shape, 88, seed=1), shape.sample_surface(40, 2)])
    got = np.asarray(shape.sdf_batch(X))
    np.testing.assert_allclose(got, ref(body(X, shape)), atol=1e-6 if "bowl" in name else 1e-12)
    assert np.sum(got < 0) > 5 and np.sum(got > 0) > 5


def test_rotated_box_is_axis_aligned_box_at_back_transformed_point():
    posed, plain = SHAPES["box"][0], Box(size=(0.5, 0.4, 0.25))
    X = query_points(posed, N, seed=3)
    np.testing.assert_allclose(posed.sdf_batch(X), plain.sdf_batch(body(X, posed)), atol=1e-14)
    assert float(posed.sdf(POS)) == pytest.approx(-0.125)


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


@pytest.mark.parametrize("profile", ["ellipse", "sphere"])
def test_bowl_geometry(profile):
    bowl = Bowl(0.30, 0.09, 0.006, profile=profile, position=(1.0, 2.0, 0.5))
    X = np.array(
        [
            [1.0, 2.0, 0.5],  # lowest outer point
            [1.15, 2.0, 0.59],  # outer rim point
            [1.0, 2.0, 0.503],  # middle of the bottom wall
            [1.0, 2.0, 0.55],  # in the cavity (free space)
            [1.0, 2.0, 0.45],  # below
        ]
    )
    d = np.asarray(bowl.sdf_batch(X))
    np.testing.assert_allclose(d[:3], [0, 0, -0.003], atol=1e-12)
    assert d[3] > 0.04 and d[4] == pytest.approx(0.05)
    lo, hi = bowl.bounds()
    np.testing.assert_allclose(lo[2], 0.5, atol=1e-12)
    assert 0.59 <= hi[2] <= 0.59 + 0.006  # the rounded lip rises less than thickness
    np.testing.assert_allclose(hi[:2] - [1.0, 2.0], 0.15, atol=1e-3)
    rim_normal = np.asarray(bowl.normal(X[1]))
    if profile == "sphere":
        assert bowl.sphere_radius == pytest.approx((0.15**2 + 0.09**2) / 0.18)
        np.testing.assert_allclose(bowl.sphere_center, [0, 0, bowl.sphere_radius])
        # the cap's outer wall leans at the rim: normal along the ray from the sphere centre
        R = bowl.sphere_radius
        np.testing.assert_allclose(rim_normal, np.array([0.15, 0, 0.09 - R]) / R, atol=1e-12)
        with pytest.raises(AttributeError, match="ellipse"):
            _ = bowl.mid_semi_axes
    else:
        np.testing.assert_allclose(bowl.mid_semi_axes, (0.147, 0.087), atol=1e-15)
        # half-ellipsoid: exact bounds, lip top at height + thickness / 2, vertical rim walls
        np.testing.assert_allclose(
            bowl.bounds(), [[0.85, 1.85, 0.5], [1.15, 2.15, 0.593]], atol=1e-12
        )
        np.testing.assert_allclose(rim_normal, [1, 0, 0], atol=1e-12)
        inner_rim = np.asarray(bowl.normal(X[1] - [0.006, 0, 0]))
        np.testing.assert_allclose(inner_rim, [-1, 0, 0], atol=1e-12)
        lip_top = jnp.array([1.147, 2.0, 0.593])
        assert abs(float(bowl.sdf(lip_top))) < 1e-12
        np.testing.assert_allclose(bowl.normal(lip_top), [0, 0, 1], atol=1e-12)
        with pytest.raises(AttributeError, match="sphere"):
            _ = bowl.sphere_radius


@pytest.mark.parametrize("profile", ["ellipse", "sphere"])
def test_bowl_meridian_is_the_mid_surface(profile):
    """bowl.meridian: the mid-surface (sdf = -t/2), its outward normals and curvature."""
    bowl = Bowl(profile=profile)
    u = np.linspace(0, 1, 33)
    pts, nrm, kappa = bowl.meridian(u)
    tau = bowl.thickness / 2
    q = np.c_[pts[:, 0], np.zeros(33), pts[:, 1]]  # in the meridian plane y = 0
    n3 = np.c_[nrm[:, 0], np.zeros(33), nrm[:, 1]]
    np.testing.assert_allclose(bowl.sdf_batch(q), -tau, atol=1e-12)
    np.testing.assert_allclose(bowl.sdf_batch(q + tau * n3), 0, atol=1e-12)
    np.testing.assert_allclose(bowl.normal_batch(q + tau * n3), n3, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1, atol=1e-12)
    arc = bowl_mid_arc(0.30, 0.09, 0.006, profile, 20001)  # same parameter: uniform in u
    np.testing.assert_allclose(pts, arc[::625], atol=1e-12)
    # curvature against the dense arc's turning angle per arc length
    seg = np.diff(arc, axis=0)
    length = np.linalg.norm(seg, axis=1)
    turn = np.diff(np.unwrap(np.arctan2(seg[:, 1], seg[:, 0])))
    k_ref = turn / (0.5 * (length[1:] + length[:-1]))
    np.testing.assert_allclose(kappa[1:-1], k_ref[624::625][:31], rtol=1e-6)


def test_ellipsoid_medial_plane_and_centre():
    """Inside points on the plane of the two long axes: the closest point leaves the plane."""
    rng = np.random.default_rng(5)
    Q = np.c_[rng.uniform(-0.05, 0.05, (N, 2)), np.zeros(N)]
    S = ELL0.sample_surface(200_000, 1)
    ref = -cKDTree(S).query(Q)[0]
    np.testing.assert_allclose(ELL0.sdf_batch(Q), ref, atol=1e-5)  # exactly on the plane
    posed = ALL["ellipsoid"]
    np.testing.assert_allclose(posed.sdf_batch(Q @ ROT.T + POS), ref, atol=1e-5)  # off by rounding
    assert padded(ELL0.sdf_batch, np.zeros((1, 3)))[0] == pytest.approx(-0.1, abs=1e-14)
    spheroid = Ellipsoid(radii=(0.1, 0.1, 0.1))
    X = query_points(spheroid, N)
    np.testing.assert_allclose(spheroid.sdf_batch(X), ref_sphere(X, 0.1), atol=1e-14)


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
    shape = SHAPES["torus"][0]
    a = shape.sample_surface(100, jax.random.PRNGKey(3))
    np.testing.assert_array_equal(a, shape.sample_surface(100, jax.random.PRNGKey(3)))
    np.testing.assert_array_equal(a, shape.sample_surface(100, jax.random.key(3)))
    assert not np.allclose(a, shape.sample_surface(100, jax.random.PRNGKey(4)))
    assert shape.sample_surface(0, 0).shape == (0, 3)
    for other in ALL.values():  # tiny n leaves some mixture components empty
        for n in (1, 2, 5):
            assert other.sample_surface(n, n).shape == (n, 3)


def assert_fractions(labels, areas, n):
    """Each label's share of n samples matches its share of area within 4.5 binomial sigmas."""
    p = np.asarray(areas) / np.sum(areas)
    counts = np.bincount(labels, minlength=len(p))
    assert np.all(np.abs(counts - n * p) <= 4.5 * np.sqrt(n * p * (1 - p)) + 1)


@pytest.mark.parametrize("which", ["box", "mesh"])
def test_box_faces_sampled_in_proportion_to_area(which):
    size = np.array([0.5, 0.4, 0.25]) if which == "box" else np.array([0.3, 0.2, 0.1])
    shape = ALL[which]
    n = 20000
    q = body(shape.sample_surface(n, 11), shape) / (size / 2)
    axis = np.argmax(np.abs(q), axis=1)
    face = axis + 3 * (q[np.arange(n), axis] < 0)
    areas = [size[1] * size[2], size[0] * size[2], size[0] * size[1]] * 2
    assert_fractions(face, areas, n)


def test_curved_shapes_sampled_in_proportion_to_area():
    n = 20000
    S = Sphere(radius=0.2).sample_surface(n, 1)
    np.testing.assert_allclose(S.mean(0), 0, atol=4.5 * 0.2 / np.sqrt(3 * n))
    np.testing.assert_allclose((S**2).mean(0), 0.04 / 3, rtol=0.05)
    z = Cylinder(radius=0.1, height=0.3).sample_surface(n, 2)[:, 2]
    labels = np.where(np.abs(z) < 0.15 - 1e-12, 0, 1)
    assert_fractions(labels, [2 * np.pi * 0.1 * 0.3, 2 * np.pi * 0.01], n)
    R, r = 0.15, 0.05
    xy = Torus(major_radius=R, minor_radius=r).sample_surface(n, 3)[:, :2]
    outer = np.hypot(xy[:, 0], xy[:, 1]) > R  # cos(phi) > 0
    assert_fractions(outer.astype(int), [np.pi * R - 2 * r, np.pi * R + 2 * r], n)


def test_ellipsoid_sampled_in_proportion_to_area():
    a, b, c = 0.2, 0.15, 0.1
    th, ph = np.meshgrid(np.linspace(0, np.pi, 601), np.linspace(0, 2 * np.pi, 1201))
    dth = np.stack([a * np.cos(th) * np.cos(ph), b * np.cos(th) * np.sin(ph), -c * np.sin(th)])
    dph = np.stack([-a * np.sin(th) * np.sin(ph), b * np.sin(th) * np.cos(ph), 0 * th])
    dA = np.linalg.norm(np.cross(dth, dph, axis=0), axis=0)
    cap = np.abs(a * np.sin(th) * np.cos(ph)) > 0.12  # the two ends along the long axis
    n = 20000
    x = Ellipsoid(radii=(a, b, c)).sample_surface(n, 4)[:, 0]
    assert_fractions((np.abs(x) > 0.12).astype(int), [dA[~cap].sum(), dA[cap].sum()], n)


def test_bowl_sampled_in_proportion_to_area():
    bowl = Bowl(profile="sphere")
    n = 20000
    dist = np.linalg.norm(bowl.sample_surface(n, 5) - bowl.sphere_center, axis=1)
    R, t = bowl.sphere_radius, bowl.thickness
    label = np.where(dist > R - 1e-9, 0, np.where(dist < R - t + 1e-9, 1, 2))
    cap = 1 - (R - bowl.height) / R  # zone area = 2 pi R^2 (1 + cos(rim polar angle))
    r_mid, tau = R - t / 2, t / 2
    w, hc = 0.15 * r_mid / R, (bowl.height - R) * r_mid / R
    rim = 2 * np.pi * tau * (np.pi * w - 2 * tau * hc / r_mid)
    assert_fractions(label, [2 * np.pi * R**2 * cap, 2 * np.pi * (R - t) ** 2 * cap, rim], n)


def test_ellipse_bowl_sampled_in_proportion_to_area():
    """Outer wall, inner wall, lip and height bands against frustum sums of dense curves."""
    bowl = Bowl()
    tau, h = bowl.thickness / 2, bowl.height
    arc = bowl_mid_arc(0.30, 0.09, 0.006, "ellipse", 40001)  # nodes 4.8e-6 m apart
    A, C = 0.15 - tau, h - tau
    g = np.stack([arc[:, 0] / A**2, (arc[:, 1] - h) / C**2], axis=1)  # implicit-form gradient
    g /= np.linalg.norm(g, axis=1, keepdims=True)
    psi = np.linspace(0, np.pi, 4001)
    curves = [
        arc + tau * g,  # outer wall
        arc - tau * g,  # inner wall
        np.stack([A + tau * np.cos(psi), h + tau * np.sin(psi)], axis=1),  # lip
    ]

    def frusta(c):  # areas (k - 1,) of the surface of revolution of a (rho, z) polyline, mid z
        seg = np.linalg.norm(np.diff(c, axis=0), axis=1)
        return np.pi * (c[1:, 0] + c[:-1, 0]) * seg, 0.5 * (c[1:, 1] + c[:-1, 1])

    n = 20000
    S = bowl.sample_surface(n, 5)
    rz = np.stack([np.hypot(S[:, 0], S[:, 1]), S[:, 2]], axis=1)
    gaps = np.array([cKDTree(c).query(rz)[0] for c in curves])
    assert np.all(gaps.min(axis=0) < 3e-6)  # on one of the three curves
    label = np.argmin(gaps, axis=0)
    assert_fractions(label, [frusta(c)[0].sum() for c in curves], n)
    # height bands of the two walls together: the density along the meridian
    edges = np.array([0.02, 0.04, 0.06, 0.08])
    band_area = np.zeros(len(edges) + 1)
    for c in curves[:2]:
        da, zm = frusta(c)
        band_area += np.bincount(np.digitize(zm, edges), da, minlength=len(band_area))
    walls = label < 2
    assert_fractions(np.digitize(rz[walls, 1], edges), band_area, int(walls.sum()))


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


def test_box_edge_normal_bisects_faces():
    n = padded(BOX0.normal_batch, np.array([[0.25, 0.25, 0.0], [0.3, 0.0, 0.0]]))
    np.testing.assert_allclose(n, [[np.sqrt(0.5), np.sqrt(0.5), 0], [1, 0, 0]], atol=1e-12)
    assert float(SPH0.sdf(jnp.zeros(3))) == -0.15
    np.testing.assert_array_equal(SPH0.normal(jnp.zeros(3)), 0)  # vanishing gradient: zero normal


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
        (lambda: Box(size=(0.5, -0.1, 0.2)), "positive"),
        (lambda: Box(size=(0.5, 0.1)), "shape"),
        (lambda: Sphere(radius=0.0), "positive"),
        (lambda: Sphere(radius=np.nan), "positive"),
        (lambda: Cylinder(height=-1.0), "positive"),
        (lambda: Ellipsoid(radii=(1.0, 0.0, 1.0)), "positive"),
        (lambda: Torus(major_radius=0.1, minor_radius=0.2), "smaller"),
        (lambda: Bowl(thickness=0.09), "thickness"),
        (lambda: Bowl(diameter=0.01, height=0.2, thickness=0.15), "thickness"),
        (lambda: Bowl(diameter=0.01, height=0.2, thickness=0.15, profile="sphere"), "thickness"),
        (lambda: Bowl(diameter=0.30, height=0.01, thickness=0.008), "curvature"),
        (lambda: Bowl(profile="cone"), "profile"),
        (lambda: Sphere(position=(0.0, 1.0)), "position"),
        (lambda: Sphere(rotation=np.diag([1.0, 1.0, -1.0])), "det"),
        (lambda: Sphere(rotation=2 * np.eye(3)), "orthonormal"),
        (lambda: Sphere(rotation=np.eye(2)), r"\(3, 3\)"),
    ],
)
def test_invalid_parameters_raise(make, match):
    with pytest.raises(ValueError, match=match):
        make()


# ---- meshes --------------------------------------------------------------------------------------
def test_box_mesh_equals_analytic_box():
    mesh, box = ALL["mesh"], Box(size=(0.3, 0.2, 0.1), **POSE)
    X = query_points(box, N, seed=12)
    np.testing.assert_allclose(mesh.sdf_batch(X), box.sdf_batch(X), atol=1e-12)
    assert mesh.is_convex
    np.testing.assert_allclose(mesh.bounds(), box.bounds(), atol=1e-14)


def test_icosphere_mesh_close_to_sphere():
    sph = Sphere(radius=0.1, position=POS)
    sagitta = 0.1 - np.min(np.linalg.norm(ICO_TM.triangles_center, axis=1))
    X = query_points(sph, N, seed=13)
    d_mesh, d_sph = np.asarray(ICO.sdf_batch(X)), np.asarray(sph.sdf_batch(X))
    assert np.all(d_mesh >= d_sph - 1e-12) and np.all(d_mesh <= d_sph + sagitta + 1e-12)
    assert ICO.is_convex and ICO.area == pytest.approx(ICO_TM.area)


def test_torus_mesh_sign_from_winding_number():
    tm = trimesh.creation.torus(major_radius=0.15, minor_radius=0.05, minor_sections=16)
    mesh, tor = Mesh.from_trimesh(tm, **POSE), ALL["torus"]
    X = np.concatenate([query_points(tor, N - 1, seed=14), POS[None]])
    np.testing.assert_allclose(mesh.sdf_batch(X), tor.sdf_batch(X), atol=3e-3)
    assert float(mesh.sdf_batch(X)[-1]) > 0.09  # the hole is free space
    assert not mesh.is_convex


@pytest.mark.parametrize("ext", ["obj", "stl", "ply"])
def test_from_file_round_trip(tmp_path, ext):
    path = tmp_path / f"ball.{ext}"
    ICO_TM.export(path)
    loaded = Mesh.from_file(path, **POSE)
    assert loaded.faces.shape == ICO.faces.shape
    np.testing.assert_allclose(loaded.rotation, ROT)
    gap, index = cKDTree(ICO.vertices).query(loaded.vertices)  # same vertices (STL is float32)
    assert np.max(gap) < 1e-6 and len(np.unique(index)) == len(ICO.vertices)

    def cycles(F):  # each face as its rotation starting at the smallest index (keeps orientation)
        k = np.argmin(F, axis=1)[:, None]
        return {tuple(r) for r in np.take_along_axis(F, (k + np.arange(3)) % 3, axis=1)}

    assert cycles(index[loaded.faces]) == cycles(ICO.faces)  # same, equally oriented triangles
    assert loaded.area == pytest.approx(ICO.area, rel=1e-6)
    with pytest.raises(ValueError, match="no such"):
        Mesh.from_file(tmp_path / "missing.obj")


def test_mesh_validation_and_orientation():
    tm = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    V, F = np.asarray(tm.vertices), np.asarray(tm.faces)
    with pytest.raises(ValueError, match="open"):
        Mesh(V, F[1:])
    bad = F.copy()
    bad[0] = bad[0, ::-1]
    with pytest.raises(ValueError, match="oriented"):
        Mesh(V, bad)
    with pytest.raises(ValueError, match="indices"):
        Mesh(V, F + 100)
    with pytest.raises(ValueError, match="integer"):
        Mesh(V, F + 0.5)
    with pytest.raises(ValueError, match="shape"):
        Mesh(V[:, :2], F)
    with pytest.raises(ValueError, match="degenerate"):
        Mesh(np.r_[V, V[:1]], np.r_[F[:-1], [[F[-1, 0], F[-1, 1], F[-1, 1]]]])
    inverted = Mesh(V, F[:, ::-1])  # inward-facing faces are flipped back outwards
    np.testing.assert_array_equal(inverted.faces, F)
    assert "n_faces=12" in repr(inverted)


def test_mesh_batch_chunking():
    X = query_points(ICO, 300, seed=16)  # 320 faces: 512 padded rows in chunks of 128
    np.testing.assert_allclose(ICO.sdf_batch(X)[:N], ICO.sdf_batch(X[:N]), atol=1e-15)
    assert ICO.sdf_batch(np.zeros((0, 3))).shape == (0,)
