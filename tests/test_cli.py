"""The command line on small sizes: explore / report / scene / demo / sphere, bad arguments,
atomic writes, the HTML report in headless Chromium, and a real SIGKILL followed by --resume."""

from __future__ import annotations

import base64
import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from jaxgpis import experiments
from jaxgpis.cli import main, parse_object
from jaxgpis.io import (
    FileFormatError,
    atomic_write,
    check_writable_dir,
    read_json,
    read_jsonl,
    remove_stale_temporaries,
)

ROOT = Path(__file__).resolve().parents[1]
SMALL = ["--budget", "0.3", "--resolution", "16", "--checkpoint", "0.1"]
EXPLORE = ["explore", "sphere:0.15", "--strategies", "random_probe", "active_probe"]
EXPLORE += ["--seeds", "2", *SMALL]
SUMMARY_KEYS = {"shape", "characteristic_size_m", "table", "travel_to_5pct_hausdorff_m"}
SUMMARY_KEYS |= {"seconds", "settings", "runs"}


@pytest.fixture(scope="module")
def explored(tmp_path_factory) -> Path:
    """One uninterrupted explore run (2 strategies x 2 seeds), shared by several tests."""
    out = tmp_path_factory.mktemp("explore")
    assert main([*EXPLORE, "--quiet", "--out", str(out)]) == 0
    return out


def _numbers(summary: dict) -> dict:
    """The summary's results (everything but the wall times)."""
    return {k: summary[k] for k in ("table", "travel_to_5pct_hausdorff_m", "runs")}


def test_explore_writes_every_file(explored):
    trimesh = pytest.importorskip("trimesh")
    tag = "sphere"
    for strat in ("random_probe", "active_probe"):
        ply = trimesh.load(explored / f"{tag}_{strat}_surface.ply", process=False)
        colors = np.asarray(ply.visual.vertex_colors)
        assert len(ply.vertices) > 50 and colors.shape == (len(ply.vertices), 4)
        assert len(np.unique(colors[:, :3], axis=0)) > 10  # the variance colours vary
        obj = trimesh.load(explored / f"{tag}_{strat}_surface.obj", process=False)
        assert len(obj.faces) == len(ply.faces)
        with (explored / f"{tag}_{strat}_path.csv").open() as fh:
            rows = list(csv.DictReader(fh))
        assert rows and set(rows[0]) == {"x", "y", "z", "kind"}
        assert {r["kind"] for r in rows} <= {"contact", "free", "touch"}
        assert (explored / f"{tag}_{strat}_mesh.png").read_bytes()[:4] == b"\x89PNG"
    for fig in ("uncertainty", "hausdorff"):
        assert (explored / f"{tag}_{fig}.png").read_bytes()[:4] == b"\x89PNG"
    summary = read_json(explored / f"{tag}_summary.json")
    assert SUMMARY_KEYS <= set(summary)
    assert {r["strategy"] for r in summary["table"]} == {"random_probe", "active_probe"}
    assert all(r["seeds"] == 2 and r["travel"] == 0.3 for r in summary["table"])
    assert len(summary["runs"]) == 4 and summary["settings"]["object"] == "sphere:0.15"
    with (explored / f"{tag}_history.csv").open() as fh:
        hist = list(csv.DictReader(fh))
    assert {(r["strategy"], r["seed"]) for r in hist} == {
        (s, k) for s in ("random_probe", "active_probe") for k in "01"
    }
    log = read_jsonl(explored / "runs.jsonl")
    assert [r["kind"] for r in log].count("run") == 4
    # every checkpoint of every run is logged before the run's record, with its metrics
    for run in (r for r in log if r["kind"] == "run"):
        cps = [r for r in log if r["kind"] == "checkpoint" and r["seed"] == run["seed"]]
        cps = [r for r in cps if r["strategy"] == run["strategy"]]
        assert [r["travel"] for r in cps] == run["travel"] and len(cps) >= 2
    assert np.load(explored / f"{tag}_truth_points.npy").shape == (3000, 3)
    # no temporary files left behind by the atomic writes
    assert not [p for p in explored.rglob(".*") if p.is_file()]


