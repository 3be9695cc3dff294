"""positioner_autotune under bad input: refused with a reason, nothing changed, never a hang.

The node runs as its process against a real controller process; the probe plays the actuator
(actuator/state and the drive services). Hostile and broken rules files are also checked on the
core, where every rules file is read.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import threading
import time
from importlib import resources

import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.action import ActionClient
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from std_srvs.srv import Trigger

from actions import in_executor, send_goal
from positioner_autotune.autotune_node import MATCH_TIMEOUT_S
from positioner_autotune.rules import RulesError, default_rules, dump_rules, load_rules
from positioner_msgs.action import Autotune as AutotuneAction
from positioner_msgs.msg import ActuatorState
from positioner_msgs.srv import Autotune
from positioner_runtime.diagnostics import values_of
from positioner_runtime.drive_services import DRIVE_SERVICES
from positioner_runtime.names import (
    AUTOTUNE,
    AUTOTUNE_NODE,
    CONTROLLER_NODE,
    DIAGNOSTICS_TOPIC,
    STATE_TOPIC,
    drive_service,
)

pytestmark = pytest.mark.ros

STATE_RATE_HZ = 200.0


class FakeActuator:
    """actuator/state at 200 Hz (unless paused) with whatever travel the test sets, and drive
    services that only count (offered at once, or with ``services=False`` once the test calls
    ``offer_services``)."""

    def __init__(self, probe, namespace: str, *, services: bool = True) -> None:
        self.travel_mm = 5.0
        self.publishing = True
        self.garbage: bytes | None = None  # published after each state when set
        self.requests: list[str] = []
        self._probe = probe
        self._publisher = probe.create_publisher(
            ActuatorState, f'{namespace}/{STATE_TOPIC}', qos_profile_sensor_data
        )
        self._publishing_lock = (
            threading.Lock()
        )  # the probe's executor threads publish while the test withdraws

        def publish() -> None:
            with self._publishing_lock:
                if not self.publishing:
                    return
                msg = ActuatorState(
                    travel_mm=self.travel_mm, chamber_pressure_kpa=0.0, supply_pressure_kpa=400.0
                )
                msg.header.stamp = probe.get_clock().now().to_msg()
                self._publisher.publish(msg)
                if self.garbage is not None:
                    self._publisher.publish(self.garbage)

        probe.create_timer(1.0 / STATE_RATE_HZ, publish)
        self._namespace = namespace
        if services:
            self.offer_services()

    def offer_services(self) -> None:
        for name in DRIVE_SERVICES:
            self._probe.create_service(
                Trigger, f'{self._namespace}/{drive_service(name)}', self._serve(name)
            )

    def withdraw(self) -> None:
        """Stop publishing and take the publisher off the graph, as a simulator that ended."""
        with self._publishing_lock:
            self.publishing = False
            self._probe.destroy_publisher(self._publisher)

    def _serve(self, name: str):
        def serve(_request, response):
            self.requests.append(name)
            response.success = True
            return response

        return serve


class Bench:
    """The autotune and controller processes of one namespace, and calls to them."""

    def __init__(
        self,
        launch,
        probe,
        namespace: str,
        services,
        *autotune_arguments: str,
        drive_services: bool = True,
    ) -> None:
        self.actuator = FakeActuator(probe, namespace, services=drive_services)
        self.controller = launch(
            'positioner_controller', 'positioner_controller', namespace=namespace
        )
        self.autotune = launch(
            'positioner_autotune', 'positioner_autotune', *autotune_arguments, namespace=namespace
        )
        calls = services(probe, namespace)
        self.call, self.set, self.get = calls.call, calls.set_parameters, calls.get_parameters


@pytest.fixture
def bench(launch, probe, namespace, services) -> Bench:
    running = Bench(launch, probe, namespace, services)
    assert running.get(CONTROLLER_NODE, 'mode') == ['auto']
    running.get(AUTOTUNE_NODE, 'basis')  # the autotune node is up too
    return running


def test_a_silent_actuator_fails_the_autotune_after_the_discovery_wait_and_drives_nothing(bench):
    """Its publisher is on the graph but sends nothing: the autotune gives discovery
    MATCH_TIMEOUT_S (both sides must know each other before a best-effort sample flows), then fails
    naming it."""
    bench.actuator.publishing = False
    time.sleep(1.5)  # older than stale_input_s (1 s)
    started = time.monotonic()
    response = bench.call(Autotune, AUTOTUNE, Autotune.Request(apply=True), timeout_s=30.0)
    took_s = time.monotonic() - started
    assert not response.success
    assert (
        f'no actuator/state received within {MATCH_TIMEOUT_S:g} s although its publisher is on '
        'the graph: '
        'is the actuator (simulator) stalled?'
    ) in response.message, response.message
    assert MATCH_TIMEOUT_S <= took_s < MATCH_TIMEOUT_S + 5.0, took_s  # plus the calls around it
    assert bench.actuator.requests == []
    assert bench.get(CONTROLLER_NODE, 'mode') == ['auto']


def test_no_actuator_on_the_graph_fails_the_autotune_after_stale_input_s_and_drives_nothing(
    bench, probe, namespace, wait
):
    statuses: list[DiagnosticStatus] = []
    probe.create_subscription(
        DiagnosticArray,
        DIAGNOSTICS_TOPIC,
        lambda msg: statuses.extend(
            s for s in msg.status if s.hardware_id == f'{namespace}/{AUTOTUNE_NODE}'
        ),
        10,
    )
    # the autotune node has seen the actuator (before it ever has, it waits for its discovery)
    assert wait(
        lambda: statuses and values_of(statuses[-1]).get('actuator_state_publishers') == '1', 15.0
    ), statuses[-1:]
    bench.actuator.withdraw()
    # the autotune node itself sees no publisher any more (its diagnostics count them)
    assert wait(
        lambda: statuses and values_of(statuses[-1]).get('actuator_state_publishers') == '0', 15.0
    ), statuses[-1:]
    started = time.monotonic()
    response = bench.call(Autotune, AUTOTUNE, Autotune.Request(apply=True), timeout_s=15.0)
    took_s = time.monotonic() - started
    assert not response.success
    assert (
        'no actuator/state received within 1 s: is the actuator (simulator) running?'
        in response.message
    )
    assert 1.0 <= took_s < 1.0 + 2.0, took_s  # it waited stale_input_s, plus the calls around it
    assert bench.actuator.requests == []
    assert bench.get(CONTROLLER_NODE, 'mode') == ['auto']


def test_drive_services_found_after_the_state_are_awaited_and_none_at_all_fail_naming_the_service(
    launch, probe, namespace, services
):
    """The simulator's services may be discovered after its state stream: the autotune waits up to
    service_timeout_s (2 s) for them before its first request (made where it cannot wait)."""
    bench = Bench(launch, probe, namespace, services, drive_services=False)
    assert bench.get(CONTROLLER_NODE, 'mode') == ['auto']
    started = time.monotonic()
    response = bench.call(Autotune, AUTOTUNE, Autotune.Request(apply=True), timeout_s=15.0)
    assert not response.success
    assert f'service {namespace}/{drive_service("charge")} not available' in response.message, (
        response.message
    )
    assert time.monotonic() - started >= 2.0 and bench.actuator.requests == []
    bench.actuator.travel_mm = (
        math.nan
    )  # then the experiment ends after its first request: stale travel
    offer = threading.Timer(0.5, bench.actuator.offer_services)
    offer.start()
    try:
        response = bench.call(Autotune, AUTOTUNE, Autotune.Request(apply=True), timeout_s=15.0)
    finally:
        offer.join()
    assert 'no actuator/state with a finite travel for 1 s during step 1' in response.message, (
        response.message
    )
    assert bench.actuator.requests == ['discharge', 'release']
    assert bench.get(CONTROLLER_NODE, 'mode') == ['auto']


def test_a_sensor_sending_only_nan_fails_the_autotune_in_stale_input_s_and_restores_the_controller(
    bench,
):
    bench.actuator.travel_mm = math.nan
    started = time.monotonic()
    response = bench.call(Autotune, AUTOTUNE, Autotune.Request(apply=True), timeout_s=15.0)
    took_s = time.monotonic() - started
    assert not response.success
    assert 'no actuator/state with a finite travel for 1 s during step 1' in response.message, (
        response.message
    )
    assert took_s < 1.0 + 2.0, took_s  # stale_input_s, plus the calls around the experiment
    assert bench.actuator.requests == ['discharge', 'release']
    assert bench.get(CONTROLLER_NODE, 'mode') == ['auto']


def test_bytes_that_are_no_state_are_refused_and_logged_and_the_autotune_fails_as_without_them(
    bench,
):
    """The sampler reads the states' bytes itself (positioner_runtime.cdr): a peer's garbage on
    actuator/state is refused with a line in the log, and the experiment judges the rest."""
    bench.actuator.travel_mm = math.nan
    bench.actuator.garbage = b'\x00\x01\x00\x00\x07'  # no ActuatorState: 5 bytes
    response = bench.call(Autotune, AUTOTUNE, Autotune.Request(apply=True), timeout_s=15.0)
    assert not response.success
    assert 'no actuator/state with a finite travel for 1 s during step 1' in response.message, (
        response.message
    )
    assert bench.actuator.requests == ['discharge', 'release']
    bench.autotune.send_signal(2)
    output, _ = bench.autotune.communicate(timeout=10.0)
    assert bench.autotune.returncode == 0, output
    refusals = [line for line in output.splitlines() if 'actuator/state refused' in line]
    assert 1 <= len(refusals) <= 3, output  # a line a second at most, however many came
    assert 'too short for a positioner_msgs/ActuatorState' in refusals[0], refusals


def test_a_failed_autotune_is_logged_and_shown_on_diagnostics(bench, probe, namespace, wait):
    statuses: list[DiagnosticStatus] = []
    probe.create_subscription(
        DiagnosticArray,
        DIAGNOSTICS_TOPIC,
        lambda msg: statuses.extend(
            s for s in msg.status if s.hardware_id == f'{namespace}/{AUTOTUNE_NODE}'
        ),
        10,
    )
    assert wait(lambda: statuses and statuses[-1].message == 'ready', 5.0), statuses
    bench.actuator.travel_mm = math.nan
    response = bench.call(Autotune, AUTOTUNE, Autotune.Request(apply=True), timeout_s=15.0)
    assert not response.success

    def shown() -> bool:
        values = values_of(statuses[-1])
        return (statuses[-1].level, statuses[-1].message, values['last_result']) == (
            DiagnosticStatus.WARN,
            'last autotune failed',
            response.message,
        )

    assert wait(shown, 5.0), statuses[-1]
    bench.autotune.send_signal(2)
    output, _ = bench.autotune.communicate(timeout=10.0)
    assert response.message in output, output


def test_a_cancelled_autotune_is_logged(bench, probe, namespace, wait):
    action = ActionClient(probe, AutotuneAction, f'{namespace}/{AUTOTUNE}')
    assert action.wait_for_server(timeout_sec=10.0)
    feedback = []
    goal = send_goal(
        probe, action, AutotuneAction.Goal(apply=True), feedback_callback=feedback.append
    )
    assert wait(goal.done) and goal.result().accepted and wait(lambda: feedback, 10.0)
    assert wait(in_executor(probe, goal.result().cancel_goal_async).done)
    result = in_executor(probe, goal.result().get_result_async)
    assert wait(result.done, 15.0) and not result.result().result.success
    bench.autotune.send_signal(2)
    output, _ = bench.autotune.communicate(timeout=10.0)
    assert f'autotune cancelled: {result.result().result.message}' in output, output


def test_a_request_with_an_unknown_basis_is_refused_at_once_and_touches_nothing(bench):
    response = bench.call(Autotune, AUTOTUNE, Autotune.Request(apply=True, basis='sideways'))
    assert (
        not response.success
        and "basis must be one of up, down, both or empty, got 'sideways'" in response.message
    )
    assert bench.actuator.requests == []
    assert bench.get(CONTROLLER_NODE, 'mode') == ['auto']


def test_a_request_with_an_unknown_method_is_refused_at_once_and_touches_nothing(bench):
    response = bench.call(Autotune, AUTOTUNE, Autotune.Request(apply=True, method='fast'))
    assert (
        not response.success
        and "method must be one of full, quick or empty, got 'fast'" in response.message
    )
    assert bench.actuator.requests == []
    assert bench.get(CONTROLLER_NODE, 'mode') == ['auto']


def test_every_parameter_refuses_bad_values_with_a_reason_and_keeps_its_own(bench, tmp_path):
    witness = tmp_path / 'executed'
    hostile = tmp_path / 'hostile.yaml'
    hostile.write_text(f'!!python/object/apply:os.system ["touch {witness}"]\n')
    broken = tmp_path / 'broken.yaml'
    broken.write_text('model: paper\nup: {kp: {a: 1.0\n')
    bad = {
        'basis': ['sideways', '', 3],
        'rules_file': [
            str(hostile),
            str(broken),
            str(tmp_path / 'missing.yaml'),
            str(tmp_path),
            1.5,
        ],
        'stale_input_s': [math.nan, math.inf, -1.0, 0.0, 1e300, 2, 'soon'],
        'service_timeout_s': [math.nan, math.inf, -1.0, 0.0, 1e300, 2, 'soon'],
        'controller_node': ['/elsewhere/positioner_controller'],
        'save_to': [str(tmp_path / 'no_such_folder' / 'tuned.yaml'), str(tmp_path), 7],
    }
    for name, values in bad.items():
        for value in values:
            (result,) = bench.set(AUTOTUNE_NODE, Parameter(name, value=value))
            assert not result.successful and result.reason, (name, value)
    assert not witness.exists()
    assert bench.get(AUTOTUNE_NODE, *bad) == ['both', '', 1.0, 2.0, CONTROLLER_NODE, '']
    assert bench.autotune.poll() is None


def test_rules_refused_in_an_atomic_set_are_never_applied_later(bench, tmp_path):
    rules = tmp_path / 'rules.yaml'
    dump_rules(default_rules(), rules)
    (refused,) = bench.set(
        AUTOTUNE_NODE,
        Parameter('rules_file', value=str(rules)),
        Parameter('basis', value='sideways'),
        atomically=True,
    )
    assert not refused.successful
    (accepted,) = bench.set(AUTOTUNE_NODE, Parameter('stale_input_s', value=2.0))
    assert accepted.successful
    assert bench.get(AUTOTUNE_NODE, 'rules_file') == ['']
    bench.autotune.send_signal(2)
    output, _ = bench.autotune.communicate(timeout=10.0)
    assert 'rules now' not in output, (
        output
    )  # the refused rules did not slip in with the next change


def peak_rss_mb(pid: int) -> float:
    """The peak resident memory of process ``pid`` so far (VmHWM), MB."""
    with open(f'/proc/{pid}/status', encoding='ascii') as status:
        for line in status:
            if line.startswith('VmHWM:'):
                return int(line.split()[1]) / 1024.0
    raise AssertionError(f'no VmHWM in /proc/{pid}/status')


def sparse_file(path, size_bytes: int = 1 << 30):
    with open(path, 'wb') as stream:
        stream.truncate(size_bytes)
    return path


def test_rules_file_never_returns_a_files_content_in_its_refusal(bench, tmp_path):
    """Setting rules_file to any file is no way to read it: the refusal names the path and what is
    wrong (the type found, the keys expected), never a word of the file."""
    notes = tmp_path / 'notes.txt'
    notes.write_text('the password is hunter2 SECRET\n')
    config = tmp_path / 'config.yaml'
    config.write_text('SECRET_KEY: hunter2\ndatabase: {password: hunter2}\n')
    for path, reason in (
        (notes, f'rules file {notes}: rules: expected a mapping, got a text'),
        (config, f'rules file {config}: rules: 2 unknown keys (expected model, provenance'),
    ):
        (result,) = bench.set(AUTOTUNE_NODE, Parameter('rules_file', value=str(path)))
        assert not result.successful and result.reason.startswith(reason), result.reason
        assert 'SECRET' not in result.reason and 'hunter2' not in result.reason, result.reason
    assert bench.get(AUTOTUNE_NODE, 'rules_file') == ['']


def test_rules_file_refuses_a_huge_or_endless_file_at_once_without_reading_it(bench, tmp_path):
    """A 1 GiB file took 5.4 s and 2 GB of the node's memory to refuse, /dev/zero never ended, a
    FIFO blocked the parameter service: now each is refused within 3 s, the node's peak memory up
    by less than 100 MB over all of them."""
    huge = sparse_file(tmp_path / 'huge.yaml')
    fifo = tmp_path / 'fifo.yaml'
    os.mkfifo(fifo)
    peak_before_mb = peak_rss_mb(bench.autotune.pid)
    for path, reason in (
        (huge, 'is larger than 64 kB, the most it may be'),
        ('/dev/zero', 'is a character device, not a regular file'),
        (fifo, 'is a FIFO, not a regular file'),
    ):
        started = time.monotonic()
        (result,) = bench.set(AUTOTUNE_NODE, Parameter('rules_file', value=str(path)))
        took_s = time.monotonic() - started
        assert not result.successful and reason in result.reason, result.reason
        assert took_s < 3.0, (path, took_s)
    growth_mb = peak_rss_mb(bench.autotune.pid) - peak_before_mb
    assert growth_mb < 100.0, growth_mb
    assert bench.get(AUTOTUNE_NODE, 'rules_file') == ['']
    (accepted,) = bench.set(AUTOTUNE_NODE, Parameter('basis', value='up'))
    assert accepted.successful  # the parameter service is not stuck


def test_save_to_refuses_a_foreign_file_a_link_or_another_name_than_yaml(bench, tmp_path):
    foreign = tmp_path / 'notes.yaml'
    foreign.write_bytes(b'# my notes\nkp: 1\n')
    link = tmp_path / 'link.yaml'
    link.symlink_to(tmp_path / 'nowhere.yaml')
    rules = tmp_path / 'rules.yaml'
    dump_rules(default_rules(), rules)
    (accepted,) = bench.set(AUTOTUNE_NODE, Parameter('rules_file', value=str(rules)))
    assert accepted.successful, accepted.reason
    for path, reason in (
        (foreign, f"{foreign} exists and is not positioner's own controller settings file"),
        (link, f"{link} exists and is not positioner's own controller settings file"),
        (rules, f'{rules} is the input {rules}'),  # its own rules file, even though positioner's
        (tmp_path / '.bashrc', 'must be a params file named *.yaml or *.yml'),
    ):
        (result,) = bench.set(AUTOTUNE_NODE, Parameter('save_to', value=str(path)))
        assert not result.successful and reason in result.reason, (path, result.reason)
    assert foreign.read_bytes() == b'# my notes\nkp: 1\n'
    assert bench.get(AUTOTUNE_NODE, 'save_to') == ['']


@pytest.mark.parametrize(
    ('argument', 'named'),
    [
        ('basis:=sideways', "got 'sideways'"),
        ('stale_input_s:=0.0', 'stale_input_s must be'),
        ('stale_input_s:=-1.0', 'Parameter stale_input_s out of range'),
        ('service_timeout_s:=.inf', 'Parameter service_timeout_s out of range'),
        ('stale_input_s:=2', "'stale_input_s'"),  # an integer for a double
        (
            'save_to:=/no/such/folder/tuned.yaml',
            'save_to: /no/such/folder/tuned.yaml: no such folder /no/such/folder',
        ),
    ],
)
def test_a_bad_start_up_value_exits_1_with_one_line_naming_it(
    launch, namespace, one_line_exit, argument, named
):
    assert named in one_line_exit(
        launch('positioner_autotune', 'positioner_autotune', '-p', argument, namespace=namespace)
    )


# --- rules files, on the core -------------------------------------------------------------------
def laughs(depth: int) -> str:
    """A 'billion laughs' YAML: each level refers to the one below ten times."""
    lines = ['a0: &a0 "lol"']
    lines += [f'a{k}: &a{k} [{", ".join([f"*a{k - 1}"] * 10)}]' for k in range(1, depth)]
    return '\n'.join(lines) + '\n'


@pytest.mark.parametrize(
    ('text', 'match'),
    [
        (
            '!!python/object/apply:os.system ["touch WITNESS"]\n',
            'not valid YAML at line 1, column 1: a tag or value safe YAML does not construct',
        ),
        (
            'model: !!python/name:os.system\n',
            'not valid YAML at line 1, column 8: a tag or value safe YAML does not construct',
        ),
        ('!!python/object/new:subprocess.Popen [["touch", "WITNESS"]]\n', 'not valid YAML'),
        (laughs(9), r'rules: 9 unknown keys \(expected model, provenance, up, down, limits\)'),
        ('', 'rules: expected a mapping, got nothing'),
        ('- model\n- paper\n', 'rules: expected a mapping, got a list'),
    ],
    ids=['object-apply', 'python-name', 'object-new', 'billion-laughs', 'empty', 'list'],
)
def test_a_hostile_or_malformed_rules_file_is_refused_and_never_executed(tmp_path, text, match):
    witness = tmp_path / 'executed'
    path = tmp_path / 'rules.yaml'
    path.write_text(text.replace('WITNESS', str(witness)))
    with pytest.raises(RulesError, match=match):
        load_rules(path)
    assert not witness.exists()


def test_a_rules_file_that_is_not_text_is_refused_as_such(tmp_path):
    path = tmp_path / 'rules.yaml'
    path.write_bytes(b'model: paper\n\xff\xfe\x00garbage')
    with pytest.raises(RulesError, match='rules.yaml is not UTF-8 text'):
        load_rules(path)


def default_rules_data() -> dict:
    text = resources.files('positioner_autotune').joinpath('data/rules_default.yaml').read_text()
    return yaml.safe_load(text)


def rules_with(**changes) -> str:
    """The shipped rules as YAML, with ``changes`` (key path with '__') made."""
    data = default_rules_data()
    for path, value in changes.items():
        *parents, last = path.split('__')
        node = data
        for key in parents:
            node = node[key]
        node[last] = value
    return yaml.safe_dump(data)


@pytest.mark.parametrize(
    'text',
    [
        'SECRET hunter2\n',
        'SECRET: hunter2\n',
        '- SECRET\n- hunter2\n',
        '!SECRET hunter2\n',
        'key: "SECRET hunter2\n',
        '{SECRET: [hunter2}\n',
        '*SECRET\n',
        'a: 1\n SECRET: hunter2\n',
        rules_with(model='SECRET'),
        rules_with(provenance=['SECRET']),
        rules_with(up__kp__SECRET=1.0),
        rules_with(up__kp__a='SECRET'),
        rules_with(limits__kp=['SECRET', 1.0]),
        rules_with(limits__kp='SECRET'),
    ],
    ids=[
        'text',
        'mapping',
        'list',
        'tag',
        'unterminated',
        'unbalanced',
        'alias',
        'indentation',
        'model',
        'provenance',
        'key',
        'coefficient',
        'limit',
        'limits',
    ],
)
def test_no_refusal_of_a_rules_file_quotes_it(tmp_path, text):
    path = tmp_path / 'rules.yaml'
    path.write_text(text)
    with pytest.raises(RulesError) as refused:
        load_rules(path)
    assert 'SECRET' not in str(refused.value) and 'hunter2' not in str(refused.value), str(
        refused.value
    )


@pytest.mark.parametrize(
    ('text', 'match'),
    [
        ('[' * 60_000, 'nested too deeply'),
        (rules_with(up__kp__a=1.0).replace('a: 1.0', 'a: 1' + '0' * 5000, 1), 'cannot construct'),
    ],
    ids=['deep', 'long-number'],
)
def test_a_rules_file_that_breaks_the_parser_is_a_rules_error(tmp_path, text, match):
    path = tmp_path / 'rules.yaml'
    path.write_text(text)
    assert len(text) < 64 * 1024  # under the cap of a rules file: what is tested is the parser
    with pytest.raises(RulesError, match=match):
        load_rules(path)


# In a child with its address space capped at 3 GiB, so that an unbounded read fails there rather
# than exhausting the machine: the reason, the seconds taken and the growth of the peak RSS.
LOAD_IN_A_CHILD = """
import json, resource, sys, time
resource.setrlimit(resource.RLIMIT_AS, (3 << 30, 3 << 30))
from positioner_autotune.rules import RulesError, load_rules

