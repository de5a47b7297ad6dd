"""Command line: ``jaxgpis explore OBJECT``, ``report OUT``, ``scene OBJECT``,
``replay SCENE QPOS``, ``demo``, ``sphere``.

``explore`` runs strategies x seeds on any object, in the idealised simulator or in MuJoCo
(``--physics mjx|c``), and writes the learned surfaces (PLY with per-vertex variance colours,
OBJ), the paths, Fig. 3e/3f, a summary JSON and a CSV history; physics runs also write the scene
and each run's joint trajectory, which ``replay`` plays in the MuJoCo viewer (or checks
headless). Every checkpoint's metrics (idealised runs) and then each finished run are appended
(fsync'd) to ``OUT/runs.jsonl`` as they are taken, so a killed run keeps them and ``--resume``
continues it: finished runs are reused, a run cut off mid-way is run again from its start (same
seed, same numbers). ``report`` turns such a folder into one self-contained HTML page and
``scene`` writes the MuJoCo scene of an object. Also runnable as ``python -m jaxgpis.cli``.

Bad arguments are argparse errors (exit status 2, a message naming the argument), found before
anything is computed; the output folder is checked for writing first.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from jaxgpis.io import (
    FileFormatError,
    append_jsonl,
    atomic_write,
    check_writable_dir,
    read_json,
    read_jsonl,
    remove_stale_temporaries,
)
from jaxgpis.sim.kinematic import (
    MODELS,
    RECOMMENDED_MODEL,
    REFERENCE_DIAGONAL,
    STRATEGIES,
    SizeMismatchWarning,
    size_mismatch,
)

PHYSICS = ("ideal", "mjx", "c")
PRIMITIVES = {  # name: (constructor argument names, example)
    "box": (("size",), "box:0.5,0.5,0.25"),
    "sphere": (("radius",), "sphere:0.15"),
    "cylinder": (("radius", "height"), "cylinder:0.15,0.3"),
    "torus": (("major_radius", "minor_radius"), "torus:0.2,0.07"),
    "bowl": ((), "bowl"),
}
MESH_SUFFIXES = (".obj", ".stl", ".ply", ".off", ".glb")
SETTINGS_FILE = "explore_settings.json"
RUN_LOG = "runs.jsonl"
OBJECT_HELP = (
    "a primitive with its dimensions in metres (box:0.5,0.5,0.25, sphere:0.15, "
    "cylinder:0.15,0.3 (radius,height), torus:0.2,0.07 (major,minor), bowl), a YCB name "
    "(e.g. 003_cracker_box) or a mesh file (.obj, .stl, .ply)"
)


def _log(msg: str, quiet: bool = False) -> None:
    if not quiet:
        print(f"[jaxgpis] {msg}", flush=True)


def _number(kind: type, text: str, ok, what: str):
    try:
        v = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not {what}") from None
    if not ok(v):
        raise argparse.ArgumentTypeError(f"must be {what}, got {text}")
    return v


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0 (NaN, inf, 0 and negatives are refused)."""
    return _number(float, text, lambda v: math.isfinite(v) and v > 0, "a positive finite number")


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    return _number(int, text, lambda v: v >= 1, "an integer >= 1")


def resolution(text: str) -> int:
    """argparse type: grid cells per axis, 8 to 256 (memory grows with its cube)."""
    return _number(int, text, lambda v: 8 <= v <= 256, "an integer from 8 to 256")