def test_table_one_number_per_cell_for_one_seed():
    row = {"strategy": "greedy", "travel": 1.0, "U_median": 0.3199, "U_min": 0.3199}
    row |= {"U_max": 0.3199, "H_median": 0.02, "H_min": 0.02, "H_max": 0.02}
    one = experiments.format_table([{**row, "seeds": 1}])
    assert "[" not in one and "0.3199" in one and "median" not in one
    many = experiments.format_table([{**row, "seeds": 3, "U_min": 0.3, "U_max": 0.4}])
    assert "median [min, max]" in many and "[0.3000, 0.4000]" in many


BAD = [
    (["explore", "sphere", "--budget", "-1"], "argument --budget"),
    (["explore", "sphere", "--budget", "nan"], "argument --budget"),
    (["explore", "sphere", "--budget", "inf"], "argument --budget"),
    (["explore", "sphere", "--budget", "0"], "argument --budget"),
    (["explore", "sphere", "--seeds", "0"], "argument --seeds"),
    (["explore", "sphere", "--strategies", "nope"], "argument --strategies"),
    (["explore", "sphere", "--strategies"], "argument --strategies"),
    (["explore", "sphere", "--model", "nope"], "argument --model"),
    (["explore", "sphere", "--resolution", "100000"], "argument --resolution"),
    (["explore", "sphere", "--normals", "sideways"], "argument --normals"),
    (["explore", "teapot"], "unknown object"),
    (["explore", "box:1,2"], "box takes 1 or 3 dimensions"),
    (["explore", "sphere:abc"], "dimensions must be numbers"),
    (["explore", "torus:0.1,0.2"], "minor_radius"),
    (["explore", "missing.stl"], "no such mesh file"),
    (["explore", "sphere", "--physics", "c", "--strategies", "random_probe"], "lift-off"),
    (["explore", "sphere", "--physics", "mjx", "--model", "prior"], "argument --model"),
    (["explore", "sphere", "--physics", "c", "--normals", "tangent"], "argument --normals"),
    (["explore", "sphere", "--physics", "euler"], "argument --physics"),
    (["explore", "sphere", "--scale", "0"], "argument --scale"),
    (["explore", "sphere", "--scale", "big"], "argument --scale"),
    (["explore", "sphere", "--physics", "c", "--scale", "2"], "argument --scale"),
    (["demo", "--seeds", "0"], "argument --seeds"),
    (["demo", "--budget", "-1"], "argument --budget"),
    (["demo", "--strategies", "nope"], "argument --strategies"),
    (["scene", "sphere", "--robot", "crane"], "argument --robot"),
]


@pytest.mark.parametrize(("argv", "message"), BAD, ids=[" ".join(a) for a, _ in BAD])
def test_bad_arguments_exit_2(argv, message, tmp_path, capsys):
    out = tmp_path / "out"
    extra = [] if argv[0] == "scene" else ["--out", str(out)]
    with pytest.raises(SystemExit) as e:
        main([*argv, *extra])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "error:" in err and message in err, err
    assert not out.exists() or not any(out.iterdir())  # nothing computed, nothing left behind


def test_unwritable_out_is_refused_before_computing(tmp_path, capsys, monkeypatch):
    from jaxgpis import experiments

    def computed(*a, **k):  # "before computing": no exploration is ever started
        raise AssertionError("an exploration started before --out was checked")

    monkeypatch.setattr(experiments, "compare", computed)
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    for argv in (["explore", "sphere"], ["demo"], ["sphere"]):
        with pytest.raises(SystemExit) as e:
            main([*argv, "--out", str(blocker / "sub")])
        assert e.value.code == 2
        assert "argument --out" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["report", str(tmp_path)])  # a folder without explore results
    assert "holds no `jaxgpis explore` results" in capsys.readouterr().err


