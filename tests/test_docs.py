"""The API reference builds from the docstrings (pdoc, ``docs/build_api.py``) and documents the
main public names, with their Google-style sections rendered."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MODULES = ["jaxgpis.gpis", "jaxgpis.surface", "jaxgpis.sim.kinematic", "jaxgpis.sim.ideal"]
MODULES += ["jaxgpis.experiments"]
#: module page -> public names it must document
KEY_NAMES = {
    "jaxgpis/gpis.html": ("fit", "add", "predict", "normal", "variance_grad", "GPISParams"),
    "jaxgpis/surface.html": ("extract_mesh", "uncertainty_measure", "write_ply", "SurfaceMesh"),
    "jaxgpis/sim/kinematic.html": ("explore", "make_policy", "Recorder"),
    "jaxgpis/sim/ideal.html": ("greedy_run", "slide_step", "ray_cast"),
    "jaxgpis/experiments.html": ("compare", "summary_table", "write_outputs", "save_run"),
}


def _build_api():
    spec = importlib.util.spec_from_file_location("build_api", ROOT / "docs" / "build_api.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_api_reference_documents_the_main_names(tmp_path):
    pytest.importorskip("pdoc")
    build_api = _build_api()
    files = build_api.build(MODULES, tmp_path)
    pages = {p.relative_to(tmp_path).as_posix() for p in files}
    assert set(KEY_NAMES) <= pages and "index.html" in pages, pages
    for page, names in KEY_NAMES.items():
        html = (tmp_path / page).read_text()
        for name in names:
            assert re.search(rf'id="{name}"', html), f"{name} is not documented in {page}"
    gpis = (tmp_path / "jaxgpis/gpis.html").read_text()
    # the docstring of fit, with its Google "Args"/"Returns"/"Raises" sections rendered
    assert "Build a GPIS from a batch of observations" in gpis
    assert re.search(r"<h6[^>]*>Arguments:</h6>", gpis) and "Raises:" in gpis


def test_public_modules_leave_out_private_ones_and_shims():
    mods = _build_api().public_modules()
    assert {"jaxgpis", "jaxgpis.gpis.update", "jaxgpis.sim.physics.mjx_loop"} <= set(mods)
    assert "jaxgpis.replay" in mods and "jaxgpis.sim.physics.explore" in mods
    assert not [m for m in mods if "._" in m] and "jaxgpis.sim.rollout" not in mods
