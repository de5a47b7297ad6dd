"""Build, load and register the native XLA:CPU kernels of :mod:`jaxgpis.gpis.triangular`.

The kernels are one C11 file beside this module (``_triangular.c``) written against the C ABI of
the XLA FFI (``xla/ffi/api/c_api.h``, shipped with jaxlib: ``jax.ffi.include_dir()``). On first
use it is compiled with the system C compiler (``$CC`` or ``cc``) into a cache folder
(``$JAXGPIS_CACHE_DIR`` unless it says the caches are off -- ``0``, ``off``, ``none`` -- else
``$XDG_CACHE_HOME/jaxgpis``, else ``~/.cache/jaxgpis``), under a
name keyed by the source, the compiler, the flags and the jaxlib version, so a later process
loads it in milliseconds. The library is written to a temporary file and renamed into place, so
concurrent processes (pytest-xdist workers) never load a half-written one.

Wide multi-right-hand-side solves call BLAS ``trsm`` through the function pointers that
``scipy.linalg.cython_blas`` exports (the same BLAS jaxlib's own LAPACK kernels use).

``JAXGPIS_TRIANGULAR=xla`` skips all of this (the pure-XLA fallback); ``=native`` makes a failed
build an error instead of a silent fallback.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

import jax
import jaxlib

__all__ = ["TARGETS", "available", "build_error", "load"]

SOURCE = Path(__file__).with_name("_triangular.c")
ABI_VERSION = 2
TARGETS = {
    "solve_lower": "jaxgpis_solve_lower",
    "solve_upper": "jaxgpis_solve_upper",
    "chol_delete": "jaxgpis_chol_delete",
    "set_columns": "jaxgpis_set_columns",
}
_FLAGS = ["-O2", "-std=c11", "-ffp-contract=fast", "-shared", "-fPIC", "-Wno-psabi"]

_lock = threading.Lock()
_state: dict = {"lib": None, "error": None, "tried": False}


def _mode() -> str:
    mode = os.environ.get("JAXGPIS_TRIANGULAR", "auto").strip().lower()
    if mode not in ("auto", "native", "xla"):
        raise ValueError(f"JAXGPIS_TRIANGULAR must be 'auto', 'native' or 'xla', got {mode!r}")
    return mode


def _cache_dir() -> Path:
    explicit = os.environ.get("JAXGPIS_CACHE_DIR")
    # "", "0", "off", "none" turn the data caches off (jaxgpis.shapes.mesh_grid.cache_dir); the
    # compiled kernels still need a home, so they go to the default one (before, "off" was
    # taken as a folder name relative to the working directory)
    if explicit and explicit.strip().lower() not in ("0", "off", "none"):
        return Path(explicit)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "jaxgpis"


def _compiler() -> str | None:
    cc = os.environ.get("CC", "cc")
    return shutil.which(cc) or shutil.which("gcc") or shutil.which("clang")


def _compile(cc: str, out: Path, extra: list[str]) -> None:
    include = jax.ffi.include_dir()
    fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=f".{out.stem}.tmp-", suffix=".so")
    os.close(fd)
    try:
        cmd = [cc, *_FLAGS, *extra, f"-I{include}", str(SOURCE), "-o", tmp, "-lm"]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        if proc.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} failed:\n{proc.stderr.strip()[-2000:]}")
        os.replace(tmp, out)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _build() -> ctypes.CDLL:
    cc = _compiler()
    if cc is None:
        raise RuntimeError("no C compiler found (set $CC)")
    src = SOURCE.read_bytes()
    folder = _cache_dir()
    folder.mkdir(parents=True, exist_ok=True)
    errors = []
    # target_clones (an x86-64-v3 variant picked at load time) first, the same as 'haswell' for
    # older compilers, plain C if both are refused
    for extra in ([], ["-DJAXGPIS_CLONES_HASWELL"], ["-DJAXGPIS_NO_CLONES"]):
        key = hashlib.sha256(
            b"\0".join(
                [src, cc.encode(), " ".join(_FLAGS + extra).encode(), jaxlib.__version__.encode()]
            )
            + sys.platform.encode()
        ).hexdigest()[:16]
        out = folder / f"libjaxgpis_triangular-{key}.so"
        try:
            if not out.exists():
                _compile(cc, out, extra)
            lib = ctypes.CDLL(str(out))
            if lib.jaxgpis_tri_abi_version() != ABI_VERSION:
                raise RuntimeError(f"{out}: ABI version mismatch")
            return lib
        except (OSError, RuntimeError, subprocess.SubprocessError) as e:
            errors.append(str(e))
    raise RuntimeError("; ".join(errors))


def _capsule_pointer(capsule) -> int:
    api = ctypes.pythonapi
    api.PyCapsule_GetName.restype = ctypes.c_char_p
    api.PyCapsule_GetName.argtypes = [ctypes.py_object]
    api.PyCapsule_GetPointer.restype = ctypes.c_void_p
    api.PyCapsule_GetPointer.argtypes = [ctypes.py_object, ctypes.c_char_p]
    return api.PyCapsule_GetPointer(capsule, api.PyCapsule_GetName(capsule))


def _set_blas(lib: ctypes.CDLL) -> None:
    try:
        from scipy.linalg import cython_blas

        d = _capsule_pointer(cython_blas.__pyx_capi__["dtrsm"])
        s = _capsule_pointer(cython_blas.__pyx_capi__["strsm"])
    except Exception:  # noqa: BLE001 - no SciPy BLAS: the kernels solve wide blocks themselves
        d = s = None
    lib.jaxgpis_tri_set_blas.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
    lib.jaxgpis_tri_set_blas(d, s)


def load() -> ctypes.CDLL | None:
    """The loaded, registered library, or None when the native path is off or failed to build.

    Thread-safe; builds at most once per process. With ``JAXGPIS_TRIANGULAR=native`` a failure
    raises ``RuntimeError``.
    """
    mode = _mode()
    if mode == "xla":
        return None
    with _lock:
        if not _state["tried"]:
            _state["tried"] = True
            try:
                lib = _build()
                _set_blas(lib)
                for symbol in TARGETS.values():
                    fn = getattr(lib, symbol)
                    jax.ffi.register_ffi_target(symbol, jax.ffi.pycapsule(fn), platform="cpu")
                _state["lib"] = lib
            except Exception as e:  # noqa: BLE001 - reported by build_error(), fallback used
                _state["error"] = f"{type(e).__name__}: {e}"
    if _state["lib"] is None and mode == "native":
        raise RuntimeError(f"jaxgpis native triangular kernels unavailable: {_state['error']}")
    return _state["lib"]


def available() -> bool:
    """True when the native kernels are built and registered (builds them on first call)."""
    return load() is not None


def build_error() -> str | None:
    """Why the native kernels are unavailable (None when they are, or were not tried)."""
    return _state["error"]