def parse_object(spec: str):
    """The shape and a file-name tag of an OBJECT argument (see ``OBJECT_HELP``).

    Raises:
        ValueError: with a message that says what was wrong and what is accepted.
    """
    from jaxgpis import shapes

    name, _, dims = spec.partition(":")
    key = name.strip().lower()
    if key in PRIMITIVES:
        fields, example = PRIMITIVES[key]
        cls = {"box": shapes.Box, "sphere": shapes.Sphere, "cylinder": shapes.Cylinder}
        cls |= {"torus": shapes.Torus, "bowl": shapes.Bowl}
        if not dims:
            return cls[key](), key
        try:
            v = [float(x) for x in dims.split(",")]
        except ValueError:
            msg = f"object {spec!r}: dimensions must be numbers, e.g. {example}"
            raise ValueError(msg) from None
        if not all(math.isfinite(x) and x > 0 for x in v):
            raise ValueError(f"object {spec!r}: dimensions must be positive, e.g. {example}")
        if key == "box" and len(v) in (1, 3):
            return shapes.Box(size=tuple(v * 3 if len(v) == 1 else v)), key
        if key != "box" and len(v) == len(fields):
            return cls[key](**dict(zip(fields, v, strict=True))), key
        want = "1 or 3" if key == "box" else str(len(fields)) or "no"
        raise ValueError(f"object {spec!r}: {key} takes {want} dimensions, e.g. {example}")
    path = Path(spec)
    if path.suffix.lower() in MESH_SUFFIXES or path.is_file():
        if not path.is_file():
            raise ValueError(f"object {spec!r}: no such mesh file")
        try:
            return shapes.Mesh.from_file(path), _slug(path.stem)
        except ImportError as e:
            raise ValueError(f"object {spec!r}: mesh files need trimesh ({e})") from None
    if len(key) > 4 and key[:3].isdigit() and key[3] == "_":
        return _ycb(spec), _slug(spec)
    raise ValueError(f"unknown object {spec!r}: use {OBJECT_HELP}")


def _ycb(name: str):
    from jaxgpis import shapes

    try:
        return shapes.ycb(name)
    except (ImportError, OSError, KeyError, ValueError) as e:
        raise ValueError(f"YCB object {name!r}: {e}") from None


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in text) or "object"


def _require_out(ap: argparse.ArgumentParser, out: Path) -> None:
    err = check_writable_dir(out)
    if err:
        ap.error(f"argument --out: {err}")


# ---------------------------------------------------------------------------------------------
# explore


def scale_arg(text: str) -> float | str:
    """argparse type of ``--scale``: ``auto`` or a positive finite factor."""
    if text.strip().lower() == "auto":
        return "auto"
    return positive_float(text)


def _length_scale(ap, args, shape) -> float:
    """The ``--scale`` factor (``auto``: the object's diagonal over the paper box's 0.75 m);
    a warning where the default lengths do not fit the object."""
    diag = float(shape.characteristic_size)
    if args.scale == "auto":
        f = diag / REFERENCE_DIAGONAL
        _log(f"--scale auto: the object's diagonal is {diag:.3g} m: lengths x {f:.3g}", args.quiet)
        return f
    f = float(args.scale)
    ratio = size_mismatch(diag, f)
    if ratio is not None:
        _log(
            f"warning: the object's diagonal is {diag:.3g} m, {ratio:.2g} x the "
            f"{REFERENCE_DIAGONAL * f:.3g} m the run's lengths (kernel length scale, sample "
            "spacing, step length) are made for: --scale auto scales them to the object",
            args.quiet,
        )
    return f


def _explore_config(ap, args, scale: float = 1.0) -> dict:
    """ExploreConfig overrides from the arguments, validated by building the config; with
    ``scale`` (``--scale``), every length setting of the config and of its model is scaled by
    it (``ExploreConfig.scaled``) except the metric ``--checkpoint`` spacing and ``--budget``,
    which stay the metres typed."""
    from jaxgpis.sim.kinematic import ExploreConfig

    over = {"normals": args.normals, "checkpoint": args.checkpoint}
    if args.resolution is not None:
        over["mesh_resolution"] = args.resolution
        over["plan_resolution"] = min(32, args.resolution)
    if args.model is not None:
        over["model"] = args.model
    elif args.physics == "ideal":  # the physics loops run the paper's model
        over["model"] = RECOMMENDED_MODEL
    try:
        cfg = ExploreConfig(**over)
        if scale != 1.0:  # what scaled() changes, but the checkpoint spacing (metres typed)
            scaled = cfg.scaled(scale)
            for field in dataclasses.fields(cfg):
                name = field.name
                if name != "checkpoint" and getattr(scaled, name) != getattr(cfg, name):
                    over[name] = getattr(scaled, name)
            ExploreConfig(**over)
    except (TypeError, ValueError) as e:
        ap.error(str(e))
    return over


def _settings(args, tag: str, over: dict) -> dict:
    return {
        "object": args.object,
        "tag": tag,
        "budget": args.budget,
        "physics": args.physics,
        "model": over.get("model", "paper"),
        "config": over,
    }


