"""The valve diagnostics in running cells: each simulator fault raises its detector's
`/diagnostics` status and its `positioner/status` alarm bit; a fault-free cell stays OK; neither a
forged stamp nor a simulator restarted on sim time silences them.

Each cell's controller starts with what the autotune would push to it (the fastest preset,
identified on the virtual simulator by the same identifier and rules, without the 3 s of strokes
and the service calls a live autotune takes): with its T_up and T_down the scaled thresholds are
short enough for a test (1 s deviation and saturation windows, a stuck stem found within 2 T_up or
2 T_down, a leak judged over 0.5 s of holding).
"""

from __future__ import annotations

import dataclasses
import functools
import subprocess
import time

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.parameter import Parameter
from std_msgs.msg import Float64

from positioner_autotune.autotune_node import IDENTIFIED_PARAMETERS
from positioner_autotune.rules import default_rules
from positioner_bringup.cell import Cell, cell_nodes
from positioner_controller.diagnostics import ALARM_BITS, Level
from positioner_lab.virtual import identify_actuator
from positioner_msgs.msg import ActuatorState, PositionerStatus
from positioner_runtime.diagnostics import values_of
from positioner_runtime.names import (
    COMMAND_TOPIC,
    CONTROLLER_NODE,
    DIAGNOSTICS_TOPIC,
    SIM_NODE,
    STATE_TOPIC,
    STATUS_TOPIC,
)
from positioner_runtime.streams import STREAM_QOS
from positioner_runtime.timestamps import STAMP_TOLERANCE_S, stamp_s
from positioner_sim.presets import load_preset

pytestmark = pytest.mark.ros

FAST = 'AT63SR5 Air Torque'
#: Sim time run before the simulator restarts: its new clock, from 0, stays that far behind the
#: old one, time for the controller to find it (0.6-0.9 s after the restart beside a busy core,
#: the new clock then at 0.1-0.6 s) and for the alarm to be shown.
OLD_CLOCK_S = 12.0


class DiagnosedCell:
    """A running cell, what its controller publishes, and calls to its nodes."""

    def __init__(self, namespace: str, services, fast_probe, wait) -> None:
        self.namespace, self.services, self.wait = namespace, services, wait
        self.statuses: list[PositionerStatus] = []
        self.diagnostics: list[DiagnosticStatus] = []
        fast_probe.create_subscription(
            PositionerStatus, f'{namespace}/{STATUS_TOPIC}', self.statuses.append, 10
        )
        fast_probe.create_subscription(
            DiagnosticArray,
            DIAGNOSTICS_TOPIC,
            lambda msg: self.diagnostics.extend(
                s for s in msg.status if s.hardware_id == f'{namespace}/{CONTROLLER_NODE}'
            ),
            10,
        )
        self.command_pub = fast_probe.create_publisher(Float64, f'{namespace}/{COMMAND_TOPIC}', 10)

    def set(self, node: str, name: str, value) -> None:
        (result,) = self.services.set_parameters(node, Parameter(name, value=value))
        assert result.successful, result.reason

    def command(self, pct: float, timeout_s: float = 10.0) -> None:
        """Until the controller shows ``pct`` as its command (the publisher may need discovery
        first)."""

        def taken() -> bool:
            self.command_pub.publish(Float64(data=pct))
            return bool(self.statuses) and self.statuses[-1].command_pct == pct

        assert self.wait(taken, timeout_s), f'the controller did not take the command {pct} %'

    def settled(self, band_pct: float = 1.0, timeout_s: float = 15.0) -> None:
        assert self.wait(lambda: abs(self.statuses[-1].error_pct) < band_pct, timeout_s), (
            self.statuses[-1]
        )

    def loop_total(self, key: str) -> int:
        """The newest control loop status's ``key`` (-1 before one came)."""
        name = f'{self.namespace}/{CONTROLLER_NODE}: control loop'
        loops = [values_of(s) for s in self.diagnostics if s.name == name]
        return int(loops[-1].get(key, -1)) if loops else -1

    def supply_alarm_within(self, timeout_s: float) -> float:
        """Lose the supply; how long until a status showed the supply alarm (asserted within
        ``timeout_s``)."""
        self.set(SIM_NODE, 'fault_supply_factor', 0.0)
        lost, since = time.monotonic(), len(self.statuses)
        bit = PositionerStatus.ALARM_SUPPLY_PRESSURE
        assert self.wait(lambda: any(s.alarms & bit for s in self.statuses[since:]), timeout_s), (
            f'no supply alarm within {timeout_s} s of the supply lost'
        )
        return time.monotonic() - lost

    def detector_levels(self, detector: str, since: int = 0) -> list[int]:
        name = f'{self.namespace}/{CONTROLLER_NODE}: {detector}'
        return [ord(s.level) for s in self.diagnostics[since:] if s.name == name]


