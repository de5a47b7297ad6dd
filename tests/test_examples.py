"""The examples run as written (small sizes: ``JAXGPIS_EXAMPLES_SMALL=1``), in this process so
that they cost their compiles only, and print what they claim: the learned sphere's radius and
normal, a sweep with its picture, the add-vs-refit latency."""

from __future__ import annotations

import re
import runpy
import sys
from pathlib import Path

import numpy as np
import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def run_example(name: str, monkeypatch, capsys, *argv: str) -> str:
    monkeypatch.setenv("JAXGPIS_EXAMPLES_SMALL", "1")
    monkeypatch.setattr(sys, "argv", [name, *argv])
    runpy.run_path(str(EXAMPLES / name), run_name="__main__")
    return capsys.readouterr().out


def _floats(text: str) -> list[float]:
    return [float(v) for v in re.findall(r"-?\d+(?:\.\d*)?(?:e[-+]\d+)?", text)]


def test_the_examples_are_these_three():
    assert sorted(p.name for p in EXAMPLES.glob("*.py")) == [
        "library.py",
        "sweep.py",
        "update_latency.py",
    ]


def test_library_example(monkeypatch, capsys):
    out = run_example("library.py", monkeypatch, capsys)
    lines = dict(line.split(":", 1) for line in out.splitlines() if ":" in line)
    assert "OK" in lines["points"] and lines["points"].split()[0] == "80"
    normal = _floats(lines["normal at the north pole"])
    np.testing.assert_allclose(normal, [0, 0, 1], atol=0.02)  # the sphere's outward normal
    r_min, r_max = _floats(lines["mesh"].split("radius")[1])[:2]
    assert 0.19 < r_min <= r_max < 0.21, (r_min, r_max)  # the true radius is 0.2
    assert all(m > 0 for m in _floats(lines["mean off the surface"])[:4])  # outside: c -> 1
    assert 0 < _floats(out.splitlines()[-1])[0] < 1


def test_sweep_example_one_vmapped_call_and_a_picture(monkeypatch, capsys, tmp_path):
    png = tmp_path / "sweep.png"
    out = run_example("sweep.py", monkeypatch, capsys, str(png))
    rows = [line for line in out.splitlines() if line.startswith("l = ")]
    assert len(rows) == 4, out  # 2 length scales x 2 steps, each the median of 2 seeds
    for line in rows:
        travel = [float(v) for v in re.search(r"travel \[(.*?)\]", line)[1].split(",")]
        assert all(t >= 0.2 for t in travel), line  # every run slid its budget
    # halving the step doubles the samples (the sliding step is the sample spacing)
    points = [[int(v) for v in re.search(r"points \[(.*?)\]", r)[1].split(",")] for r in rows]
    assert 1.6 < np.mean(points[0]) / np.mean(points[1]) < 2.4, points
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_update_latency_example(monkeypatch, capsys):
    out = run_example("update_latency.py", monkeypatch, capsys)
    m = re.search(r"n = (\d+): add ([\d.]+) ms .* refit ([\d.]+) ms: refit / add = (\d+)x", out)
    assert m, out
    assert int(m[1]) == 256 + 17 and float(m[2]) > 0 and float(m[3]) > 0  # no timing asserts


@pytest.mark.parametrize("name", ["library.py", "sweep.py", "update_latency.py"])
def test_examples_say_how_to_run_them(name):
    text = (EXAMPLES / name).read_text()
    assert f"python examples/{name}" in text and "JAXGPIS_EXAMPLES_SMALL" in text