def _prepare_out(ap, args, settings: dict) -> list[dict]:
    """Check/start the run log in ``args.out``; returns the finished runs' records to reuse."""
    out, log = args.out, args.out / RUN_LOG
    for folder in (out, out / "runs"):  # left by a killed run
        remove_stale_temporaries(folder)
    if args.resume and (out / SETTINGS_FILE).exists():
        try:
            old = read_json(out / SETTINGS_FILE)
            records = read_jsonl(log)
        except FileFormatError as e:
            ap.error(f"argument --resume: {e}")
        if old != json.loads(json.dumps(settings)):
            diff = sorted(k for k in settings if old.get(k) != settings[k])
            ap.error(f"argument --resume: {out} was explored with other settings ({diff})")
        return records
    atomic_write(out / SETTINGS_FILE, json.dumps(settings, indent=2))
    atomic_write(log, "")  # a fresh run log
    return []


class Progress:
    """A one-line progress bar over the runs (``--quiet`` turns it off)."""

    def __init__(self, total: int, done: int, quiet: bool):
        self.total, self.done, self.quiet, self.t0 = total, done, quiet, time.perf_counter()
        self.new = 0

    def step(self, label: str) -> None:
        self.done += 1
        self.new += 1
        if self.quiet:
            return
        dt = time.perf_counter() - self.t0
        left = (self.total - self.done) * dt / self.new
        bar = "#" * round(20 * self.done / self.total)
        print(
            f"[jaxgpis] [{bar:<20}] {self.done}/{self.total} runs  ({label})  "
            f"{dt:.0f} s elapsed, ~{left:.0f} s left",
            flush=True,
        )


def run_explore(ap: argparse.ArgumentParser, args) -> dict:
    """The ``explore`` subcommand (arguments already parsed)."""
    import jax

    jax.config.update("jax_enable_x64", True)
    physics = _check_physics(ap, args) if args.physics != "ideal" else None
    try:
        shape, tag = parse_object(args.object)
    except ValueError as e:
        ap.error(f"argument OBJECT: {e}")
    if args.scale != 1.0 and physics is not None:
        ap.error(f"argument --scale: --physics {args.physics} runs the paper's lengths only")
    over = _explore_config(ap, args, _length_scale(ap, args, shape) if physics is None else 1.0)
    _require_out(ap, args.out)
    strategies, seeds = tuple(args.strategies or STRATEGIES), tuple(range(args.seeds))
    if physics is not None:
        strategies = tuple(args.strategies or physics.SLIDING_STRATEGIES)
        explore_fn, write_trajectory, replay_hint, write_scene = _physics_runs(
            ap, args, shape, tag, seeds
        )
    settings = _settings(args, tag, over)
    records = _prepare_out(ap, args, settings)
    if physics is not None:
        write_scene()  # after the settings check: a refused --resume leaves the folder as it was

    from jaxgpis import experiments

    runs_dir = args.out / "runs"
    try:
        done = experiments.finished_runs(records, runs_dir)
    except FileFormatError as e:
        ap.error(f"argument --resume: {e}")
    done = {k: v for k, v in done.items() if k[0] in strategies and k[1] in seeds}
    total = len(strategies) * len(seeds)
    bar = Progress(total, len(done), args.quiet)
    if done:
        _log(f"resuming: {len(done)} of {total} runs already finished", args.quiet)
    _log(f"exploring {args.object} with {', '.join(strategies)}; {args.budget} m", args.quiet)

    def finished(strat, seed, result):
        if physics is not None:  # the trajectory first: a logged run always has its file
            write_trajectory(strat, seed)
        append_jsonl(args.out / RUN_LOG, experiments.save_run(result, runs_dir, seed))
        bar.step(f"{strat}, seed {seed}: {result.status}")

    def checkpoint(strat, seed, row):  # each checkpoint on disk as it is taken
        append_jsonl(args.out / RUN_LOG, experiments.checkpoint_record(strat, seed, row))

    t0 = time.perf_counter()
    with warnings.catch_warnings():  # the CLI said it already (_length_scale), once
        warnings.simplefilter("ignore", SizeMismatchWarning)
        results = experiments.compare(
            shape,
            strategies,
            args.budget,
            seeds,
            not args.quiet,
            done,
            finished,
            explore_fn=explore_fn if physics is not None else None,
            on_checkpoint=checkpoint if physics is None else None,
            **over,
        )
    end = args.budget
    if physics is not None:  # a physics run may slide less than its budget
        end = min([args.budget] + [float(r.travel[-1]) for r in results.values() if len(r.travel)])
    travels = [t for t in (0.5, 1.0, 2.0, 4.0, 8.0) if t < end - 1e-9] + [end]
    extra = {"settings": settings, "runs": experiments.final_rows(results)}
    info = experiments.write_outputs(results, args.out, shape, tag, extra, travels)
    info["files"] += experiments.write_surfaces(results, args.out, tag, shape)
    for what in info["skipped"]:
        _log(f"skipped {what}", args.quiet)
    print(experiments.format_table(experiments.summary_table(results, travels)), flush=True)
    _log(
        f"finished in {time.perf_counter() - t0:.0f} s; wrote {len(info['files'])} files to "
        f"{args.out} (see `jaxgpis report {args.out}`)",
        args.quiet,
    )
    if physics is not None:
        _log(f"replay a run in MuJoCo: {replay_hint(strategies[0], seeds[0])}", args.quiet)
    return info