@functools.cache
def autotuned() -> dict[str, float]:
    """The controller parameters an autotune of FAST pushes: the rules' settings and the
    identified range and time constants."""
    identified = identify_actuator(load_preset(FAST))
    settings = dataclasses.asdict(default_rules().settings(identified.t_up_s, identified.t_down_s))
    return {
        **settings,
        **{name: float(getattr(identified, name)) for name in IDENTIFIED_PARAMETERS},
    }


@pytest.fixture
def start_cell(probe, fast_probe, namespace, wait, services):
    cells = []

    def start() -> DiagnosedCell:
        tuned = autotuned()
        nodes = [
            dataclasses.replace(node, parameters={**node.parameters, **tuned})
            if node.executable == 'positioner_controller'
            else node
            for node in cell_nodes({'actuator': FAST})
        ]
        cell = Cell(nodes, namespace=namespace)
        cells.append(cell.__enter__())
        running = DiagnosedCell(namespace, services(probe, namespace), fast_probe, wait)
        assert wait(lambda: running.statuses and not running.statuses[-1].stale_input, 30.0), (
            'the cell did not come up'
        )
        assert running.services.get_parameters(CONTROLLER_NODE, 't_up_s', 't_down_s') == [
            pytest.approx(tuned['t_up_s'], rel=1e-12),
            pytest.approx(tuned['t_down_s'], rel=1e-12),
        ]  # the thresholds scale with these
        return running

    yield start
    for cell in cells:
        cell.stop()


# (simulator fault parameter, value, command after the fault, detectors that must name it, least
# level)
FAULTS = {
    'supply lost': ('fault_supply_factor', 0.0, None, ('supply_pressure',), Level.ERROR),
    'supply low': ('fault_supply_factor', 0.7, None, ('supply_pressure',), Level.WARN),
    'frozen sensor': ('fault_frozen_sensor', True, None, ('travel_sensor',), Level.ERROR),
    'noise burst': ('fault_noise_factor', 20.0, None, ('travel_sensor',), Level.WARN),
    'stuck stem': (
        'fault_stuck',
        True,
        80.0,
        ('travel_deviation', 'drive_saturation'),
        Level.WARN,
    ),
    'leak': ('fault_leak_dm3_s_bar', 0.01, None, ('leak',), Level.WARN),
    # a packing whose break-away doubled: the next hold hunts around its set point
    'stiction': ('fault_breakaway_factor', 2.0, 30.0, ('stiction',), Level.WARN),
}


@pytest.mark.parametrize('fault', list(FAULTS))
def test_each_fault_raises_its_detector_on_diagnostics_and_its_alarm_bit(start_cell, wait, fault):
    parameter, value, command_after, detectors, level = FAULTS[fault]
    cell = start_cell()
    cell.command(50.0)
    cell.settled()
    assert cell.statuses[-1].alarms == 0
    since, since_status = len(cell.diagnostics), len(cell.statuses)
    cell.set(SIM_NODE, parameter, value)
    if command_after is not None:
        cell.command(command_after)
    for detector in detectors:
        assert wait(
            lambda: any(lv >= level for lv in cell.detector_levels(detector, since)), 20.0
        ), (
            f'{detector} did not reach level {level} after {fault}: '
            f'{cell.detector_levels(detector, since)}'
        )
        bit = getattr(PositionerStatus, f'ALARM_{detector.upper()}')
        assert bit == ALARM_BITS[detector]
        assert wait(lambda: any(s.alarms & bit for s in cell.statuses[since_status:]), 5.0), (
            f'no alarm bit {bit} in positioner/status'
        )
    raised = [
        s
        for s in cell.diagnostics[since:]
        if ord(s.level) >= level and s.name.endswith(detectors[0])
    ]
    assert raised[0].message != 'ok' and raised[0].values, raised[
        0
    ]  # the cause named, with its values