def peak_mb():
    with open('/proc/self/status') as status:
        return next(int(l.split()[1]) for l in status if l.startswith('VmHWM:')) / 1024

before_mb, started = peak_mb(), time.monotonic()
try:
    load_rules(sys.argv[1])
    reason = None
except RulesError as err:
    reason = str(err)
print(json.dumps({'reason': reason, 'took_s': time.monotonic() - started,
                  'growth_mb': peak_mb() - before_mb}))
"""


@pytest.mark.parametrize('kind', ['1-GiB', 'dev-zero', 'fifo'])
def test_load_rules_refuses_a_huge_or_endless_file_in_bounded_time_and_memory(tmp_path, kind):
    path = {
        '1-GiB': lambda: sparse_file(tmp_path / 'huge.yaml'),
        'dev-zero': lambda: '/dev/zero',
        'fifo': lambda: (os.mkfifo(tmp_path / 'fifo.yaml'), tmp_path / 'fifo.yaml')[1],
    }[kind]()
    try:
        done = subprocess.run(
            [sys.executable, '-c', LOAD_IN_A_CHILD, str(path)],
            capture_output=True,
            text=True,
            timeout=30.0,  # a child that blocks on the FIFO (start-up on a busy machine: seconds)
        )
    except subprocess.TimeoutExpired:
        pytest.fail(f'load_rules({path}) did not return within 30 s')
    assert done.returncode == 0, done.stderr[-2000:]
    outcome = json.loads(done.stdout)
    assert outcome['reason'] is not None and str(path) in outcome['reason'], outcome
    assert outcome['took_s'] < 3.0 and outcome['growth_mb'] < 100.0, outcome
