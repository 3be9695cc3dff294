"""Test session set-up: keep every test's ROS traffic on this machine and off other runs'
domains."""

from __future__ import annotations

import fcntl
import json
import os
import random
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
from polling import wait_for

from positioner_runtime.processes import stop_processes

REPO = Path(__file__).resolve().parents[1]
#: How often a parameter service's request is sent again while unanswered (Services.call).
RESEND_S = 2.0
# Before rclpy loads: discovery on localhost only, and a domain of this session's own so that
# concurrent test runs (and any other ROS graph on the machine) never see each other's topics.
# pytest-xdist's workers inherit the session's domain and each takes the next ones (gw1: +1), so
# that `positioner autotune --all` or a count of /diagnostics in one never sees the other's cells.
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', str(random.SystemRandom().randint(1, 200)))
if 'PYTEST_XDIST_WORKER' in os.environ:
    _worker = int(os.environ['PYTEST_XDIST_WORKER'].removeprefix('gw'))
    os.environ['ROS_DOMAIN_ID'] = str(int(os.environ['ROS_DOMAIN_ID']) + _worker)
os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')


def _fast_discovery_profile() -> str:
    """The installed profile whose participants announce themselves every 0.25 s, not every 3 s
    (docs/usage.md, "Discovery"): a test's nodes started together find each other in about a
    second, not 3.5 s. Imported here, after the environment above is set."""
    from positioner_bringup.cell import FAST_DISCOVERY_PROFILE, config_path

    return str(config_path(FAST_DISCOVERY_PROFILE))


if 'FASTRTPS_DEFAULT_PROFILES_FILE' not in os.environ:
    os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'] = _fast_discovery_profile()


def pytest_collection_modifyitems(config, items):
    """Under pytest-xdist's ``--dist loadgroup`` (``make test``), the tests that share a fixture
    wider than a test (a cell launched for the module) go to one worker together, so that it is
    set up once; every other test goes to whichever worker is free. The collection's order is
    kept: it mixes the CPU-bound virtual-time tests with the live cells' waits (handing the
    groups out first left the cores half idle, load average 1.5, for the first minutes).

    When a test collected needs the upstream ``ros2`` CLI, its build starts now, in the
    background (:func:`start_ros2cli_build`): it took 75 s of a worker's time in the first such
    test's setup, while the other worker ran on alone."""
    for item in items:
        fixtures = item._fixtureinfo.name2fixturedefs.values()
        if any(defs[-1].scope in ('class', 'module', 'package') for defs in fixtures):
            item.add_marker(pytest.mark.xdist_group(item.module.__name__))
    if any('ros2cli' in item.fixturenames for item in items):
        start_ros2cli_build()


@pytest.fixture
def namespace() -> str:
    """A namespace no other test uses, so parallel graphs never mix."""
    return f'/t_{uuid.uuid4().hex[:8]}'


@pytest.fixture
def context():
    """An rclpy context of the test's own, shut down after it."""
    import rclpy

    context = rclpy.Context()
    rclpy.init(context=context)
    yield context
    rclpy.try_shutdown(context=context)


@pytest.fixture
def probe():
    """An rclpy node of the test, spun in a background thread (single-threaded executor).

    Not the multi-threaded executor: its threads keep the GIL from the test's own thread, which
    then polls, publishes and calls every 60 ms instead of every 2.5 ms (measured: 51 of 1,200
    publishes in 3 s got through), so a wait for a forced drive outlasts its lease."""
    import rclpy

    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node(f'probe_{uuid.uuid4().hex[:6]}', context=context)
    stop, thread = _spin_in_thread(node, 'single')
    yield node
    stop.set()
    thread.join(timeout=5.0)  # before the node and the context it spins are destroyed under it
    node.destroy_node()
    rclpy.try_shutdown(context=context)


def _spin_in_thread(node, kind: str) -> tuple[threading.Event, threading.Thread]:
    """Spin ``node`` on the suite's ``kind`` executor in a background thread until the event is
    set."""
    from positioner_runtime.node_main import EXECUTORS, spin_until_stopped

    executor = EXECUTORS[kind](node.context)
    executor.add_node(node)
    stop = threading.Event()
    thread = threading.Thread(
        target=spin_until_stopped, args=(executor, node.context, stop), daemon=True
    )
    thread.start()
    return stop, thread


