"""``positioner bag play`` on the graph: the bag's bytes under their remapped names with the
recorded QoS and the bag's clock; Ctrl-C ends it with status 0; and a recorded autotune, replayed
into a fresh domain and recorded again, is analysed to the same time constants."""

from __future__ import annotations

import contextlib
import json
import os
import pty
import random
import signal
import subprocess
import threading
import time
import uuid

import pytest
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from polling import interrupted_at_end
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64

from positioner_bags import BagWriter
from positioner_msgs.msg import ActuatorState
from positioner_runtime.node_main import CLOCK_QOS
from positioner_runtime.names import (
    AUTOTUNE_NODE,
    CONTROLLER_NODE,
    SIM_NODE,
    STATE_TOPIC,
    STATUS_TOPIC,
)

pytestmark = pytest.mark.ros

STATES = 400  # 1 s at 400 Hz
PERIOD_NS = 2_500_000
START_NS = 1_800_000_000_000_000_000
LATCHED = QoSProfile(
    depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
)
# A process on a loaded machine: discovery and start-up take seconds.
START_TIMEOUT_S = 60.0


def unique(prefix: str) -> str:
    return f'/{prefix}_{uuid.uuid4().hex[:8]}'


@pytest.fixture
def small_bag(tmp_path):
    """1 s of numbered states (travel_mm 0, 1, ...; best effort, as recorded from the simulator)
    and one latched status (transient local) in the namespace /cell."""
    from rclpy.serialization import serialize_message

    from positioner_bringup.recorder_node import bag_qos

    bag = tmp_path / 'small'
    with BagWriter(bag) as writer:
        writer.add_topic(
            f'/cell/{STATE_TOPIC}',
            'positioner_msgs/msg/ActuatorState',
            [bag_qos(qos_profile_sensor_data)],
        )
        writer.add_topic(f'/cell/{STATUS_TOPIC}', 'std_msgs/msg/Float64', [bag_qos(LATCHED)])
        writer.write(f'/cell/{STATUS_TOPIC}', serialize_message(Float64(data=42.0)), START_NS)
        for index in range(STATES):
            data = serialize_message(ActuatorState(travel_mm=float(index)))
            writer.write(f'/cell/{STATE_TOPIC}', data, START_NS + index * PERIOD_NS)
    return bag


