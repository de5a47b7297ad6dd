"""Host-side checks of a :class:`~jaxgpis.sim.physics.config.RolloutConfig` and the approach time
that sets a default run's length.

* :func:`validate_config`: every numeric field finite (where infinity means nothing sensible) and
  in its range, else a ``ValueError`` naming the field and the range. Works on stacked (batched)
  fields element by element; leaves that are not concrete numbers (tracers under jit, the
  placeholders of pytree utilities) are skipped, so a config can still travel through jit/vmap.
* :func:`approach_time`: how long the approach along ``start_direction`` at ``v_approach`` takes
  to reach the object (or the table) of a scene, from the tip's home position.
"""

from __future__ import annotations

import math
from typing import Any

import jax
import numpy as np

__all__ = ["FIELD_RANGES", "CONTROLLER_RANGES", "approach_time", "validate_config"]

# (low, high, low_inclusive, high_inclusive); bounds may be +-inf. A range ending at inf
# (inclusive) accepts inf, i.e. "off".
_POS = (0.0, math.inf, False, False)  # > 0, finite
_NONNEG = (0.0, math.inf, True, False)  # >= 0, finite
_FINITE = (-math.inf, math.inf, False, False)
_POS_OR_INF = (0.0, math.inf, False, True)  # > 0, inf allowed (disables the check)

#: Allowed range of each numeric :class:`RolloutConfig` field.
FIELD_RANGES: dict[str, tuple[float, float, bool, bool]] = {
    "alpha": _POS,
    "length_scale": _POS,
    "noise": _POS,
    "prior_mean": _FINITE,
    "start_direction": _FINITE,
    "v_approach": _POS,
    "v_contact": _POS,
    "slow_distance": _NONNEG,
    "touch_force": _POS,
    "approach_box": _FINITE,
    "start_offset": _FINITE,
    "start_jitter": _NONNEG,
    "contact_threshold": _POS,
    "free_margin": _NONNEG,
    "kick_tick": (-1.0, math.inf, True, False),
    "kick_velocity": _FINITE,
    "force_filter": _NONNEG,
    "z_limit": (-math.inf, math.inf, True, False),  # -inf: no restriction
    "tip_stiffness": _NONNEG,
    "tip_damping": _NONNEG,
    "max_penetration": _POS_OR_INF,
    "force_bound": _POS_OR_INF,
    "stall_fraction": _NONNEG,
}

#: Allowed range of each :class:`~jaxgpis.control.ControllerParams` field.
CONTROLLER_RANGES: dict[str, tuple[float, float, bool, bool]] = {
    "k_p": _NONNEG,
    "k_d": _NONNEG,
    "k_n": _NONNEG,
    "v_n": _NONNEG,
    "w_posture": _POS,
    "k_orient": _NONNEG,
    "k_limit": _NONNEG,
    "limit_margin": _NONNEG,
    "kp_joint": _NONNEG,
    "kd_joint": _NONNEG,
    "gamma": (0.0, 1.0, True, True),
    "f_max": _POS,
    "k_f": _NONNEG,
    "k_i": _NONNEG,
    "f_sharpness": _POS,
    "f_int_max": _NONNEG,
    "max_step": _POS,
}


def _numeric(v: Any) -> np.ndarray | None:
    """``v`` as a float64 array if it is a concrete number (or array of them), else None."""
    if isinstance(v, jax.core.Tracer):
        return None
    if isinstance(v, (bool, np.bool_)):
        return None
    if isinstance(v, (int, float, np.number, np.ndarray, jax.Array, tuple, list)):
        try:
            a = np.asarray(v, dtype=np.float64)
        except (TypeError, ValueError):
            return None
        return a
    return None


def _describe(rng: tuple[float, float, bool, bool]) -> str:
    lo, hi, lo_in, hi_in = rng
    left = ("[" if lo_in else "(") + f"{lo:g}"
    right = f"{hi:g}" + ("]" if hi_in else ")")
    return f"{left}, {right}"


