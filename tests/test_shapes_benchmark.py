"""``benchmarks/shapes.py``'s bookkeeping on a synthetic run log (no exploration): medians and
ranges over seeds, stalled runs named in the table, the probing baselines compared under the
paper's model when they were run only with it, run logs of several shards summarised as one,
and bad ``--configs`` / ``--shard`` refused."""

from __future__ import annotations

import json

import numpy as np
import pytest

from jaxgpis.sim import kinematic as K
from tests import benchmark_scripts

bench = benchmark_scripts.load("shapes", "shapes_benchmark")
CPS = (1.0, 2.0, 4.0)
DIAG = 0.75
REC = f"{K.RECOMMENDED_STRATEGY}:{K.RECOMMENDED_MODEL}"


def _run(strategy, model, seed, h, u, status="ok", reach=None):
    """A run record with Hausdorff ``h[i]`` (m) and U ``u[i]`` at the checkpoints."""
    at = {
        str(t): {"hausdorff": h[i], "chamfer": h[i] / 10, "uncertainty": u[i]}
        for i, t in enumerate(CPS)
    }
    return {
        "kind": "run",
        "object": "box",
        "strategy": strategy,
        "model": model,
        "seed": seed,
        "status": status,
        "diagonal_m": DIAG,
        "at": at,
        "travel_to_5pct_m": reach,
        "final_travel_m": 4.0,
        "n_points": 100,
        "seconds": 1.0,
    }


def _call(*args) -> int:
    try:
        return bench.main(list(args))
    except SystemExit as e:  # argparse's usage errors
        return e.code


@pytest.fixture(scope="module")
def runs_dir(tmp_path_factory):
    """A results folder with two shards' run logs (no summary yet)."""
    d = tmp_path_factory.mktemp("results")
    s, m = REC.split(":")
    mine = [
        _run(s, m, 0, [0.20, 0.05, 0.030], [1.0, 0.5, 0.30], reach=4.0),
        _run(s, m, 1, [0.22, 0.06, 0.035], [1.1, 0.6, 0.32], reach=4.0),
        _run(s, m, 2, [0.30, 0.30, 0.300], [2.0, 2.0, 2.00], status="stalled"),
    ]
    mine[0]["code"] = {"commit": "abc", "dirty": False}  # the code each run was made with
    mine[1]["code"] = {"commit": "abc", "dirty": True}  # (the others: logged before it was)
    for r, h in zip(mine, (0.020, 0.025, None), strict=True):  # --final-resolution's record
        r["fine"] = {"resolution": 100, "hausdorff": h, "chamfer": 0.004, "floor_hausdorff": 0.01}
    probes = [
        _run("random_probe", "paper", k, [0.15, 0.14, 0.13], [2.0, 1.8, 1.5]) for k in range(3)
    ] + [_run("active_probe", "paper", k, [0.18, 0.17, 0.16], [1.9, 1.2, 0.8]) for k in range(3)]
    # two shards' logs, each with some of the runs (and a checkpoint record, skipped)
    for i, recs in enumerate((mine[:2] + probes[:3], mine[2:] + probes[3:])):
        lines = [json.dumps({"kind": "checkpoint", "object": "box"})] + [
            json.dumps(r) for r in recs
        ]
        (d / f"shapes_runs.{i}of2.jsonl").write_text("\n".join(lines) + "\n")
    return d


@pytest.fixture(scope="module")
def summary(runs_dir):
    d = runs_dir
    rc = _call(
        "--objects", "box", "--configs", REC, "random_probe:paper", "active_probe:paper",
        "--seeds", "3", "--budget", "4", "--checkpoints", *map(str, CPS),
        "--results", str(d), "--summarise-only",
    )  # fmt: skip
    assert rc == 0
    return json.loads((d / "shapes.json").read_text()), (d / "shapes.md").read_text()


