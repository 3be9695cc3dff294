"""The drive services: one table that the simulator serves, the autotune calls and the virtual loop
follows."""

from __future__ import annotations

from positioner_autotune.identification import DriveRequest
from positioner_msgs.msg import ActuatorState
from positioner_runtime.drive_services import DRIVE_SERVICES
from positioner_sim.model import DriveSource


def test_every_request_of_the_identifier_is_a_service_the_simulator_serves():
    assert {request.value for request in DriveRequest} == set(DRIVE_SERVICES)


def test_the_simulators_drive_sources_are_numbered_as_the_state_message_reports_them():
    assert {source.name: source.value for source in DriveSource} == {
        name: getattr(ActuatorState, name)
        for name in ('CONTROLLER', 'CHARGE', 'DISCHARGE', 'HOLD', 'FAIL_SAFE')
    }
    # Every source but FAIL_SAFE has its service; FAIL_SAFE only the simulator's fail action sets.
    served = {DriveSource(source) for source in DRIVE_SERVICES.values()}
    assert served == set(DriveSource) - {DriveSource.FAIL_SAFE}
