"""Normal finding in steps in the physics loops (jaxgpis.sim.physics.normal_steps): the paper's
two-step experiment (sec. VII-B.2: n_d1, then n_d2 once a(x) has converged) and the shortest path
on the true surface it is compared with.

Fast variant (default suite): the probe on the session's 0.2 m box (tests/conftest.py) in the C
MuJoCo loop, n_d1 = +x (the face it first touches) then n_d2 = +y (the next face round the
edge). The arm on the upright bowl with the paper's normals is the slow test in
tests/test_arm.py.
"""

import dataclasses

import jax
import numpy as np
import pytest

from jaxgpis.shapes import Box, Sphere
from jaxgpis.sim.physics.normal_steps import converged, find_normals, surface_geodesic


def test_surface_geodesic_against_closed_forms():
    s = Sphere(radius=0.15)
    a, b = np.array([0.15, 0.0, 0.0]), np.array([0.0, 0.15, 0.0])  # a quarter great circle
    g = surface_geodesic(s, a, b, n_samples=20000)
    np.testing.assert_allclose(g, 0.15 * np.pi / 2, rtol=0.01)  # measured +0.02 %
    # on a box: from the middle of the +x face to the middle of the +y face, over the edge
    box = Box(size=(0.2, 0.2, 0.2))
    g = surface_geodesic(box, (0.1, 0.0, 0.0), (0.0, 0.1, 0.0), n_samples=20000)
    np.testing.assert_allclose(g, 0.2, rtol=0.05)  # measured +3 % (the edge)
    # no samples left above z_min: the straight chord through the sphere is not a surface path
    assert surface_geodesic(s, a, b, n_samples=5000, z_min=0.2) == np.inf


def test_a_step_ends_at_the_threshold_or_when_it_has_converged():
    t = np.arange(0.0, 10.0, 0.4)
    kw = dict(threshold=0.95, plateau_window=4.0, plateau_tol=0.005, plateau_min=0.9)
    rising = np.minimum(0.5 + 0.05 * t, 0.96)  # reaches 0.96 at t = 9.2
    assert converged(t[:5], rising[:5], **kw) == ""
    assert converged(t, rising, **kw) == "threshold"
    # the bowl's second step (measured): a climbs to 0.93, then stays (or sags) for 4 s
    plateau = np.minimum(0.6 + 0.1 * t, 0.93)
    k = int(np.argmax(plateau >= 0.93))  # first at the cap
    assert converged(t[: k + 5], plateau[: k + 5], **kw) == ""  # not 4 s at the cap yet
    assert converged(t[: k + 12], plateau[: k + 12], **kw) == "plateau"
    assert converged(t, np.maximum(plateau - 0.01 * np.maximum(t - t[k], 0), 0), **kw)
    # a low plateau (stuck far from the desired normal) is not convergence
    assert converged(t, np.full_like(t, 0.5), **kw) == ""
    # a slow but steady climb is not a plateau
    slow = 0.9 + 0.004 * t
    assert converged(t, slow, **kw) == ""
    # the threshold only
    assert converged(t, plateau, **{**kw, "plateau_window": np.inf}) == ""
    assert converged([], [], **kw) == ""


def test_bad_arguments(scene, cfg):
    with pytest.raises(ValueError, match="acquisition"):
        find_normals(scene, cfg, jax.random.key(0))
    c = dataclasses.replace(cfg, acquisition="normal")
    with pytest.raises(ValueError, match="normals"):
        find_normals(scene, c, jax.random.key(0), normals=[(0.0, 0.0, 0.0)])
    with pytest.raises(ValueError, match="loop"):
        find_normals(scene, c, jax.random.key(0), loop="gpu")


def test_two_steps_on_the_box_in_the_c_loop(scene, cfg):
    c = dataclasses.replace(cfg, acquisition="normal", duration=5.0)
    out = find_normals(
        scene, c, jax.random.key(0), normals=((1.0, 0.0, 0.0), (0.0, 1.0, 0.0)), loop="c"
    )
    s1, s2 = out.steps
    assert s1.found and s2.found, out.steps
    assert s1.a > 0.95 and s2.a > 0.95
    assert s1.t < s2.t < 5.0 and len(out.result.t) < 25  # stopped once both were found
    h = out.history  # a(x) at every check (the paper's Fig. 5a)
    assert np.all(np.diff(h["step"]) >= 0) and h["step"][-1] == 1
    np.testing.assert_allclose(h["a"][-1], s2.a)
    np.testing.assert_allclose(h["t"][-1], s2.t)
    # the model was right: the true normal there is the desired one (within ~25 degrees)
    assert s1.true_cos > 0.9 and s2.true_cos > 0.9
    # step 2 slid from the +x face to its +y edge: travel against the shortest path on the true
    # surface between the same points. Measured 0.224 m against 0.100 m (2.2x): greedy ascent of
    # a(x) under a GPIS with 3 cm of data is no straight line on a 20 cm box (the upright bowl,
    # the paper's case, is within 1.5x: tests/test_arm.py, benchmarks/arm_bowl.py)
    g = surface_geodesic(scene.shape, s2.start, s2.point)
    assert 0.05 < g and s2.travel <= 2.5 * g, (s2.travel, g)


def test_normal_finding_after_an_exploration_phase(scene, cfg):
    # the paper's procedure: explore the shape first (variance acquisition), then find the
    # normal on the GPIS that exploration learned; the step's travel and start are counted from
    # the end of the exploration. In float32, JAX's default (the rest of the file runs x64);
    # the exploration ends on the -y face; the desired normal is the top face's, next to it (on
    # the opposite face a(x) = -1 has no gradient to ascend). Measured: found at 9.2 s.
    c = dataclasses.replace(cfg, acquisition="normal", duration=12.0)
    explore = 1.5
    with jax.enable_x64(False):
        out = find_normals(
            scene, c, jax.random.key(0), normals=((0.0, 0.0, 1.0),), loop="c", explore=explore
        )
    assert out.result.gp.X.dtype == np.float32
    r, (s1,) = out.result, out.steps
    t0 = float(r.first_contact_time)
    h = out.history
    # no normal-finding check before the exploration is over
    assert len(h["t"]) > 0 and h["t"][0] >= t0 + explore - 1e-6, (h["t"][:3], t0)
    assert s1.found and s1.a > 0.95, s1
    assert s1.true_cos > 0.9, s1  # the model was right: the true normal there is the top's
    assert s1.t >= t0 + explore
    # the step starts where the exploration ended, not at the first contact
    i = np.flatnonzero(np.asarray(r.gp.y)[: int(r.gp.n)] == 0)[0]
    assert np.linalg.norm(s1.start - np.asarray(r.gp.X)[i]) > 0.01
    # its travel is the step's own, less than the run's total (exploration included)
    assert 0.0 < s1.travel < float(r.travel[-1]) - 0.01
    for bad in (-1.0, float("nan"), "soon"):
        with pytest.raises(ValueError, match="explore"):
            find_normals(scene, c, jax.random.key(0), explore=bad)