SUBPROCESS_BAD = [
    (["explore", "sphere", "--budget", "-1"], "argument --budget"),
    (["explore", "x:1"], "argument OBJECT"),
]


@pytest.mark.parametrize(("argv", "message"), SUBPROCESS_BAD)
def test_bad_arguments_in_a_subprocess(argv, message, tmp_path):
    p = subprocess.run(
        [sys.executable, "-m", "jaxgpis.cli", *argv, "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
    )
    assert p.returncode == 2 and message in p.stderr and "Traceback" not in p.stderr, p.stderr
    assert p.stderr.startswith("usage: jaxgpis explore")


def test_parse_object(tmp_path, monkeypatch):
    from jaxgpis import shapes

    assert np.allclose(parse_object("box:0.5,0.4,0.25")[0].size, (0.5, 0.4, 0.25))
    assert parse_object("sphere:0.2")[0].radius == 0.2
    c, _ = parse_object("cylinder:0.15,0.3")
    assert (c.radius, c.height) == (0.15, 0.3)
    t, _ = parse_object("torus:0.2,0.07")
    assert (t.major_radius, t.minor_radius) == (0.2, 0.07)
    assert isinstance(parse_object("bowl")[0], shapes.Bowl)
    trimesh = pytest.importorskip("trimesh")
    stl = tmp_path / "my part.stl"
    trimesh.creation.box((0.2, 0.1, 0.1)).export(stl)
    m, tag = parse_object(str(stl))
    assert isinstance(m, shapes.Mesh) and tag == "my_part"
    # a YCB name goes to shapes.ycb (the real scans are tested in test_shapes_ycb.py; building
    # one's distance grid takes ~20-40 s, too long to repeat here)
    calls = []
    monkeypatch.setattr(shapes, "ycb", lambda name, **kw: calls.append(name) or shapes.Sphere())
    obj, _ = parse_object("003_cracker_box")
    assert calls == ["003_cracker_box"] and isinstance(obj, shapes.Sphere)


def test_atomic_write_and_run_log(tmp_path):
    target = tmp_path / "f.json"
    atomic_write(target, '{"a": 1}')

    def fail(tmp):
        Path(tmp).write_text("partial")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        atomic_write(target, fail)
    assert read_json(target) == {"a": 1} and os.listdir(tmp_path) == ["f.json"]
    target.write_text("{garbage")
    with pytest.raises(FileFormatError, match="not a JSON file"):
        read_json(target)
    log = tmp_path / "runs.jsonl"
    log.write_text('{"a": 1}\n{"b": 2}\n{"c": ')  # the last line cut off by a kill
    assert read_jsonl(log) == [{"a": 1}, {"b": 2}]
    log.write_text('{"a": 1}\nnot json\n{"b": 2}\n')
    with pytest.raises(FileFormatError, match="line 2"):
        read_jsonl(log)
    assert check_writable_dir(tmp_path / "new" / "dir") is None
    assert "not a directory" in check_writable_dir(target)
    (tmp_path / ".f.tmp-abc.json").write_text("left by a kill")
    assert remove_stale_temporaries(tmp_path) == 1 and not list(tmp_path.glob(".*"))


def test_outputs_without_matplotlib_skip_only_the_pictures(explored, tmp_path, monkeypatch):
    """``pip install 'jaxgpis[sim]'`` has no matplotlib: explore still writes its numbers."""
    import importlib.util

    from jaxgpis import shapes

    results = experiments.finished_runs(read_jsonl(explored / "runs.jsonl"), explored / "runs")
    find_spec = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda n, *a: None if n == "matplotlib" else find_spec(n, *a)
    )
    info = experiments.write_outputs(results, tmp_path, shapes.Sphere(), "sphere", None, (0.3,))
    assert info["skipped"] and "jaxgpis[plot]" in info["skipped"][0]
    assert not list(tmp_path.glob("*.png"))
    assert read_json(tmp_path / "sphere_summary.json")["table"]
    assert (tmp_path / "sphere_history.csv").read_text().startswith("shape,strategy")


