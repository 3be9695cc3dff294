"""stop_processes: every process still running gets the signal, all are waited for, a straggler is
killed."""

from __future__ import annotations

import signal
import subprocess
import sys

from positioner_runtime.processes import stop_processes

DEAF_TO_SIGINT = (
    "import signal, time; signal.signal(signal.SIGINT, signal.SIG_IGN); print('ready', "
    "flush=True); "
    "time.sleep(600)"
)


def test_the_signal_stops_who_heeds_it_and_a_straggler_is_killed_after_the_timeout():
    heeds = subprocess.Popen(['sleep', '600'])
    deaf = subprocess.Popen(
        [sys.executable, '-c', DEAF_TO_SIGINT], stdout=subprocess.PIPE, text=True
    )
    ended = subprocess.Popen(['true'])
    ended.wait()
    try:
        assert deaf.stdout.readline() == 'ready\n'  # its SIGINT handler is in place
        stop_processes([heeds, deaf, ended], signal.SIGINT, timeout_s=5.0)
        assert (heeds.returncode, deaf.returncode, ended.returncode) == (
            -signal.SIGINT,
            -signal.SIGKILL,
            0,
        )
    finally:
        for process in (heeds, deaf):
            if process.poll() is None:
                process.kill()
                process.wait()
        deaf.stdout.close()
