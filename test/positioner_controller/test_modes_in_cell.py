"""actuator_sim + positioner_controller as processes: a mode that drives nothing holds the stem."""

from __future__ import annotations

import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from std_msgs.msg import Float64

from positioner_lab.virtual import identify_actuator
from positioner_msgs.msg import PositionerStatus
from positioner_runtime.names import CONTROLLER_NODE
from positioner_runtime.timestamps import stamp_s
from positioner_sim.presets import load_preset

pytestmark = pytest.mark.ros

ACTUATOR = 'R250 Polna'
DEEP_QOS = QoSProfile(depth=2000)
MODES = {'manual': PositionerStatus.MANUAL, 'out_of_service': PositionerStatus.OUT_OF_SERVICE}


@pytest.mark.parametrize('mode', list(MODES))
def test_a_mode_switched_mid_step_holds_the_stem_where_it_is(
    launch, fast_probe, namespace, wait, services, mode
):
    """Issue 25: on main, manual 0.3 s into a 10 -> 90 % step on R250 (kp 20, tr_s 0.1) left the
    step's flow demand in force, and the stem ran on by 34 % of its range in the next 3 s."""
    travel = identify_actuator(load_preset(ACTUATOR), noise=False)
    launch('positioner_sim', 'actuator_sim', '-p', f'actuator:={ACTUATOR}', namespace=namespace)
    settings = {
        'kp': 20.0,
        'tr_s': 0.1,
        'x1_mm': travel.x1_mm,
        'x2_mm': travel.x2_mm,
        'status_rate_hz': 0.0,
    }
    launch(
        'positioner_controller',
        'positioner_controller',
        *[arg for name, value in settings.items() for arg in ('-p', f'{name}:={float(value)!r}')],
        namespace=namespace,
    )
    statuses: list[PositionerStatus] = []
    fast_probe.create_subscription(
        PositionerStatus, f'{namespace}/positioner/status', statuses.append, DEEP_QOS
    )
    command = fast_probe.create_publisher(Float64, f'{namespace}/positioner/command', 10)
    assert wait(lambda: len(statuses) > 100 and not statuses[-1].stale_input, 20.0), 'no loop'

    def span_s(since: int) -> float:
        if len(statuses) <= since:
            return 0.0
        return stamp_s(statuses[-1].header.stamp) - stamp_s(statuses[since].header.stamp)

    command.publish(Float64(data=10.0))
    assert wait(lambda: abs(statuses[-1].travel_pct - 10.0) < 1.0, 20.0), 'did not reach 10 %'
    command.publish(Float64(data=90.0))
    assert wait(lambda: statuses[-1].command_pct == 90.0, 10.0), 'the command did not arrive'
    stepped = 1 + next(
        i for i in range(len(statuses) - 1, -1, -1) if statuses[i].command_pct != 90.0
    )
    assert wait(lambda: span_s(stepped) >= 0.3, 10.0)
    calls = services(fast_probe, namespace)
    (result,) = calls.set_parameters(CONTROLLER_NODE, Parameter('mode', value=mode))
    assert result.successful, result.reason
    assert wait(lambda: statuses[-1].mode == MODES[mode], 5.0)
    switched = next(i for i, s in enumerate(statuses) if i >= stepped and s.mode == MODES[mode])
    assert wait(lambda: span_s(switched) >= 3.0, 20.0), 'the loop stopped after the switch'
    held = np.array([s.travel_pct for s in statuses[switched:] if not s.stale_input])
    moving_pct = statuses[switched].travel_pct - statuses[stepped].travel_pct
    assert moving_pct > 5.0, 'the stem was not moving at the switch: nothing to hold'
    assert np.ptp(held) < 2.0, f'the stem moved {np.ptp(held):.1f} % of its range after the switch'
    assert {s.drive for s in statuses[switched:]} == {0.0}
