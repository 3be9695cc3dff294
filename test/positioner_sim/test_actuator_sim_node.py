"""actuator_sim as users run it: the installed executable, its topics, services and parameters."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

from positioner_msgs.msg import ActuatorState
from positioner_runtime.names import (
    DRIVE_TOPIC,
    SIM_NODE,
    STATE_TOPIC,
    drive_service,
)
from positioner_runtime.timestamps import stamp_s
from positioner_sim.fail_safe import DEFAULT_FORCING_LEASE_S

pytestmark = pytest.mark.ros

# Best effort like the publisher, and deep enough that a probe behind on a busy machine drops
# nothing
# itself: what the tests count is what the simulator sent.
DEEP_SENSOR_QOS = QoSProfile(depth=400, reliability=ReliabilityPolicy.BEST_EFFORT)


def start_sim(launch, node, namespace: str, wait) -> list[tuple[float, ActuatorState]]:
    """A running actuator_sim (R1-400 Polna, reverse action); the states ``node`` receives, with
    their arrival."""
    launch('positioner_sim', 'actuator_sim', '-p', 'actuator:=R1-400 Polna', namespace=namespace)
    states: list[tuple[float, ActuatorState]] = []
    node.create_subscription(
        ActuatorState,
        f'{namespace}/{STATE_TOPIC}',
        lambda msg: states.append((time.monotonic(), msg)),
        DEEP_SENSOR_QOS,
    )
    assert wait(lambda: len(states) > 10, 20.0), 'actuator_sim published nothing'
    return states


@pytest.fixture
def sim(launch, probe, namespace, wait):
    return start_sim(launch, probe, namespace, wait)


@pytest.fixture
def calls(probe, namespace, services):
    """Service calls into the test's namespace (each service found within 10 s)."""
    return services(probe, namespace, available_s=10.0)


def renewing(calls, period_s: float = 0.3):
    """A wrapper of predicates polled by a wait that also renews the forcing's lease every
    ``period_s`` (without waiting for the answer), as the owner of a forced source does while it
    waits for the stem. The renewal service is found before this returns: a client found while
    the lease runs may take longer than the lease on a loaded machine, and the forcing ends."""
    client = calls.client(Trigger, 'actuator/renew')
    last = [-math.inf]

    def while_renewing(predicate):
        def renew_and_check():
            if time.monotonic() - last[0] >= period_s:
                client.call_async(Trigger.Request())
                last[0] = time.monotonic()
            return predicate()

        return renew_and_check

    return while_renewing


# alone: it times a live stream, which failed beside two busy workers and a busy loop
@pytest.mark.alone
def test_state_is_published_at_400_hz_measured_over_5_s(
    launch, fast_probe, namespace, wait, diagnostic_counts
):
    # (arrival, the simulator's steps_dropped so far)
    dropped = diagnostic_counts(fast_probe, f'{namespace}/{SIM_NODE}: actuator', 'steps_dropped')
    states = start_sim(launch, fast_probe, namespace, wait)
    assert wait(lambda: dropped, 10.0), 'no diagnostics from actuator_sim'
    dropped_before = dropped[-1][1]
    start = len(states)
    assert wait(
        lambda: states[-1][0] - states[start][0] >= 5.0 if len(states) > start else False, 20.0
    )
    received = states[start:]
    assert wait(lambda: dropped[-1][0] > received[-1][0], 10.0), 'no diagnostics after the window'
    stamps = np.array([stamp_s(s.header.stamp) for _, s in received])
    assert np.all(np.diff(stamps) > 0), 'stamps must increase'
    # Each state is stamped with the instant it stands for: 2.5 ms apart, in step with the wall
    # clock.
    assert np.median(np.diff(stamps)) == pytest.approx(0.0025, rel=0.01)
    assert stamps[-1] - stamps[0] == pytest.approx(received[-1][0] - received[0][0], rel=0.01)
    # And they arrive: best-effort on a loaded 2-core machine may drop a few, not more. A simulator
    # stalled
    # past its catch-up cap skips states (its stamps jump over them) and counts them: those were
    # never sent.
    skipped = dropped[-1][1] - dropped_before
    sent = round((stamps[-1] - stamps[0]) / 0.0025) + 1 - skipped
    gaps = np.diff(stamps) / 0.0025
    assert len(received) >= 0.97 * sent, (
        f'{len(received)} of {sent} sent ({skipped} skipped by the simulator); '
        f'gaps of periods: {sorted(np.round(gaps[gaps > 1.5]).astype(int))}'
    )