def test_medians_ranges_and_stalled_runs(summary):
    data, table = summary
    assert data["missing_runs"] == []
    s, m = REC.split(":")
    row = next(
        r for r in data["rows"] if (r["strategy"], r["model"], r.get("travel")) == (s, m, 4.0)
    )
    h = np.array([0.030, 0.035, 0.300])
    assert row["seeds"] == 3
    assert row["hausdorff_m"]["median"] == pytest.approx(np.median(h))
    assert row["hausdorff_pct"]["max"] == pytest.approx(100 * 0.3 / DIAG)
    reach = next(r for r in data["rows"] if (r["strategy"], r.get("travel")) == (s, None))
    assert reach["not_ok"] == ["seed 2: stalled"] and reach["travel_to_5pct_median_m"] == 4.0
    assert "seed 2: stalled" in table


def test_the_final_models_fine_metrics_are_summarised(summary):
    data, _ = summary
    s, m = REC.split(":")
    row = next(r for r in data["rows"] if (r["strategy"], r.get("travel")) == (s, None))
    assert row["fine_resolution"] == 100
    # a run with no surface at the fine resolution (None) is left out of the median
    assert row["fine_hausdorff_pct"]["n"] == 2
    assert row["fine_hausdorff_pct"]["median"] == pytest.approx(100 * 0.0225 / DIAG)
    assert row["fine_floor_pct"]["median"] == pytest.approx(100 * 0.01 / DIAG)
    probe = next(
        r for r in data["rows"] if (r["strategy"], r.get("travel")) == ("random_probe", None)
    )
    assert "fine_resolution" not in probe


def test_targets_compare_with_the_probing_baselines(summary):
    data, _ = summary
    t = {c["target"].split(" (")[0]: c["pass"] for c in data["targets"]}
    # 4 m: median H 0.035 m = 4.7 % <= 8 %; C 0.47 % <= 1.5 %
    assert t["box: Hausdorff <= 8 % at 4 m"] and t["box: Chamfer <= 1.5 % at 4 m"]
    # 1 m: 0.22 m against random probing's 0.15 m: MISS; U 1.1 < 2.0: PASS
    assert not t["box: Hausdorff below random_probe at 1 m"]
    assert t["box: U below random_probe at 1 m"]
    # 4 m: U 0.32 against active probing's 0.8
    assert t["box: U below active_probe at 4 m"] and t["box: Hausdorff below active_probe at 4 m"]
    # reached at 4 m; the probes never reach 5 %
    assert t["box: Hausdorff <= 5 % with less travel than random_probe"]


def test_the_metric_floor_is_reported_and_named_where_a_target_is_below_it(summary):
    data, table = summary
    f = data["floors"]["box"]
    # the box on the runs' grid (margin 0.2, 40 cells: 2.25 cm cells) misses its own edges and
    # corners by a fraction of a cell; 4000 truth samples add their gaps
    assert f["cell_m"] == pytest.approx(0.9 / 40)
    assert 0 < f["hausdorff_m"] < 2 * f["cell_m"] and 0 < f["chamfer_m"] < f["hausdorff_m"]
    assert f["hausdorff_pct"] == pytest.approx(100 * f["hausdorff_m"] / DIAG)
    assert "Floor of the metric grid" in table
    # a target below the floor says the true surface itself misses it on this grid; one above
    # does not
    high = {"box": {**f, "hausdorff_pct": 9.0}}
    texts = [t for t, _ in bench.targets(data["rows"], *REC.split(":")[::-1], 4.0, high)]
    assert any("8 % at 4 m" in t and "the true surface itself" in t for t in texts)
    assert not any("the true surface itself" in c["target"] for c in data["targets"])


def test_the_summary_counts_the_runs_of_each_code_version(summary):
    data, _ = summary
    assert data["machine"]["code_of_runs"] == {"abc": 1, "abc+dirty": 1, "unrecorded": 7}


