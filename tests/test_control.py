"""Tests of the compliant sliding controller (paper sec. V, eq. 11-23).

References are written here independently: numpy least squares for the IK (eq. 17), numpy
projectors/eigendecompositions, and small explicit simulations (1-D wall, point mass on a sphere and
a plane with penalty contact) for the closed-loop behaviour.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgpis.control import (
    ControllerParams,
    Task,
    arm7_params,
    compliance_projector,
    compliant_stiffness,
    ik_step,
    joint_limit_task,
    limit_force_init,
    limit_force_torque,
    limit_force_update,
    normal_task,
    orientation_task,
    pd_torque,
    position_stiffness,
    position_task,
    posture_task,
    projected_reference,
    sliding_control,
    sliding_ik,
    sliding_pd,
    tangent_basis,
    tangent_projector,
)


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _random_normals(rng, m=200):
    """Random unit normals plus hard cases: both poles, near-poles, the equator."""
    base = _unit(rng.normal(size=(m, 3)))
    eps = [1e-2, 1e-4, 1e-6, 1e-8, 1e-12]
    hard = [[0, 0, 1], [0, 0, -1], [1, 0, 0], [0, 1, 0], [-1, 0, 0], [0.6, 0.8, 0]]
    for e in eps:
        for sz in (1.0, -1.0):
            hard += [[e, 0, sz], [0, e, sz], [-e, e, sz], [e, -2 * e, sz]]
    return np.concatenate([base, _unit(np.array(hard, float))])


# --------------------------------------------------------------------------- tangent geometry


def test_tangent_projector(dtype, tol):
    rng = np.random.default_rng(0)
    normals = _random_normals(rng, 50).astype(dtype)
    projs = jax.jit(jax.vmap(tangent_projector))(normals)
    assert projs.dtype == dtype
    for n, p in zip(normals, np.asarray(projs, np.float64), strict=True):
        np.testing.assert_allclose(p @ p, p, atol=10 * tol[1])
        np.testing.assert_allclose(p, p.T, atol=0)
        np.testing.assert_allclose(p @ n, 0, atol=10 * tol[1])
        np.testing.assert_allclose(np.trace(p), 2, atol=10 * tol[1])


_basis = jax.jit(jax.vmap(tangent_basis))


def test_tangent_basis_orthonormal(dtype):
    atol = 1e-5 if dtype == np.float32 else 1e-13
    rng = np.random.default_rng(1)
    normals = _random_normals(rng).astype(dtype)
    t1, t2 = _basis(normals)
    assert t1.dtype == dtype and t2.dtype == dtype
    t1, t2, n = (np.asarray(a, np.float64) for a in (t1, t2, normals))
    n = _unit(n)
    frame = np.stack([t1, t2, n], axis=-1)  # columns t1, t2, n
    gram = np.einsum("mki,mkj->mij", frame, frame)
    np.testing.assert_allclose(gram, np.broadcast_to(np.eye(3), gram.shape), atol=atol)
    np.testing.assert_allclose(np.linalg.det(frame), 1.0, atol=atol)  # right-handed
    assert np.all(np.isfinite(t1)) and np.all(np.isfinite(t2))


def test_tangent_basis_continuous_away_from_south_pole():
    rng = np.random.default_rng(2)
    n = _random_normals(rng, 300)
    n = n[n[:, 2] > -0.99]  # stay away from the single singular direction (0, 0, -1)
    dn = _unit(n + 1e-6 * rng.normal(size=n.shape))
    t_a, _ = _basis(n)
    t_b, _ = _basis(dn)
    assert np.max(np.linalg.norm(np.asarray(t_a) - np.asarray(t_b), axis=-1)) < 1e-4


def test_position_stiffness_eigen(dtype, tol):
    rng = np.random.default_rng(3)
    k = 7.5
    normals = _random_normals(rng, 20).astype(dtype)
    kmats = jax.jit(jax.vmap(lambda n: position_stiffness(n, k)))(normals)
    assert kmats.dtype == dtype
    t1s, t2s = (np.asarray(t) for t in _basis(normals))
    for n, kmat, t1, t2 in zip(normals, np.asarray(kmats), t1s, t2s, strict=True):
        w, v = np.linalg.eigh(np.asarray(kmat, np.float64))
        np.testing.assert_allclose(w, [0, k, k], atol=20 * k * tol[1])
        np.testing.assert_allclose(abs(v[:, 0] @ n), 1, atol=1e-3)
        # Eq. 12-14 literally: V diag(0, k, k) V^T with V = (n, t1, t2).
        vmat = np.stack([n, t1, t2], axis=1).astype(np.float64)
        ref = vmat @ np.diag([0, k, k]) @ vmat.T
        np.testing.assert_allclose(np.asarray(kmat, np.float64), ref, atol=20 * k * tol[1])
    kn = np.asarray(position_stiffness(np.array([0.0, 0.0, 1.0]), 2.0, k_normal=0.5))
    np.testing.assert_allclose(kn, np.diag([2.0, 2.0, 0.5]))


def _sphere_normal(x):
    return x / jnp.linalg.norm(x)


def test_projected_reference_near_is_eq16(dtype, tol):
    x = np.array([0.0, 0.0, 0.1], dtype)
    d = np.array([0.003, -0.002, 0.05], dtype)
    x_ref = jax.jit(lambda x, d: projected_reference(x, d, _sphere_normal, max_step=0.01))(x, d)
    assert x_ref.dtype == dtype
    np.testing.assert_allclose(x_ref, [0.003, -0.002, 0.1], rtol=tol[0], atol=tol[1])


def test_projected_reference_plane_clipped():
    n = jnp.array([0.0, 0.0, 1.0])
    x = np.array([0.1, 0.2, 0.0])
    d = np.array([0.3, 0.4, 0.7])  # |P d| = 0.5
    for k, expect in ((1, 0.01), (4, 0.04), (100, 0.5)):
        x_ref = projected_reference(x, d, lambda _x: n, max_step=0.01, max_substeps=k)
        np.testing.assert_allclose(np.asarray(x_ref) - x, expect * np.array([0.6, 0.8, 0.0]))


def test_projected_reference_sphere_substeps():
    """Remote reference on a sphere: numpy walk with re-projection at every sub-step."""
    r = 0.1
    x = np.array([r, 0.0, 0.0])
    d = np.array([0.0, 0.05, 0.01])
    h, k = 0.01, 8
    xi, rem = x.copy(), min(np.linalg.norm(d - (d @ _unit(x)) * _unit(x)), k * h)
    steps = []
    while rem > 1e-15:
        ni = _unit(xi)
        s = min(h, rem)
        xi = xi + s * _unit(d - (d @ ni) * ni)
        steps.append(s)
        rem -= s
    assert len(steps) > 1 and max(steps) <= h
    x_ref = np.asarray(projected_reference(x, d, _sphere_normal, max_step=h, max_substeps=k))
    np.testing.assert_allclose(x_ref, xi, atol=1e-12)
    straight = x + (d - (d @ _unit(x)) * _unit(x))
    assert x_ref @ _unit(x) < r  # bends with the surface, unlike the straight tangent step
    assert abs(np.linalg.norm(x_ref) - r) < abs(np.linalg.norm(straight) - r)
    # Differentiable through the sub-step loop (central finite differences in x and max_step).
    f = jax.jit(
        lambda x, h: jnp.sum(projected_reference(x, d, _sphere_normal, h, k) * jnp.array([1, 2, 3]))
    )
    gx, gh = jax.jit(jax.grad(f, argnums=(0, 1)))(x, h)
    e = 1e-6
    fd_x = [(f(x + e * ei, h) - f(x - e * ei, h)) / (2 * e) for ei in np.eye(3)]
    np.testing.assert_allclose(gx, fd_x, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(gh, (f(x, h + e) - f(x, h - e)) / (2 * e), rtol=1e-6)
    # Parallel d: no motion, no NaN.
    x_par = projected_reference(x, np.array([0.02, 0.0, 0.0]), _sphere_normal, 0.01)
    np.testing.assert_allclose(x_par, x)
    with pytest.raises(ValueError):
        projected_reference(x, d, _sphere_normal, 0.01, max_substeps=0)


# --------------------------------------------------------------------------- tasks and IK


LINKS = np.array([0.5, 0.4, 0.3])


def _arm_pos(q):
    """Planar 3-link arm tip position (2,)."""
    a = jnp.cumsum(q)
    return jnp.stack([jnp.sum(LINKS * jnp.cos(a)), jnp.sum(LINKS * jnp.sin(a))])


def _arm_pos_np(q):
    a = np.cumsum(q)
    return np.array([np.sum(LINKS * np.cos(a)), np.sum(LINKS * np.sin(a))])


def _arm_jac_np(q):
    a = np.cumsum(q)
    jac = np.zeros((2, 3))
    for j in range(3):
        jac[0, j] = -np.sum(LINKS[j:] * np.sin(a[j:]))
        jac[1, j] = np.sum(LINKS[j:] * np.cos(a[j:]))
    return jac


def _spd(rng, d):
    a = rng.normal(size=(d, d))
    return a @ a.T + 0.5 * np.eye(d)


def _lstsq_ik(blocks, w, n):
    """Eq. 17 linearised: min sum |L_i^T (J_i dq - e_i)|^2 + w |dq|^2, with K_i = L_i L_i^T."""
    rows, rhs = [], []
    for jac, kmat, err in blocks:
        lt = np.linalg.cholesky(kmat).T
        rows.append(lt @ jac)
        rhs.append(lt @ err)
    rows.append(np.sqrt(w) * np.eye(n))
    rhs.append(np.zeros(n))
    sol, *_ = np.linalg.lstsq(np.concatenate(rows), np.concatenate(rhs), rcond=None)
    return sol


@jax.jit
def _two_task_ik(q0, x_ref, xdot_ref, kp_pos, kd_pos, a_ref, adot_ref, kp_ang, kd_ang):
    tasks = [
        Task(_arm_pos, x_ref, xdot_ref, kp_pos, kd_pos),
        (lambda q: jnp.sum(q)[None], a_ref, adot_ref, kp_ang, kd_ang),
    ]
    return ik_step(q0, tasks, posture_weight=0.05)


def test_ik_matches_numpy_lstsq(dtype, tol):
    rng = np.random.default_rng(4)
    w = 0.05
    for _ in range(3):
        q0 = rng.uniform(-1.5, 1.5, size=3)
        kp_pos, kd_pos = _spd(rng, 2), _spd(rng, 2)
        kp_ang, kd_ang = 0.7, 1.3
        x_ref, xdot_ref = rng.normal(size=2), rng.normal(size=2)
        a_ref, adot_ref = rng.normal(), rng.normal()
        args = (q0, x_ref, xdot_ref, kp_pos, kd_pos, a_ref, adot_ref, kp_ang, kd_ang)
        sol = _two_task_ik(*(np.asarray(a, dtype) for a in args))
        assert sol.q_star.dtype == dtype and sol.qdot_star.dtype == dtype
        jp, ja = _arm_jac_np(q0), np.ones((1, 3))
        dq = _lstsq_ik(
            [
                (jp, kp_pos, x_ref - _arm_pos_np(q0)),
                (ja, np.array([[kp_ang]]), np.array([a_ref - q0.sum()])),
            ],
            w,
            3,
        )
        qdot = _lstsq_ik(
            [(jp, kd_pos, xdot_ref), (ja, np.array([[kd_ang]]), np.array([adot_ref]))], w, 3
        )
        rtol, atol = tol
        np.testing.assert_allclose(sol.q_star, q0 + dq, rtol=5 * rtol, atol=50 * atol)
        np.testing.assert_allclose(sol.qdot_star, qdot, rtol=5 * rtol, atol=50 * atol)


def test_ik_converges_to_reachable_target(dtype):
    target = np.array([0.6, 0.5])
    q = np.array([0.3, 0.4, 0.5], dtype)
    step = jax.jit(lambda q: ik_step(q, [Task(position_task(_arm_pos), target, None, 1.0)]).q_star)
    for _ in range(60):
        q = step(q)
    assert q.dtype == dtype
    err = np.linalg.norm(_arm_pos_np(np.asarray(q, np.float64)) - target)
    assert err < (1e-4 if dtype == np.float32 else 1e-10)


def test_ik_zero_stiffness_direction_regularised():
    """Rank-2 position stiffness (eq. 14) on a point: the normal component stays at q0."""
    n = _unit(np.array([0.2, -0.3, 1.0]))
    q0 = np.array([0.1, 0.2, 0.3])
    x_ref = q0 + np.array([0.05, 0.02, 0.4])
    k = 10.0
    tasks = [Task(lambda q: q, x_ref, None, position_stiffness(n, k), position_stiffness(n, 1.0))]
    sol = ik_step(q0, tasks, posture_weight=1e-6)
    assert np.all(np.isfinite(sol.q_star))
    dq = np.asarray(sol.q_star) - q0
    np.testing.assert_allclose(dq @ n, 0, atol=1e-8)  # cond(A_p) ~ 1e7
    p = np.eye(3) - np.outer(n, n)
    np.testing.assert_allclose(dq, k / (k + 1e-6) * p @ (x_ref - q0), atol=1e-8)
    np.testing.assert_allclose(sol.qdot_star, 0)
    with pytest.raises(ValueError):
        ik_step(q0, tasks, posture_weight=0.0)


def _ellipsoid_normal(x):
    g = x / jnp.array([0.3, 0.2, 0.1]) ** 2
    return g / jnp.linalg.norm(g)


def test_normal_task_holds_normal_constant():
    pos = lambda q: jnp.array([q[0] + q[1], q[1] * q[2], jnp.sin(q[2])])
    q = np.array([0.2, 0.15, 0.1])
    phi = normal_task(pos, _ellipsoid_normal)
    x = np.array([q[0] + q[1], q[1] * q[2], np.sin(q[2])])
    g = x / np.array([0.3, 0.2, 0.1]) ** 2
    n = g / np.linalg.norm(g)
    np.testing.assert_allclose(jax.jit(phi)(q), [-n @ x])
    jac = np.asarray(jax.jit(jax.jacfwd(phi))(q))
    j_pos = np.asarray(jax.jit(jax.jacfwd(pos))(q))
    np.testing.assert_allclose(jac, -n[None] @ j_pos, atol=1e-14)
    full_fn = jax.jacfwd(lambda qq: -_ellipsoid_normal(pos(qq)) @ pos(qq))
    full = np.asarray(jax.jit(full_fn)(q))
    assert np.linalg.norm(full - jac[0]) > 1e-3  # the curvature term is really dropped


def test_joint_limit_task():
    lo, hi = np.array([-1.0, -2.0]), np.array([1.0, 0.5])
    phi = joint_limit_task(lo, hi, margin=0.1)
    phi_j = jax.jit(phi)
    assert np.all(np.asarray(phi_j(jnp.array([0.0, -0.7]))) < 1e-5)
    near = np.asarray(phi_j(jnp.array([0.98, -1.99])))
    assert np.all(near > 0.05)
    # An IK step with the barrier moves both joints back inside.
    q0 = jnp.array([0.98, -1.99])
    task = Task(phi, np.zeros(2), None, 1.0, 1.0)
    q1 = np.asarray(jax.jit(lambda q: ik_step(q, [task], posture_weight=1e-3).q_star)(q0))
    assert q1[0] < 0.98 and q1[1] > -1.99
    assert np.all(np.asarray(posture_task()(q0)) == np.asarray(q0))


def _rot_x(a):
    c, s = jnp.cos(a), jnp.sin(a)
    one, zero = jnp.ones_like(a), jnp.zeros_like(a)
    return jnp.array([[one, zero, zero], [zero, c, -s], [zero, s, c]])


def _rot_z(a):
    c, s = jnp.cos(a), jnp.sin(a)
    one, zero = jnp.ones_like(a), jnp.zeros_like(a)
    return jnp.array([[c, -s, zero], [s, c, zero], [zero, zero, one]])


def test_orientation_task_aligns_axis():
    rot = lambda q: _rot_z(q[0]) @ _rot_x(q[1])
    phi = orientation_task(rot)
    target = _unit(np.array([0.5, -0.5, -0.7]))
    q = jnp.array([0.1, 0.2])
    step = jax.jit(lambda q: ik_step(q, [Task(phi, target, None, 1.0)], posture_weight=1e-3).q_star)
    for _ in range(40):
        q = step(q)
    np.testing.assert_allclose(phi(q), target, atol=1e-6)


# --------------------------------------------------------------------------- compliance and PD


_cproj = jax.jit(compliance_projector)


def test_compliance_projector(dtype, tol):
    rng = np.random.default_rng(5)
    rtol, atol = tol
    for nq in (1, 7):
        p = rng.normal(size=nq).astype(dtype)
        v = rng.normal(size=nq)
        v = (v - (v @ p) / (p @ p) * p).astype(dtype)  # v orthogonal to p
        for gamma in (0.0, 0.3, 1.0):
            proj = _cproj(p, dtype(gamma))
            assert proj.dtype == dtype
            np.testing.assert_allclose(proj @ p, (1 - gamma) * p, rtol=rtol, atol=10 * atol)
            np.testing.assert_allclose(proj @ v, v, rtol=rtol, atol=10 * atol)
            np.testing.assert_allclose(proj, np.asarray(proj).T)
    # p = 0 is safe, with finite gradients; tiny p still gives the right projector.
    zero = np.zeros(4, dtype)
    np.testing.assert_array_equal(_cproj(zero, dtype(0.5)), np.eye(4))
    g = jax.jit(jax.grad(lambda p, gm: jnp.sum(compliance_projector(p, gm) ** 2), argnums=(0, 1)))(
        zero, dtype(0.5)
    )
    assert all(np.all(np.isfinite(gi)) for gi in g)
    tiny = np.array([1e-30, 0.0, 0.0], dtype)
    np.testing.assert_allclose(_cproj(tiny, dtype(1.0)), np.diag([0.0, 1.0, 1.0]))


def test_compliant_stiffness(dtype, tol):
    rng = np.random.default_rng(6)
    j_pos = rng.normal(size=(3, 5)).astype(dtype)
    n = _unit(rng.normal(size=3)).astype(dtype)
    kbase = rng.uniform(10, 100, size=5).astype(dtype)
    cs = jax.jit(compliant_stiffness)
    khat = cs(kbase, j_pos, n, dtype(0.8))
    assert khat.dtype == dtype
    p = j_pos.astype(np.float64).T @ n
    proj = np.eye(5) - 0.8 * np.outer(p, p) / (p @ p)
    ref = proj @ np.diag(kbase.astype(np.float64)) @ proj
    np.testing.assert_allclose(khat, ref, rtol=tol[0], atol=100 * tol[1])
    k1 = np.asarray(cs(kbase, j_pos, n, dtype(1.0)), np.float64)
    np.testing.assert_allclose(k1 @ p, 0, atol=100 * tol[1] * np.linalg.norm(p) * kbase.max())
    # Eager (op-by-op) evaluation equals the jitted one.
    eager = compliant_stiffness(kbase, j_pos, n, dtype(0.8))
    np.testing.assert_allclose(eager, khat, rtol=tol[0], atol=10 * tol[1])


def test_pd_torque(dtype):
    q, qd = np.array([0.1, 0.2], dtype), np.array([0.0, -1.0], dtype)
    qs, qds = np.array([0.3, 0.1], dtype), np.array([0.5, 0.0], dtype)
    kp = np.array([[10.0, 1.0], [1.0, 20.0]], dtype)
    u = jax.jit(pd_torque)(q, qd, qs, qds, kp, np.array([2.0, 3.0], dtype), np.array([1, 0], dtype))
    assert u.dtype == dtype
    ref = kp @ (qs - q) + np.diag([2.0, 3.0]) @ (qds - qd) + [1.0, 0.0]
    np.testing.assert_allclose(u, ref, rtol=1e-5)
    np.testing.assert_allclose(pd_torque(q, qd, qs, qds, 5.0, 1.0), 5 * (qs - q) + (qds - qd))


# --------------------------------------------------------------------------- limit force


def test_limit_force_static_response():
    n = _unit(np.array([0.3, -0.2, 1.0]))
    st = limit_force_init(np.float64)
    f_max = 2.0
    update = jax.jit(lambda s, f: limit_force_update(s, f, n, 1e-3, f_max=f_max))
    mags = []
    for f in np.linspace(0.0, 4.0, 41):
        new, f_cmd = update(st, f * n)
        f_cmd = np.asarray(f_cmd)
        np.testing.assert_allclose(np.cross(f_cmd, n), 0, atol=1e-12)  # along +n
        mags.append(f_cmd @ n)
        if f < f_max - 0.5:
            assert abs(f_cmd @ n) < 1e-6 and float(new.integral) == 0.0
    mags = np.array(mags)
    assert np.all(np.diff(mags) >= 0) and mags[-1] > 1.9  # grows above the limit
    # The integral builds up only above the limit, and unwinds to 0 below it.
    for _ in range(100):
        st, _ = update(st, 3.0 * n)
    assert float(st.integral) > 0.5
    for _ in range(200):
        st, _ = update(st, 0.0 * n)
    assert float(st.integral) == 0.0
    j = np.arange(6.0).reshape(3, 2)
    np.testing.assert_allclose(limit_force_torque(j, np.array([1.0, 2.0, 3.0])), j.T @ [1, 2, 3])


@pytest.mark.parametrize("push", [5.0, 0.5])
def test_limit_force_wall_settles_at_limit(dtype, push):
    """Point mass (1 kg) pushed by a constant command into a stiff penalty wall (x > 0 is wall)."""
    f_max, mass, k_wall, c_wall, damping, dt = 1.0, 1.0, 2e4, 50.0, 20.0, 1e-3
    n = jnp.array([-1.0, 0.0, 0.0], dtype)  # outward normal of the wall at x = 0

    def step(carry, _):
        x, v, st = carry
        pen = jnp.maximum(x, 0)
        f_wall = jnp.where(pen > 0, jnp.maximum(k_wall * pen + c_wall * v, 0), 0)
        f_meas = f_wall * n  # pushes the mass out along -x
        st, f_cmd = limit_force_update(st, f_meas, n, dt, f_max=f_max)
        u = push - damping * v + f_cmd[0]
        v = v + dt * (u - f_wall) / mass
        return (x + dt * v, v, st), f_wall

    init = (jnp.asarray(0.0, dtype), jnp.asarray(0.0, dtype), limit_force_init(dtype))
    run = jax.jit(lambda i: jax.lax.scan(step, i, None, length=3000))
    (_, _, st), f_hist = run(init)
    assert f_hist.dtype == dtype
    f_ss = np.asarray(f_hist[-500:], np.float64)
    expected = min(push, f_max)
    np.testing.assert_allclose(f_ss, expected, rtol=0.02)  # within 2 % of f_max (or of the push)
    assert f_hist.max() < 2 * push  # a step response, no runaway


# --------------------------------------------------------------------------- closed loop


R_SPHERE = 0.1
MASS = 1.0


def _sphere_contact(x, v, k=1e4, c=100.0):
    """Penalty contact with the true sphere; returns the force on the probe."""
    r = jnp.linalg.norm(x)
    n = x / r
    pen = R_SPHERE - r
    mag = jnp.where(pen > 0, jnp.maximum(k * pen - c * jnp.dot(v, n), 0), 0)
    return mag * n


def _plane_contact(x, v, k=1e4, c=100.0):
    pen = -x[2]
    mag = jnp.where(pen > 0, jnp.maximum(k * pen - c * v[2], 0), 0)
    return jnp.array([0.0, 0.0, 1.0], x.dtype) * mag


def _rollout(contact, normal_fn, d, x0, steps, params, kick_at=-1, kick=None, dt=1e-3, ik_every=1):
    """Point-mass robot (q = x, pos_fn = identity), semi-implicit Euler at 1 kHz.

    ik_every = 1 runs :func:`sliding_control` every tick; ik_every = 10 runs the IK at 100 Hz and
    the PD at 1 kHz as in the paper, holding (q*, qdot*) in between.
    """
    kick = jnp.zeros(3) if kick is None else jnp.asarray(kick)
    pos_fn = lambda q: q

    def step(carry, k):
        x, v, st, q_s, qd_s = carry
        x = jnp.where(k == kick_at, x + kick, x)
        f = contact(x, v)
        if ik_every == 1:
            u, st, info = sliding_control(x, v, st, pos_fn, normal_fn, d, f, params, dt)
        else:
            refs = sliding_ik(x, pos_fn, normal_fn, d, params)
            new = k % ik_every == 0
            q_s = jnp.where(new, refs.q_star, q_s)
            qd_s = jnp.where(new, refs.qdot_star, qd_s)
            u, st, info = sliding_pd(x, v, q_s, qd_s, st, f, pos_fn, normal_fn, params, dt)
        v = v + dt * (u + f) / MASS
        x = x + dt * v
        return (x, v, st, q_s, qd_s), (x, info.f_normal)

    init = (x0, jnp.zeros(3), limit_force_init(jnp.float64), x0, jnp.zeros(3))
    _, (xs, fn) = jax.jit(lambda i: jax.lax.scan(step, i, jnp.arange(steps)))(init)
    return np.asarray(xs), np.asarray(fn)


@pytest.mark.parametrize("ik_every", [1, 10])
def test_closed_loop_sphere_slides_and_stays_on_surface(ik_every):
    params = ControllerParams()

    def d(x):  # azimuthal exploration direction, 1 cm long
        t = jnp.cross(jnp.array([0.0, 0.0, 1.0]), x)
        return 0.01 * t / jnp.linalg.norm(t)

    x0 = _unit(np.array([1.0, 0.0, 0.2])) * (R_SPHERE + 0.02)  # starts 2 cm off the surface
    xs, fn = _rollout(
        _sphere_contact, _sphere_normal, d, jnp.asarray(x0), 3000, params, ik_every=ik_every
    )
    dist = np.linalg.norm(xs, axis=1) - R_SPHERE
    settled = slice(600, None)
    assert np.max(np.abs(dist[settled])) < 1e-3  # within 1 mm of the true surface
    phi = np.unwrap(np.arctan2(xs[:, 1], xs[:, 0]))
    assert np.all(np.diff(phi[settled]) > 0)  # moves in the commanded (azimuthal) direction
    assert phi[-1] - phi[600] > 0.8  # > 8 cm travelled along the surface
    np.testing.assert_allclose(fn[1500:], params.f_max, rtol=0.05)  # force held at the limit


def test_closed_loop_plane_recovers_after_displacement():
    params = ControllerParams()
    plane_normal = lambda x: jnp.array([0.0, 0.0, 1.0], x.dtype)
    d = jnp.array([0.01, 0.0, 0.0])
    xs, _ = _rollout(
        _plane_contact, plane_normal, d, jnp.zeros(3), 2500, params, kick_at=1000, kick=[0, 0, 0.03]
    )
    z = xs[:, 2]
    assert np.max(np.abs(z[500:1000])) < 1e-3
    assert z[1000] > 0.025  # displaced 3 cm off the surface
    back = np.nonzero(np.abs(z[1000:]) < 1e-3)[0]
    assert back.size and back[0] < 600  # back in contact within 0.6 s (v_n = 0.1 m/s)
    assert np.max(np.abs(z[1000 + back[0] + 100 :])) < 1e-3  # and stays
    assert np.all(np.diff(xs[200:, 0]) > 0) and xs[-1, 0] > 0.08  # keeps moving along +x
    np.testing.assert_allclose(xs[:, 1], 0, atol=1e-12)


def _arm4_pos_rot(q):
    """Spatial 4-dof arm: base yaw, then three pitch joints; tool axis = last link's x."""
    rot = _rot_z(q[0])
    pos = jnp.array([0.0, 0.0, 0.3])
    for qi, link in zip(q[1:], (0.4, 0.3, 0.1), strict=True):
        c, s = jnp.cos(qi), jnp.sin(qi)
        rot = rot @ jnp.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
        pos = pos + rot @ jnp.array([link, 0.0, 0.0])
    return pos, rot


