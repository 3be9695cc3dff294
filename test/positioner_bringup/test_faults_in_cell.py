"""Faults in running cells (`positioner cell` processes): the autotune fails naming the cause,
within its step timeout, never hangs, and leaves the controller as it was; the cell recovers when
the fault goes; one cell's autotune never touches another cell.

test_autotune_node.py has the neighbours: supply lost *before* the autotune, a cancel, and a second
request refused while one runs ('refused: an autotune is already running in this cell').
"""

from __future__ import annotations

import re
import signal
import subprocess
import time

import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

from positioner_autotune.identification import IdentificationConfig
from positioner_bringup.cell import Cell, NodeSpec, cell_nodes
from positioner_msgs.srv import Autotune
from positioner_msgs.msg import ActuatorState, PositionerStatus
from positioner_runtime.diagnostics import values_of
from positioner_runtime.names import (
    AUTOTUNE,
    AUTOTUNE_NODE,
    CONTROLLER_NODE,
    DIAGNOSTICS_TOPIC,
    SIM_NODE,
    STATE_TOPIC,
    STATUS_TOPIC,
    drive_service,
)
from positioner_runtime.timestamps import stamp_s
from positioner_sim.model import ActuatorSim
from positioner_sim.presets import load_preset

pytestmark = pytest.mark.ros

TUNED = (
    'kp',
    'ti_s',
    'td_s',
    'tr_s',
    'x1_mm',
    'x2_mm',
    't_up_s',
    't_down_s',
)  # the time constants scale the diagnostics
FAST = 'AT63SR5 Air Torque'  # the fastest of Table 1: its whole experiment takes 3 s
SLOW = 'R1-400 Polna'  # step 3 (charge to x2) alone takes 5.4 s: time to inject a fault in it
CONFIG = IdentificationConfig()
CONTROLLER = NodeSpec(
    'positioner_controller', 'positioner_controller', {}, 'positioner_controller.yaml'
)
SIMULATOR = 'positioner_sim/actuator_sim'


class RunningCell:
    """One cell's processes, what its nodes publish, and calls to them.

    The autotune is called as the plain service: rclpy 7.1's ActionClient, from a test, sometimes
    never delivered the feedback or result the node had sent (test_autotune_node.py tests the
    action). Where the experiment stands is read off the actuator's own state: the drive source it
    reports is DISCHARGE in steps 1-2 of Algorithm 1 and CHARGE in step 3.
    """

    def __init__(self, cell: Cell, services, fast_probe, namespace: str, wait) -> None:
        self.cell, self.services, self.namespace, self.wait = cell, services, namespace, wait
        self.states: list[ActuatorState] = []
        self.statuses: list[PositionerStatus] = []
        self.diagnostics: list[DiagnosticStatus] = []
        self.sim_diagnostics: list[DiagnosticStatus] = []
        fast_probe.create_subscription(
            ActuatorState,
            f'{namespace}/{STATE_TOPIC}',
            self.states.append,
            qos_profile_sensor_data,
        )
        fast_probe.create_subscription(
            PositionerStatus, f'{namespace}/{STATUS_TOPIC}', self.statuses.append, 10
        )
        fast_probe.create_subscription(
            DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diagnostics, 10
        )
        self.autotune_client = services.probe.create_client(Autotune, f'{namespace}/{AUTOTUNE}')

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        self.diagnostics.extend(
            s for s in msg.status if s.name == f'{self.namespace}/{CONTROLLER_NODE}: control loop'
        )
        self.sim_diagnostics.extend(
            s for s in msg.status if s.name == f'{self.namespace}/{SIM_NODE}: actuator'
        )

    def sim_values(self) -> dict[str, str]:
        """The key-value pairs of the simulator's newest /diagnostics status ({} before the
        first)."""
        return values_of(self.sim_diagnostics[-1]) if self.sim_diagnostics else {}

    def ready(self) -> None:
        assert self.autotune_client.wait_for_service(timeout_sec=30.0), 'the cell did not come up'
        assert self.wait(lambda: self.statuses and not self.statuses[-1].stale_input, 20.0)
        assert self.wait(lambda: self.states, 20.0), (
            'no actuator/state reached the test'
        )  # matched later than status
        self.controller()  # answers

    def autotune(self, apply: bool = True):
        """Start an autotune; its future, and the index of the first actuator state after the
        request."""
        return self.autotune_client.call_async(Autotune.Request(apply=apply)), len(self.states)

    def wait_drive(self, started: int, source: int, timeout_s: float = 15.0) -> None:
        """Until the actuator reports ``source`` in force, in a state after index ``started``."""
        assert self.wait(
            lambda: any(s.drive_source == source for s in self.states[started:]), timeout_s
        ), f'no drive source {source} within {timeout_s} s'

    def result(self, future, timeout_s: float) -> Autotune.Response:
        assert self.wait(future.done, timeout_s), f'no autotune result within {timeout_s} s'
        return future.result()

    def result_in_sim_time(self, future, sim_s: float, then_s: float) -> Autotune.Response:
        """The result, due within ``sim_s`` on the simulator's clock (the state stamps) and
        ``then_s`` of wall time after it: a simulator faster than real time falls behind its factor
        on a loaded machine, and the autotune times its steps by the stamps."""
        start_s = stamp_s(self.states[-1].header.stamp)
        due: list[float] = []

        def done_or_overdue() -> bool:
            if not due and stamp_s(self.states[-1].header.stamp) - start_s >= sim_s:
                due.append(time.monotonic() + then_s)
            return future.done() or bool(due) and time.monotonic() >= due[0]

        assert self.wait(done_or_overdue, 20.0 * sim_s + then_s) and future.done(), (
            f'no autotune result within {sim_s} s of simulated time and {then_s} s after'
        )
        return future.result()

    def set(self, node: str, name: str, value) -> None:
        (result,) = self.services.set_parameters(node, Parameter(name, value=value))
        assert result.successful, result.reason

    def controller(self, names=TUNED + ('mode',)) -> dict[str, object]:
        return dict(zip(names, self.services.get_parameters(CONTROLLER_NODE, *names)))

    def restart_controller(self, *params_files: str) -> subprocess.Popen:
        """Stop the controller (SIGINT, as a service manager would) and start it again."""
        old = self.cell.processes['positioner_controller/positioner_controller']
        old.send_signal(signal.SIGINT)
        assert old.wait(timeout=10.0) == 0
        self.statuses.clear()
        command = CONTROLLER.command(self.namespace, use_sim_time=False)
        for path in params_files:
            command += ['--params-file', path]
        process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
        self.cell.processes['positioner_controller/positioner_controller'] = process
        assert self.wait(lambda: self.statuses and not self.statuses[-1].stale_input, 20.0)
        return process


