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