def _check(name: str, v: Any, rng: tuple[float, float, bool, bool]) -> None:
    a = _numeric(v)
    if a is None:
        return
    lo, hi, lo_in, hi_in = rng
    ok = (a >= lo if lo_in else a > lo) & (a <= hi if hi_in else a < hi)
    if not np.all(ok):
        bad = a[~ok] if a.ndim else a
        raise ValueError(f"RolloutConfig.{name} must be in {_describe(rng)}, got {bad}")


def validate_config(cfg: Any) -> None:
    """Raise ``ValueError`` if a numeric field of ``cfg`` is non-finite or out of range.

    Ranges: :data:`FIELD_RANGES`, :data:`CONTROLLER_RANGES` (``controller.<name>``); statics:
    ``duration`` > 0 or None, ``explore_time`` > 0, ``stall_window`` > 0, ``impact_window`` >
    0, ``capacity`` >= 1 or None, ``max_substeps`` >= 1, ``height_c`` >= 0; ``n_desired``
    finite and non-zero; ``start_direction`` non-zero; ``approach_box`` (2, 3) with lower <=
    upper. Arrays (stacked batches) are checked elementwise.
    """
    for name, rng in FIELD_RANGES.items():
        _check(name, getattr(cfg, name), rng)
    d = _numeric(cfg.start_direction)
    if d is not None and d.shape[-1:] == (3,) and np.any(np.linalg.norm(d, axis=-1) == 0):
        raise ValueError("RolloutConfig.start_direction must be non-zero")
    box = _numeric(cfg.approach_box) if cfg.approach_box is not None else None
    if box is not None:
        if box.shape[-2:] != (2, 3):
            raise ValueError(
                f"RolloutConfig.approach_box must be (2, 3) (lower, upper corner), got {box.shape}"
            )
        if np.any(box[..., 0, :] > box[..., 1, :]):
            raise ValueError("RolloutConfig.approach_box: lower corner above the upper corner")
    ctl = cfg.controller
    if hasattr(ctl, "_fields"):
        for name, rng in CONTROLLER_RANGES.items():
            if name in ctl._fields:
                _check(f"controller.{name}", getattr(ctl, name), rng)
    if cfg.duration is not None:
        _check("duration", cfg.duration, _POS)
    _check("explore_time", cfg.explore_time, _POS)
    _check("stall_window", cfg.stall_window, _POS)
    _check("impact_window", cfg.impact_window, _POS)
    _check("height_c", cfg.height_c, _NONNEG)
    if cfg.capacity is not None and not (int(cfg.capacity) == cfg.capacity and cfg.capacity >= 1):
        raise ValueError(f"RolloutConfig.capacity must be an integer >= 1, got {cfg.capacity}")
    if not (int(cfg.max_substeps) == cfg.max_substeps and cfg.max_substeps >= 1):
        raise ValueError(f"RolloutConfig.max_substeps must be >= 1, got {cfg.max_substeps}")
    nd = _numeric(cfg.n_desired)
    if nd is not None and (
        nd.shape[-1:] != (3,)
        or not np.all(np.isfinite(nd))
        or not np.all(np.linalg.norm(nd, axis=-1) > 0)
    ):
        raise ValueError(f"RolloutConfig.n_desired must be a finite non-zero 3-vector, got {nd}")


def _tip_start(scene: Any) -> np.ndarray:
    """(3,) tip centre at the scene's home pose."""
    import mujoco

    d = mujoco.MjData(scene.mj_model)
    d.qpos[:] = scene.home_qpos
    mujoco.mj_kinematics(scene.mj_model, d)
    return d.site_xpos[scene.tip_site].copy()


