"""A result the identifier cannot vouch for is never applied: the live autotune node on a real
simulator and controller (their plant hosts), its step-7 charges made late on purpose (a loaded
host cannot be made on demand), fails as charge_late and leaves the controller as it was."""

from __future__ import annotations

import threading

import pytest
from rclpy.parameter import Parameter

from positioner_autotune.autotune_node import TUNED_PARAMETERS, VOUCH_PARAMETERS, AutotuneNode
from positioner_autotune.identification import DriveRequest, IdentificationConfig, Step
from positioner_bringup.cell import Cell, plant_nodes
from positioner_runtime.names import CONTROLLER_NODE, STATE_TOPIC

pytestmark = pytest.mark.ros

#: Each step-7 charge goes out this late: 40 ms on AT63SR5's T_up of 0.11 s would add about 10 %,
#: where late_charge_periods allow 5 ms.
LATE_S = 0.04


@pytest.fixture
def late_cell(namespace, context, spin):
    """The simulator and controller of an AT63SR5 cell in ``namespace`` (processes), and this
    process's autotune node for it, whose step-7 charge requests go out LATE_S late."""
    hosts = plant_nodes(
        {namespace: {'actuator': 'AT63SR5 Air Torque'}},
        kinds=('actuator_sim', 'positioner_controller'),
    )
    with Cell(hosts):
        node = spin(
            AutotuneNode(
                context=context,
                namespace=namespace,
                parameter_overrides=[
                    Parameter('readings_retries', value=0),
                    # a loaded machine's lost readings must not end the run first
                    Parameter('max_gap_periods', value=VOUCH_PARAMETERS['max_gap_periods'][0]),
                    Parameter('max_gap_fraction', value=VOUCH_PARAMETERS['max_gap_fraction'][0]),
                ],
            ),
            'multi',
        )
        sampler = node._sampler
        on_time = sampler.request_drive

        def request_drive(experiment, request: DriveRequest) -> None:
            if request is DriveRequest.CHARGE and experiment.identifier.step == Step.TIME_T_UP:
                threading.Timer(LATE_S, on_time, (experiment, request)).start()
            else:
                on_time(experiment, request)

        sampler.request_drive = request_drive
        yield node


def test_an_autotune_whose_every_charge_came_late_applies_nothing(
    late_cell, probe, namespace, services, wait
):
    calls = services(probe, namespace, available_s=30.0)
    names = TUNED_PARAMETERS + ('mode',)
    assert wait(lambda: len(calls.get_parameters(CONTROLLER_NODE, *names)) == len(names), 30.0)
    before = calls.get_parameters(CONTROLLER_NODE, *names)
    # this process's autotune node has discovered the simulator and the controller (a loaded
    # machine takes seconds)
    clients = [*late_cell._sampler.drive.values(), late_cell._get_params, late_cell._set_params]
    assert wait(lambda: late_cell.count_publishers(f'{namespace}/{STATE_TOPIC}') > 0, 30.0)
    assert wait(lambda: all(client.service_is_ready() for client in clients), 30.0)

    outcome = late_cell._autotune(apply=True, basis='')

    assert not outcome.success and outcome.result is None and outcome.settings is None
    assert 'charge_late: step 7' in outcome.message, outcome.message
    retries = IdentificationConfig().late_charge_retries
    assert f'timed {retries + 1} times, none vouched for' in outcome.message, outcome.message
    assert outcome.message.endswith('controller restored'), outcome.message
    assert calls.get_parameters(CONTROLLER_NODE, *names) == before


def test_the_vouching_thresholds_are_parameters_with_the_identifiers_defaults_and_ranges(
    context,
):
    node = AutotuneNode(context=context)
    try:
        defaults = IdentificationConfig()
        for name, (high, _text) in VOUCH_PARAMETERS.items():
            assert node.get_parameter(name).value == getattr(defaults, name), name
            (refused,) = node.set_parameters([Parameter(name, value=type(high)(2 * high + 1))])
            assert not refused.successful, name
        (taken,) = node.set_parameters([Parameter('late_charge_periods', value=4.0)])
        assert taken.successful
        assert node._identification_config().late_charge_periods == 4.0
    finally:
        node.destroy_node()
