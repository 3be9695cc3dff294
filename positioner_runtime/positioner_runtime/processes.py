"""Stopping the node processes a runner, a test or a benchmark started: signal all, then wait for
all.

All are signalled before any is waited for, so that they shut down together (a cell's nodes stop in
about the time of the slowest, not the sum), and a straggler is killed and reaped so that none is
left.
"""

from __future__ import annotations

import contextlib
import signal
import subprocess
import time
from collections.abc import Iterable

#: How long the processes together may take to end on the signal before the ones left are killed.
STOP_TIMEOUT_S = 10.0


def stop_processes(
    processes: Iterable[subprocess.Popen],
    signum: int = signal.SIGINT,
    timeout_s: float = STOP_TIMEOUT_S,
) -> None:
    """Send ``signum`` to every process still running, wait up to ``timeout_s`` for all, SIGKILL
    the rest."""
    live = [process for process in processes if process.poll() is None]
    for process in live:
        with contextlib.suppress(ProcessLookupError):  # it ended since poll()
            process.send_signal(signum)
    deadline = time.monotonic() + timeout_s
    for process in live:
        try:
            process.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