# alone: it times a live stream, which failed beside two busy workers and a busy loop
@pytest.mark.alone
def test_play_publishes_the_bags_bytes_remapped_with_its_qos_and_clock_and_stops_on_ctrl_c(
    small_bag, fast_probe, wait
):
    bag = small_bag
    target = unique('replayed')
    foreign: list[ActuatorState] = []
    statuses: list[float] = []
    clock_ns: list[int] = []
    run = {'last': -1, 'length': 0, 'longest': 0}

    def receive(state: ActuatorState) -> None:
        """Follow the longest run of states in bag order from the first: a whole pass is 400.
        (Compared by content: the middleware pads the bytes it delivers to a multiple of 4.)"""
        index = int(state.travel_mm)
        if index != state.travel_mm or not 0 <= index < STATES:
            foreign.append(state)
            return
        run['length'] = run['length'] + 1 if index == run['last'] + 1 else int(index == 0)
        run['last'], run['longest'] = index, max(run['longest'], run['length'])

    fast_probe.create_subscription(
        ActuatorState, f'{target}/{STATE_TOPIC}', receive, qos_profile_sensor_data
    )
    fast_probe.create_subscription(
        Clock,
        f'{target}/clock',
        lambda msg: clock_ns.append(msg.clock.sec * 10**9 + msg.clock.nanosec),
        CLOCK_QOS,
    )
    player = subprocess.Popen(
        [
            'positioner',
            'bag',
            'play',
            str(bag),
            '--loop',
            '--remap',
            f'/cell:={target}',
            '--clock',
            '-n',
            target,
        ],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        # Looping: a whole pass in order within a few passes (a best-effort sample may be lost).
        assert wait(lambda: run['longest'] == STATES, START_TIMEOUT_S), (run, len(foreign))
        assert not foreign  # the bag's bytes, as recorded
        publishers = fast_probe.get_publishers_info_by_topic(f'{target}/{STATE_TOPIC}')
        assert [p.qos_profile.reliability for p in publishers] == [ReliabilityPolicy.BEST_EFFORT]
        (status_publisher,) = fast_probe.get_publishers_info_by_topic(f'{target}/{STATUS_TOPIC}')
        assert status_publisher.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
        # A late joiner gets the latched status, as it would from the recorded publisher.
        fast_probe.create_subscription(
            Float64, f'{target}/{STATUS_TOPIC}', lambda msg: statuses.append(msg.data), LATCHED
        )
        assert wait(lambda: statuses, START_TIMEOUT_S) and statuses[0] == 42.0
        assert wait(lambda: len(clock_ns) >= 10, START_TIMEOUT_S)
        assert all(START_NS <= ns <= START_NS + STATES * PERIOD_NS for ns in clock_ns)
    finally:
        player.send_signal(signal.SIGINT)
        out, err = player.communicate(timeout=30)
    assert player.returncode == 0, out + err
    assert 'Traceback' not in err, err
    assert out.startswith(f'{bag}: ') and out.rstrip().endswith('(stopped)'), out


class Terminal:
    """A command run at a terminal of its own (a pty it controls, in its foreground), as a user
    starts it: what it prints is collected by a reader thread."""

    def __init__(self, *command: str) -> None:
        self.pid, self.fd = pty.fork()
        if self.pid == 0:  # the child: the pty is its controlling terminal
            os.execvp(command[0], list(command))
        self.output = b''
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        with contextlib.suppress(OSError):  # EIO once the child has closed the terminal
            while chunk := os.read(self.fd, 4096):
                self.output += chunk

    def type(self, keys: bytes) -> None:
        os.write(self.fd, keys)

    def wait(self, timeout_s: float) -> int:
        """The exit status once the command ended (a signal: its negative number)."""
        deadline = time.monotonic() + timeout_s
        while (done := os.waitpid(self.pid, os.WNOHANG))[0] == 0:
            assert time.monotonic() < deadline, self.output.decode(errors='replace')
            time.sleep(0.05)  # polling the exit of a process: no event to wait on
        self._reader.join(timeout=5.0)
        os.close(self.fd)
        return os.waitstatus_to_exitcode(done[1])


def test_at_a_terminal_space_pauses_and_resumes_and_ctrl_c_stops_with_status_0(
    small_bag, fast_probe, wait
):
    target = unique('paused')
    clock_ns: list[int] = []
    fast_probe.create_subscription(
        Clock,
        f'{target}/clock',
        lambda msg: clock_ns.append(msg.clock.sec * 10**9 + msg.clock.nanosec),
        CLOCK_QOS,
    )
    status = None
    terminal = Terminal(
        'positioner', 'bag', 'play', str(small_bag), '--loop', '--clock', '100', '-n', target
    )
    try:
        assert wait(lambda: len(set(clock_ns)) >= 10, START_TIMEOUT_S), terminal.output
        terminal.type(b' ')
        assert wait(lambda: b'paused' in terminal.output, START_TIMEOUT_S), terminal.output
        # Paused: the clock goes on ticking, at the bag time of the pause.
        ticks = len(clock_ns)
        assert wait(lambda: len(clock_ns) >= ticks + 20, START_TIMEOUT_S)
        assert len(set(clock_ns[ticks + 5 :])) == 1, clock_ns[ticks:]
        terminal.type(b' ')
        assert wait(lambda: b'resumed' in terminal.output, START_TIMEOUT_S), terminal.output
        ticks = len(clock_ns)
        assert wait(lambda: len(set(clock_ns[ticks:])) >= 10, START_TIMEOUT_S)
        terminal.type(b'\x03')  # Ctrl-C: the terminal sends SIGINT to its foreground
        status = terminal.wait(30.0)
    finally:
        if status is None:  # failed on the way: no process left behind
            os.kill(terminal.pid, signal.SIGKILL)
            terminal.wait(30.0)
    output = terminal.output.decode(errors='replace')
    assert status == 0, output
    assert 'Traceback' not in output and '(stopped)' in output, output


def test_play_waits_for_readers_up_to_its_limit_and_says_which_had_none(small_bag):
    """No reader anywhere (a domain of its own): the wait ends at its limit, names every topic
    played, and the bag is played all the same."""
    done = subprocess.run(
        ['positioner', 'bag', 'play', str(small_bag), '--wait-for-readers', '0.5'],
        env=fresh_domain_env(),
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert 'no reader matched within 0.5 s: ' in done.stderr, done.stderr
    assert 'messages played' in done.stdout, done.stdout


def test_play_refuses_bad_options_in_one_line(small_bag, tmp_path):
    """As a user runs it (in a process of its own: play makes the stop signals its own)."""
    for args, expected in (
        ([str(small_bag), '--start-offset', '5'], 'start offset 5.0 s is outside the bag (0 to'),
        ([str(small_bag), '--topics', '/other'], 'not in the bag: /other'),
        ([str(small_bag), '--remap', 'cell:=/x'], "remap 'cell:=/x' is not FROM:=TO"),
        ([str(tmp_path / 'nothing')], 'no bag at'),
    ):
        done = subprocess.run(
            ['positioner', 'bag', 'play', *args],
            stdin=subprocess.DEVNULL,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert done.returncode == 2 and done.stdout == '', (args, done.stdout + done.stderr)
        err = done.stderr
        assert err.startswith('positioner bag play: ') and expected in err, err
        assert err.count('\n') == 1, err


# --- end to end ----------------------------------------------------------------------------------
ACTUATOR = 'AT63SR5 Air Torque'  # Table 2: T_up 0.11 s, T_down 0.25 s; its autotune takes seconds


def analyzed(bag) -> dict:
    """The one experiment ``positioner analyze --json`` finds in ``bag``."""
    done = subprocess.run(
        ['positioner', 'analyze', str(bag), '--json'], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stdout + done.stderr
    (experiment,) = json.loads(done.stdout)['experiments']
    assert experiment['ok'], experiment
    return experiment


def fresh_domain_env() -> dict[str, str]:
    """This environment on another domain than the session's (and the recorded cell's)."""
    domain = int(os.environ['ROS_DOMAIN_ID'])
    other = random.SystemRandom().choice([d for d in range(1, 201) if d != domain])
    return {**os.environ, 'ROS_DOMAIN_ID': str(other)}


# alone: a replay of best-effort 400 Hz streams into a live recorder; beside two busy workers and a
# busy loop the re-recorded experiment came out incomplete once
@pytest.mark.alone
def test_an_autotune_replayed_into_a_fresh_domain_and_recorded_again_analyses_the_same(
    tmp_path, probe, wait
):
    namespace, original = unique('cell'), tmp_path / 'original'
    with interrupted_at_end(
        ['positioner', 'cell', '-n', namespace, '--actuator', ACTUATOR, '--record', str(original)]
    ):
        nodes = {(node, namespace) for node in (SIM_NODE, CONTROLLER_NODE, AUTOTUNE_NODE)}
        assert wait(lambda: nodes <= set(probe.get_node_names_and_namespaces()), START_TIMEOUT_S)
        tuned = subprocess.run(
            ['positioner', 'autotune', '-n', namespace, '--json'],
            stdin=subprocess.DEVNULL,
            capture_output=True,
            text=True,
            timeout=240,
        )
        assert tuned.returncode == 0, tuned.stdout + tuned.stderr
    before = analyzed(original)

    # Replayed under another namespace into a domain of its own, while `positioner record`
    # records it there.
    env, replayed, again = fresh_domain_env(), unique('replayed'), tmp_path / 'again'
    with interrupted_at_end(['positioner', 'record', '-o', str(again), '-n', replayed], env=env):
        import rclpy

        context = rclpy.Context()
        rclpy.init(context=context, domain_id=int(env['ROS_DOMAIN_ID']))
        watcher = rclpy.create_node('watcher', context=context)
        try:
            # The recorder subscribes its typed topics at once: once they are on the graph, the
            # replay's publishers match them as they appear.
            assert wait(
                lambda: watcher.get_subscriptions_info_by_topic(f'{replayed}/{STATE_TOPIC}'),
                START_TIMEOUT_S,
            ), 'the recorder did not subscribe'
        finally:
            watcher.destroy_node()
            rclpy.try_shutdown(context=context)
        played = subprocess.run(
            # the recorder's participant is discovered within a second or two, sometimes three:
            # the states sent before would be lost (all but the last 0.5 s of 3.4, seen once)
            [
                'positioner',
                'bag',
                'play',
                str(original),
                '--remap',
                f'{namespace}:={replayed}',
                '--wait-for-readers',
                '30',
            ],
            env=env,
            stdin=subprocess.DEVNULL,
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert played.returncode == 0, played.stdout + played.stderr
    after = analyzed(again)
    for key in ('t_up_s', 't_down_s'):
        assert after[key] == pytest.approx(before[key], rel=0.01), (key, before, after)