@pytest.fixture
def start_cell(probe, fast_probe, namespace, wait, services):
    """``start_cell(actuator, real_time_factor=1.0, namespace=the test's)``: a running cell,
    stopped at the end."""
    started: list[RunningCell] = []

    def start(
        actuator: str, real_time_factor: float = 1.0, namespace: str = namespace
    ) -> RunningCell:
        sim_time = (
            real_time_factor != 1.0
        )  # faster than real time: the nodes follow the simulator's clock
        cell = Cell(
            cell_nodes(
                {'actuator': actuator}, real_time_factor=real_time_factor, use_sim_time=sim_time
            ),
            namespace=namespace,
            use_sim_time=sim_time,
        )
        running = RunningCell(
            cell.__enter__(), services(probe, namespace), fast_probe, namespace, wait
        )
        started.append(running)
        running.ready()
        return running

    yield start
    for running in started:
        running.cell.stop()


def test_supply_lost_in_the_middle_of_the_autotune_fails_it_naming_the_supply_in_the_step_timeout(
    start_cell, wait
):
    cell = start_cell(FAST)
    before = cell.controller()
    call, started = cell.autotune()
    cell.wait_drive(
        started, ActuatorState.CHARGE
    )  # x1 found, step 3 charging: the experiment is under way
    cell.set(SIM_NODE, 'fault_supply_factor', 0.0)
    lost = time.monotonic()
    result = cell.result(call, 15.0)
    took_s = time.monotonic() - lost
    assert not result.success and 'supply_lost' in result.message, result.message
    # The charge (of step 3, or of step 7 after the discharges) shows no pressure rise within
    # supply_check_s;
    # both steps would allow at least min_timeout_s.
    assert (
        took_s < CONFIG.supply_check_s + 1.5 and CONFIG.supply_check_s + 1.5 < CONFIG.min_timeout_s
    ), took_s
    assert result.t_up_s == 0.0 and result.t_down_s == 0.0  # no time constant made up
    assert cell.controller() == before
    assert wait(
        lambda: cell.states[-1].drive_source == ActuatorState.CONTROLLER, 3.0
    )  # actuator released


