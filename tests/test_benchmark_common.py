"""benchmarks/_common.py: the code version every results file records."""

from __future__ import annotations

import importlib.util
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def common():
    spec = importlib.util.spec_from_file_location(
        "benchmarks_common", ROOT / "benchmarks" / "_common.py"
    )
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # its dataclasses look their module up
    try:
        spec.loader.exec_module(mod)
        yield mod
    finally:
        sys.modules.pop(spec.name, None)


def _git(repo: Path, *args: str) -> str:
    out = subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


@pytest.mark.skipif(shutil.which("git") is None, reason="no git")
def test_code_version_names_the_commit_and_a_changed_tracked_file(common, tmp_path):
    """A fresh repository: its commit, clean; a tracked file changed: dirty; an untracked
    file does not count; outside any repository: None."""
    repo = tmp_path / "r"
    repo.mkdir()
    _git(repo, "init", "-q")
    (repo / "a.txt").write_text("1\n")
    _git(repo, "add", "a.txt")
    _git(repo, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "one")
    head = _git(repo, "rev-parse", "HEAD")
    assert common.code_version(repo) == {"commit": head, "dirty": False}
    (repo / "new.txt").write_text("x\n")
    assert common.code_version(repo) == {"commit": head, "dirty": False}
    (repo / "a.txt").write_text("2\n")
    assert common.code_version(repo) == {"commit": head, "dirty": True}
    outside = tmp_path / "plain"
    outside.mkdir()
    if subprocess.run(["git", "-C", str(outside), "rev-parse"], capture_output=True).returncode:
        assert common.code_version(outside) == {"commit": None, "dirty": None}


def test_machine_info_records_the_code_version(common):
    info = common.machine_info()
    assert set(info["code"]) == {"commit", "dirty"}
    assert info["code"] == common.code_version()
    assert sys.version.split()[0] == info["python"]
