"""Test-suite setup shared by every test folder.

Keeps pytest from importing the repository root as a package, makes a CI run that passed no test
fail, fails a `./ember test` run whose ruff check failed, and sets the Hypothesis profiles (no
deadline: timings on a 2-core CI machine are noise).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest
from hypothesis import settings

REPO_ROOT = Path(__file__).resolve().parent.parent
# Shared closed-form oracles (tests/oracles.py) import as a top-level module from any folder.
sys.path.insert(0, str(Path(__file__).resolve().parent))

settings.register_profile("dev", deadline=None)
settings.register_profile("ci", deadline=None, derandomize=True, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci" if os.environ.get("CI") else "dev"))


class _RepoRootIsAPlainDir:
    """Collect the repository root as a plain folder, not as a package.

    The root holds the add-on's `__init__.py`, so pytest would make it a Package and import that
    file (as a module named after nothing meaningful) before the first test, dragging the
    add-on's imports into every test process. Tests import it as `ember` instead. A conftest's own
    hooks do not apply to its parent folder, hence a plugin registered globally.
    """

    @pytest.hookimpl(tryfirst=True)
    def pytest_collect_directory(self, path: Path, parent: pytest.Collector):
        if path.resolve() == REPO_ROOT:
            return pytest.Dir.from_parent(parent, path=path)
        return None


class _RequirePassingTests:
    """With EMBER_REQUIRE_PASSING_TESTS=1 (.ci/run sets it), a run in which no test passed fails,
    so a CI run that skipped or deselected everything cannot look green."""

    def __init__(self) -> None:
        self.passed = 0

    def pytest_runtest_logreport(self, report: pytest.TestReport) -> None:
        if report.when == "call" and report.passed:
            self.passed += 1

    def pytest_sessionfinish(self, session: pytest.Session, exitstatus: int) -> None:
        if exitstatus == pytest.ExitCode.OK and self.passed == 0:
            session.exitstatus = pytest.ExitCode.TESTS_FAILED

    def pytest_terminal_summary(self, terminalreporter) -> None:
        if self.passed == 0:
            terminalreporter.write_line(
                "EMBER_REQUIRE_PASSING_TESTS: no test passed, failing the run", red=True
            )


class _RuffFailed:
    """`./ember test` runs ruff, then replaces itself with pytest (so that a signal sent to the
    launcher reaches pytest), passing ruff's exit status in EMBER_RUFF_STATUS: a run whose lint
    failed fails, even when every test passed."""

    def __init__(self, status: str) -> None:
        self.status = status

    def pytest_sessionfinish(self, session: pytest.Session, exitstatus: int) -> None:
        if exitstatus == pytest.ExitCode.OK:
            session.exitstatus = pytest.ExitCode.TESTS_FAILED

    def pytest_terminal_summary(self, terminalreporter) -> None:
        terminalreporter.write_line(
            f"ruff check failed (exit {self.status}), failing the run", red=True
        )


def pytest_configure(config: pytest.Config) -> None:
    config.pluginmanager.register(_RepoRootIsAPlainDir(), "ember-repo-root-is-a-plain-dir")
    if os.environ.get("EMBER_RUFF_STATUS", "0") != "0":
        config.pluginmanager.register(_RuffFailed(os.environ["EMBER_RUFF_STATUS"]), "ember-ruff")
    if os.environ.get("EMBER_REQUIRE_PASSING_TESTS") == "1":
        config.pluginmanager.register(_RequirePassingTests(), "ember-require-passing-tests")