def test_a_sensor_frozen_in_the_middle_of_the_autotune_fails_it_as_frozen_without_a_time_constant(
    start_cell, wait
):
    cell = start_cell(SLOW)
    before = cell.controller()
    call, started = cell.autotune()
    cell.wait_drive(started, ActuatorState.CHARGE)  # step 3
    cell.set(SIM_NODE, 'fault_frozen_sensor', True)
    frozen = time.monotonic()
    result = cell.result(call, 10.0)
    assert not result.success and 'sensor_frozen: step 3' in result.message, result.message
    assert time.monotonic() - frozen < CONFIG.frozen_window_s + 1.0
    assert result.t_up_s == 0.0 and result.t_down_s == 0.0
    assert cell.controller() == before


@pytest.mark.parametrize(
    ('fault', 'hint'), [('fault_stuck', 'stuck stem?'), ('fault_frozen_sensor', 'frozen sensor?')]
)
def test_a_stuck_stem_or_a_sensor_frozen_from_the_start_fails_as_no_motion_within_the_step_timeout(
    start_cell, wait, fault, hint
):
    """The stem must start moving within motion_start_timeout_s of the charge: 20 s of simulated
    time, here 5 s of wall time with the cell four times faster than real time (on the simulator's
    clock)."""
    cell = start_cell(FAST, real_time_factor=4.0)
    # a controller cycling at 1600 Hz answers late
    cell.set(AUTOTUNE_NODE, 'service_timeout_s', 10.0)
    # and a process of 1600 Hz nodes on a loaded machine may leave the sampler a moment (a busy run
    # saw 1 s)
    # without a state: the lost-sensor check is not what this test is about
    cell.set(AUTOTUNE_NODE, 'stale_input_s', 5.0)
    before = cell.controller()
    cell.set(SIM_NODE, fault, True)
    set_at = len(
        cell.states
    )  # let the states published before the fault pass, so the autotune sees it from the start
    assert wait(lambda: len(cell.states) >= set_at + 200, 5.0)
    call, _ = cell.autotune()
    result = cell.result_in_sim_time(call, CONFIG.quiet_s + CONFIG.motion_start_timeout_s, 10.0)
    assert not result.success, result.message
    assert 'no_motion: step 3' in result.message, result.message
    # The figure is the time waited when the check ran: the timeout or, on a loaded machine, a
    # little more.
    waited = re.search(r'did not move on charge in (\d+\.\d+) s', result.message)
    assert (
        waited
        and CONFIG.motion_start_timeout_s
        <= float(waited[1])
        < CONFIG.motion_start_timeout_s + 10.0
    ), result.message
    assert hint in result.message and result.t_up_s == 0.0
    assert cell.controller() == before


def test_a_killed_simulator_fails_the_autotune_in_stale_input_s_and_the_cell_recovers_on_return(
    start_cell, wait
):
    cell = start_cell(FAST)
    before = cell.controller()
    call, started = cell.autotune()
    cell.wait_drive(started, ActuatorState.DISCHARGE)  # step 1 or 2: the discharge
    cell.cell.processes[SIMULATOR].kill()
    killed = time.monotonic()
    result = cell.result(call, 15.0)
    took_s = time.monotonic() - killed
    assert not result.success
    assert 'no actuator/state with a finite travel for 1 s during step 2' in result.message, (
        result.message
    )
    assert took_s < 1.0 + 2 * 2.0 + 1.0, (
        took_s
    )  # stale_input_s, then release and restore (service_timeout_s each)
    assert cell.controller() == before

    # The controller holds: stale input, no drive in AUTO but 0, an ERROR on /diagnostics.
    assert wait(lambda: cell.statuses[-1].stale_input, 3.0)
    assert wait(lambda: cell.diagnostics and 'stale input' in cell.diagnostics[-1].message, 3.0)
    assert cell.diagnostics[-1].level == DiagnosticStatus.ERROR

    simulator = subprocess.Popen(
        cell_nodes({'actuator': FAST})[0].command(cell.namespace, use_sim_time=False),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.STDOUT,
    )
    cell.cell.processes[SIMULATOR] = simulator
    assert wait(lambda: not cell.statuses[-1].stale_input, 20.0)
    assert wait(lambda: cell.diagnostics[-1].level != DiagnosticStatus.ERROR, 5.0)
    # And the autotune is free again, once it too has found the new simulator (discovery takes a
    # moment).
    deadline = time.monotonic() + 15.0
    while True:
        call, _ = cell.autotune(apply=False)
        result = cell.result(call, 30.0)
        if (
            result.success
            or 'no actuator/state received' not in result.message
            or time.monotonic() > deadline
        ):
            break
        time.sleep(0.5)
    assert result.success, result.message