def test_sliding_ik_on_spatial_arm():
    pos_fn = lambda q: _arm4_pos_rot(q)[0]
    rot_fn = lambda q: _arm4_pos_rot(q)[1]
    q = jnp.array([0.1, 0.5, 0.8, 0.6])
    plane_normal = lambda x: jnp.array([0.0, 0.0, 1.0], x.dtype)
    d = jnp.array([0.01, 0.005, 0.0])
    lims = (-2.0 * jnp.ones(4), 2.0 * jnp.ones(4))
    params = arm7_params()

    @jax.jit
    def run(q, p):
        refs = sliding_ik(
            q, pos_fn, plane_normal, d, p, rot_fn=rot_fn, tool_axis=(1.0, 0, 0), q_limits=lims
        )
        u, _, info = sliding_pd(
            q, jnp.zeros(4), refs.q_star, refs.qdot_star, limit_force_init(), jnp.zeros(3), pos_fn,
            plane_normal, p, 1e-3,
        )  # fmt: skip
        return refs, u, info, jax.jacfwd(pos_fn)(q)

    refs, u, info, j = run(q, params)
    j = np.asarray(j)
    tip_vel = j @ np.asarray(refs.qdot_star)
    tip_step = j @ (np.asarray(refs.q_star) - np.asarray(q))
    assert tip_vel[2] < 0  # velocity reference presses along -n
    assert tip_step @ np.asarray(d) > 0.5 * 0.01**2  # position reference moves along P d
    assert np.all(np.isfinite(u)) and info.kp_hat.shape == (4, 4)


