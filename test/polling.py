"""The one wait of the test suite (``pytest.ini`` puts this folder on sys.path): tests wait for a
condition, never for a guessed time. Tests take it as the ``wait`` fixture, or import it for
helpers."""

from __future__ import annotations

import contextlib
import signal
import subprocess
import time
from collections.abc import Callable, Iterator


def wait_for(
    predicate: Callable[[], object], timeout_s: float = 10.0, poll_s: float = 0.01
) -> bool:
    """Poll ``predicate`` until true or ``timeout_s``; its last value."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(poll_s)
    return bool(predicate())


def interrupt_when(
    process: subprocess.Popen,
    predicate: Callable[[], object],
    timeout_s: float,
    poll_s: float = 0.01,
    end_timeout_s: float = 60.0,
) -> tuple[str, str]:
    """Ctrl-C (SIGINT) ``process`` once ``predicate`` holds (asserting that it came within
    ``timeout_s``), as a user would; its (stdout, stderr) once it ended. A process that outlives
    the test is killed."""
    try:
        assert wait_for(predicate, timeout_s, poll_s), (
            f'not reached within {timeout_s} s: nothing to interrupt'
        )
        process.send_signal(signal.SIGINT)
        return process.communicate(timeout=end_timeout_s)
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate()


@contextlib.contextmanager
def interrupted_at_end(
    argv: list[str], env: dict[str, str] | None = None, end_timeout_s: float = 60.0
) -> Iterator[subprocess.Popen]:
    """Run ``argv`` (stdout and stderr in one text) while the block runs, then Ctrl-C it as a user
    would and assert that it ended with status 0 (its output in the message). A block that raises
    leaves its own error, the process stopped; a process that outlives the test is killed."""
    process = subprocess.Popen(
        argv,
        env=env,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        yield process
        process.send_signal(signal.SIGINT)
        output, _ = process.communicate(timeout=end_timeout_s)
        assert process.returncode == 0, output
    finally:
        if process.poll() is None:
            process.send_signal(signal.SIGINT)
            try:
                process.communicate(timeout=end_timeout_s)
            except subprocess.TimeoutExpired:
                process.kill()
                process.communicate()
