"""``positioner hmi`` started by a test (pytest.ini puts this folder on sys.path): its URL and its
access token from its own lines on stdout. Its stderr (the middleware's logs: a Fast DDS warning
may come before the HMI's first line) goes to a log file, so that it never stands in for them."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

from positioner_runtime.processes import stop_processes


def start_hmi(options: list[str], log: Path) -> tuple[subprocess.Popen, str, str | None]:
    """(the process, its URL, the access token or None with --users); stop it with
    positioner_runtime.processes.stop_processes."""
    with open(log, 'w', encoding='utf-8') as stderr:
        process = subprocess.Popen(
            ['positioner', 'hmi', '--port', '0', *options],
            stdout=subprocess.PIPE,
            stderr=stderr,
            text=True,
        )
    try:
        serving = process.stdout.readline()  # '' if it ended: the log says why
        url = re.search(r'serving (http://127\.0\.0\.1:\d+)/', serving)
        assert url, f'positioner hmi did not start: {serving!r}\n{log.read_text()}'
        token = None
        if '--users' not in options:
            token = re.search(r'#token=(\S+)', process.stdout.readline())
            assert token, log.read_text()
    except BaseException:
        stop_processes([process])
        raise
    return process, url[1], token and token[1]