def test_a_fault_free_cell_stepping_stays_ok(start_cell, wait):
    cell = start_cell()
    since, since_status = len(cell.diagnostics), len(cell.statuses)
    for pct in (30.0, 70.0, 40.0, 60.0):
        cell.command(pct)
        cell.settled()
        stop = (
            len(cell.statuses) + 50
        )  # hold 2 s (25 Hz status) past settling: the hold detectors judge
        assert wait(lambda: len(cell.statuses) >= stop, 10.0)
    assert wait(
        lambda: len(cell.diagnostics) > since + 2 * len(ALARM_BITS), 5.0
    )  # the periodic statuses too
    detectors = {f'{cell.namespace}/{CONTROLLER_NODE}: {d}' for d in ALARM_BITS}
    raised = [
        (s.name, s.message)
        for s in cell.diagnostics[since:]
        if s.name in detectors and s.level != DiagnosticStatus.OK
    ]
    assert not raised
    assert all(s.alarms == 0 for s in cell.statuses[since_status:])
    counters = [s for s in cell.diagnostics if s.name.endswith(': valve counters')][-1]
    values = {kv.key: float(kv.value) for kv in counters.values}
    assert values['reversals'] >= 2 and values['total_travel_pct'] >= 85.0, (
        values
    )  # 30 -> 70 -> 40 -> 60 at least


@pytest.fixture
def bare_cell(probe, fast_probe, namespace, wait, services):
    """``bare_cell(use_sim_time=False)``: a running cell, a process per node, not autotuned (the
    supply detector's time does not scale); its Cell and its DiagnosedCell."""
    cells = []

    def start(use_sim_time: bool = False) -> tuple[Cell, DiagnosedCell]:
        cell = Cell(
            cell_nodes({'actuator': FAST}, use_sim_time=use_sim_time),
            namespace=namespace,
            use_sim_time=use_sim_time,
        )
        cells.append(cell.__enter__())
        running = DiagnosedCell(namespace, services(probe, namespace), fast_probe, wait)
        assert wait(lambda: running.statuses and not running.statuses[-1].stale_input, 30.0), (
            'the cell did not come up'
        )
        return cell, running

    yield start
    for cell in cells:
        cell.stop()


def test_one_state_stamped_11_days_ahead_then_a_lost_supply_raises_the_alarm_within_3_s(
    bare_cell, fast_probe, wait
):
    _, cell = bare_cell()
    forger = fast_probe.create_publisher(
        ActuatorState, f'{cell.namespace}/{STATE_TOPIC}', STREAM_QOS
    )
    assert wait(lambda: forger.get_subscription_count() >= 1, 20.0)  # the controller's reader
    forged = ActuatorState(travel_mm=10.0, supply_pressure_kpa=400.0)
    forged.header.stamp = fast_probe.get_clock().now().to_msg()
    forged.header.stamp.sec += 11 * 86400
    # One state, sent until the controller surely matched its writer (its copies are repeats)
    for _ in range(10):
        forger.publish(forged)
        time.sleep(0.05)
    took_s = cell.supply_alarm_within(3.0)
    assert took_s < 3.0
    # it came, and was refused for its stamp
    assert wait(lambda: cell.loop_total('implausible_stamps_total') >= 1, 5.0)
    assert not any(stamp_s(s.header.stamp) > time.time() + 86400 for s in cell.statuses)


def test_a_simulator_restarted_on_sim_time_restarts_the_diagnostics_and_they_still_alarm(
    bare_cell, wait
):
    processes, cell = bare_cell(use_sim_time=True)
    simulator = 'positioner_sim/actuator_sim'
    # sim time runs a while, so that the restarted simulator's clock goes back further than the
    # test lasts after it (a core that ignored older samples would stay blind all that time)
    assert wait(lambda: stamp_s(cell.statuses[-1].header.stamp) > OLD_CLOCK_S, 60.0)
    processes.processes[simulator].kill()
    processes.processes[simulator].wait()  # (sim time stops with it: nothing goes stale)
    processes.processes[simulator] = subprocess.Popen(
        cell_nodes({'actuator': FAST}, use_sim_time=True)[0].command(
            cell.namespace, use_sim_time=False
        ),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.STDOUT,
    )
    # the new simulator's samples, on its new clock, run the loop: once the controller found the
    # new clock's publisher (discovery, seconds on a loaded host; until then a sample more than
    # stamp_tolerance_s behind its clock is refused), its statuses go back by more than that
    back_from_s = stamp_s(cell.statuses[-1].header.stamp) - STAMP_TOLERANCE_S
    assert wait(
        lambda: (
            not (last := cell.statuses[-1]).stale_input
            and stamp_s(last.header.stamp) < back_from_s
        ),
        30.0,
    ), cell.statuses[-1]
    cell.supply_alarm_within(3.0)
    assert wait(lambda: cell.loop_total('clock_resets_total') >= 1, 5.0)  # counted