def test_a_restarted_controller_comes_back_with_its_params_file_or_the_autotuned_settings_saved(
    start_cell, wait, tmp_path
):
    cell = start_cell(FAST)
    defaults = cell.controller()
    saved = tmp_path / 'tuned.yaml'
    cell.set(AUTOTUNE_NODE, 'save_to', str(saved))
    call, _ = cell.autotune()
    result = cell.result(call, 30.0)
    assert result.success, result.message

    written = yaml.safe_load(saved.read_text())
    assert list(written) == [f'{cell.namespace}/{CONTROLLER_NODE}']
    values = written[f'{cell.namespace}/{CONTROLLER_NODE}']['ros__parameters']
    assert values == pytest.approx({name: getattr(result, name) for name in TUNED}, rel=1e-12)

    cell.restart_controller()
    assert cell.controller() == defaults  # its params file: the autotune was not saved into it

    cell.restart_controller(str(saved))
    restarted = cell.controller()
    assert restarted.pop('mode') == 'auto' and restarted == pytest.approx(values, rel=1e-12)
    assert wait(lambda: cell.statuses[-1].kp == pytest.approx(values['kp'], rel=1e-12))


def test_one_cells_autotune_never_touches_another_cells_controller_or_actuator(
    start_cell, namespace
):
    tuned, other = (
        start_cell(FAST, namespace=f'{namespace}_a'),
        start_cell(FAST, namespace=f'{namespace}_b'),
    )
    before = {cell.namespace: cell.controller() for cell in (tuned, other)}
    other.states.clear()
    other.statuses.clear()
    call, _ = tuned.autotune()
    result = tuned.result(call, 30.0)
    assert result.success, result.message
    assert tuned.controller() != before[tuned.namespace] and tuned.controller()[
        'kp'
    ] == pytest.approx(result.kp)
    assert other.controller() == before[other.namespace]
    # Throughout: the other controller in AUTO with its own settings, its actuator under its
    # control.
    assert (
        len(other.statuses) > 25 and len(other.states) > 400
    )  # over a second of each (status at 25 Hz)
    settings = tuple(before[other.namespace][name] for name in ('kp', 'ti_s', 'td_s', 'tr_s'))
    assert {(s.mode, s.kp, s.ti_s, s.td_s, s.tr_s) for s in other.statuses} == {
        (PositionerStatus.AUTO, *settings)
    }
    assert {s.drive_source for s in other.states} == {ActuatorState.CONTROLLER}


# --- the fail action and leased forcing (issue 25)
# ---------------------------------------------------
FAIL_SAFE_ACTUATOR = 'R250 Polna'
CONTROLLER_PROCESS = 'positioner_controller/positioner_controller'
AUTOTUNE_PROCESS = 'positioner_autotune/positioner_autotune'


def fail_position_mm(actuator: str) -> tuple[float, float]:
    """Where the vented actuator rests (the model's fail position x1, noise-free) and its travel
    between stops."""
    params = load_preset(actuator)
    return ActuatorSim(
        params, noise=False
    ).stem_travel_mm, params.stop_charged_mm - params.stop_discharged_mm


def test_a_killed_controller_leaves_the_valve_vented_at_its_fail_position_with_an_error(
    start_cell, wait, probe
):
    """SIGKILL of the controller, a process of its own, with the stem held at 60 %: the simulator's
    I/P is de-energised (FAIL_SAFE), the stem reaches x1 within 3 % of its range within 8 s, and
    /diagnostics says so with an ERROR, the trip counted."""
    cell = start_cell(FAIL_SAFE_ACTUATOR)
    cell.set('positioner_controller', 'kp', 20.0)
    cell.set('positioner_controller', 'tr_s', 0.1)
    command = probe.create_publisher(Float64, f'{cell.namespace}/positioner/command', 10)
    x1_mm, range_mm = fail_position_mm(FAIL_SAFE_ACTUATOR)
    held_mm = 0.6 * 20.0  # the controller's default travel range is 0..20 mm (direct)
    assert wait(
        lambda: (
            command.publish(Float64(data=60.0)) or abs(cell.states[-1].travel_mm - held_mm) < 0.5
        ),
        30.0,
    )
    assert abs(held_mm - x1_mm) > 0.3 * range_mm  # far from the fail position
    # the stem can be there before the simulator's first status (1 Hz) has reached the probe
    assert wait(lambda: cell.sim_diagnostics, 10.0), 'no /diagnostics from the simulator'
    assert cell.sim_values().get('fail_safe_trips') == '0'
    after = len(cell.states)
    cell.cell.processes[CONTROLLER_PROCESS].kill()
    killed_s = (
        time.time()
    )  # the state stamps are system time: a probe behind on a loaded machine does not count

    def at_x1() -> ActuatorState | None:
        return next(
            (s for s in cell.states[after:] if abs(s.travel_mm - x1_mm) < 0.03 * range_mm), None
        )

    assert wait(at_x1, 20.0), cell.states[-1]
    assert stamp_s(at_x1().header.stamp) - killed_s < 8.0
    assert at_x1().drive_source == ActuatorState.FAIL_SAFE and at_x1().drive == -1.0
    assert wait(
        lambda: (
            cell.sim_diagnostics[-1].level == DiagnosticStatus.ERROR
            and 'fail-safe: no actuator/drive for' in cell.sim_diagnostics[-1].message
        ),
        3.0,
    ), cell.sim_diagnostics[-1]
    assert (
        cell.sim_values()['fail_safe_trips'] == '1'
        and float(cell.sim_values()['drive_lost_s']) > 0.2
    )


