"""Normal finding on the salad bowl (paper sec. VI-C, VII-B.2): greedy sliding with eq. 30.

The paper's PR2 experiment looks for ``n_d = (0, -1, 0.1)`` on a 30 cm x 9 cm salad bowl with the
greedy strategy and reports that the acquisition ``a(x) = <n_d, n_F(x)>`` (under the GP model)
converges to 1. Here the idealised sliding simulator explores the default ``shapes.Bowl``
(half-ellipsoid shell, vertical walls at the rim: ``n_d`` exists on its inner wall on the +y side
and within 6 degrees of it on the outer wall's rim band on the -y side) with the paper's
hyperparameters (``GPISParams()``: IMQ, l = 0.2, sigma_n = 0.3; alpha = 0.04 m) from three start
azimuths fixed in advance (0, 120, 240 degrees about the bowl, approaching along the default
``start_direction``'s elevation), 1 m of travel each.

Two questions, kept apart: does the model's acquisition reach the paper's criterion (it does:
a ~ 1.0 on every run), and does the point the model picks really have the desired normal? With
l = 0.2 m, larger than the bowl's rim curvature radius (5 cm), and data only along the path, the
model's normal at the found point is off the true one by up to ~30 degrees on two of the three
runs (true cosine 0.86), so that check is an expected failure, kept strict so that a better model
shows up.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgpis import acquisition, gpis
from jaxgpis.gpis import GPISParams
from jaxgpis.shapes import Bowl
from jaxgpis.sim.kinematic import explore

N_D = np.array([0.0, -1.0, 0.1]) / np.linalg.norm([0.0, -1.0, 0.1])
BUDGET = 1.0
SEEDS = (0, 1, 2)  # start azimuth 120 * seed degrees; chosen before any run


def start_direction(seed: int) -> tuple[float, float, float]:
    """The default start direction (-1, 0, -0.3) turned by 120 * seed degrees about z."""
    phi = 2 * np.pi * seed / 3
    return (-np.cos(phi), -np.sin(phi), -0.3)


def recorded_acquisition(params, X, y, acq):
    """a(x_i) (N,) under the model right after observation i was added, re-played in order.

    Independent of the simulator's bookkeeping: a fresh state gets the run's data one point at a
    time (the sequence the run's state went through) and evaluates ``acq`` at the new point.
    """
    cap = int(np.ceil((len(X) + 1) / 128) * 128)

    @jax.jit
    def replay(X, y):
        def step(s, xy):
            s = gpis.add(s, xy[0], xy[1])
            return s, acq(s, xy[0])

        return jax.lax.scan(step, gpis.init(params, cap, 3, X.dtype), (X, y))[1]

    return np.asarray(replay(jnp.asarray(X), jnp.asarray(y)))


@pytest.fixture(scope="module")
def runs():
    bowl = Bowl()
    acq = acquisition.normal_finding(N_D)
    a_batch = jax.jit(jax.vmap(acq, in_axes=(None, 0)))
    out = {}
    for seed in SEEDS:
        res = explore(
            bowl,
            strategy="greedy",
            budget=BUDGET,
            params=GPISParams(),
            key=seed,
            acquisition=acq,
            start_direction=start_direction(seed),
            checkpoint=BUDGET,  # metrics only at the start and the end (they do not steer)
            mesh_resolution=24,
            hausdorff_samples=500,
        )
        assert res.status == "ok" and res.state.n_rejected == 0
        P = res.path[res.in_contact]
        X, y = gpis.valid_data(res.state)
        online = recorded_acquisition(res.state.params, X, y, acq)[y == 0]
        np.testing.assert_allclose(X[y == 0], P, atol=1e-12)  # the same points, in path order
        final = np.asarray(a_batch(res.state, jnp.asarray(P)))
        cos_true = np.asarray(bowl.normal_batch(P)) @ N_D
        out[seed] = dict(P=P, online=online, final=final, cos_true=cos_true)
    return out


@pytest.mark.parametrize("seed", SEEDS)
def test_greedy_normal_finding_reaches_the_desired_normal_under_the_model(runs, seed):
    """The paper's criterion: a(x) -> 1 along the path, as recorded and under the final model."""
    r = runs[seed]
    assert r["online"].max() > 0.95  # measured 0.9999, 0.9999, 0.9998
    assert r["final"].max() > 0.95  # measured 0.9999, 0.9998, 1.0000
    # the final model still believes n_d at the point the probe ended at
    assert r["final"][-1] > 0.95  # measured 0.999, 1.000, 1.000


@pytest.mark.xfail(
    strict=True,
    reason="GP artefact with the paper's l = 0.2 m: on 2 of 3 start azimuths the point of best "
    "a(x) (0.9999) lies on the outer wall 2.3 cm below the rim, where the true normal is "
    "30 degrees off n_d (cosine 0.862 and 0.864; 0.995 on the third run)",
)
def test_found_point_has_the_true_desired_normal(runs):
    cos = [float(runs[s]["cos_true"][np.argmax(runs[s]["final"])]) for s in SEEDS]
    assert min(cos) > 0.9, f"true cos(n, n_d) at the best-a point per run: {np.round(cos, 4)}"


def test_desired_normal_exists_on_the_default_bowl():
    """Geometry behind the test: n_d is a true normal of the inner wall, 5 mm below the rim."""
    bowl = Bowl()
    tau = bowl.thickness / 2
    A, C = bowl.diameter / 2 - tau, bowl.height - tau  # the mid-surface ellipse's semi-axes
    # inner wall = mid ellipse (A cos t, h + C sin t) moved by tau against its outward normal
    # (C cos t, A sin t) / |.|; that normal is -n_d (in the (y, z) plane, at +y) where
    # A sin t / (C cos t) = -0.1
    t = -np.arctan(0.1 * C / A)
    n_mid = np.array([C * np.cos(t), A * np.sin(t)]) / np.hypot(C * np.cos(t), A * np.sin(t))
    y, z = np.array([A * np.cos(t), bowl.height + C * np.sin(t)]) - tau * n_mid
    x = jnp.array([0.0, y, z])
    assert abs(float(bowl.sdf(x))) < 1e-12 and 0.004 < bowl.height - z < 0.006
    np.testing.assert_allclose(bowl.normal(x), N_D, atol=1e-9)
    # the outer wall at the -y rim faces straight out: within 6 degrees of n_d
    rim = jnp.array([0.0, -bowl.diameter / 2, bowl.height])
    assert abs(float(bowl.sdf(rim))) < 1e-12
    np.testing.assert_allclose(bowl.normal(rim), [0.0, -1.0, 0.0], atol=1e-9)
