"""benchmarks/shape_errors.py: the error regions it reports, and the README table made of them."""

from __future__ import annotations

import numpy as np
import pytest

from tests import benchmark_scripts


@pytest.fixture(scope="module")
def script():
    return benchmark_scripts.load("shape_errors")


def test_error_region_counts_bounds_and_worst_point(script):
    P = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 3.0], [-1.0, 0.5, 4.0], [0.2, 0.2, 0.2]])
    d = np.array([0.01, 0.3, 0.2, 0.05])
    r = script.error_region(P, d, 0.1)
    assert r["count"] == 2 and r["of"] == 4 and r["max_m"] == pytest.approx(0.3)
    assert r["worst"] == [1.0, 2.0, 3.0]
    np.testing.assert_allclose(r["bbox"], [[-1.0, 0.5, 3.0], [1.0, 2.0, 4.0]])
    # nothing beyond the tolerance: no box
    r = script.error_region(P, d, 1.0)
    assert r["count"] == 0 and "bbox" not in r


def test_the_readme_table_says_what_the_results_file_holds():
    report = benchmark_scripts.load("report")
    run = {
        "object": "box",
        "seed": 3,
        "hausdorff_pct": 12.345,
        "contacts": 800,
        "missing": {"count": 7, "of": 4000, "bbox": [[0, 0, 0.1], [0.1, 0.2, 0.3]],
                    "contacts_within_tolerance": 0},
        "spurious": {"count": 0, "of": 1000},
        "highest_variance_vertex": {"at": [0.0, 0.0, 0.11], "variance": 0.18,
                                    "median_vertex_variance": 0.0055},
    }  # fmt: skip
    data = {
        "config": dict(strategy="global", model="prior", budget=8.0, seeds=[3], tolerance=0.05,
                       mesh_resolution=40, hausdorff_samples=4000),
        "results": {"runs": [run, {"object": "bowl", "seed": 1, "status": "no_surface",
                                   "diagonal_m": 0.43}]},
        "machine": {"cpu_count": 2, "jax": "x"},
    }  # fmt: skip
    text = report.shape_errors({"shape_errors.json": data})
    row = next(line for line in text.splitlines() if line.startswith("| box, 3"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[1] == "12.3"
    assert cells[2] == "7 of 4000: x [0.000, 0.100], y [0.000, 0.200], z [0.100, 0.300]"
    assert cells[3] == "0 of 800"
    assert cells[4] == "0 of 1000: -"
    assert cells[5].startswith("(0.0, 0.0, 0.11): 0.180")
    # a run that learned no surface says so instead of a row of numbers
    row = next(line for line in text.splitlines() if line.startswith("| bowl, 1"))
    assert [c.strip() for c in row.strip("|").split("|")][1:] == ["no_surface", "-", "-", "-", "-"]
