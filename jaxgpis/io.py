"""Files that cannot half-happen: atomic writes, an fsync'd run log, and clear errors on garbage.

Every file the CLI, :mod:`jaxgpis.experiments`, :mod:`jaxgpis.plot` and :mod:`jaxgpis.report`
write goes through :func:`atomic_write`: the data go to a temporary file in the same folder, which
is flushed, fsync'd and then renamed over the target with ``os.replace`` (atomic on POSIX and
Windows), so a reader sees either the old file or the complete new one, never a partial file.

The run log (:func:`append_jsonl`) is the resume point of ``jaxgpis explore`` and of
``benchmarks/shapes.py``: one JSON object per checkpoint (``"kind": "checkpoint"``) and per
finished run (``"kind": "run"``), appended and fsync'd as each is taken, so a killed run keeps
every checkpoint it completed. :func:`read_jsonl` ignores a
trailing line that was cut off by a kill (no final newline) and raises on garbage elsewhere.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ["FileFormatError", "append_jsonl", "atomic_write", "check_writable_dir", "read_json"]
__all__ += ["json_safe", "read_jsonl", "remove_stale_temporaries"]


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


_UMASK = _umask()
_TMP = ".tmp-"  # temporary files are named ".<stem>.tmp-<random><suffix>"


class FileFormatError(ValueError):
    """A file written by jaxgpis (JSON, JSON lines) holds something it cannot parse."""


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # pragma: no cover - e.g. Windows, where directories cannot be opened
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover - some filesystems refuse fsync on directories
        pass
    finally:
        os.close(fd)


def atomic_write(path: str | Path, data: str | bytes | Callable[[Path], Any]) -> Path:
    """Write ``path`` atomically: a temporary file beside it, fsync, then ``os.replace``.

    Args:
        path: the target file; its folder must exist.
        data: the contents (``str`` is written as UTF-8), or a callback ``f(tmp_path)`` that
            writes the file itself (e.g. ``fig.savefig`` or :func:`jaxgpis.write_ply`). The
            temporary name keeps the target's suffix, so writers that pick the format from the
            extension (matplotlib, trimesh) still do.

    Returns:
        ``path`` as a :class:`~pathlib.Path`.

    Raises:
        Whatever the write raises; the temporary file is removed and ``path`` is unchanged.
    """
    path = Path(path)
    prefix = f".{path.stem}{_TMP}"
    fd, tmp_name = tempfile.mkstemp(dir=path.parent, prefix=prefix, suffix=path.suffix)
    tmp = Path(tmp_name)
    try:
        if callable(data):
            os.close(fd)
            fd = -1
            data(tmp)
        else:
            with os.fdopen(fd, "wb") as fh:
                fd = -1
                fh.write(data.encode() if isinstance(data, str) else data)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; give the file the usual mode
        os.replace(tmp, path)
    except BaseException:
        if fd >= 0:
            os.close(fd)
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)
    return path


def remove_stale_temporaries(folder: str | Path) -> int:
    """Delete the temporary files that killed :func:`atomic_write` calls left in ``folder``.

    Returns:
        How many were removed. Call it only when no other process writes to ``folder``.
    """
    n = 0
    for p in Path(folder).glob(f".*{_TMP}*"):
        if p.is_file():
            p.unlink(missing_ok=True)
            n += 1
    return n


def json_safe(obj: Any) -> Any:
    """``obj`` as strict JSON data: NaN and infinities become ``None`` (JSON ``null``), NumPy
    scalars and arrays become Python numbers and lists. For files other programs read (a
    summary with ``Infinity`` in it is not JSON to most parsers)."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if hasattr(obj, "tolist") and not isinstance(obj, (str, bytes)):  # NumPy scalar or array
        return json_safe(obj.tolist())
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    return obj


def append_jsonl(path: str | Path, record: dict) -> None:
    """Append one JSON object as a line to ``path`` and fsync it (a durable log entry)."""
    line = json.dumps(record, allow_nan=True, separators=(",", ":")) + "\n"
    with open(path, "a", encoding="utf-8") as fh:
        fh.write(line)
        fh.flush()
        os.fsync(fh.fileno())


def read_jsonl(path: str | Path) -> list[dict]:
    """The objects of a JSON-lines log; a last line cut off by a kill is dropped.

    Raises:
        FileFormatError: a complete line (one that ends in a newline) is not a JSON object.
    """
    path = Path(path)
    if not path.exists():
        return []
    text = path.read_text(encoding="utf-8", errors="replace")
    lines = text.split("\n")
    complete, tail = lines[:-1], lines[-1]  # tail: text after the last newline (cut off)
    out = []
    for i, line in enumerate(complete, 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError as e:
            raise FileFormatError(f"{path}, line {i}: not a JSON object ({e.msg})") from None
        if not isinstance(rec, dict):
            raise FileFormatError(f"{path}, line {i}: expected a JSON object")
        out.append(rec)
    del tail  # a partial last record: the run it describes is not finished
    return out


def read_json(path: str | Path) -> Any:
    """Read a JSON file written by jaxgpis, with a clear error on a missing or garbage file."""
    path = Path(path)
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FileFormatError(f"{path}: no such file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise FileFormatError(f"{path}: not a JSON file ({e})") from None


def check_writable_dir(path: str | Path) -> str | None:
    """Create ``path`` (and parents) and try to write a file in it.

    Returns:
        None when files can be written there, else a sentence saying why not.
    """
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        return f"{path} exists and is not a directory"
    except OSError as e:
        return f"cannot create {path}: {e.strerror or e}"
    if not path.is_dir():
        return f"{path} is not a directory"
    try:
        fd, name = tempfile.mkstemp(dir=path, prefix=".jaxgpis-write-test.")
        os.close(fd)
        os.unlink(name)
    except OSError as e:
        return f"cannot write to {path}: {e.strerror or e}"
    return None
