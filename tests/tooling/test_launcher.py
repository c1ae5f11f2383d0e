"""The ./ember launcher: signals reach Python, the temporary Blender folder goes, lint fails a run.

The launcher replaces itself with the venv's Python, so a SIGINT sent to the pid that started it
(a CI runner, `kill -INT`) is Python's own; a watcher removes the temporary Blender folder once
Python has exited. Each test starts the launcher in a session of its own, so no signal can
reach the test run.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[2]
LAUNCHER = REPO_ROOT / "ember"

WAIT_FOR_SIGINT = textwrap.dedent(
    """
    import os, sys, time
    try:  # entered before "ready": a SIGINT right after it lands in here
        print("ready", os.environ["BLENDER_USER_RESOURCES"], flush=True)
        time.sleep(120)
    except KeyboardInterrupt:
        print("KeyboardInterrupt", flush=True)
        sys.exit(130)
    print("not interrupted", flush=True)
    """
)


def launcher_env() -> dict[str, str]:
    """The test run's environment without BLENDER_USER_RESOURCES, so the launcher makes (and
    must remove) a temporary folder of its own."""
    return {k: v for k, v in os.environ.items() if k != "BLENDER_USER_RESOURCES"}


def wait_until_gone(path: Path, seconds: float = 10.0) -> bool:
    """The watcher removes the folder just after Python exits, asynchronously."""
    deadline = time.monotonic() + seconds
    while path.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    return not path.exists()


@pytest.mark.skipif(sys.platform == "win32", reason="the launcher is a bash script")
def test_sigint_to_the_launchers_pid_reaches_python_and_the_folder_is_removed(tmp_path) -> None:
    script = tmp_path / "wait_for_sigint.py"
    script.write_text(WAIT_FOR_SIGINT)
    proc = subprocess.Popen(
        [str(LAUNCHER), "python", str(script)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=launcher_env(),
        start_new_session=True,
        # As a terminal starts it: a test run started in the background of a non-interactive
        # shell inherits SIGINT ignored, which bash cannot undo and Python then keeps (no
        # KeyboardInterrupt), and this test timed out.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        ready = proc.stdout.readline().split()
        assert ready[:1] == ["ready"], ready + [proc.stderr.read()]
        folder = Path(ready[1])
        assert folder.is_dir() and folder.name.startswith("ember-blender.")
        os.kill(proc.pid, signal.SIGINT)  # the launcher's own pid, not its process group
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130 and out.strip() == "KeyboardInterrupt", (out, err)
    assert wait_until_gone(folder), f"{folder} left behind"


def test_a_failed_lint_fails_the_test_run(tmp_path) -> None:
    """./ember test hands ruff's exit status to pytest in EMBER_RUFF_STATUS; a failed lint
    fails the run although the tests pass, and says why."""
    env = {**launcher_env(), "EMBER_RUFF_STATUS": "1"}
    args = [sys.executable, "-P", "-m", "pytest", "-q", "-p", "no:cacheprovider"]
    test = "tests/tooling/test_manifest.py::test_tagline"
    out = subprocess.run(
        [*args, test], capture_output=True, text=True, env=env, cwd=REPO_ROOT, timeout=120
    )
    assert out.returncode == 1, out.stdout + out.stderr
    assert "1 passed" in out.stdout and "ruff check failed (exit 1)" in out.stdout
    # EMBER_RUFF_STATUS=0 needs no test here: every `./ember test` run sets it.