def test_report_without_plotly_is_a_clear_error(explored, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "plotly", None)  # import plotly raises ImportError
    with pytest.raises(SystemExit) as e:
        main(["report", str(explored), "-o", str(explored / "x.html")])
    assert e.value.code == 2 and "pip install 'jaxgpis[report]'" in capsys.readouterr().err
    assert not (explored / "x.html").exists()


def test_scene_loads_in_mujoco(tmp_path):
    mujoco = pytest.importorskip("mujoco")
    for robot, nu in (("probe", 6), ("arm", 7)):
        out = tmp_path / robot / "scene.xml"
        assert main(["scene", "box:0.5,0.5,0.25", "--robot", robot, "-o", str(out), "--quiet"]) == 0
        m = mujoco.MjModel.from_xml_path(str(out))
        assert m.nu == nu and m.ngeom >= 3
    stl = tmp_path / "part.stl"
    pytest.importorskip("trimesh").creation.box((0.2, 0.1, 0.1)).export(stl)
    main(["scene", str(stl), "-o", str(tmp_path / "mesh.xml"), "--quiet"])
    assert mujoco.MjModel.from_xml_path(str(tmp_path / "mesh.xml")).nmesh == 1


def test_demo_and_sphere_small(tmp_path, capsys):
    argv = ["demo", "--budget", "0.25", "--strategies", "random_probe", "--out", str(tmp_path)]
    assert main([*argv, "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "median" not in out and "[" not in out  # one seed: one number per cell
    assert SUMMARY_KEYS - {"settings", "runs"} <= set(read_json(tmp_path / "box_summary.json"))
    assert main(["sphere", "--out", str(tmp_path)]) == 0
    assert read_json(tmp_path / "sphere_summary.json")["vertices"] > 100


def test_kill_and_resume_gives_the_same_summary(explored, tmp_path, capsys):
    """SIGKILL a real explore process in the middle of its second run, as soon as that run's
    first checkpoint is on disk; every checkpoint taken stays in runs.jsonl and --resume
    finishes it to the numbers of the uninterrupted run."""
    out = tmp_path / "killed"
    log = out / "runs.jsonl"
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "jaxgpis.cli", *EXPLORE, "--quiet", "--out", str(out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        cwd=ROOT,
        env=env,
    )
    try:
        t0 = time.time()
        while time.time() - t0 < 600 and proc.poll() is None:
            text = log.read_text() if log.exists() else ""
            if '"kind":"run"' in text and '"strategy":"active_probe"' in text:
                proc.send_signal(signal.SIGKILL)  # the second run's first checkpoint is logged
                break
            time.sleep(0.02)
    finally:
        proc.kill()
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    recs = read_jsonl(log)
    runs = [r for r in recs if r["kind"] == "run"]
    kept = [r for r in recs if r["kind"] == "checkpoint" and r["strategy"] == "active_probe"]
    assert [r["strategy"] for r in runs] == ["random_probe"] and kept, recs
    assert not (out / "sphere_summary.json").exists()
    assert main([*EXPLORE, "--out", str(out), "--resume"]) == 0
    assert "1 of 4 runs already finished" in capsys.readouterr().out
    assert len([r for r in read_jsonl(log) if r["kind"] == "run"]) == 4
    resumed = read_json(out / "sphere_summary.json")
    assert _numbers(resumed) == _numbers(read_json(explored / "sphere_summary.json"))
    # the rerun of the cut-off run measured the kept checkpoints again, to the same numbers
    again = [
        r
        for r in read_jsonl(log)
        if r["kind"] == "checkpoint" and (r["strategy"], r["seed"]) == ("active_probe", 0)
    ]
    assert json.dumps(again[: len(kept)]) == json.dumps(kept) and len(again) > len(kept)
    # a resume with other settings is refused
    with pytest.raises(SystemExit) as e:
        main([*EXPLORE[:-6], "--budget", "0.5", "--out", str(out), "--resume"])
    assert e.value.code == 2 and "other settings" in capsys.readouterr().err


# --------------------------------------------------------------------------------------------
# the HTML report in a real headless browser


def _browser() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        if shutil.which(name):
            return shutil.which(name)
    return None


def render(html_file: Path, png: Path, timeout: float = 60.0) -> dict:
    """Load a page in headless Chromium over the DevTools protocol; screenshot it.

    Returns:
        ``{"errors": [console errors and uncaught exceptions], "rect": the 3-D view's
        bounding box (CSS pixels)}``; the screenshot is written to ``png``.
    """
    from websockets.sync.client import connect

    # chromium's helper processes can still write to the profile after the browser is gone (a
    # CI run failed in the cleanup: "Directory not empty: 'Default'"): the browser starts in its
    # own process group, the whole group is killed, and a leftover file cannot fail the test
    with tempfile.TemporaryDirectory(ignore_cleanup_errors=True) as profile:
        proc = subprocess.Popen(
            [
                _browser(), "--headless", "--no-sandbox", "--disable-gpu",
                "--enable-unsafe-swiftshader", "--use-angle=swiftshader", "--no-first-run",
                f"--user-data-dir={profile}", "--remote-debugging-port=0",
                "--window-size=1200,900", "about:blank",
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )  # fmt: skip
        try:
            port_file, t0 = Path(profile) / "DevToolsActivePort", time.time()
            while not (port_file.exists() and len(port_file.read_text().split()) >= 2):
                assert time.time() - t0 < timeout, "chromium did not start"
                time.sleep(0.1)
            port = int(port_file.read_text().split()[0])
            page = _first_page(port, t0 + timeout)
            with connect(page["webSocketDebuggerUrl"], max_size=None) as ws:
                return _drive(ws, html_file, png, timeout)
        finally:
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:  # the group is gone already
                pass
            proc.wait(timeout=30)


def _first_page(port: int, deadline: float) -> dict:
    """The DevTools target of the browser's page, asked again until ``deadline`` while the
    DevTools server is not listening yet or lists no page (the port file can appear first:
    a run here once failed with a refused connection at this point)."""
    while True:
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=5) as r:
                pages = [t for t in json.load(r) if t["type"] == "page"]
            if pages:
                return pages[0]
        except OSError:
            if time.time() > deadline:
                raise
        assert time.time() < deadline, "chromium lists no page"
        time.sleep(0.2)


def _drive(ws, html_file: Path, png: Path, timeout: float) -> dict:
    errors, ids = [], iter(range(1, 10**6))

    def call(method, **params):
        i = next(ids)
        ws.send(json.dumps({"id": i, "method": method, "params": params}))
        while True:
            msg = json.loads(ws.recv(timeout=timeout))
            if msg.get("id") == i:
                return msg.get("result", {})
            m, p = msg.get("method"), msg.get("params", {})
            if m == "Runtime.consoleAPICalled" and p["type"] in ("error", "assert"):
                args = (a.get("value", a.get("description")) for a in p["args"])
                errors.append(" ".join(map(str, args)))
            elif m == "Runtime.exceptionThrown":
                d = p["exceptionDetails"]
                errors.append(d.get("exception", {}).get("description") or d.get("text"))
            elif m == "Log.entryAdded" and p["entry"]["level"] == "error":
                errors.append(p["entry"]["text"])

    for domain in ("Runtime", "Log", "Page"):
        call(f"{domain}.enable")
    call("Page.navigate", url=html_file.resolve().as_uri())
    js = (
        "(() => { const g = document.getElementById('scene3d');"
        " const c = g && g.querySelector('canvas');"
        " if (!c || !g._fullLayout) return null; const r = g.getBoundingClientRect();"
        " return [r.x, r.y, r.width, r.height]; })()"
    )
    t0, rect = time.time(), None
    while rect is None and time.time() - t0 < timeout:
        time.sleep(0.25)
        rect = call("Runtime.evaluate", expression=js, returnByValue=True)["result"].get("value")
    time.sleep(1.5)  # let WebGL draw the first frame
    call("Runtime.evaluate", expression="1")  # collect the events of that time
    shot = call("Page.captureScreenshot", format="png")
    png.write_bytes(base64.b64decode(shot["data"]))
    return {"errors": errors, "rect": rect}


def test_report_renders_in_headless_chromium(explored, tmp_path):
    pytest.importorskip("plotly")
    pytest.importorskip("websockets")
    PIL = pytest.importorskip("PIL.Image")
    html_file = tmp_path / "report.html"
    assert main(["report", str(explored), "-o", str(html_file), "--quiet"]) == 0
    text = html_file.read_text()
    assert "<script" in text and 'src="http' not in text  # self-contained: plotly.js inlined
    if _browser() is None:
        pytest.skip("no chromium (run .ci/ensure-chromium)")
    png = tmp_path / "report.png"
    res = render(html_file, png)
    assert res["rect"] is not None, "the 3-D view did not appear"
    assert res["errors"] == [], res["errors"]
    x, y, w, h = (int(v) for v in res["rect"])
    img = np.asarray(PIL.open(png).convert("RGB"))[max(y, 0) : y + h, max(x, 0) : x + w]
    colors = np.unique(img.reshape(-1, 3), axis=0)
    r, g, b = (img[..., k].astype(int) for k in range(3))
    shaded = ((r - b > 60) | (b - r > 60)).mean()  # the variance colour scale (red/blue)
    assert len(colors) > 500 and shaded > 0.02, (len(colors), shaded)


# --------------------------------------------------------------------------------------------
# --physics mjx|c: the same outputs, the scene and each run's qpos trajectory, and its replay

PHYSICS = ["explore", "sphere:0.15", "--strategies", "greedy", "--budget", "0.15"]
PHYSICS += ["--resolution", "16", "--checkpoint", "0.1", "--quiet"]
TIP_RADIUS = 0.01  # make_scene's default


def _check_physics_folder(out: Path, loop: str):
    """The files of a physics explore run, checked against the sphere's geometry."""
    from jaxgpis import replay

    mujoco = pytest.importorskip("mujoco")
    summary = read_json(out / "sphere_summary.json")
    assert summary["settings"]["physics"] == loop
    (run,) = summary["runs"]
    assert run["status"] == "ok" and run["travel"] >= 0.15 - 1e-9, run
    ply = pytest.importorskip("trimesh").load(out / "sphere_greedy_surface.ply", process=False)
    assert len(np.unique(np.asarray(ply.visual.vertex_colors)[:, :3], axis=0)) > 10
    # the sensed contacts lie on the true sphere (radius 0.15; sensing is the tip centre minus
    # the tip radius along the contact normal)
    with (out / "sphere_greedy_path.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    P = np.array([[float(r[k]) for k in "xyz"] for r in rows if r["kind"] == "contact"])
    assert len(P) >= 3 and np.abs(np.linalg.norm(P, axis=1) - 0.15).max() < 2e-3
    # the trajectory: the probe's slide joints are its tip centre, which slides on the sphere
    # at radius + tip radius once in contact
    scene = out / "sphere_scene.xml"
    m = mujoco.MjModel.from_xml_path(str(scene))
    traj = replay.read_qpos(out / "sphere_greedy_seed0_qpos.csv")
    assert traj.qpos.shape[1] == m.nq == 6 and traj.names[:3] == ("probe_x", "probe_y", "probe_z")
    np.testing.assert_allclose(np.diff(traj.t), 0.01, atol=1e-9)
    r = np.linalg.norm(traj.qpos[:, :3], axis=1)
    last = r[traj.t > traj.t[-1] - 0.5]
    assert np.abs(last - (0.15 + TIP_RADIUS)).max() < 1e-3, (last.min(), last.max())
    s = replay.check(scene, traj)
    path = np.linalg.norm(np.diff(traj.qpos[:, :3], axis=0), axis=1).sum()
    assert s["frames"] == len(traj.t) and s["out_of_range_frames"] == 0
    assert s["tip_path_m"] == pytest.approx(path, rel=1e-6) and path > run["travel"]
    assert s["touch_frames"] >= 50 and s["max_penetration_m"] < 5e-3  # max_penetration bound
    return traj


def test_explore_physics_c_writes_the_run_and_its_replay(tmp_path, capsys):
    """One C MuJoCo run (greedy, 0.15 m) through the CLI; replay --check and its errors."""
    pytest.importorskip("mujoco")
    out = tmp_path / "c"
    assert main([*PHYSICS, "--physics", "c", "--out", str(out)]) == 0
    _check_physics_folder(out, "c")
    scene, qpos = out / "sphere_scene.xml", out / "sphere_greedy_seed0_qpos.csv"
    capsys.readouterr()
    assert main(["replay", str(scene), str(qpos), "--check"]) == 0
    assert "frames touching" in capsys.readouterr().out
    # no display: the viewer falls back to the headless check
    os.environ.pop("DISPLAY", None), os.environ.pop("WAYLAND_DISPLAY", None)
    assert main(["replay", str(scene), str(qpos)]) == 0
    assert "no display" in capsys.readouterr().out
    bad = tmp_path / "bad.csv"
    bad.write_text("t,a\n0.0,nope\n")
    other = tmp_path / "one_hinge.xml"  # nq = 1
    other.write_text(
        '<mujoco><worldbody><body><joint type="hinge"/><geom size="0.1"/></body></worldbody>'
        "</mujoco>"
    )
    for argv, message in (
        ([str(scene), str(bad), "--check"], "argument QPOS"),
        ([str(tmp_path / "none.xml"), str(qpos)], "argument SCENE"),
        ([str(other), str(qpos), "--check"], "nq = 1"),
    ):
        with pytest.raises(SystemExit) as e:
            main(["replay", *argv])
        assert e.value.code == 2 and message in capsys.readouterr().err


@pytest.mark.slow
def test_explore_physics_mjx_matches_the_c_loop(tmp_path):
    """The same run in MJX (compiles the segment program: ~25-75 s on 2 cores) writes the same
    files, and its trajectory follows the C loop's over the first second of contact."""
    pytest.importorskip("mujoco.mjx")
    runs = {}
    for loop in ("mjx", "c"):
        assert main([*PHYSICS, "--physics", loop, "--out", str(tmp_path / loop)]) == 0
        runs[loop] = _check_physics_folder(tmp_path / loop, loop)
    a, b = runs["mjx"].qpos, runs["c"].qpos
    n = min(len(a), len(b), 400)
    assert np.abs(a[:n, :3] - b[:n, :3]).max() < 1e-3


def test_explore_physics_refuses_what_the_loops_cannot_do():
    pytest.importorskip("mujoco")
    from jaxgpis import shapes
    from jaxgpis.sim.physics.explore import explore_physics

    for kw, message in (
        ({"loop": "euler"}, "loop must be one of"),
        ({"strategy": "random_probe"}, "no lift-off"),
        ({"budget": -1.0}, "budget must be a positive"),
        ({"budget": float("nan")}, "budget must be a positive"),
        ({"model": "prior"}, "paper's GPIS only"),
        ({"normals": "tangent"}, "paper's GPIS only"),
    ):
        with pytest.raises(ValueError, match=message):
            explore_physics(shapes.Sphere(), **{"loop": "c", **kw})


def test_qpos_file_round_trip_and_garbage(tmp_path):
    pytest.importorskip("mujoco")
    from jaxgpis import replay

    t = np.arange(1, 6) * 0.01
    q = np.random.default_rng(0).normal(size=(5, 2))
    path = replay.write_qpos(tmp_path / "q.csv", replay.Trajectory(t, q, ("a", "b_0")))
    back = replay.read_qpos(path)
    assert back.names == ("a", "b_0")
    np.testing.assert_allclose(back.t, t, rtol=1e-9)
    np.testing.assert_allclose(back.qpos, q, rtol=1e-8)
    for text, message in (
        ("", "not a qpos trajectory"),
        ("x,a\n0,1\n", "not a qpos trajectory"),
        ("t,a\n", "want rows"),
        ("t,a\n0,1\n0.1\n", "want rows|not numbers"),
        ("t,a\n0,1\n0,2\n", "do not increase"),
        ("t,a\n0,nan\n", "non-finite"),
    ):
        (tmp_path / "bad.csv").write_text(text)
        with pytest.raises(FileFormatError, match=message):
            replay.read_qpos(tmp_path / "bad.csv")
    with pytest.raises(FileFormatError, match="cannot read"):
        replay.read_qpos(tmp_path / "missing.csv")


def test_summary_json_is_strict_json(explored):
    """A 5 % target that is never reached is ``null`` in the summary, not ``Infinity`` (which
    Python writes by default and most JSON parsers refuse)."""
    text = (explored / "sphere_summary.json").read_text()
    assert "Infinity" not in text and "NaN" not in text
    reach = json.loads(text)["travel_to_5pct_hausdorff_m"]
    values = [v for vs in reach.values() for v in vs]
    assert values and all(v is None or (isinstance(v, float) and v > 0) for v in values)


def test_scale_auto_explores_a_small_box_as_the_papers_box_in_other_units(tmp_path, capsys):
    """``--scale auto`` on a box 0.4 times the paper's: the lengths are scaled to it (the
    settings say so), and random probing with the same seed ends with 0.4 times the
    paper-size box's Hausdorff error (metres) and 1 / 0.4 times its U (the paper's IMQ kernel
    has amplitude 1 / l): the same run in other units. Without it, the CLI warns."""
    small = ["explore", "box:0.2,0.2,0.1", "--strategies", "random_probe", "--seeds", "1"]
    small += ["--resolution", "16", "--budget", "0.12", "--checkpoint", "0.04"]
    big = ["explore", "box:0.5,0.5,0.25", "--strategies", "random_probe", "--seeds", "1"]
    big += ["--resolution", "16", "--budget", "0.3", "--checkpoint", "0.1"]
    assert main([*small, "--scale", "auto", "--out", str(tmp_path / "s")]) == 0
    assert "lengths x 0.4" in capsys.readouterr().out
    assert main([*big, "--quiet", "--out", str(tmp_path / "b")]) == 0
    cfg = read_json(tmp_path / "s" / "explore_settings.json")["config"]
    assert cfg["length_unit"] == pytest.approx(0.4)
    assert cfg["spacing"] == pytest.approx(0.004) and cfg["alpha"] == pytest.approx(0.016)
    assert cfg["checkpoint"] == 0.04  # the metres typed
    a = read_json(tmp_path / "b" / "box_summary.json")["table"][-1]
    b = read_json(tmp_path / "s" / "box_summary.json")["table"][-1]
    assert b["H_median"] == pytest.approx(0.4 * a["H_median"], rel=1e-6)
    assert b["U_median"] == pytest.approx(a["U_median"] / 0.4, rel=1e-6)
    # the paper's lengths on the small box: a warning that says what to do
    assert main([*small, "--out", str(tmp_path / "w"), "--budget", "0.05"]) == 0
    assert "--scale auto" in capsys.readouterr().out