def _ray_distance(scene: Any, x0: np.ndarray, u: np.ndarray) -> float:
    """Distance the tip sphere travels from ``x0`` along unit ``u`` until it touches the shape
    or the table (sphere tracing on the shape's SDF); inf if it misses both."""
    r = scene.tip_radius
    lo, hi = scene.shape.bounds(0.0)
    dist = math.inf
    if scene.table_geom >= 0 and u[2] < -1e-9:
        dist = max(0.0, (x0[2] - r - lo[2]) / -u[2])
    reach = float(np.linalg.norm(x0 - 0.5 * (lo + hi)) + np.linalg.norm(hi - lo))
    s = 0.0
    for _ in range(200):
        x = x0 + s * u
        f = float(scene.shape.sdf(x)) - r
        if f < 1e-4:
            return min(dist, s)
        s += max(f, 1e-4)
        if s > min(dist, reach):
            break
    return dist


def _box_distance(x: np.ndarray, box: np.ndarray, r: float) -> np.ndarray:
    """(k,) distance from tip centres x (k, 3) to the box (2, 3), minus the tip radius r."""
    gap = np.maximum(np.maximum(box[0] - x, x - box[1]), 0.0)
    return np.linalg.norm(gap, axis=-1) - r


def approach_time(
    scene: Any,
    start_direction: Any,
    v_approach: Any,
    *,
    start_offset: Any = (0.0, 0.0, 0.0),
    v_contact: Any = None,
    slow_distance: Any = 0.0,
    box: Any = None,
) -> float:
    """Simulated time [s] the approach needs to touch: ``1.25 T + 0.2`` with T the time to travel
    the distance d from the tip's start (home + ``start_offset``) along ``start_direction`` to
    the object or table at the approach's speed profile (``v_approach``, slowing down linearly to
    ``v_contact`` within ``slow_distance`` of ``box``, see
    :func:`~jaxgpis.sim.physics.core.approach_speed`; ``v_contact`` None: no slow-down, T =
    d / v_approach). The factor and the 0.2 s cover the acceleration and the build-up of the
    force past the contact threshold. The longest over a stacked batch. A ray that misses
    everything gets the time to the object's centre (the run will report ``no_contact``).

    Args:
        scene: a :class:`~jaxgpis.sim.physics.scene.Scene`.
        start_direction: (3,) or (B, 3).
        start_offset: (3,) or (B, 3) offset of the start from the home tip position [m].
        v_approach, v_contact, slow_distance: () or (B,) [m/s, m/s, m].
        box: (2, 3) or (B, 2, 3) predicted object box (default: ``scene.shape.bounds()``).
    """
    dirs = np.atleast_2d(np.asarray(start_direction, np.float64))
    B = dirs.shape[:1]
    v = np.broadcast_to(np.asarray(v_approach, np.float64), B)
    vc = v if v_contact is None else np.broadcast_to(np.asarray(v_contact, np.float64), B)
    ds = np.broadcast_to(np.asarray(slow_distance, np.float64), B)
    lo, hi = scene.shape.bounds(0.0)
    boxes = np.asarray(scene.shape.bounds(0.0) if box is None else box, np.float64)
    boxes = np.broadcast_to(boxes, (*B, 2, 3))
    offs = np.broadcast_to(np.asarray(start_offset, np.float64), (*B, 3))
    home = _tip_start(scene)
    times = []
    for u, vi, vci, di, bi, off in zip(dirs, v, vc, ds, boxes, offs, strict=True):
        x0 = home + off
        u = u / np.linalg.norm(u)
        d = _ray_distance(scene, x0, u)
        if not math.isfinite(d):
            d = float(np.linalg.norm(x0 - 0.5 * (lo + hi)))
        s = np.linspace(0.0, d, 2001)
        b = _box_distance(x0 + s[:, None] * u, bi, scene.tip_radius)
        frac = np.clip(b / max(di, 1e-12), 0.0, 1.0)
        inv = 1.0 / (vci + (vi - vci) * frac)
        T = float(np.sum(0.5 * (inv[1:] + inv[:-1]) * np.diff(s)))
        times.append(1.25 * T + 0.2)
    return float(max(times))
