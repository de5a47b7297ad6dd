"""The memory budget: calls that would allocate more are refused before they allocate.

A GPIS of capacity ``c`` holds a ``c x c`` factor, a mesh of resolution ``r`` a ``(r+1)^3``
grid: a careless argument (``capacity=10**7``, ``resolution=100000``) asks for terabytes, and
without a check XLA or NumPy either dies with an unhelpful allocation error or, worse, runs for
minutes before it does. Every such entry point estimates its peak memory first and calls
:func:`check_memory`, which raises :class:`MemoryBudgetError` (a ``ValueError``) naming the
memory it would need, the budget and the argument to change.

The budget is, in bytes:

* the environment variable ``JAXGPIS_MEMORY_BUDGET`` if set (a number of bytes, or with a
  suffix ``K``, ``M``, ``G``, ``T``: ``"24G"``), read at every check;
* otherwise :data:`DEFAULT_FRACTION` of the machine's physical memory (``os.sysconf``), or
  :data:`FALLBACK_BUDGET` where that is unknown.

Checked today: :func:`jaxgpis.init`, :func:`jaxgpis.fit`, :func:`jaxgpis.resize` and
:func:`jaxgpis.ensure_capacity` (``capacity``: the factor and the buffers),
:func:`jaxgpis.extract_mesh` and :func:`jaxgpis.surface.evaluate_grid` (``resolution``: the
grid, its refinement masks and marching cubes). :func:`jaxgpis.sim.kinematic.explore` checks its
rows (``budget`` / ``spacing``) against ``MAX_ROWS`` and its meshes against ``MAX_RESOLUTION``
first. The estimates are of the large arrays only, so the budget is an upper limit on those, not
on the whole process.
"""

from __future__ import annotations

import math
import os

__all__ = [
    "DEFAULT_FRACTION",
    "ENV_VAR",
    "FALLBACK_BUDGET",
    "MemoryBudgetError",
    "check_memory",
    "format_bytes",
    "memory_budget",
]

ENV_VAR = "JAXGPIS_MEMORY_BUDGET"
DEFAULT_FRACTION = 0.5  #: share of the physical memory one call may plan to use
FALLBACK_BUDGET = 8 << 30  #: bytes, where the physical memory cannot be read
_SUFFIX = {"": 1, "B": 1, "K": 1 << 10, "M": 1 << 20, "G": 1 << 30, "T": 1 << 40}


class MemoryBudgetError(ValueError):
    """A call would allocate more than the memory budget (see :func:`memory_budget`)."""


def _physical_memory() -> int | None:
    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):  # pragma: no cover - not POSIX
        return None


def memory_budget() -> int:
    """The budget in bytes: ``$JAXGPIS_MEMORY_BUDGET``, else half the physical memory.

    Raises:
        ValueError: the environment variable is set but is not a positive size.
    """
    text = os.environ.get(ENV_VAR, "").strip()
    if text:
        num, unit = text.rstrip("KMGTBkmgtb"), text[len(text.rstrip("KMGTBkmgtb")) :].upper()
        unit = unit[:-1] if unit.endswith("B") and len(unit) > 1 else unit
        try:
            value = float(num) * _SUFFIX[unit]
        except (ValueError, KeyError):
            value = math.nan
        if not (math.isfinite(value) and value > 0):
            raise ValueError(
                f"{ENV_VAR} must be a positive number of bytes (e.g. 8G), got {text!r}"
            )
        return int(value)
    phys = _physical_memory()
    return int(DEFAULT_FRACTION * phys) if phys else FALLBACK_BUDGET


def format_bytes(n: float) -> str:
    """``1.5 GiB``, ``800 TiB``, ``12 MiB`` (binary units)."""
    for unit, size in (("TiB", 1 << 40), ("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{int(n)} B"


def check_memory(
    nbytes: float, what: str, change: str, error: type[Exception] = MemoryBudgetError
) -> None:
    """Refuse a call that would need ``nbytes`` of memory beyond the budget.

    Args:
        nbytes: the estimated peak of the call's large arrays.
        what: the call and its arguments, e.g. ``"extract_mesh: resolution 100000"``.
        change: the advice, e.g. ``"lower resolution"``.
        error: the exception raised; it is made a subclass of both ``error`` and
            :class:`MemoryBudgetError` so callers can catch either.

    Raises:
        MemoryBudgetError: ``"<what> needs about <n> GiB, more than the memory budget of <b> GiB
            (set JAXGPIS_MEMORY_BUDGET to change it): <change>"``.
    """
    budget = memory_budget()
    if nbytes <= budget:
        return
    cls = error if issubclass(error, MemoryBudgetError) else _combined(error)
    raise cls(
        f"{what} needs about {format_bytes(nbytes)}, more than the memory budget of "
        f"{format_bytes(budget)} (set {ENV_VAR} to change it): {change}"
    )


_COMBINED: dict[type, type] = {}


def _combined(error: type[Exception]) -> type[Exception]:
    if error not in _COMBINED:
        _COMBINED[error] = type(error.__name__, (error, MemoryBudgetError), {})
    return _COMBINED[error]