def test_a_stalled_simulator_or_a_stalled_cell_does_not_trip_the_fail_action(start_cell, wait):
    """SIGSTOP of the simulator (then of simulator and controller together) for 0.5 s: it catches
    the lag up on resuming, and the drive the stopped simulator could not have been sent never
    counts as lost."""
    cell = start_cell(FAST)
    simulator, controller = cell.cell.processes[SIMULATOR], cell.cell.processes[CONTROLLER_PROCESS]
    for stopped in ([simulator], [simulator, controller]):
        before = len(cell.states)
        for process in stopped:
            process.send_signal(signal.SIGSTOP)
        time.sleep(0.5)  # the stall injected
        for process in stopped:
            process.send_signal(signal.SIGCONT)
        assert wait(
            lambda: len(cell.states) > before + 400, 10.0
        )  # the catch-up and a second of states more
        now = len(cell.sim_diagnostics)
        assert wait(
            lambda: len(cell.sim_diagnostics) > now + 1, 5.0
        )  # a diagnostics period after it
    assert all(s.drive_source == ActuatorState.CONTROLLER for s in cell.states), 'tripped'
    values = cell.sim_values()
    assert values['fail_safe_trips'] == '0', values
    assert float(values['drive_age_max_s']) < float(values['drive_timeout_s']), values


def test_an_autotune_killed_while_it_charges_leaves_the_actuator_to_the_controller_within_3_s(
    start_cell, wait
):
    """Its lease not renewed, the CHARGE lapses; timed on the state stamps (system time), so that a
    probe behind on a loaded machine does not count."""
    cell = start_cell(SLOW)
    call, started = cell.autotune()
    cell.wait_drive(started, ActuatorState.CHARGE)  # step 3
    after = len(cell.states)
    cell.cell.processes[AUTOTUNE_PROCESS].kill()
    killed_s = time.time()
    assert wait(
        lambda: any(s.drive_source != ActuatorState.CHARGE for s in cell.states[after:]), 10.0
    )
    lapsed = next(s for s in cell.states[after:] if s.drive_source != ActuatorState.CHARGE)
    assert (
        lapsed.drive_source == ActuatorState.CONTROLLER
        and stamp_s(lapsed.header.stamp) - killed_s < 3.0
    )
    assert wait(
        lambda: 'forcing owner lost: the lease of CHARGE' in cell.sim_diagnostics[-1].message, 3.0
    )
    assert (
        cell.sim_diagnostics[-1].level >= DiagnosticStatus.WARN
        and cell.sim_values()['lease_lapses'] == '1'
    )


def test_forcing_is_refused_naming_the_mode_while_the_controller_is_out_of_service(
    start_cell, wait
):
    cell = start_cell(FAST)
    cell.set('positioner_controller', 'mode', 'out_of_service')
    assert wait(lambda: cell.statuses[-1].mode == PositionerStatus.OUT_OF_SERVICE, 5.0)
    after = len(cell.states)
    for name in ('charge', 'discharge', 'hold'):
        response = cell.services.call(Trigger, drive_service(name), Trigger.Request())
        assert not response.success and 'out_of_service' in response.message, response.message
    assert {s.drive_source for s in cell.states[after:]} <= {
        ActuatorState.CONTROLLER,
        ActuatorState.FAIL_SAFE,
    }
    cell.set('positioner_controller', 'mode', 'auto')
    assert wait(lambda: cell.statuses[-1].mode == PositionerStatus.AUTO, 5.0)
    assert cell.services.call(Trigger, drive_service('hold'), Trigger.Request()).success
    assert cell.services.call(Trigger, drive_service('release'), Trigger.Request()).success
