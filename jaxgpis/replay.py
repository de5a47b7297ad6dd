"""Replaying a physics run in MuJoCo: the joint trajectory as a CSV file, a headless check and the
interactive viewer (needs the ``sim`` extra).

``jaxgpis explore OBJECT --physics mjx|c`` writes the scene (``<tag>_scene.xml``) and, per run,
``<tag>_<strategy>_seed<k>_qpos.csv``: a header ``t,<qpos names>`` and one row per 100 Hz
controller tick (time in seconds, then the model's whole ``qpos``). ``jaxgpis replay SCENE QPOS``
plays it in ``mujoco.viewer`` where a display exists; ``--check`` (or no display) steps
``mj_forward`` through every row headless and prints a summary (:func:`check`).
"""

from __future__ import annotations

import io
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from jaxgpis.io import FileFormatError, atomic_write
from jaxgpis.sim.physics.explore import Trajectory

__all__ = [
    "TOUCH_DISTANCE",
    "Trajectory",
    "check",
    "has_display",
    "read_qpos",
    "view",
    "write_qpos",
]


def write_qpos(path: str | Path, traj: Any) -> Path:
    """Write a trajectory (``t``, ``qpos``, ``names``) as CSV, atomically."""
    t, q = np.asarray(traj.t, float), np.asarray(traj.qpos, float)
    if q.ndim != 2 or t.shape != (len(q),) or len(traj.names) != q.shape[1]:
        raise ValueError(f"write_qpos: t {t.shape}, qpos {q.shape}, {len(traj.names)} names")
    buf = io.StringIO()
    buf.write(",".join(["t", *traj.names]) + "\n")
    np.savetxt(buf, np.column_stack([t, q]), fmt="%.9g", delimiter=",")
    return atomic_write(path, buf.getvalue())


def read_qpos(path: str | Path) -> Trajectory:
    """Read a :func:`write_qpos` file.

    Raises:
        FileFormatError: missing file, no ``t`` column, ragged or non-numeric rows, non-finite
            values, times that do not increase, or no rows.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise FileFormatError(f"cannot read the trajectory {path}: {e}") from None
    lines = [ln for ln in text.splitlines() if ln.strip()]
    header = lines[0].split(",") if lines else []
    if len(header) < 2 or header[0] != "t":
        raise FileFormatError(f"{path}: not a qpos trajectory (want a header 't,<qpos names>')")
    try:
        rows = np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]], float)
    except ValueError as e:
        raise FileFormatError(f"{path}: a row is not numbers ({e})") from None
    if rows.ndim != 2 or rows.shape[0] == 0 or rows.shape[1] != len(header):
        raise FileFormatError(f"{path}: want rows of {len(header)} numbers under the header")
    if not np.isfinite(rows).all():
        raise FileFormatError(f"{path}: non-finite values")
    if np.any(np.diff(rows[:, 0]) <= 0):
        raise FileFormatError(f"{path}: the times (column t) do not increase")
    return Trajectory(rows[:, 0], rows[:, 1:], tuple(header[1:]))


def _load(scene: str | Path, traj: Trajectory):
    import mujoco

    try:
        m = mujoco.MjModel.from_xml_path(str(scene))
    except (ValueError, OSError) as e:
        raise FileFormatError(f"{scene}: not a MuJoCo scene ({e})") from None
    if traj.qpos.shape[1] != m.nq:
        raise FileFormatError(
            f"the trajectory has {traj.qpos.shape[1]} qpos columns, the scene {scene} has "
            f"nq = {m.nq}: replay the trajectory with the scene of its own run"
        )
    return m


#: a frame counts as touching when the tip is within this distance of the object or table [m]
TOUCH_DISTANCE = 1e-3


def check(scene: str | Path, traj: Trajectory) -> dict:
    """Step ``mj_forward`` through every row headless.

    Returns:
        ``{"frames", "duration_s", "nq", "tip_path_m", "touch_frames", "max_penetration_m",
        "out_of_range_frames"}``: the path length of the tip (site ``tip``; NaN without one),
        the frames where the tip geom is within :data:`TOUCH_DISTANCE` of the object or the
        table (geoms of body ``object``, geom ``table``; ``mj_geomDistance``), the deepest
        penetration and the frames with a joint outside its range.

    Raises:
        FileFormatError: the scene does not load or does not match the trajectory.
    """
    import mujoco

    m = _load(scene, traj)
    d = mujoco.MjData(m)
    tip = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tip")
    tip_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "tip")
    body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "object")
    others = [int(g) for g in np.flatnonzero(m.geom_bodyid == body)] if body >= 0 else []
    others += [g for g in [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "table")] if g >= 0]
    lim = m.jnt_limited.astype(bool) & (m.jnt_type >= int(mujoco.mjtJoint.mjJNT_SLIDE))
    adr, lo, hi = m.jnt_qposadr[lim], m.jnt_range[lim, 0], m.jnt_range[lim, 1]
    tips, touch, pen, out = [], 0, 0.0, 0
    for q in traj.qpos:
        d.qpos[:] = q
        mujoco.mj_forward(m, d)
        if tip >= 0:
            tips.append(d.site_xpos[tip].copy())
        if tip_geom >= 0 and others:
            gap = min(
                mujoco.mj_geomDistance(m, d, tip_geom, g, 10 * TOUCH_DISTANCE, None) for g in others
            )
            touch += gap < TOUCH_DISTANCE
            pen = max(pen, -gap)
        out += bool(np.any((q[adr] < lo - 1e-9) | (q[adr] > hi + 1e-9)))
    path = float(np.linalg.norm(np.diff(np.array(tips), axis=0), axis=1).sum()) if tips else 0
    return {
        "frames": len(traj.t),
        "duration_s": float(traj.t[-1] - traj.t[0]),
        "nq": int(m.nq),
        "tip_path_m": path if tip >= 0 else math.nan,
        "touch_frames": int(touch),
        "max_penetration_m": float(pen),
        "out_of_range_frames": int(out),
    }


def has_display() -> bool:
    """Whether an interactive viewer can open (a display on Linux; macOS and Windows: yes)."""
    if sys.platform.startswith("linux"):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


def view(scene: str | Path, traj: Trajectory, speed: float = 1.0, loop: bool = False):
    """Play the trajectory in ``mujoco.viewer`` at ``speed`` x real time (until the window is
    closed; ``loop`` restarts it at the end)."""
    import mujoco
    import mujoco.viewer

    m = _load(scene, traj)
    d = mujoco.MjData(m)
    with mujoco.viewer.launch_passive(m, d) as v:
        while v.is_running():
            t0 = time.perf_counter()
            for t, q in zip(traj.t - traj.t[0], traj.qpos, strict=True):
                if not v.is_running():
                    return
                d.qpos[:] = q
                d.time = float(t)
                mujoco.mj_forward(m, d)
                v.sync()
                time.sleep(max(0.0, t / speed - (time.perf_counter() - t0)))
            if not loop:
                while v.is_running():  # hold the last frame until the window is closed
                    time.sleep(0.05)
                return
