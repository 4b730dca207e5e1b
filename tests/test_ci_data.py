"""A CI run (``CI=true``) without the real EEG fails instead of skipping the real-data tests;
elsewhere those tests skip and name the folder."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

from tests.conftest import (
    EEGMMIDB_RUNS,
    EEGMMIDB_SUBJECTS,
    ROOT,
    SHARED_DATA,
    ci_data_missing,
    eegmmidb_available,
)


def test_ci_without_the_data_is_an_error_and_without_ci_it_is_not(tmp_path: Path) -> None:
    empty = tmp_path / "data"
    why = ci_data_missing({"CI": "true"}, empty)
    assert why is not None and str(empty) in why and "S001" in why and "xdf/minimal.xdf" in why
    assert ci_data_missing({}, empty) is None
    assert ci_data_missing({"CI": "false"}, empty) is None


def test_ci_with_the_data_goes_ahead() -> None:
    present = all(eegmmidb_available(s, EEGMMIDB_RUNS) for s in EEGMMIDB_SUBJECTS)
    assert (ci_data_missing({"CI": "true"}) is None) == (present and (SHARED_DATA / "xdf" / "minimal.xdf").is_file())


def test_a_ci_pytest_run_in_a_clone_without_shared_data_fails(tmp_path: Path) -> None:
    """The project's own conftest, in a clone with no ``shared/`` beside it: pytest refuses to
    run under CI=true (exit 4, the reason on stderr) and runs the test without it."""
    clone = tmp_path / "clone"
    (clone / "tests").mkdir(parents=True)
    shutil.copy(ROOT / "tests" / "conftest.py", clone / "tests" / "conftest.py")
    (clone / "tests" / "__init__.py").write_text("")
    (clone / "tests" / "test_nothing.py").write_text("def test_nothing() -> None:\n    pass\n")
    env = {k: v for k, v in os.environ.items() if k not in ("CI", "PYTEST_XDIST_WORKER", "PYTEST_ADDOPTS")}
    command = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "no:xdist", "tests"]
    ci = subprocess.run(command, cwd=clone, env={**env, "CI": "true"}, capture_output=True, text=True, timeout=120)
    assert ci.returncode == 4, ci.stdout + ci.stderr
    assert f"CI=true but the real EEG is missing under {tmp_path / 'shared' / 'data'}" in ci.stderr
    plain = subprocess.run(command, cwd=clone, env=env, capture_output=True, text=True, timeout=120)
    assert plain.returncode == 0 and "1 passed" in plain.stdout, plain.stdout + plain.stderr
