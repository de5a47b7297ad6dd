"""Packaging: ``python -m build`` makes a wheel holding the whole package with its metadata,
extras and the ``jaxgpis`` entry point, and the wheel installs and runs.

* fast (default suite): the wheel is built offline (``--no-isolation``, from a copy of the
  sources) and checked against the source tree; it is installed with ``pip --no-deps`` into a
  bare venv whose dependencies come from this environment (a ``.pth`` file), and its console
  script runs from outside the checkout;
* slow: a fresh venv installs ``'<wheel>[sim]'`` from the package index and runs
  ``jaxgpis --help`` and ``jaxgpis explore box --budget 0.5`` (minutes: it downloads jax, jaxlib
  and mujoco). ``.ci/check-wheel`` does the same from a shell.
"""

from __future__ import annotations

import email.parser
import os
import shutil
import site
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
ENV = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "PYTHONPATH": ""}


def _run(cmd, cwd, timeout=300, env=ENV) -> subprocess.CompletedProcess:
    p = subprocess.run(
        [str(c) for c in cmd], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout
    )
    assert p.returncode == 0, f"{cmd}\n{p.stdout[-2000:]}\n{p.stderr[-3000:]}"
    return p


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    pytest.importorskip("build")
    src = tmp_path_factory.mktemp("src")
    for f in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / f, src / f)
    shutil.copytree(ROOT / "jaxgpis", src / "jaxgpis", ignore=shutil.ignore_patterns("__pycache__"))
    dist = tmp_path_factory.mktemp("dist")
    cmd = [sys.executable, "-m", "build", "--wheel", "--no-isolation", "--outdir", dist, src]
    _run(cmd, cwd=src)
    (whl,) = dist.glob("jaxgpis-*.whl")
    return whl


def test_wheel_holds_the_package_its_metadata_and_entry_point(wheel):
    version = PYPROJECT["project"]["version"]
    assert wheel.name == f"jaxgpis-{version}-py3-none-any.whl"
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        meta = email.parser.Parser().parsestr(
            z.read(f"jaxgpis-{version}.dist-info/METADATA").decode()
        )
        entry = z.read(f"jaxgpis-{version}.dist-info/entry_points.txt").decode()
    sources = {p.relative_to(ROOT).as_posix() for p in (ROOT / "jaxgpis").rglob("*.py")}
    assert {n for n in names if n.endswith(".py")} == sources  # every module, nothing else
    assert not [n for n in names if n.startswith(("tests/", "benchmarks/", "examples/"))]
    assert meta["Name"] == "jaxgpis" and meta["Version"] == version
    assert meta["Requires-Python"] == PYPROJECT["project"]["requires-python"]
    requires = meta.get_all("Requires-Dist")
    for dep in PYPROJECT["project"]["dependencies"]:
        assert dep in requires, (dep, requires)
    assert 'mujoco==3.17.0; extra == "sim"' in requires
    assert 'mujoco-mjx==3.17.0; extra == "sim"' in requires
    extras = set(meta.get_all("Provides-Extra"))
    assert set(PYPROJECT["project"]["optional-dependencies"]) == extras
    assert "[console_scripts]\njaxgpis = jaxgpis.cli:main" in entry
    assert "jaxgpis explore" in meta.get_payload()  # the README is the long description


def test_wheel_installs_and_its_console_script_runs(wheel, tmp_path):
    """Into a bare venv (``--no-deps``; the dependencies of this environment on a ``.pth``), run
    from outside the checkout: the installed copy is imported, not the sources."""
    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", venv], cwd=tmp_path)
    py = venv / "bin" / "python"
    purelib = Path(_run([py, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                        cwd=tmp_path).stdout.strip())  # fmt: skip
    (purelib / "_deps_from_dev_env.pth").write_text("\n".join(site.getsitepackages()) + "\n")
    pip = [sys.executable, "-m", "pip", "--python", py, "install", "--no-deps", "--no-index"]
    _run([*pip, "--quiet", wheel], cwd=tmp_path)
    find = "import importlib.util as u; print(u.find_spec('jaxgpis').origin)"  # no jax import
    where = _run([py, "-c", find], cwd=tmp_path).stdout
    assert where.strip() == str(purelib / "jaxgpis" / "__init__.py"), where
    jaxgpis = venv / "bin" / "jaxgpis"
    assert (jaxgpis.read_text().splitlines()[0]) == f"#!{py}"
    help_text = _run([jaxgpis, "--help"], cwd=tmp_path).stdout
    for cmd in ("explore", "report", "scene", "replay", "demo"):
        assert cmd in help_text


@pytest.mark.slow
def test_fresh_venv_installs_the_wheel_with_sim_and_explores(wheel, tmp_path):
    """``pip install '<wheel>[sim]'`` into a fresh venv (from the package index), then the two
    commands of the issue."""
    venv = tmp_path / "fresh"
    _run([sys.executable, "-m", "venv", venv], cwd=tmp_path)
    _run([venv / "bin" / "python", "-m", "pip", "install", "--quiet", f"{wheel}[sim]"],
         cwd=tmp_path, timeout=1800)  # fmt: skip
    jaxgpis = venv / "bin" / "jaxgpis"
    assert "explore" in _run([jaxgpis, "--help"], cwd=tmp_path).stdout
    out = tmp_path / "out"
    _run([jaxgpis, "explore", "box", "--budget", "0.5", "--out", out], cwd=tmp_path, timeout=1800)
    assert (out / "box_summary.json").is_file() and (out / "box_greedy_surface.ply").is_file()