def test_charge_moves_the_stem_and_release_hands_it_back_to_the_drive_topic(
    sim, calls, probe, namespace, wait
):
    resting = sim[-1][1]
    assert resting.drive_source == ActuatorState.CONTROLLER and resting.chamber_pressure_kpa < 5.0
    while_renewing = renewing(calls)
    response = calls.call(Trigger, drive_service('charge'), Trigger.Request())
    assert response.success
    # Reverse action (air-to-open): charging raises the chamber pressure and opens the valve.
    assert wait(
        while_renewing(
            lambda: sim[-1][1].drive_source == ActuatorState.CHARGE and sim[-1][1].drive == 1.0
        )
    )
    assert wait(while_renewing(lambda: sim[-1][1].travel_mm > resting.travel_mm + 10.0), 20.0)
    charged = sim[-1][1]
    assert charged.chamber_pressure_kpa > 150.0

    drive = probe.create_publisher(Float64, f'{namespace}/{DRIVE_TOPIC}', 10)
    assert calls.call(Trigger, drive_service('release'), Trigger.Request()).success
    assert wait(lambda: sim[-1][1].drive_source == ActuatorState.CONTROLLER)
    for value in (math.nan, -1.0):  # NaN is ignored; -1 discharges
        drive.publish(Float64(data=value))
    assert wait(lambda: sim[-1][1].drive == -1.0)
    assert wait(lambda: sim[-1][1].travel_mm < charged.travel_mm - 5.0, 20.0)


def test_a_fault_out_of_range_is_rejected_and_a_read_only_actuator_cannot_change(sim, calls, wait):
    def set_parameter(name: str, value: ParameterValue):
        request = SetParameters.Request(parameters=[ParameterMsg(name=name, value=value)])
        return calls.call(SetParameters, 'actuator_sim/set_parameters', request).results[0]

    too_high = set_parameter(
        'fault_supply_factor',
        ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=2.0),
    )
    assert not too_high.successful
    renamed = set_parameter(
        'actuator', ParameterValue(type=ParameterType.PARAMETER_STRING, string_value='R250 Polna')
    )
    assert not renamed.successful and 'read-only' in renamed.reason
    lost = set_parameter(
        'fault_supply_factor',
        ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=0.0),
    )
    assert lost.successful
    assert wait(lambda: sim[-1][1].supply_pressure_kpa < 10.0)


def test_a_forced_source_is_leased_renewing_keeps_it_and_renewing_nothing_is_refused(
    sim, calls, wait
):
    """Renewed every 0.3 s a charge outlives two leases; not renewed it lapses back to CONTROLLER
    within forcing_lease_s, and /diagnostics says the owner was lost. A renewal with nothing forced
    is refused."""
    refused = calls.call(Trigger, 'actuator/renew', Trigger.Request())
    assert not refused.success and 'nothing is forced' in refused.message, refused.message
    assert calls.call(Trigger, 'actuator/charge', Trigger.Request()).success
    assert wait(lambda: sim[-1][1].drive_source == ActuatorState.CHARGE)
    renewed_from = len(sim)
    started = next_s = time.monotonic()
    while next_s - started < 2.5 * DEFAULT_FORCING_LEASE_S:
        response = calls.call(Trigger, 'actuator/renew', Trigger.Request())
        assert response.success and 'CHARGE' in response.message, response.message
        next_s += 0.3
        wait(lambda: time.monotonic() >= next_s, 1.0)  # the owner's renewal period
    assert {s.drive_source for _, s in sim[renewed_from:]} == {ActuatorState.CHARGE}
    stopped = len(sim)
    assert wait(
        lambda: sim[-1][1].drive_source != ActuatorState.CHARGE, 3.0 + DEFAULT_FORCING_LEASE_S
    )
    lapsed = next(s for _, s in sim[stopped:] if s.drive_source != ActuatorState.CHARGE)
    assert lapsed.drive_source == ActuatorState.CONTROLLER
    refused = calls.call(Trigger, 'actuator/renew', Trigger.Request())
    assert not refused.success and 'nothing is forced' in refused.message, refused.message
