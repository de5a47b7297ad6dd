"""Load a script of ``benchmarks/`` as a module in the test process (not a test file).

The scripts import their siblings (``_common``, ``shapes``) from their own folder, which is on
``sys.path`` only when they run as ``python benchmarks/<script>.py``; some turn float64 on when
imported (for their runs). :func:`load` gives the folder for the import and puts the x64 setting
back, so a test file that uses a script passes alone and leaves the session's dtype alone.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import jax

BENCHMARKS = Path(__file__).resolve().parent.parent / "benchmarks"


def load(script: str, name: str | None = None) -> ModuleType:
    """``benchmarks/<script>.py`` as a fresh module named ``name`` (default ``bench_<script>``)."""
    x64 = jax.config.jax_enable_x64
    spec = importlib.util.spec_from_file_location(
        name or f"bench_{script}", BENCHMARKS / f"{script}.py"
    )
    mod = importlib.util.module_from_spec(spec)
    sys.path.insert(0, str(BENCHMARKS))
    try:
        spec.loader.exec_module(mod)
    finally:
        sys.path.remove(str(BENCHMARKS))
        jax.config.update("jax_enable_x64", x64)
    return mod