def _check_physics(ap: argparse.ArgumentParser, args):
    """The physics module for ``--physics mjx|c``, after refusing what the loops cannot do."""
    try:
        from jaxgpis.sim.physics import explore as physics
    except ImportError as e:
        ap.error(
            f"argument --physics: the physics loops need MuJoCo: pip install 'jaxgpis[sim]' ({e})"
        )
    bad = [s for s in args.strategies or () if s not in physics.SLIDING_STRATEGIES]
    if bad:
        ap.error(
            f"argument --strategies: {', '.join(bad)} cannot run with --physics {args.physics} "
            f"(touch probing needs lift-off, which the sliding controller does not do): use "
            f"{', '.join(physics.SLIDING_STRATEGIES)}, or --physics ideal"
        )
    if args.model not in (None, "paper"):
        ap.error(f"argument --model: --physics {args.physics} runs the paper's model only")
    if args.normals != "none":
        ap.error(f"argument --normals: --physics {args.physics} records no normals")
    return physics


def _physics_runs(ap: argparse.ArgumentParser, args, shape, tag: str, seeds: tuple):
    """(explore_fn for ``experiments.compare``, a writer of a finished run's qpos trajectory,
    the replay command of a run, a writer of the scene to ``OUT/<tag>_scene.xml``)."""
    from jaxgpis import replay
    from jaxgpis.sim.physics.explore import explore_physics, run_duration
    from jaxgpis.sim.physics.scene import make_scene

    try:
        scene = make_scene(shape)
    except ValueError as e:
        ap.error(f"argument OBJECT: no MuJoCo scene for it ({e})")
    duration = run_duration(scene, args.budget, seeds)  # one duration: one compiled program
    scene_file = args.out / f"{tag}_scene.xml"
    trajectories = {}

    def explore_fn(shape, strategy, budget, key, start_direction=None, progress=False, **cfg):
        del start_direction  # the physics seeds aim from the probe's home (seed_direction)
        run = explore_physics(
            shape, strategy, budget, key, loop=args.physics, scene=scene, duration=duration,
            progress=progress, **cfg,
        )  # fmt: skip
        trajectories[strategy, key] = run.trajectory
        return run.result

    def qpos_file(strategy, seed) -> Path:
        return args.out / f"{tag}_{strategy}_seed{seed}_qpos.csv"

    def write_trajectory(strategy, seed):
        replay.write_qpos(qpos_file(strategy, seed), trajectories.pop((strategy, seed)))

    def hint(strategy, seed) -> str:
        return f"jaxgpis replay {scene_file} {qpos_file(strategy, seed)}"

    def write_scene():
        atomic_write(scene_file, scene.xml)

    return explore_fn, write_trajectory, hint, write_scene


# ---------------------------------------------------------------------------------------------
# scene, report, demo, sphere


