"""The README's benchmark tables are what ``benchmarks/report.py`` generates from the committed
``benchmarks/results/*.json`` (a table edited by hand, or a results file rerun without
regenerating the README, fails here)."""

from __future__ import annotations

import importlib.util
import json
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "report.py"
_spec = importlib.util.spec_from_file_location("benchmark_report", SCRIPT)
report = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(report)


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=60
    )


def test_readme_tables_match_the_committed_results():
    p = _run("--check")
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr


def test_check_fails_on_a_changed_result_and_on_missing_markers(tmp_path, capsys):
    results = tmp_path / "results"
    shutil.copytree(ROOT / "benchmarks" / "results", results)
    readme = tmp_path / "README.md"
    shutil.copy(ROOT / "README.md", readme)
    args = ["--readme", str(readme), "--results", str(results)]
    assert report.main(["--check", *args]) == 0
    # a new measurement: the generated table changes, --check fails with a diff, a plain run
    # rewrites the README, and --check passes again
    f = results / "update_latency.json"
    data = json.loads(f.read_text())
    data["results"]["updates"][0]["add"]["timing"]["median"] = 0.123
    f.write_text(json.dumps(data))
    capsys.readouterr()
    assert report.main(["--check", *args]) == 1
    assert "+| float64 | 256 | 384 | 123 ms |" in capsys.readouterr().out
    assert report.main(args) == 0
    assert "| float64 | 256 | 384 | 123 ms |" in readme.read_text()
    assert report.main(["--check", *args]) == 0
    # every section must have its markers
    readme.write_text(readme.read_text().replace("<!-- report.py:begin normals_bowl -->", ""))
    try:
        report.main(["--check", *args])
    except SystemExit as e:
        assert "normals_bowl" in str(e)
    else:
        raise AssertionError("a README without the normals_bowl markers passed")


def test_throughput_sections_of_separate_runs_keep_their_own_settings():
    """``rollout_throughput.py --robot arm`` adds the arm's section to a file whose probe
    section came from another run: the table has a row per robot, each robot's batches from
    its own settings ("-" where it ran no such batch), and the line under it names both runs."""
    data = json.loads((ROOT / "benchmarks" / "results" / "rollout_throughput.json").read_text())
    probe = json.loads(json.dumps(data["results"]["probe"]))
    probe["config"] = {**probe["config"], "batches": [1, 8], "duration": 2.0}
    probe["mjx"] = [m for m in probe["mjx"] if m["batch"] in (1, 8)]
    data["results"]["probe"] = probe
    text = report.rollout_throughput({"rollout_throughput.json": data})
    rows = {line.split(" | ")[0].lstrip("| "): line for line in text.splitlines()[:4]}
    probe_cells = rows["probe on a 0.2 m box"].split(" | ")
    assert probe_cells[4:7] == ["-", "-", "-"]  # no batch 32, 64, 128 in its own run
    arm = [r.split(" | ") for k, r in rows.items() if k.startswith("arm")]
    assert len(arm) == 1 and "-" not in arm[0][2:7]
    assert "probe on a 0.2 m box: 2 s runs, MJX vmap batches 1, 8" in text
    assert "4 s runs, MJX vmap batches 1, 8, 32, 64, 128" in text
