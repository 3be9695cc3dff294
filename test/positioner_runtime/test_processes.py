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


# Ends on SIGINT as any program with the default action does; 'ready' once it runs. (A `sleep`
# signalled right after Popen may not have been executed yet: the forked child takes the signal
# with the test's own handler and then executes `sleep`, which never sees it. Seen once, on a busy
# machine: killed after the timeout.)
HEEDS_SIGINT = (
    "import signal, time; signal.signal(signal.SIGINT, signal.SIG_DFL); print('ready', "
    'flush=True); time.sleep(600)'
)


def test_the_signal_stops_who_heeds_it_and_a_straggler_is_killed_after_the_timeout():
    heeds, deaf = (
        subprocess.Popen([sys.executable, '-c', code], stdout=subprocess.PIPE, text=True)
        for code in (HEEDS_SIGINT, DEAF_TO_SIGINT)
    )
    ended = subprocess.Popen(['true'])
    ended.wait()
    try:
        for process in (heeds, deaf):  # each one's SIGINT action is in place
            assert process.stdout.readline() == 'ready\n'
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
            process.stdout.close()