def run_scene(ap: argparse.ArgumentParser, args) -> Path:
    """The ``scene`` subcommand: the MJCF of the object, the table and the robot."""
    try:
        shape, _ = parse_object(args.object)
    except ValueError as e:
        ap.error(f"argument OBJECT: {e}")
    out = Path(args.output)
    _require_out(ap, out.parent)
    try:
        from jaxgpis.sim.physics.scene import make_scene
    except ImportError as e:
        ap.error(f"scenes need MuJoCo: pip install 'jaxgpis[sim]' ({e})")
    try:
        scene = make_scene(shape, robot=args.robot)
    except ValueError as e:
        ap.error(f"argument OBJECT: {e}")
    atomic_write(out, scene.xml)
    _log(f"wrote {out}; open it with: python -m mujoco.viewer --mjcf {out}", args.quiet)
    return out


def run_report(ap: argparse.ArgumentParser, args) -> Path:
    """The ``report`` subcommand: one self-contained HTML page of an explore folder."""
    from jaxgpis import report

    folder = Path(args.folder)
    if not (folder / SETTINGS_FILE).is_file():
        ap.error(f"argument OUT: {folder} holds no `jaxgpis explore` results ({SETTINGS_FILE})")
    out = Path(args.output) if args.output else folder / "report.html"
    _require_out(ap, out.parent)
    try:
        path = report.write_report(folder, out)
    except (FileFormatError, ImportError) as e:
        ap.error(str(e))
    _log(f"wrote {path}", args.quiet)
    return path


def run_replay(ap: argparse.ArgumentParser, args) -> dict | None:
    """The ``replay`` subcommand: the viewer where a display exists, else (or with ``--check``)
    a headless pass of ``mj_forward`` through the trajectory with a printed summary."""
    try:
        from jaxgpis import replay
    except ImportError as e:
        ap.error(f"replay needs MuJoCo: pip install 'jaxgpis[sim]' ({e})")
    try:
        traj = replay.read_qpos(args.qpos)
    except FileFormatError as e:
        ap.error(f"argument QPOS: {e}")
    if not Path(args.scene).is_file():
        ap.error(f"argument SCENE: no such file {args.scene}")
    check = args.check
    if not check and not replay.has_display():
        _log("no display: checking the trajectory headless instead (--check)", args.quiet)
        check = True
    try:
        if not check:
            replay.view(args.scene, traj, speed=args.speed, loop=args.loop)
            return None
        s = replay.check(args.scene, traj)
    except FileFormatError as e:
        ap.error(str(e))
    print(
        f"[jaxgpis] replayed {s['frames']} frames ({s['duration_s']:.2f} s, nq = {s['nq']}) of "
        f"{args.scene}: tip path {s['tip_path_m']:.3f} m, {s['touch_frames']} frames touching "
        f"(within 1 mm), deepest penetration {1000 * s['max_penetration_m']:.2f} mm, "
        f"{s['out_of_range_frames']} frames outside the joint ranges",
        flush=True,
    )
    return s


