"""``metrics.resolution_floor``: the error of meshing the true surface on a metric grid, checked
against analytic shapes (a sphere's own mesh is within the linear-interpolation error of the
sphere) and against the thin-wall case that motivated it (the bowl's 6 mm wall is not resolved
by the shape benchmark's 1.75 cm cells)."""

import jax
import numpy as np
import pytest

from jaxgpis import metrics, shapes
from jaxgpis.sim.kinematic import ExploreConfig

R = 0.2
BOUNDS = np.array([[-0.3] * 3, [0.3] * 3])


def _sphere_points(n, seed=0):
    """Exact samples of the sphere of radius R (numpy, independent of the library)."""
    v = np.random.default_rng(seed).normal(size=(n, 3))
    return R * v / np.linalg.norm(v, axis=1, keepdims=True)


@pytest.mark.parametrize("x64", [True, False], ids=["f64", "f32"])
def test_the_floor_of_a_sphere_is_its_interpolation_and_sampling_error(x64):
    sphere = shapes.Sphere(radius=R)
    truth = _sphere_points(20000)
    with jax.enable_x64(x64):
        f = metrics.resolution_floor(sphere, BOUNDS, 30, n_samples=20000, truth=truth)
    h = 0.6 / 30
    assert f.cell == pytest.approx(h)
    # marching cubes on the exact SDF: vertices on the sphere to O(h^2 / R), chords within
    # h^2 / (8 R) of it; the rest is sampling: 20000 random points on each surface are about
    # 5 mm apart, and their largest gaps are a few times that
    spacing = np.sqrt(4 * np.pi * R**2 / 20000)
    assert 0 < f.hausdorff < 3 * spacing + h**2 / R
    assert 0 < f.chamfer < spacing
    assert f.chamfer < f.hausdorff


def test_a_thin_wall_on_coarse_cells_has_a_high_floor_and_a_finer_grid_lowers_it():
    """The benchmark's bowl (6 mm wall) on its bounds (margin 0.2): at 40 cells per axis
    (1.75 cm cells) the true surface's own mesh is several % of the diagonal from the truth, so a
    5 % target cannot be met there; at 80 cells (8.75 mm) it can."""
    bowl = shapes.Bowl()
    bounds = bowl.bounds(margin=ExploreConfig().margin)
    diag = bowl.characteristic_size
    coarse = metrics.resolution_floor(bowl, bounds, 40, n_samples=4000)
    fine = metrics.resolution_floor(bowl, bounds, 80, n_samples=4000)
    assert coarse.hausdorff > 0.05 * diag
    assert fine.hausdorff < 0.03 * diag
    assert fine.chamfer < coarse.chamfer


def test_bad_arguments_are_named():
    sphere = shapes.Sphere(radius=R)
    with pytest.raises(ValueError, match="bounds"):
        metrics.resolution_floor(sphere, [[0, 0, 0], [0, 1, 1]], 10)
    with pytest.raises(Exception, match="resolution"):
        metrics.resolution_floor(sphere, BOUNDS, 0)
    far = np.array([[1.0] * 3, [2.0] * 3])  # the sphere does not cross this grid
    with pytest.raises(ValueError, match="does not cross"):
        metrics.resolution_floor(sphere, far, 10)
