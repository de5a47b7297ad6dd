"""The idealised simulator's buffers: a run whose samples outgrow the capacity it started with
grows its model (no sample is dropped), and one that reaches MAX_ROWS ends ``"full"``, never a
plain ``"ok"`` (measured before: the cracker box with ``model="sensed"`` filled its 5,120 rows
before 4 m, learned nothing more and reported ``ok``)."""

import jax
import numpy as np

from jaxgpis import gpis, shapes
from jaxgpis.sim import ideal
from jaxgpis.sim import kinematic as K

BOX = shapes.Box((0.3, 0.3, 0.2))


def _explore(**kw):
    # one checkpoint on a coarse metric grid: the test is about the buffers, not the metrics
    return K.explore(
        BOX, "greedy", budget=0.3, model="free", key=0, checkpoints=(0.3,), progress=False,
        mesh_resolution=16, hausdorff_samples=300, **kw,
    )  # fmt: skip


def test_a_run_grows_past_its_estimated_capacity(monkeypatch):
    """Start with 128 rows (the estimate for this run is ~900; it needs ~170): every contact
    and its free rows are still in the model; float32, what a user gets by default."""
    monkeypatch.setattr(ideal, "run_capacity", lambda budget, spacing, rows=1: 128)
    with jax.enable_x64(False):
        r = _explore()
    assert r.status == "ok", r.message
    s = r.state
    n = int(s.n)
    assert s.capacity > 128 and n > 128
    assert int(s.n_rejected) == 0
    # every recorded contact is a zero row of the model (none was dropped for lack of room)
    X, y = gpis.valid_data(s)
    contacts = np.asarray(r.path)[np.asarray(r.in_contact)]
    rows = X[y == 0]
    d = np.min(np.linalg.norm(contacts[:, None] - rows[None], axis=-1), axis=1)
    assert d.max() < 1e-5 and len(rows) >= len(contacts)


def test_a_run_that_reaches_max_rows_ends_full(monkeypatch):
    monkeypatch.setattr(ideal, "run_capacity", lambda budget, spacing, rows=1: 128)
    monkeypatch.setattr(K, "MAX_ROWS", 128)  # no room to grow: the ~170 rows do not fit
    r = _explore()
    assert r.status == "full" and "MAX_ROWS" in r.message
    assert r.state.capacity == 128 and int(r.state.n) > 128 - 4