def demo_sphere(out: Path, n: int = 400, resolution: int = 64, seed: int = 0) -> dict:
    """Fit a GPIS to points touched on a sphere; write the mesh and a picture coloured by variance.

    The "touches" are surface points on one hemisphere plus a few free-space points, so the
    picture shows low variance where the sphere was touched and high variance elsewhere.
    """
    import jax

    jax.config.update("jax_enable_x64", True)
    import jaxgpis as gp
    from jaxgpis.plot import plot_mesh

    rng = np.random.default_rng(seed)
    radius = 0.15
    P = rng.normal(size=(n, 3))
    P /= np.linalg.norm(P, axis=1, keepdims=True)
    P = P[P[:, 0] + 0.3 * P[:, 2] > -0.2] * radius  # touched on one side only
    F = rng.normal(size=(60, 3))
    F = 0.3 * F / np.linalg.norm(F, axis=1, keepdims=True)  # free space around it
    X = np.vstack([P, F])
    y = np.r_[np.zeros(len(P)), np.ones(len(F))]
    _log(f"fitting a GPIS to {len(P)} contacts and {len(F)} free-space points (float64)")
    t = time.perf_counter()
    state = gp.fit(gp.GPISParams(), X, y)
    bounds = np.array([[-0.3] * 3, [0.3] * 3])
    mesh = gp.extract_mesh(state, bounds, resolution)
    U = gp.uncertainty_measure(state, mesh)
    elapsed = time.perf_counter() - t
    r = np.linalg.norm(mesh.vertices, axis=1)
    touched = mesh.vertices[:, 0] + 0.3 * mesh.vertices[:, 2] > -0.2 * radius
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(out / "sphere_gpis.ply", lambda tmp: gp.write_ply(tmp, mesh))
    atomic_write(out / "sphere_gpis.obj", lambda tmp: gp.write_obj(tmp, mesh))
    plot_mesh(
        mesh,
        out / "sphere_gpis.png",
        title=f"GPIS of a touched sphere, U = {U:.4f}",
        points=P,
        azim=150,
    )
    summary = {
        "contacts": int(len(P)),
        "free_space_points": int(len(F)),
        "vertices": int(len(mesh.vertices)),
        "faces": int(len(mesh.faces)),
        "uncertainty_measure": U,
        "radius_error_touched_side_max": float(np.abs(r[touched] - radius).max()),
        "mean_variance_touched": float(mesh.variance[touched].mean()),
        "mean_variance_untouched": float(mesh.variance[~touched].mean()),
        "seconds": elapsed,
    }
    atomic_write(out / "sphere_summary.json", json.dumps(summary, indent=2))
    _log(
        f"mesh: {summary['vertices']} vertices; U = {U:.4f}; "
        f"max radius error on the touched side {summary['radius_error_touched_side_max']:.4f} m"
    )
    _log(f"wrote {out}/sphere_gpis.ply, .obj, .png and sphere_summary.json")
    return summary


def explore_box(
    out: Path, budget: float = 4.0, seeds=(0,), strategies=None, quiet: bool = False
) -> dict:
    """The main job: explore the paper's 50 x 50 x 25 cm box with every strategy.

    Writes Fig. 3e/3f (uncertainty and Hausdorff against travel), each strategy's final mesh
    coloured by variance with its path, and the numbers (CSV per checkpoint, JSON summary).
    """
    import jax

    jax.config.update("jax_enable_x64", True)
    from jaxgpis import experiments, shapes

    box = shapes.Box()
    strategies = strategies or STRATEGIES
    _log(f"exploring the box with {', '.join(strategies)}; budget {budget} m per run", quiet)
    t = time.perf_counter()
    results = experiments.compare(
        box, strategies, budget=budget, seeds=seeds, checkpoint=0.25, progress=not quiet
    )
    info = experiments.write_outputs(results, out, box, tag="box")
    for what in info["skipped"]:
        _log(f"skipped {what}", quiet)
    travels = [t for t in (0.5, 1.0, 2.0, 4.0, 8.0) if t <= budget]
    print(experiments.format_table(experiments.summary_table(results, travels)), flush=True)
    _log(f"finished in {time.perf_counter() - t:.0f} s; wrote:", quiet)
    for f in info["files"]:
        _log(f"    {f}", quiet)
    return info