# --------------------------------------------------------------------------- jit / vmap / dtype


def _tick(params, x, v, f, dtype):
    d = jnp.array([0.01, 0.004, 0.0], dtype)
    return sliding_control(
        x, v, limit_force_init(dtype), lambda q: q, _sphere_normal, d, f, params, 1e-3
    )


def test_jit_and_vmap_over_gains_match_unbatched(dtype, tol):
    x = np.array([0.02, -0.01, 0.099], dtype)
    v = np.array([0.01, 0.0, -0.02], dtype)
    f = np.array([0.0, 0.0, 1.8], dtype)
    base = ControllerParams()
    batch = 4
    params_b = jax.tree.map(lambda p: jnp.full((batch,), p, dtype), base)
    params_b = params_b._replace(
        k_p=jnp.array([0.5, 1.0, 2.0, 4.0], dtype),
        kd_joint=jnp.array([10.0, 20.0, 30.0, 40.0], dtype),
        f_max=jnp.array([0.5, 1.0, 1.5, 2.0], dtype),
        v_n=jnp.array([0.05, 0.1, 0.15, 0.2], dtype),
        gamma=jnp.array([0.0, 0.5, 0.9, 1.0], dtype),
    )
    u_b, st_b, info_b = jax.jit(jax.vmap(lambda p: _tick(p, x, v, f, dtype)))(params_b)
    u_b, z_b, q_b = np.asarray(u_b), np.asarray(st_b.integral), np.asarray(info_b.q_star)
    assert u_b.dtype == dtype and info_b.q_star.dtype == dtype and st_b.integral.dtype == dtype
    jitted = jax.jit(lambda p: _tick(p, x, v, f, dtype))
    for i in range(batch):
        p_i = jax.tree.map(lambda a, i=i: a[i], params_b)
        u_i, st_i, info_i = jitted(p_i)  # unbatched
        assert u_i.dtype == dtype
        for a, b in ((u_b[i], u_i), (q_b[i], info_i.q_star)):
            np.testing.assert_allclose(a, b, rtol=tol[0], atol=10 * tol[1])
        np.testing.assert_allclose(z_b[i], st_i.integral, rtol=tol[0], atol=tol[1])
    # Python-float default gains keep float32 inputs in float32 (checked by tracing only).
    u, st, info = jax.eval_shape(lambda: _tick(base, x, v, f, dtype))
    assert u.dtype == dtype and info.x_ref.dtype == dtype and info.kp_hat.dtype == dtype
    assert st.integral.dtype == dtype


def test_sliding_control_differentiable_in_gains():
    x = jnp.array([0.02, -0.01, 0.099])
    v = jnp.array([0.01, 0.0, -0.02])
    f = jnp.array([0.0, 0.0, 1.8])
    loss = lambda kp: jnp.sum(_tick(ControllerParams(k_p=kp), x, v, f, jnp.float64)[0] ** 2)
    vg = jax.jit(jax.value_and_grad(loss))
    g = vg(1.0)[1]
    fd = (vg(1.0 + 1e-6)[0] - vg(1.0 - 1e-6)[0]) / 2e-6
    np.testing.assert_allclose(g, fd, rtol=1e-5)
