"""The approach of the idealised simulator: where the ray through the centre of the object's
bounds misses the object (a ring seen along its axis), the probe approaches again along the same
direction through a point of the object nearest that centre, instead of reporting no contact."""

import jax
import numpy as np
import pytest

from jaxgpis import shapes
from jaxgpis.sim import kinematic as K

TORUS = shapes.Torus(major_radius=0.2, minor_radius=0.05)


def test_a_ray_through_a_rings_hole_is_moved_onto_the_ring():
    """In float32, what a user gets by default (the rule is dtype-free host code)."""
    with jax.enable_x64(False):
        r = K.explore(
            TORUS, "greedy", budget=0.05, start_direction=(0.0, 0.0, -1.0), progress=False
        )
    assert r.status == "ok", r.message
    path, contact = np.asarray(r.path, float), np.asarray(r.in_contact)
    first = path[np.argmax(contact)]
    # the first contact is on the ring: the top of its tube (|xy| in the tube, z = minor radius)
    rho = np.hypot(first[0], first[1])
    assert abs(rho - 0.2) < 0.05 and first[2] == pytest.approx(
        np.sqrt(0.05**2 - (rho - 0.2) ** 2), abs=2e-3
    )
    # before it, the free space of the first ray: straight down the axis, through the hole
    down = path[: np.argmax(contact)]
    axis = down[np.hypot(down[:, 0], down[:, 1]) < 1e-6]
    assert axis[:, 2].max() > 0.3 and axis[:, 2].min() < -0.3


def test_no_contact_only_when_the_object_is_not_in_that_direction():
    """A ray that passes the object even through its nearest point: still ``no_contact``
    (the start direction must point at the object)."""
    far = shapes.Sphere(radius=0.1)
    r = K.explore(far, "greedy", budget=0.05, start_direction=(1.0, 0.0, 0.0),
                  start_offset=(0.0, 0.5, 0.0), progress=False)  # fmt: skip
    assert r.status == "no_contact"


def test_a_run_whose_final_model_has_no_surface_does_not_report_ok(monkeypatch):
    """The metric mesh of the last checkpoint is empty (the mean does not change sign in the
    bounds: seen with the paper's model after a few touches of the scanned banana): status
    ``no_surface``, NaN metrics, a message; a run with a surface stays ``ok``."""
    box = shapes.Box(size=(0.2, 0.2, 0.2))
    kw = dict(budget=0.1, checkpoints=(0.05, 0.1), progress=False)
    r = K.explore(box, "greedy", **kw)
    assert r.status == "ok" and np.isfinite(r.hausdorff[-1])
    real = K.surface.extract_mesh
    calls = []

    def empty_after_the_first(state, *a, **k):
        calls.append(1)
        mesh = real(state, *a, **k)
        if len(calls) == 1:
            return mesh
        return K.surface.SurfaceMesh(mesh.vertices[:0], mesh.faces[:0], mesh.normals[:0], None)

    monkeypatch.setattr(K.surface, "extract_mesh", empty_after_the_first)
    r = K.explore(box, "greedy", **kw)
    assert r.status == "no_surface", r.status
    assert "no zero level set" in r.message
    assert np.isnan(r.hausdorff[-1]) and np.isfinite(r.hausdorff[0])
