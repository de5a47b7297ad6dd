"""Test configuration: float64 is enabled so both dtypes can be tested side by side.

Functions under test must preserve the dtype of their inputs; float32 tests pass float32 arrays.
"""

import os

# One OpenBLAS thread: the BLAS/LAPACK calls of numpy, scipy and XLA:CPU oversubscribe the two
# cores otherwise (Cholesky factorisations measured 10-60x slower under load). Set before numpy
# is imported; an explicit setting in the environment wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
# No disk cache of mesh grids (jaxgpis.shapes.mesh_grid): the tests build what they test and
# write nothing outside their temporary folders (the cache's own tests point it at tmp_path).
os.environ.setdefault("JAXGPIS_CACHE_DIR", "off")


def _share_compilations() -> None:
    """One persistent XLA compilation cache for the whole test run.

    Many test files compile the same programs (an exploration of the box, the rollout of a
    scene, the CLI's subprocesses): with a cache directory shared by the pytest-xdist workers
    and every subprocess they start, each program is compiled once per run. The directory is
    new for every run (made by the first process, inherited through the environment, removed
    at the end), so no entry outlives the jax/jaxlib that wrote it. ``JAXGPIS_TEST_JIT_CACHE=0``
    turns it off.
    """
    if os.environ.get("JAXGPIS_TEST_JIT_CACHE", "1") == "0":
        return
    if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
        import tempfile

        os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="jaxgpis-jit-cache-")
        os.environ["JAXGPIS_TEST_JIT_CACHE_OWNER"] = str(os.getpid())
    # cache every program that took more than 0.2 s to compile (the default, 1 s, would miss
    # most of the suite's small programs; smaller ones cost more to store than to rebuild)
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.2")
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")


_share_compilations()


def _cheap_compiles() -> None:
    """Compile the suite's programs with LLVM's cheap pipeline (about a third less CPU).

    The default suite is mostly compilation: hundreds of small programs, each run for
    milliseconds. ``--xla_backend_optimization_level=0`` and
    ``--xla_llvm_disable_expensive_passes`` cut the CPU time of compile-bound files by 13-37 %
    (measured on tests/test_gpis_prior.py, test_physics_guards.py, test_kinematic.py); the
    numerics are IEEE either way (XLA:CPU does not enable fast math) and the tolerances are
    unchanged. The slow suite (``python3 dev.py test-slow``) and the benchmarks use XLA's
    default pipeline, as users do; ``JAXGPIS_TEST_XLA_OPT=1`` does here too.
    """
    if os.environ.get("JAXGPIS_TEST_XLA_OPT", "0") == "1":
        return
    flags = os.environ.get("XLA_FLAGS", "")
    for flag in ("--xla_backend_optimization_level=0", "--xla_llvm_disable_expensive_passes=true"):
        if flag.split("=")[0] not in flags:
            flags = f"{flags} {flag}".strip()
    os.environ["XLA_FLAGS"] = flags


_cheap_compiles()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
import pytest  # noqa: E402

#: XLA's own defaults, for the few programs the suite runs long enough for optimisation to pay
XLA_DEFAULT_PIPELINE = {
    "xla_backend_optimization_level": 2,
    "xla_llvm_disable_expensive_passes": False,
}


def _optimise_the_hot_programs() -> None:
    """The simulator's superquadric prior fit (8 starts x 40 Levenberg-Marquardt steps on 1,536
    padded rows, re-run every 0.25 m of a prior-model run) is compiled with XLA's default
    pipeline, as users get it: under the cheap pipeline a fit ran 3.3x slower (1.8 vs 0.54 s on
    the box's data, about the same compile time); the shape-claims box fixture went 64 -> 52 s.
    (On the simulator's top-level jit: ``compiler_options`` cannot go on a nested one.)"""
    if os.environ.get("JAXGPIS_TEST_XLA_OPT", "0") == "1":
        return
    from jaxgpis.sim import kinematic

    kinematic.prior_fit = jax.jit(kinematic.fit_prior_padded, compiler_options=XLA_DEFAULT_PIPELINE)


_optimise_the_hot_programs()

# Tolerances keyed by dtype: (rtol, atol) for comparisons against float64 numpy references.
TOL = {np.float32: (2e-3, 2e-4), np.float64: (1e-8, 1e-10)}


@pytest.fixture(params=[np.float32, np.float64], ids=["f32", "f64"])
def dtype(request):
    return request.param


@pytest.fixture
def tol(dtype):
    return TOL[dtype]


# --- shared by tests/test_rollout.py and tests/test_rollout_batch.py: one compilation of the
# single-run program per session instead of one per module (each costs 30-80 s on 2 cores).
ROLLOUT_DURATION = 2.0


@pytest.fixture(scope="session")
def scene():
    from jaxgpis.shapes import Box
    from jaxgpis.sim.physics.scene import make_scene

    return make_scene(Box(size=(0.2, 0.2, 0.2)), probe_start=(0.16, 0.0, 0.0))


@pytest.fixture(scope="session")
def cfg():
    from jaxgpis.sim.physics.config import RolloutConfig

    return RolloutConfig(duration=ROLLOUT_DURATION)


@pytest.fixture(scope="session")
def run(scene, cfg):
    from jaxgpis.sim.physics.mjx_loop import rollout

    return jax.tree.map(np.asarray, rollout(scene, cfg, jax.random.key(1)))


def pytest_unconfigure(config):
    """Remove the run's compilation cache (only the process that made it does)."""
    if os.environ.get("JAXGPIS_TEST_JIT_CACHE_OWNER") == str(os.getpid()):
        import shutil

        shutil.rmtree(os.environ["JAX_COMPILATION_CACHE_DIR"], ignore_errors=True)


#: the files that take longest (``dev.py test`` prints the slowest tests), first: ``dev.py test``
#: hands whole files to the two xdist workers in collection order (``--dist loadfile``), so a
#: long file collected last would run alone at the end (measured: 15.7 min with the shape
#: claims, alphabetically late, running last; longest-first is the classic fix)
LONGEST_FIRST = (  # measured 2026-12-18 (--durations=0, seconds per file on one worker)
    "test_shape_claims.py",  # 112
    "test_gpis_prior.py",  # 74
    "test_priors.py",  # 65
    "test_gpis.py",  # 63
    "test_kinematic.py",  # 56
    "test_cli.py",  # 48
    "test_scaling.py",  # 48
    "test_models.py",  # 47
    "test_physics_defaults.py",  # 44
    "test_physics_policy.py",  # 40
    "test_physics_guards.py",  # 40
    "test_learn.py",  # 40
    "test_rollout_batch.py",  # 35
    "test_gradient_obs.py",  # 31
    "test_shapes_mesh.py",  # 31
    "test_readme.py",  # 29
    "test_add_with_jets.py",  # 23
    "test_streaming.py",  # 21
    "test_sharding.py",  # 20
)


def pytest_collection_modifyitems(config, items):
    """Collect the longest files first (a stable sort: the order inside a file is kept)."""
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda it: rank.get(it.path.name, len(rank)))