def build_parser() -> argparse.ArgumentParser:
    """The ``jaxgpis`` argument parser (subcommands explore, report, scene, replay, demo,
    sphere)."""
    ap = argparse.ArgumentParser(
        prog="jaxgpis", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = ap.add_subparsers(dest="cmd", required=True)
    quiet = {"action": "store_true", "help": "no progress output"}
    strat = {"nargs": "+", "choices": STRATEGIES, "metavar": "STRATEGY"}
    strat["help"] = f"one or more of {', '.join(STRATEGIES)} (default: all)"

    e = sub.add_parser("explore", help="explore an object with strategies x seeds")
    e.set_defaults(parser=e)
    e.add_argument("object", metavar="OBJECT", help=OBJECT_HELP)
    e.add_argument("--strategies", **strat)
    e.add_argument(
        "--model",
        choices=MODELS,
        default=None,
        help=f"surface model (default {RECOMMENDED_MODEL}, the one benchmarks/shapes.py "
        "recommends; paper: the paper's GPIS; --physics mjx|c run the paper's)",
    )
    e.add_argument("--budget", type=positive_float, default=2.0, help="travel per run (m)")
    e.add_argument("--seeds", type=positive_int, default=1, help="number of seeds")
    e.add_argument("--normals", choices=("none", "tangent", "gradient"), default="none")
    e.add_argument(
        "--physics",
        choices=PHYSICS,
        default="ideal",
        help="simulator: ideal (default), mjx or c (MuJoCo: the probe slides under the paper's "
        "controller; sliding strategies only; a run lasts about budget / 0.1 m/s x 1.5)",
    )
    e.add_argument(
        "--scale",
        type=scale_arg,
        default=1.0,
        help="scale every length setting (kernel length scale, sample spacing, step length, "
        "free-space offsets) by this factor, for objects of another size than the paper's "
        f"{REFERENCE_DIAGONAL} m diagonal box; auto: the object's diagonal / {REFERENCE_DIAGONAL} "
        "m (default 1: the paper's lengths; --budget and --checkpoint stay in metres)",
    )
    e.add_argument("--resolution", type=resolution, default=None, help="mesh cells per axis")
    e.add_argument("--checkpoint", type=positive_float, default=0.25, help="metric spacing (m)")
    e.add_argument("--out", type=Path, default=Path("out"), help="output folder")
    e.add_argument("--resume", action="store_true", help="skip the runs finished in --out")
    e.add_argument("--quiet", **quiet)

    r = sub.add_parser("report", help="one self-contained HTML page of an explore folder")
    r.set_defaults(parser=r)
    r.add_argument("folder", metavar="OUT", help="a folder written by `jaxgpis explore`")
    r.add_argument("-o", "--output", default=None, help="HTML file (default OUT/report.html)")
    r.add_argument("--quiet", **quiet)

    s = sub.add_parser("scene", help="write the MuJoCo scene (MJCF) of an object and a robot")
    s.set_defaults(parser=s)
    s.add_argument("object", metavar="OBJECT", help=OBJECT_HELP)
    s.add_argument("--robot", choices=("probe", "arm"), default="probe")
    s.add_argument("-o", "--output", default="scene.xml", help="MJCF file (default scene.xml)")
    s.add_argument("--quiet", **quiet)

    rp = sub.add_parser("replay", help="replay a physics run's qpos trajectory in MuJoCo")
    rp.set_defaults(parser=rp)
    rp.add_argument("scene", metavar="SCENE", help="the run's scene, OUT/<tag>_scene.xml")
    rp.add_argument(
        "qpos", metavar="QPOS", help="its trajectory, OUT/<tag>_<strategy>_seed<k>_qpos.csv"
    )
    rp.add_argument("--check", action="store_true", help="no viewer: step it headless, summarise")
    rp.add_argument("--speed", type=positive_float, default=1.0, help="x real time (1)")
    rp.add_argument("--loop", action="store_true", help="restart at the end (viewer)")
    rp.add_argument("--quiet", **quiet)

    d = sub.add_parser("demo", help="the main job: explore the box with every strategy")
    d.set_defaults(parser=d)
    d.add_argument("--out", type=Path, default=Path("out"))
    d.add_argument("--budget", type=positive_float, default=4.0, help="travel per run (m)")
    d.add_argument("--seeds", type=positive_int, default=1, help="number of seeds")
    d.add_argument("--strategies", **strat)
    d.add_argument("--quiet", **quiet)
    sp = sub.add_parser("sphere", help="fit a GPIS to touched points on a sphere, write its mesh")
    sp.set_defaults(parser=sp)
    sp.add_argument("--out", type=Path, default=Path("out"))
    sp.add_argument("--seed", type=int, default=0)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    ap = args.parser  # the subcommand's parser: its errors read "jaxgpis explore: error: ..."
    if args.cmd == "explore":
        run_explore(ap, args)
    elif args.cmd == "report":
        run_report(ap, args)
    elif args.cmd == "scene":
        run_scene(ap, args)
    elif args.cmd == "replay":
        run_replay(ap, args)
    elif args.cmd == "demo":
        _require_out(ap, args.out)
        explore_box(args.out, args.budget, tuple(range(args.seeds)), args.strategies, args.quiet)
    elif args.cmd == "sphere":
        _require_out(ap, args.out)
        demo_sphere(args.out, seed=args.seed)
    return 0


if __name__ == "__main__":
    sys.exit(main())