@pytest.fixture
def spin():
    """``spin(node, kind='events')``: spin ``node`` on that executor of the suite in a thread of
    its own; at the end of the test the threads stop, then the nodes are destroyed. Returns the
    node."""
    spun: list = []

    def start(node, kind: str = 'events'):
        spun.append((node, *_spin_in_thread(node, kind)))
        return node

    yield start
    for node, stop, thread in spun:
        stop.set()
        thread.join(timeout=5.0)
        node.destroy_node()


@pytest.fixture
def fast_probe():
    """Like ``probe``, on the events executor: keeps up with a 400 Hz stream on a loaded
    machine."""
    import rclpy

    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node(f'fast_probe_{uuid.uuid4().hex[:6]}', context=context)
    stop, thread = _spin_in_thread(node, 'events')
    yield node
    stop.set()
    thread.join(timeout=5.0)
    node.destroy_node()
    rclpy.try_shutdown(context=context)


@pytest.fixture
def diagnostic_counts():
    """``diagnostic_counts(node, status_name, key, convert=int)``: a list that ``node``'s
    subscription to /diagnostics fills with (arrival on the monotonic clock, ``convert`` of the
    value of ``key``) of each status named ``status_name`` (as ``<namespace>/<node>:
    <status>``)."""
    from diagnostic_msgs.msg import DiagnosticArray

    from positioner_runtime.diagnostics import values_of
    from positioner_runtime.names import DIAGNOSTICS_TOPIC

    def watch(node, status_name: str, key: str, convert=int) -> list[tuple[float, object]]:
        counts: list[tuple[float, object]] = []
        node.create_subscription(
            DiagnosticArray,
            DIAGNOSTICS_TOPIC,
            lambda msg: counts.extend(
                (time.monotonic(), convert(values_of(s)[key]))
                for s in msg.status
                if s.name == status_name
            ),
            10,
        )
        return counts

    return watch


class RecorderReports:
    """What the recorder writing one bag reported on /diagnostics of ``topics``: ``first_ns``, per
    topic the wall-clock ns (``time.time_ns``, the clock of a bag's receive stamps) at which it
    first reported a message received, and ``received``, the count it reported last.

    A recorder's subscription shown in the graph is not yet matched by every publisher (on a loaded
    machine that takes seconds more), and a message another subscriber heard may still be on its
    way to the recorder: what the recorder reports received is what its bag holds."""

    def __init__(self, node, bag: Path, topics: Iterable[str]) -> None:
        from diagnostic_msgs.msg import DiagnosticArray

        from positioner_bringup.recorder_node import count_key
        from positioner_runtime.names import DIAGNOSTICS_TOPIC

        self.bag = str(bag)
        self._keys = {topic: count_key(topic, 'received') for topic in topics}
        self.first_ns: dict[str, int] = {}
        self.received: dict[str, int] = {}
        node.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diagnostics, 10)

    def _on_diagnostics(self, msg) -> None:
        from positioner_runtime.diagnostics import values_of

        arrived_ns = time.time_ns()
        for status in msg.status:
            if status.hardware_id != self.bag:
                continue
            values = values_of(status)
            for topic, key in self._keys.items():
                if int(values.get(key, 0)) > 0:
                    self.first_ns.setdefault(topic, arrived_ns)
                    self.received[topic] = int(values[key])


@pytest.fixture
def recorder_reports():
    """``recorder_reports(node, bag, topics)``: the :class:`RecorderReports` of the recorder
    writing ``bag``, which ``node``'s subscription to /diagnostics (``node`` spun) keeps."""
    return RecorderReports


