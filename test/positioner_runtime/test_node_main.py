"""Every node ends with status 0 however many SIGINT/SIGTERM arrive while it shuts down.

A terminal's Ctrl-C reaches every process of the group and ``ros2 launch`` forwards one more (then
SIGTERM): here the signals keep coming, alternating, every few milliseconds from the first until
the process has exited, so that some land in each phase of its shutdown, interpreter finalisation
included.
"""

from __future__ import annotations

import contextlib
import signal
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import rclpy
from ament_index_python.packages import get_package_prefix
from rclpy.context import Context
from rclpy.executors import MultiThreadedExecutor

from positioner_runtime.node_main import finish_callbacks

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


@contextlib.contextmanager
def python_child(code: str, log: Path, wait) -> Iterator[subprocess.Popen]:
    """``python -c code``, its output in ``log``, once it has printed 'ready'; killed after if it
    still runs."""
    with log.open('w') as output:
        process = subprocess.Popen(
            [sys.executable, '-c', code], stdout=output, stderr=subprocess.STDOUT
        )
    try:
        assert wait(lambda: 'ready' in log.read_text() or process.poll() is not None, 30.0), (
            log.read_text()
        )
        yield process
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()


def test_the_stop_flag_takes_signals_as_fast_as_they_come(tmp_path, wait):
    log = tmp_path / 'output.txt'
    with python_child(STORM_CHILD, log, wait) as process:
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


# A node on the multi-threaded executor whose callback still runs on a worker thread after its
# stop hook has returned, as an autotune's action publishes the goal's last status after the
# experiment released the valve: the stop must let it finish before it destroys the node.
TAIL_CHILD = textwrap.dedent('''
    import threading, time
    from rclpy.node import Node
    from std_msgs.msg import String
    from positioner_runtime.node_main import run_nodes

    class Tail(Node):
        def __init__(self):
            super().__init__('callback_tail')
            self.publisher = self.create_publisher(String, 'tail', 1)
            self.stopping = threading.Event()
            self.timer = self.create_timer(0.01, self.work)

        def work(self):
            self.timer.cancel()
            print('ready', flush=True)
            self.stopping.wait()
            time.sleep(0.3)  # the callback's tail, after its stop hook has returned
            try:
                self.publisher.publish(String(data='last'))
                print('published', flush=True)
            except Exception as err:
                print('not published:', type(err).__name__, flush=True)

        def on_stop(self, timeout_s):
            self.stopping.set()

    raise SystemExit(run_nodes(lambda _options: [Tail()], ['tail'], executor='multi'))
''')


def test_the_stop_lets_a_worker_threads_callback_finish_before_it_destroys_the_node(
    tmp_path, wait
):
    log = tmp_path / 'output.txt'
    with python_child(TAIL_CHILD, log, wait) as process:
        process.send_signal(signal.SIGTERM)
        assert process.wait(timeout=30.0) == 0, log.read_text()
        assert 'published' in log.read_text().splitlines(), log.read_text()
        assert 'Traceback' not in log.read_text(), log.read_text()


def test_finish_callbacks_waits_for_a_worker_thread_and_gives_up_at_its_limit():
    context = Context()
    rclpy.init(context=context)
    executor = MultiThreadedExecutor(num_threads=2, context=context)
    node = rclpy.create_node('finish_callbacks', context=context)
    started, release = threading.Event(), threading.Event()

    def work():
        timer.cancel()
        started.set()
        release.wait(30.0)

    timer = node.create_timer(0.01, work)
    executor.add_node(node)
    try:
        while not started.is_set():
            executor.spin_once(timeout_sec=0.1)
        assert finish_callbacks(executor, timeout_s=0.05) == 1  # still blocked: one left running
        threading.Timer(0.05, release.set).start()
        assert finish_callbacks(executor, timeout_s=30.0) == 0
    finally:
        release.set()
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)
