"""Shared helpers for the benchmark scripts in this folder (not a benchmark itself).

Import it from a script in ``benchmarks/`` (the script's folder is on ``sys.path`` when run as
``python benchmarks/<script>.py``)::

    from _common import Bench, compile_seconds, time_calls

What it provides:

* :func:`compile_seconds`: lower + compile time of a jitted function, measured apart from the run
  (``jax.jit(f).lower(*args).compile()``), returning the compiled executable too;
* :func:`time_calls`: warm-up, then the median (and spread) over repeats, each call blocked until
  its result is ready; an optional untimed ``setup`` makes fresh arguments for every call (needed
  when a function donates its input);
* :func:`time_chain`: the per-call times of a loop that feeds each result back in (``state =
  f(state, *inputs[i])``), the way an update loop runs a donated function;
* :func:`hlo_big_copies`: ``copy``/``transpose`` instructions of a given shape in compiled HLO text;
* :func:`machine_info`, :func:`print_table`, :func:`write_json`, :class:`Bench` (progress lines,
  load-average bookkeeping and the JSON envelope every benchmark writes).
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import math
import os
import platform
import re
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

LOAD_WARN = 1.5  # 1-minute load average above which timings on a 2-core machine are suspect


# ----------------------------------------------------------------------------------------------
# timing


@dataclasses.dataclass(frozen=True)
class Timing:
    """Summary of repeated measurements, in seconds."""

    median: float
    min: float
    max: float
    q1: float
    q3: float
    repeats: int
    samples: tuple[float, ...] = ()

    @classmethod
    def of(cls, samples: Sequence[float]) -> Timing:
        s = sorted(float(t) for t in samples)
        if not s:
            raise ValueError("no samples")
        q = np.quantile(s, [0.25, 0.75]) if len(s) > 1 else (s[0], s[0])
        return cls(statistics.median(s), s[0], s[-1], float(q[0]), float(q[1]), len(s), tuple(s))

    @property
    def spread(self) -> float:
        """Interquartile range relative to the median (0 for a single sample)."""
        return (self.q3 - self.q1) / self.median if self.median > 0 else 0.0

    def as_dict(self, samples: bool = True) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["samples"] = list(self.samples) if samples else None
        d["spread"] = self.spread
        return d


def block(tree: Any) -> Any:
    """Wait for every JAX array in ``tree`` (numpy values pass through)."""
    return jax.block_until_ready(tree)


def compile_seconds(jitted, *args, **kwargs) -> tuple[float, float, Any]:
    """Time ``jitted.lower(*args, **kwargs)`` and ``.compile()`` separately.

    Returns:
        ``(lower_seconds, compile_seconds, compiled)``. The compiled executable can be called
        with the same (non-static) arguments; note that ``jax.jit``'s own cache is separate, so
        the first plain call of ``jitted`` compiles again (warm-up absorbs that).
    """
    t0 = time.perf_counter()
    lowered = jitted.lower(*args, **kwargs)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    return t1 - t0, t2 - t1, compiled


def time_calls(
    fn: Callable[..., Any],
    args: Sequence[Any] = (),
    *,
    repeats: int = 10,
    warmup: int = 2,
    setup: Callable[[], Sequence[Any]] | None = None,
    max_seconds: float | None = None,
) -> Timing:
    """Median over ``repeats`` calls of ``fn(*args)``, each blocked until its result is ready.

    Args:
        fn: the function (jitted or not).
        args: its arguments, reused for every call (ignored when ``setup`` is given).
        repeats: timed calls.
        warmup: untimed calls first (compilation, caches, allocator).
        setup: untimed, called before every call (warm-up included) to make fresh arguments,
            e.g. copies of a state that ``fn`` donates. Its result is blocked on before timing.
        max_seconds: stop repeating once the timed calls have taken this long (at least one).
    """
    samples: list[float] = []
    spent = 0.0
    for k in range(warmup + repeats):
        a = block(tuple(setup())) if setup is not None else tuple(args)
        t0 = time.perf_counter()
        block(fn(*a))
        dt = time.perf_counter() - t0
        if k >= warmup:
            samples.append(dt)
            spent += dt
            if max_seconds is not None and spent >= max_seconds:
                break
    return Timing.of(samples)


def time_chain(
    step: Callable[..., Any], state: Any, inputs: Iterable[Sequence[Any]]
) -> tuple[Timing, Any]:
    """Per-call times of ``state = step(state, *inp)`` over ``inputs`` (no warm-up inside).

    The state is fed back in, so a function jitted with ``donate_argnums=0`` updates its buffers
    in place as in a user's loop. Warm the function up on a separate state first.

    Returns:
        ``(timing, final_state)``.
    """
    samples = []
    state = block(state)
    for inp in inputs:
        t0 = time.perf_counter()
        state = block(step(state, *inp))
        samples.append(time.perf_counter() - t0)
    return Timing.of(samples), state


def loglog_slope(x: Sequence[float], y: Sequence[float]) -> float:
    """Least-squares slope of ``log y`` against ``log x`` (the growth exponent)."""
    lx, ly = np.log(np.asarray(x, float)), np.log(np.asarray(y, float))
    return float(np.polyfit(lx, ly, 1)[0])


# ----------------------------------------------------------------------------------------------
# compiled code inspection


_INSTR = re.compile(
    r"%(?P<name>[\w.\-]+) = (?P<dtype>\w+)\[(?P<dims>[\d,]*)\]\S* (?P<op>[\w\-]+)\("
)


def hlo_big_copies(hlo_text: str, shape: Sequence[int], ops=("copy", "transpose")) -> list[str]:
    """Instructions ``ops`` whose result has exactly ``shape``, anywhere in compiled HLO text.

    Searches fusion bodies too (a transpose fused into a loop fusion still moves the whole array).
    Returns the matching instruction lines, shortened.
    """
    dims = ",".join(str(int(s)) for s in shape)
    hits = []
    for line in hlo_text.splitlines():
        m = _INSTR.search(line)
        if m and m.group("dims") == dims and m.group("op") in ops:
            hits.append(line.strip()[:160])
    return hits


def hlo_aliased_params(hlo_text: str) -> str:
    """The body of the ``input_output_alias={...}`` clause of the module header ('' if none)."""
    head = hlo_text.split("\n", 1)[0]
    key = "input_output_alias={"
    start = head.find(key)
    if start < 0:
        return ""
    depth, i = 1, start + len(key)
    while i < len(head) and depth:
        depth += {"{": 1, "}": -1}.get(head[i], 0)
        i += 1
    return head[start + len(key) : i - 1].strip()


def hlo_op_summary(line: str) -> str:
    """``'transpose (jit(f)/gather)'`` from an HLO instruction line."""
    m = _INSTR.search(line)
    op = m.group("op") if m else "?"
    name = re.search(r'op_name="([^"]+)"', line)
    return f"{op} ({name.group(1)})" if name else op


# ----------------------------------------------------------------------------------------------
# the machine


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _cpu_flags() -> list[str]:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                flags = line.split(":", 1)[1].split()
                return sorted(f for f in flags if f.startswith(("avx", "fma")))
    except OSError:
        pass
    return []


def _version(mod: str) -> str | None:
    try:
        return __import__(mod).__version__
    except Exception:  # noqa: BLE001  (any import problem: just not recorded)
        return None


def _blas(mod: str) -> str | None:
    """Name and version of the BLAS a package was built against (numpy/scipy >= 1.25 style)."""
    try:
        cfg = __import__(mod).show_config(mode="dicts")
        blas = cfg["Build Dependencies"]["blas"]
        return f"{blas.get('name')} {blas.get('version')}"
    except Exception:  # noqa: BLE001  (older versions: not recorded)
        return None


def load_average() -> list[float]:
    """``os.getloadavg()`` as a list (1, 5, 15 minutes); NaNs where unavailable."""
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:
        return [math.nan] * 3


def code_version(root: Path | None = None) -> dict[str, Any]:
    """The git commit of the checkout a benchmark runs from and whether its tracked files had
    changes (``dirty``), so that results recorded by different code can be told apart (a
    change of the native kernels' rounding makes later runs diverge from the records); both
    None outside a git checkout or without git."""
    root = Path(__file__).resolve().parent.parent if root is None else Path(root)

    def git(*args: str) -> str | None:
        try:
            out = subprocess.run(
                ["git", "-C", str(root), *args], capture_output=True, text=True, timeout=10
            )
        except (OSError, subprocess.SubprocessError):
            return None
        return out.stdout.strip() if out.returncode == 0 else None

    commit = git("rev-parse", "HEAD")
    status = git("status", "--porcelain", "--untracked-files=no") if commit else None
    return {"commit": commit, "dirty": None if status is None else bool(status)}


def machine_info() -> dict[str, Any]:
    """CPU, memory, software versions, the JAX/BLAS thread settings and the code version
    (:func:`code_version`) of this run."""
    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:
        affinity = None
    try:
        mem_gb = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    except (ValueError, OSError, AttributeError):
        mem_gb = None
    env_keys = (
        "XLA_FLAGS",
        "JAX_ENABLE_X64",
        "OMP_NUM_THREADS",
        "OPENBLAS_NUM_THREADS",
        "MKL_NUM_THREADS",
    )
    return {
        "cpu_count": os.cpu_count(),
        "cpu_affinity": affinity,
        "cpu_model": _cpu_model(),
        "cpu_flags": _cpu_flags(),
        "memory_gb": None if mem_gb is None else round(mem_gb, 1),
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "jax": jax.__version__,
        "jaxlib": _version("jaxlib"),
        "numpy": np.__version__,
        "scipy": _version("scipy"),
        "blas_numpy": _blas("numpy"),
        "blas_scipy": _blas("scipy"),
        "jax_backend": jax.default_backend(),
        "jax_devices": [str(d) for d in jax.devices()],
        "jax_enable_x64": bool(jax.config.jax_enable_x64),
        "env": {k: os.environ[k] for k in env_keys if k in os.environ},
        "code": code_version(),
    }


# ----------------------------------------------------------------------------------------------
# output


def fmt_seconds(t: float | None) -> str:
    """A time with a unit that keeps 3 significant digits (``'-'`` for None/NaN)."""
    if t is None or not math.isfinite(t):
        return "-"
    for unit, scale in (("s", 1.0), ("ms", 1e-3), ("us", 1e-6)):
        if abs(t) >= scale or unit == "us":
            v = t / scale
            return f"{v:.3g} {unit}" if v < 1000 else f"{v:.0f} {unit}"
    return f"{t:.3g} s"


def print_table(rows: Sequence[dict[str, Any]], columns: Sequence[str], title: str = "") -> str:
    """Print rows (dicts) as an aligned text table of ``columns``; returns the text.

    Floats are printed with 4 significant digits; use strings for anything formatted otherwise.
    """

    def cell(v: Any) -> str:
        if v is None:
            return "-"
        if isinstance(v, float):
            return "-" if not math.isfinite(v) else f"{v:.4g}"
        return str(v)

    body = [[cell(r.get(c)) for c in columns] for r in rows]
    widths = [max([len(c)] + [len(b[i]) for b in body]) for i, c in enumerate(columns)]
    numeric = [
        all(_looks_numeric(b[i]) for b in body if b[i] != "-") and any(b[i] != "-" for b in body)
        for i in range(len(columns))
    ]

    def fmt(vals):
        return "  ".join(
            v.rjust(w) if num else v.ljust(w)
            for v, w, num in zip(vals, widths, numeric, strict=True)
        ).rstrip()

    lines = []
    if title:
        lines.append(title)
    lines.append(fmt(columns))
    lines.append("  ".join("-" * w for w in widths))
    lines.extend(fmt(b) for b in body)
    text = "\n".join(lines)
    print(text, flush=True)
    return text


def _looks_numeric(s: str) -> bool:
    head = s.split(" ")[0].rstrip("x%")
    try:
        float(head)
    except ValueError:
        return False
    return True


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, Timing):
        return obj.as_dict()
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return _jsonable(dataclasses.asdict(obj))
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.generic | np.ndarray) or (hasattr(obj, "__array__") and obj.ndim == 0):
        return _jsonable(np.asarray(obj).tolist())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, str | int | float | bool) or obj is None:
        return obj
    return str(obj)


def write_json(path: str | Path, payload: Any) -> Path:
    """Write ``payload`` (dicts, lists, numbers, :class:`Timing`, numpy values) as JSON,
    atomically (:func:`jaxgpis.io.atomic_write`: a killed benchmark leaves the old file)."""
    from jaxgpis.io import atomic_write

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write(path, json.dumps(_jsonable(payload), indent=1) + "\n")


class Bench:
    """Progress lines, load-average bookkeeping and the JSON envelope of one benchmark run.

    Example::

        bench = Bench("update_latency", quick=args.quick)
        bench.progress("n=256 float64: add ...")
        ...
        bench.finish(results, out_path)
    """

    def __init__(self, name: str, **config: Any):
        self.name = name
        self.config = config
        self.t0 = time.perf_counter()
        self.started = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
        self.machine = machine_info()
        self.load_start = load_average()
        self.load_samples: list[tuple[float, list[float]]] = []
        self.warnings: list[str] = []
        self.progress(
            f"{name}: {self.machine['cpu_count']} CPUs ({self.machine['cpu_model']}), "
            f"jax {self.machine['jax']}, numpy {self.machine['numpy']}, "
            f"load average {self.load_start}"
        )
        self.check_load("start")

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def progress(self, msg: str) -> None:
        print(f"[{self.elapsed():7.1f}s] {msg}", flush=True)

    def check_load(self, where: str) -> list[float]:
        """Sample the load average; warn (once per place) when it exceeds :data:`LOAD_WARN`."""
        la = load_average()
        self.load_samples.append((round(self.elapsed(), 1), la))
        if la[0] > LOAD_WARN:
            w = (
                f"WARNING: load average {la[0]:.2f} > {LOAD_WARN} at {where}: other jobs share "
                f"this {self.machine['cpu_count']}-core machine, timings are inflated"
            )
            self.warnings.append(w)
            print(w, flush=True)
        return la

    def finish(self, results: dict[str, Any], out: str | Path) -> Path:
        """Record the end load average and write ``{meta..., results}`` to ``out``."""
        load_end = self.check_load("end")
        payload = {
            "benchmark": self.name,
            "started_utc": self.started,
            "wall_seconds": round(self.elapsed(), 2),
            "config": self.config,
            "machine": self.machine,
            "load_average_start": self.load_start,
            "load_average_end": load_end,
            "load_samples": self.load_samples,
            "warnings": self.warnings,
            "results": results,
        }
        path = write_json(out, payload)
        self.progress(f"wrote {path}")
        return path