def test_a_run_records_the_code_it_was_made_with(tmp_path):
    """A real (tiny) run: its record in the run log carries the checkout's code version."""
    rc = _call(
        "--objects", "box", "--configs", "random_probe:paper", "--seeds", "1",
        "--budget", "0.05", "--checkpoints", "0.05", "--mesh-resolution", "8",
        "--hausdorff-samples", "50", "--results", str(tmp_path),
    )  # fmt: skip
    assert rc == 0
    runs = [r for r in bench.read_jsonl(tmp_path / "shapes_runs.jsonl") if r["kind"] == "run"]
    assert len(runs) == 1 and runs[0]["code"] == bench.code_version()
    summary = json.loads((tmp_path / "shapes.json").read_text())
    assert sum(summary["machine"]["code_of_runs"].values()) == 1


def test_bad_configs_and_shards_are_refused(tmp_path, capsys):
    assert _call("--configs", "greedy:nope", "--results", str(tmp_path), "--summarise-only") == 2
    assert "--configs" in capsys.readouterr().err
    assert _call("--shard", "2/2", "--results", str(tmp_path), "--summarise-only") == 2
    assert "--shard" in capsys.readouterr().err


def test_scale_scales_the_objects_and_refuses_mixed_run_logs(tmp_path, capsys):
    """``--scale 0.4`` (the YCB objects at real size): the objects are 0.4 times the paper's
    (their diagonals, measured here from their bounds), bad scales are refused, and a run log
    of another scale is not resumed into this one."""
    for name in ("box", "bowl", "cylinder", "torus"):
        big, small = bench.make_object(name), bench.make_object(name, 0.4)
        lo, hi = small.bounds(margin=0.0)
        assert np.linalg.norm(np.asarray(hi) - np.asarray(lo)) == pytest.approx(
            0.4 * big.characteristic_size, rel=1e-9
        )
    assert _call("--scale", "0", "--results", str(tmp_path), "--summarise-only") == 2
    assert "--scale" in capsys.readouterr().err
    rec = {**_run("random_probe", "paper", 0, [0.2, 0.1, 0.05], [1, 1, 1]), "scale": 1.0}
    (tmp_path / "shapes_runs.jsonl").write_text(json.dumps(rec) + "\n")
    rc = _call(
        "--objects", "box", "--configs", "random_probe:paper", "--seeds", "1", "--budget", "4",
        "--scale", "0.4", "--results", str(tmp_path), "--summarise-only",
    )  # fmt: skip
    assert rc == 2
    assert "scale" in capsys.readouterr().err


def test_targets_for_another_configuration(runs_dir, tmp_path):
    """``--targets-for S:M`` judges the targets for a configuration that is not the recommended
    one (here the active prober against itself and random probing) into its own summary file,
    leaving the tag's summary alone; a configuration without runs is refused."""
    import shutil

    d = tmp_path / "results"
    d.mkdir()
    for f in runs_dir.glob("shapes_runs.*of2.jsonl"):
        shutil.copy(f, d / f.name)
    args = ["--objects", "box", "--configs", REC, "random_probe:paper", "active_probe:paper"]
    args += ["--seeds", "3", "--budget", "4", "--checkpoints", *map(str, CPS)]
    args += ["--results", str(d), "--summarise-only"]
    assert _call(*args, "--targets-for", "active_probe:paper") == 0
    assert not (d / "shapes.json").exists()
    data = json.loads((d / "shapes_targets_active_probe_paper.json").read_text())
    assert data["settings"]["recommended"] == {"model": "paper", "strategy": "active_probe"}
    assert data["settings"]["targets_for_recommended"] is False
    t = {c["target"].split(" (")[0]: c["pass"] for c in data["targets"]}
    # the active prober's own 4 m Hausdorff (0.16 m = 21 %) misses 8 %
    assert t["box: Hausdorff <= 8 % at 4 m"] is False
    assert _call(*args, "--targets-for", "greedy:paper") == 2
    assert _call(*args, "--targets-for", "nonsense") == 2