@pytest.fixture
def launch():
    """Start installed executables (``lib/<package>/<executable>``); all are stopped at the end."""
    from ament_index_python.packages import get_package_prefix

    started: list[subprocess.Popen] = []

    def start(
        package: str, executable: str, *ros_args: str, namespace: str = '/'
    ) -> subprocess.Popen:
        path = Path(get_package_prefix(package)) / 'lib' / package / executable
        process = subprocess.Popen(
            [str(path), '--ros-args', '-r', f'__ns:={namespace}', *ros_args],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        started.append(process)
        return process

    yield start
    stop_processes(started)


@pytest.fixture
def wait():
    """``wait(predicate, timeout_s=10)``: poll until true; the predicate's last value."""
    return wait_for


class Services:
    """The probe's calls to the services under ``prefix`` (a namespace), each awaited: the
    parameter services of any node there by its name, and any other service by its name.

    One client per service, kept for the test: a client created for each call must be discovered
    again each time (more than a second on a loaded machine, longer than a forcing lease), and
    its first answer may be lost (below)."""

    def __init__(self, probe, prefix: str, available_s: float = 20.0) -> None:
        self.probe, self.prefix = probe, prefix
        self.available_s = available_s  # discovery of each service
        self._clients: dict[tuple[type, str], object] = {}

    def client(self, srv_type, name: str):
        """The kept client of service ``name`` (under the prefix), found within available_s."""
        key = (srv_type, name)
        if key not in self._clients:
            client = self.probe.create_client(srv_type, f'{self.prefix}/{name}')
            assert client.wait_for_service(timeout_sec=self.available_s), f'{name} not available'
            self._clients[key] = client
        return self._clients[key]

    def call(self, srv_type, name: str, request, timeout_s: float = 10.0):
        """The response to ``request``. A parameter service's request (which does the same however
        often it arrives) is sent again every RESEND_S until one is answered: a server that found
        the client a moment ago may answer before its response writer knows the client's reader,
        and on a loaded machine that answer is lost. Any other request is sent once."""
        client = self.client(srv_type, name)
        futures = [client.call_async(request)]
        deadline = time.monotonic() + timeout_s
        resend = srv_type.__module__.startswith('rcl_interfaces.srv')
        while not any(f.done() for f in futures):
            remaining_s = deadline - time.monotonic()
            assert remaining_s > 0, f'{name} did not answer within {timeout_s} s'
            if wait_for(lambda: any(f.done() for f in futures), min(remaining_s, RESEND_S)):
                break
            if resend:
                futures.append(client.call_async(request))
        return next(f for f in futures if f.done()).result()

    def set_parameters(self, node: str, *parameters, atomically: bool = False) -> list:
        """The SetParametersResult of each parameter (rclpy Parameter), or the one of an atomic
        set."""
        from rcl_interfaces.srv import SetParameters, SetParametersAtomically

        messages = [p.to_parameter_msg() for p in parameters]
        if atomically:
            return [
                self.call(
                    SetParametersAtomically,
                    f'{node}/set_parameters_atomically',
                    SetParametersAtomically.Request(parameters=messages),
                ).result
            ]
        return self.call(
            SetParameters, f'{node}/set_parameters', SetParameters.Request(parameters=messages)
        ).results

    def get_parameters(self, node: str, *names: str) -> list:
        """The values, as Python values."""
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import parameter_value_to_python

        response = self.call(
            GetParameters, f'{node}/get_parameters', GetParameters.Request(names=list(names))
        )
        return [parameter_value_to_python(value) for value in response.values]


@pytest.fixture
def services():
    """``services(probe, namespace, available_s=20.0)``: a :class:`Services`."""
    return Services


@pytest.fixture
def one_line_exit():
    """``one_line_exit(process, returncode=1)``: wait for a node that must refuse to start; assert
    it exits with ``returncode`` and one line of output starting with its name, no traceback; the
    line."""

    def check(process: subprocess.Popen, returncode: int = 1) -> str:
        output, _ = process.communicate(timeout=20.0)
        prog = Path(process.args[0]).name
        assert process.returncode == returncode, output
        assert (
            'Traceback' not in output
            and output.startswith(f'{prog}: ')
            and output.count('\n') == 1
        ), output
        return output

    return check


def outside_env() -> dict[str, str]:
    """This environment without the project's venv and install space: what a new shell starts with.

    The ROS wheels' bootstrap re-executes Python once with their libraries on LD_LIBRARY_PATH and
    marks that in the environment; another venv's Python must do it again for its own."""
    prefixes = tuple(
        str(p)
        for p in (REPO / '.venv', REPO / 'install', os.environ.get('VIRTUAL_ENV', REPO / '.venv'))
    )
    env = {
        key: value
        for key, value in os.environ.items()
        if key
        not in {
            'PYTHONPATH',
            'VIRTUAL_ENV',
            'AMENT_PREFIX_PATH',
            'CMAKE_PREFIX_PATH',
            'LD_LIBRARY_PATH',
            'COLCON_PREFIX_PATH',
            '_ROS_WHEELS_BOOTSTRAP_COMPLETE',
        }
    }
    env['PATH'] = os.pathsep.join(
        d for d in env.get('PATH', '').split(os.pathsep) if not d.startswith(prefixes)
    )
    return env


class Ros2Cli:
    """The upstream ``ros2`` command line of ``env_sh`` (../shared/ros2cli/setup.sh), on this
    session's domain."""

    #: Options of a ``ros2`` call that finds the cell's nodes itself, without a daemon. Its
    #: DirectNode spins the whole ``--spin-time`` before it answers, found or not, and
    #: :meth:`until` calls again while the answer lacks what it expects: a short wait, repeated
    #: the few times discovery takes longer, costs less than a long one every time.
    NO_DAEMON = ('--no-daemon', '--spin-time', '1')
    #: How long one call of :meth:`until` may take: a refused call answers in a second or two.
    ATTEMPT_S = 20.0

    def __init__(self, env_sh: Path) -> None:
        self.env_sh = env_sh

    def command(self, *args: str) -> list[str]:
        return [
            'bash',
            '-c',
            'set +u; . "$1" "$2" && shift 2 && exec ros2 "$@"',
            'ros2',
            str(self.env_sh),
            str(REPO),
            *args,
        ]

    @staticmethod
    def env() -> dict[str, str]:
        return {**outside_env(), 'R2E_DOMAIN': os.environ['ROS_DOMAIN_ID']}

    def run(self, *args: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess:
        return subprocess.run(
            self.command(*args), env=self.env(), capture_output=True, text=True, timeout=timeout_s
        )

    def until(self, *args: str, expect: str, timeout_s: float = 60.0) -> str:
        """``ros2 ARGS`` again until its output has ``expect`` (the nodes are still being
        discovered); the output. A call not answered within ATTEMPT_S is made again too: a
        service server that found the caller a moment ago may answer before its response writer
        knows the caller's reader, and ``ros2 service call`` then waits for that lost answer
        for ever."""
        outputs = []
        attempt_s = min(self.ATTEMPT_S, timeout_s)

        def attempt() -> bool:
            try:
                done = self.run(*args, timeout_s=attempt_s)
            except subprocess.TimeoutExpired as err:
                said = (err.stdout or b'').decode(errors='replace')
                outputs.append(f'no answer within {attempt_s:g} s: {said}')
                return False
            outputs.append(done.stdout + done.stderr)
            return expect in outputs[-1]

        assert wait_for(attempt, timeout_s, poll_s=0.5), outputs[-1]
        return outputs[-1]

    def until_each(
        self, commands: Sequence[Sequence[str]], expect: str, timeout_s: float = 60.0
    ) -> list[str]:
        """``until`` of every command at once, their outputs in order: a call is mostly its
        discovery wait (``--spin-time``) at a few per cent of a core, so side by side they
        cost the time of one."""
        with ThreadPoolExecutor(len(commands)) as pool:
            return list(
                pool.map(
                    lambda args: self.until(*args, expect=expect, timeout_s=timeout_s), commands
                )
            )

    def start(self, *args: str, output) -> subprocess.Popen:
        """``ros2 ARGS`` in a process group of its own, as a terminal starts it (Ctrl-C:
        ``os.killpg``)."""
        return subprocess.Popen(
            self.command(*args),
            env=self.env(),
            stdout=output,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )


@pytest.fixture(scope='session')
def ros2cli() -> Ros2Cli:
    """The real Jazzy ``ros2`` CLI and ``ros2 launch``, built (once, then ~2 s) beside this
    checkout's install/.

    Skipped only where ``../shared/ros2cli`` is not beside the checkout (a user's clone); CI has
    it.
    """
    if not ROS2CLI_SETUP.is_file():
        pytest.skip(
            f'the upstream ros2 CLI is not beside this checkout: {ROS2CLI_SETUP} is absent'
        )
    # One build at a time (the background one, or another worker's): the next finds it built.
    with ros2cli_lock() as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        done = subprocess.run(
            ros2cli_setup(),
            env=ros2cli_setup_env(),
            capture_output=True,
            text=True,
            timeout=900,
        )
    assert done.returncode == 0, done.stdout + done.stderr
    return Ros2Cli(ROS2CLI_ROOT / 'env.sh')


ROS2CLI_SETUP = REPO.parent / 'shared' / 'ros2cli' / 'setup.sh'
#: Where it is built: a cache, which `make clean` removes with the rest of build/.
ROS2CLI_ROOT = REPO / 'build' / 'ros2cli'


def ros2cli_setup() -> list[str]:
    """The command that builds the upstream CLI beside this checkout (once; then ~2 s)."""
    return [str(ROS2CLI_SETUP), str(REPO)]


def ros2cli_setup_env() -> dict[str, str]:
    """Its environment: a new shell's, building into :data:`ROS2CLI_ROOT`."""
    return {**outside_env(), 'R2E_ROOT': str(ROS2CLI_ROOT)}


def ros2cli_preinstall() -> list[list[str]]:
    """Commands that install the project's lock into the upstream CLI's venv before its setup
    does: ``scripts/install_requirements.sh`` (uv) took 18 s where the setup's own ``pip install``
    took 68-74 s of the parallel pass's first two minutes. The setup then finds every requirement
    satisfied; it does the whole job without them. Its venv as the setup makes it: the standard
    library's, from the project venv's interpreter."""
    venv = ROS2CLI_ROOT / 'venv'
    python = venv / 'bin' / 'python'
    create = [os.path.realpath(REPO / '.venv' / 'bin' / 'python3'), '-m', 'venv', str(venv)]
    install = [str(REPO / 'scripts' / 'install_requirements.sh'), str(python)]
    return [install] if python.exists() else [create, install]


def ros2cli_lock():
    """The lock file that orders the builds (opened; flock it)."""
    ROS2CLI_ROOT.parent.mkdir(parents=True, exist_ok=True)
    return (ROS2CLI_ROOT.parent / 'ros2cli.lock').open('w')


def start_ros2cli_build() -> None:
    """Build the upstream CLI in a process of its own (:data:`BUILD_UNLESS_LOCKED`), unless a build
    holds the lock already (another worker started one). The fixture then waits for the lock and
    runs the setup again, in about 2 s once built, reporting any failure itself."""
    if not ROS2CLI_SETUP.is_file():
        return
    ros2cli_lock().close()  # the folder and the lock file
    with (ROS2CLI_ROOT.parent / 'ros2cli_background.log').open('a') as log:
        _BACKGROUND_BUILDS.append(
            subprocess.Popen(
                [
                    sys.executable,
                    '-S',  # the standard library only: no venv, no ROS bootstrap
                    '-c',
                    BUILD_UNLESS_LOCKED,
                    str(ROS2CLI_ROOT.parent / 'ros2cli.lock'),
                    json.dumps([*ros2cli_preinstall(), ros2cli_setup()]),
                ],
                env=ros2cli_setup_env(),
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        )


#: ``LOCK COMMANDS``: run the commands (a JSON list) one after another holding the lock, or nothing
#: if another holds it; the last one's status, the others' helps it may do without. No command
#: inherits the lock (``subprocess`` closes it), so that nothing one leaves running could hold the
#: fixture's wait for ever.
BUILD_UNLESS_LOCKED = """
import fcntl, json, subprocess, sys
with open(sys.argv[1], 'w') as lock:
    try:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        raise SystemExit(0)
    *helps, command = json.loads(sys.argv[2])
    for help in helps:
        subprocess.run(help, stdin=subprocess.DEVNULL)
    raise SystemExit(subprocess.run(command, stdin=subprocess.DEVNULL).returncode)
"""
#: The background builds started (kept, so that none is collected as if it had ended).
_BACKGROUND_BUILDS: list[subprocess.Popen] = []


def children_of(pid: int) -> list[int]:
    """The processes whose parent is ``pid`` (from /proc)."""
    children = []
    for stat in Path('/proc').glob('[0-9]*/stat'):
        try:
            fields = stat.read_text().rsplit(')', 1)[1].split()
        except OSError:  # ended meanwhile
            continue
        if int(fields[1]) == pid:
            children.append(int(stat.parent.name))
    return children


def running(pid: int) -> bool:
    """``pid`` exists and is no zombie (a zombie has ended; its new parent may be slow to reap
    it)."""
    try:
        return Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[0] != 'Z'
    except OSError:
        return False


@pytest.fixture(name='children_of')
def children_of_fixture():
    """``children_of(pid)``: the processes whose parent is ``pid``."""
    return children_of


@pytest.fixture(name='running')
def running_fixture():
    """``running(pid)``: the process exists and is no zombie."""
    return running
