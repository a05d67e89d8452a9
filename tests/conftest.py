"""Test configuration: the checkout on sys.path, and skips made failures where they must not happen.

A test may skip only for an optional tool (the ``[test]`` extra installs every one). With
``NSOMO_FAIL_ON_SKIP=1`` (``.ci/run`` sets it) any skip fails the run.
"""

import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def pytest_sessionfinish(session, exitstatus):
    if os.environ.get("NSOMO_FAIL_ON_SKIP") != "1":
        return
    reporter = session.config.pluginmanager.get_plugin("terminalreporter")
    skipped = reporter.stats.get("skipped", []) if reporter else []
    if skipped:
        for rep in skipped:
            reporter.write_line(f"NSOMO_FAIL_ON_SKIP: skipped {rep.nodeid}: {rep.longrepr}")
        session.exitstatus = pytest.ExitCode.TESTS_FAILED
