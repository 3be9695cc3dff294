"""Every node ends with status 0 however many SIGINT/SIGTERM arrive while it shuts down.

A terminal's Ctrl-C reaches every process of the group and ``ros2 launch`` forwards one more (then
SIGTERM): here the signals keep coming, alternating, every few milliseconds from the first until
the process has exited, so that some land in each phase of its shutdown, interpreter finalisation
included.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from ament_index_python.packages import get_package_prefix

pytestmark = pytest.mark.ros

NODES = [  # package, executable, the log line that says it is up, ROS arguments
    ('positioner_sim', 'actuator_sim', 'simulating', ()),
    ('positioner_controller', 'positioner_controller', 'controlling at', ()),
    ('positioner_autotune', 'positioner_autotune', 'ready;', ()),
    ('positioner_bringup', 'bag_recorder', 'recording /', ('-p', 'output:={bag}')),
]


@pytest.mark.parametrize(
    ('package', 'executable', 'ready', 'ros_args'), NODES, ids=[n[1] for n in NODES]
)
def test_a_storm_of_stop_signals_ends_the_node_cleanly(
    tmp_path, namespace, wait, package, executable, ready, ros_args
):
    log = tmp_path / 'output.txt'
    command = [
        str(Path(get_package_prefix(package)) / 'lib' / package / executable),
        '--ros-args',
        '-r',
        f'__ns:={namespace}',
        *(arg.format(bag=tmp_path / 'bag') for arg in ros_args),
    ]
    with log.open('w') as output:
        process = subprocess.Popen(command, stdout=output, stderr=subprocess.STDOUT)
    try:
        assert wait(lambda: ready in log.read_text() or process.poll() is not None, 30.0), (
            log.read_text()
        )
        assert process.poll() is None, log.read_text()
        sent, deadline = 0, time.monotonic() + 30.0
        while process.poll() is None and time.monotonic() < deadline:
            process.send_signal((signal.SIGINT, signal.SIGTERM)[sent % 2])
            sent += 1
            time.sleep(0.002)
        assert process.poll() == 0, log.read_text()
        assert sent >= 2 and 'Traceback' not in log.read_text(), log.read_text()
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()


# Runs stop_signals() under a storm of signals, then ends as bag_recorder does (the stop signals
# ignored
# before, so ignored again once the handlers are put back): the flag must be set, and the
# handler must return whatever arrives while it runs (a threading.Event here ends in a
# RecursionError,
# as the recorder did in CI, within half a second of such a storm).
STORM_CHILD = textwrap.dedent('''
    import sys, time
    from positioner_runtime.node_main import ignore_stop_signals, stop_signals
    ignore_stop_signals()
    with stop_signals() as stop:
        print('ready', flush=True)
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            sum(range(100))
        stopped = stop.is_set()
    print('stopped', stopped, flush=True)
''')


def test_the_stop_flag_takes_signals_as_fast_as_they_come(tmp_path, wait):
    log = tmp_path / 'output.txt'
    with log.open('w') as output:
        process = subprocess.Popen(
            [sys.executable, '-c', STORM_CHILD], stdout=output, stderr=subprocess.STDOUT
        )
    try:
        assert wait(lambda: 'ready' in log.read_text() or process.poll() is not None, 30.0), (
            log.read_text()
        )
        sent, deadline = 0, time.monotonic() + 30.0
        while process.poll() is None and time.monotonic() < deadline:
            try:
                process.send_signal((signal.SIGINT, signal.SIGTERM)[sent % 2])
            except ProcessLookupError:
                break
            sent += 1
        assert process.wait(timeout=30.0) == 0, log.read_text()
        assert sent > 1000 and 'stopped True' in log.read_text(), (sent, log.read_text())
        assert 'Traceback' not in log.read_text(), log.read_text()
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
