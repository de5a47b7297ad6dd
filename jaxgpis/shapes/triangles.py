"""Point-triangle geometry of closed meshes: exact distances, closest features, pseudo normals.

The kernels work on component-major triangle data, ``(3, F)`` arrays per corner or edge, so that
every operation runs on contiguous ``(F,)`` vectors (about 20x faster on XLA:CPU than ``(F, 3)``
with reductions over 3); ``xp`` selects ``jax.numpy`` or ``numpy``. Used by
:class:`~jaxgpis.shapes.Mesh` (the exact path) and :mod:`jaxgpis.shapes.mesh_grid` (the
acceleration index and its build).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "closest_offset",
    "closest_point_feature",
    "cross3",
    "dot3",
    "frame_dist2",
    "frame_table",
    "PAIR_CHUNK",
    "pair_chunks",
    "face_table",
    "padded_chunk",
    "pair_dist2",
    "pseudo_normals",
    "tri_dist2",
    "tri_geom",
    "winding_number",
]


def dot3(u: jax.Array, v: jax.Array) -> jax.Array:
    """Row-wise dot product of component-major (3, F) arrays -> (F,)."""
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


def cross3(u, v, xp=jnp):
    """Cross product of component-major (3, ...) arrays."""
    return xp.stack(
        [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]]
    )


def tri_geom(a, b, c, xp=jnp) -> dict:
    """The per-triangle constants of ``tri_dist2`` from component-major corners (3, F)."""
    ba, cb, ac = b - a, c - b, a - c
    nor = cross3(ba, ac, xp)
    return dict(
        a=a, b=b, c=c, ba=ba, cb=cb, ac=ac, nor=nor,
        cba=cross3(ba, nor, xp), ccb=cross3(cb, nor, xp), cac=cross3(ac, nor, xp),
        iba=1 / dot3(ba, ba), icb=1 / dot3(cb, cb), iac=1 / dot3(ac, ac), inor=1 / dot3(nor, nor),
    )  # fmt: skip


def tri_dist2(p: jax.Array, g: dict[str, jax.Array], xp=jnp) -> jax.Array:
    """Squared exact distances (F,) from a point (3,) to each triangle (after I. Quilez).

    The triangle data in ``g`` is component-major, (3, F), so that every operation runs on
    contiguous (F,) vectors (about 20x faster on XLA:CPU than (F, 3) with reductions over 3).
    ``p`` may also be (3, F), one point per triangle; ``xp`` is ``jax.numpy`` or ``numpy``.
    """
    p = p[:, None] if p.ndim == 1 else p
    pa, pb, pc = p - g["a"], p - g["b"], p - g["c"]
    inside = xp.sign(dot3(g["cba"], pa)) + xp.sign(dot3(g["ccb"], pb))
    inside = inside + xp.sign(dot3(g["cac"], pc))

    def seg(e, pe, inv):
        v = e * xp.clip(dot3(e, pe) * inv, 0, 1) - pe
        return dot3(v, v)

    edge = xp.minimum(
        xp.minimum(seg(g["ba"], pa, g["iba"]), seg(g["cb"], pb, g["icb"])),
        seg(g["ac"], pc, g["iac"]),
    )
    plane = dot3(g["nor"], pa) ** 2 * g["inor"]
    return xp.where(inside < 2, edge, plane)


def closest_point_feature(p, a, b, c, xp=jnp):
    """Closest point on triangles (a, b, c) to p and the feature it lies on (Ericson, 5.1.5).

    Args:
        p, a, b, c: (..., 3) points and triangle corners (broadcast together).
        xp: ``jax.numpy`` or ``numpy``.

    Returns:
        ``(closest, feature)``: (..., 3) closest points and (...,) feature codes, 0 the face's
        interior, 1/2/3 the edges ab/bc/ca, 4/5/6 the vertices a/b/c (the index into the pseudo
        normals of ``pseudo_normals``).
    """

    def dot(u, v):
        return xp.sum(u * v, axis=-1)

    def ratio(num, den):
        return num / xp.where(den == 0, 1, den)

    ab, ac = b - a, c - a
    d1, d2 = dot(ab, p - a), dot(ac, p - a)
    d3, d4 = dot(ab, p - b), dot(ac, p - b)
    d5, d6 = dot(ab, p - c), dot(ac, p - c)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    den = va + vb + vc
    v, w, feat = ratio(vb, den), ratio(vc, den), xp.zeros(d1.shape, np.int32)
    zero, one = xp.zeros_like(d1), xp.ones_like(d1)
    t_bc = ratio(d4 - d3, (d4 - d3) + (d5 - d6))
    t_ac, t_ab = ratio(d2, d2 - d6), ratio(d1, d1 - d3)
    regions = [  # lowest priority first; Ericson tests them in the reverse order
        ((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), 1 - t_bc, t_bc, 2),
        ((vb <= 0) & (d2 >= 0) & (d6 <= 0), zero, t_ac, 3),
        ((d6 >= 0) & (d5 <= d6), zero, one, 6),
        ((vc <= 0) & (d1 >= 0) & (d3 <= 0), t_ab, zero, 1),
        ((d3 >= 0) & (d4 <= d3), one, zero, 5),
        ((d1 <= 0) & (d2 <= 0), zero, zero, 4),
    ]
    for cond, rv, rw, code in regions:
        v, w, feat = xp.where(cond, rv, v), xp.where(cond, rw, w), xp.where(cond, code, feat)
    return a + v[..., None] * ab + w[..., None] * ac, feat


def pseudo_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Angle-weighted pseudo normals (Baerentzen & Aanaes 2005) of every face's 7 features.

    The sign of ``(p - closest) . n`` with ``n`` the pseudo normal of the feature holding the
    closest point is the sign of the SDF at ``p`` (exact for closed, outward-oriented meshes).

    Args:
        V: (V, 3) vertices.
        F: (F, 3) outward (counter-clockwise) faces of a closed mesh.

    Returns:
        (F, 7, 3) normals of the face, its edges ab, bc, ca and its vertices a, b, c (unit face
        normals; edge and vertex normals unnormalised).
    """
    tri = V[F]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    vn = np.zeros_like(V)
    for k in range(3):
        u, w = tri[:, (k + 1) % 3] - tri[:, k], tri[:, (k + 2) % 3] - tri[:, k]
        cos = np.sum(u * w, 1) / (np.linalg.norm(u, axis=1) * np.linalg.norm(w, axis=1))
        np.add.at(vn, F[:, k], np.arccos(np.clip(cos, -1, 1))[:, None] * n)
    i, j = F.reshape(-1), np.roll(F, -1, axis=1).reshape(-1)  # edge 3 f + k runs F[f,k]->F[f,k+1]
    order = np.argsort(np.minimum(i, j) * len(V) + np.maximum(i, j), kind="stable")
    twin = np.empty_like(order)
    twin[order[0::2]], twin[order[1::2]] = order[1::2], order[0::2]
    en = (n.repeat(3, axis=0) + n[twin // 3]).reshape(-1, 3, 3)
    return np.concatenate([n[:, None], en, vn[F]], axis=1)


def closest_offset(p: jax.Array, g: dict[str, jax.Array]) -> jax.Array:
    """Vector (3,) from p (3,) to the closest point of the one triangle in ``g`` ((3, 1) arrays)."""
    p = p[:, None]
    pa, pb, pc = p - g["a"], p - g["b"], p - g["c"]
    inside = jnp.sign(dot3(g["cba"], pa)) + jnp.sign(dot3(g["ccb"], pb))
    inside = inside + jnp.sign(dot3(g["cac"], pc))

    def seg(e, pe, inv):
        return e * jnp.clip(dot3(e, pe) * inv, 0, 1) - pe

    va, vb, vc = seg(g["ba"], pa, g["iba"]), seg(g["cb"], pb, g["icb"]), seg(g["ac"], pc, g["iac"])
    da, db, dc = dot3(va, va), dot3(vb, vb), dot3(vc, vc)
    edge = jnp.where((da <= db) & (da <= dc), va, jnp.where(db <= dc, vb, vc))
    plane = -(dot3(g["nor"], pa) * g["inor"]) * g["nor"]
    return jnp.where(inside < 2, edge, plane)[:, 0]


def winding_number(p: jax.Array, g: dict[str, jax.Array], xp=jnp) -> jax.Array:
    """Generalised winding number at p (3,): solid angles (Van Oosterom-Strackee) over 4 pi."""
    p = p[:, None]
    A, B, C = g["a"] - p, g["b"] - p, g["c"] - p
    la, lb, lc = (xp.sqrt(dot3(v, v)) for v in (A, B, C))
    den = la * lb * lc + dot3(A, B) * lc + dot3(A, C) * lb + dot3(B, C) * la
    return xp.sum(xp.arctan2(dot3(A, cross3(B, C, xp)), den)) / (2 * np.pi)


@jax.jit
def _pair_kernel(p: jax.Array, table: jax.Array, fi: jax.Array) -> jax.Array:
    return tri_dist2(p.T, tri_geom(*table[fi].transpose(1, 2, 0)))


PAIR_CHUNK = 1 << 16
"""Pairs per call of the host-side float64 kernels."""


def pair_chunks(n: int) -> list[tuple[int, int]]:
    """``(start, stop)`` of the chunks of ``n`` pairs, each padded to ``PAIR_CHUNK``."""
    return [(s, min(s + PAIR_CHUNK, n)) for s in range(0, n, PAIR_CHUNK)]


def padded_chunk(a: np.ndarray, rows: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """``a[rows]`` padded to ``PAIR_CHUNK`` rows, written into ``out`` if given."""
    if out is None:
        out = np.zeros((PAIR_CHUNK, *a.shape[1:]), a.dtype)
    np.take(a, rows, axis=0, out=out[: len(rows)])
    return out


def face_table(a: np.ndarray, minimum: int = 1 << 14) -> jax.Array:
    """Per-face rows ``a`` (F, ...) as a float64 device array padded (copies of the first row)
    to ``max(minimum, 2^k)`` rows: the kernels gather from it, and meshes of up to ``minimum``
    faces share one compiled program."""
    size = max(minimum, 1 << max(0, len(a) - 1).bit_length())
    return jnp.asarray(np.concatenate([a, np.repeat(a[:1], size - len(a), axis=0)]), jnp.float64)


def pair_dist2(P: np.ndarray, tri: np.ndarray, pi: np.ndarray, fi: np.ndarray) -> np.ndarray:
    """Squared distances (M,) from points ``P[pi]`` to triangles ``tri[fi]`` (float64, host).

    Runs a jitted kernel in float64 on chunks padded to ``PAIR_CHUNK`` pairs that gathers the
    faces from a ``face_table`` (one compiled program for meshes of up to 2^14 faces).
    """
    out = np.empty(len(pi))
    bp, bf = np.zeros((PAIR_CHUNK, 3)), np.zeros(PAIR_CHUNK, np.int32)
    with jax.enable_x64(True):
        table = face_table(tri)
        for s, e in pair_chunks(len(pi)):
            bf[: e - s], bf[e - s :] = fi[s:e], 0
            d2 = _pair_kernel(padded_chunk(P, pi[s:e], bp), table, bf)
            out[s:e] = np.asarray(d2)[: e - s]
    return out


def frame_table(tri: np.ndarray) -> np.ndarray:
    """Per-face frames (F, 18) for ``frame_dist2``: ``a`` (3), the unit in-plane axes ``u``
    (along ab) and ``v`` and the normal ``n`` (3 each), then ``bx, cx, cy`` (b and c in the
    frame: a at the origin, b = (bx, 0), c = (cx, cy) with bx, cy > 0) and the inverse squared
    lengths ``1 / bx, 1 / |c|^2, 1 / |c - b|^2`` (float64; faces must not be degenerate)."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    ab, ac = b - a, c - a
    bx = np.linalg.norm(ab, axis=1)
    u = ab / bx[:, None]
    n = np.cross(ab, ac)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    v = np.cross(n, u)
    cx, cy = np.sum(ac * u, 1), np.sum(ac * v, 1)
    inv = np.stack([1 / bx, 1 / (cx * cx + cy * cy), 1 / ((cx - bx) ** 2 + cy * cy)], 1)
    return np.concatenate([a, u, v, n, np.stack([bx, cx, cy], 1), inv], axis=1)


def frame_dist2(p: jax.Array, fr: jax.Array) -> jax.Array:
    """Squared exact distances (K,) from p (3,) to the faces of ``fr`` (18, K), component-major
    rows of ``frame_table``: the squared distance from the plane plus the squared 2-D distance
    to the triangle in its plane (0 inside), about 60 flops a face and no division. ``p`` may
    also be (3, K), one point per face."""
    d = (p if p.ndim == 2 else p[:, None]) - fr[0:3]
    x = d[0] * fr[3] + d[1] * fr[4] + d[2] * fr[5]
    y = d[0] * fr[6] + d[1] * fr[7] + d[2] * fr[8]
    z = d[0] * fr[9] + d[1] * fr[10] + d[2] * fr[11]
    bx, cx, cy = fr[12], fr[13], fr[14]
    t = jnp.clip(x * fr[15], 0, 1)
    e_ab = (x - t * bx) ** 2 + y * y
    t = jnp.clip((x * cx + y * cy) * fr[16], 0, 1)
    e_ac = (x - t * cx) ** 2 + (y - t * cy) ** 2
    ex, xb = cx - bx, x - bx
    t = jnp.clip((ex * xb + cy * y) * fr[17], 0, 1)
    e_bc = (xb - t * ex) ** 2 + (y - t * cy) ** 2
    inside = (y >= 0) & (ex * y - cy * xb >= 0) & (cy * x - cx * y >= 0)
    plane = jnp.where(inside, 0, jnp.minimum(jnp.minimum(e_ab, e_ac), e_bc))
    return z * z + plane
