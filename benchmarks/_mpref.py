"""The extended-precision reference of the conditioning benchmarks: the IMQ GP mean in mpmath.

Shared by ``conditioning_sweep.py`` and ``reliability_core.py`` (run from the repository root,
so ``benchmarks/`` is on ``sys.path``). ``tests/test_gpis_conditioning.py`` keeps its own copy on
purpose: a test's reference must not come from the code it checks the library against.
"""

from __future__ import annotations

import numpy as np


def mp_mean(X, y, length_scale, noise, m, Q, dps=40):
    """Exact IMQ GP mean at ``Q`` (mpmath, ``dps`` digits) of data ``X, y``, prior mean ``m``."""
    import mpmath as mp

    mp.mp.dps = dps
    Xm = [[mp.mpf(v) for v in r] for r in np.asarray(X, np.float64).tolist()]
    l2 = mp.mpf(float(length_scale)) ** 2

    def k(a, b):
        return 1 / mp.sqrt(sum((ai - bi) ** 2 for ai, bi in zip(a, b, strict=True)) + l2)

    n = len(Xm)
    G = mp.matrix(n, n)
    for i in range(n):
        for j in range(i, n):
            G[i, j] = G[j, i] = k(Xm[i], Xm[j])
        G[i, i] += mp.mpf(float(noise)) ** 2
    b = mp.cholesky_solve(G, mp.matrix([mp.mpf(float(v)) - mp.mpf(m) for v in y]))
    Qm = [[mp.mpf(v) for v in q] for q in np.asarray(Q, np.float64).tolist()]
    return np.asarray([float(mp.mpf(m) + sum(k(q, Xm[i]) * b[i] for i in range(n))) for q in Qm])
