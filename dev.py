#!/usr/bin/env python3
"""Project tasks that need nothing but Python 3.11+ and pip.

    python3 dev.py demo        # create .venv, install jaxgpis with its extras, run the main job
    python3 dev.py test        # create .venv, install, run the test suite
    python3 dev.py lint        # ruff check + ruff format --check on the Python code
    python3 dev.py test-slow   # the slow tests only
    python3 dev.py bench       # the microbenchmarks in benchmarks/
    python3 dev.py docs        # the API reference from the docstrings (pdoc) -> docs/api/

The virtual environment lives in ./.venv and is reused; set JAXGPIS_VENV to put it elsewhere.
"""

from __future__ import annotations

import os
import subprocess
import sys
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = Path(os.environ.get("JAXGPIS_VENV", ROOT / ".venv"))
BIN = VENV / ("Scripts" if os.name == "nt" else "bin")
PY = BIN / "python"
STAMP = VENV / ".jaxgpis-installed"
# the Python code, not the *.md
LINTED = ("jaxgpis", "tests", "benchmarks", "examples", "docs", "dev.py")


def run(*cmd: str | Path) -> None:
    print("+", " ".join(map(str, cmd)), flush=True)
    subprocess.run([str(c) for c in cmd], check=True, cwd=ROOT)


def ensure_env() -> None:
    if sys.version_info < (3, 11):  # noqa: UP036 (dev.py runs before any install)
        sys.exit(f"jaxgpis needs Python >= 3.11, this is {sys.version.split()[0]}")
    if not PY.exists():
        print(f"creating virtual environment in {VENV}", flush=True)
        venv.EnvBuilder(with_pip=True).create(VENV)
    deps = (ROOT / "pyproject.toml").stat().st_mtime
    if not STAMP.exists() or STAMP.stat().st_mtime < deps:
        run(PY, "-m", "pip", "install", "--quiet", "--upgrade", "pip")
        run(PY, "-m", "pip", "install", "--quiet", "-e", f"{ROOT}[dev]")
        STAMP.touch()


def main(argv: list[str]) -> int:
    task = argv[0] if argv else "help"
    rest = argv[1:]
    if task not in {"demo", "test", "test-slow", "bench", "lint", "docs"}:
        print(__doc__)
        return 0 if task == "help" else 2
    ensure_env()
    try:
        if task == "demo":
            run(PY, "-m", "jaxgpis.cli", "demo", *rest)
        elif task == "test":
            # the HTML report test needs a headless browser: installed from the system's
            # packages when missing (the test skips itself where that is impossible)
            # and a C compiler for the native triangular solves (jaxgpis.gpis.triangular)
            if os.name == "posix":
                run("bash", ROOT / ".ci" / "ensure-chromium")
                run("bash", ROOT / ".ci" / "ensure-cc")
            # two workers, one test file each at a time (module fixtures compile once): the
            # suite took 12.9-13.6 min on the quiet 2-core development machine (2026-12-17),
            # about 25 min of CPU, most of it XLA compiles
            # (--durations: the slowest tests are named in every run's output, CI's too)
            run(PY, "-m", "pytest", "-q", "-n", "2", "--dist", "loadfile", "--durations=25", *rest)
        elif task == "test-slow":
            # XLA's default compiler pipeline, as users get it (the default suite compiles
            # with the cheap one: tests/conftest.py _cheap_compiles)
            os.environ.setdefault("JAXGPIS_TEST_XLA_OPT", "1")
            run(PY, "-m", "pytest", "-q", "-m", "slow", *rest)
        elif task == "lint":  # CI runs it before the tests; `test` itself does not lint
            run(PY, "-m", "ruff", "check", *LINTED, *rest)
            run(PY, "-m", "ruff", "format", "--check", *LINTED)
        elif task == "docs":
            run(PY, ROOT / "docs" / "build_api.py", *rest)
        elif task == "bench":
            for script in sorted((ROOT / "benchmarks").glob("[!_]*.py")):
                if script.name != "report.py":
                    run(PY, script, *rest)
            run(PY, ROOT / "benchmarks" / "report.py")  # the README tables from the new results
    except subprocess.CalledProcessError as e:
        return e.returncode
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
