"""actuator_sim + positioner_controller, as processes, track a 10 % step of the command."""

from __future__ import annotations

import time

import numpy as np
import pytest
from rclpy.qos import QoSProfile
from std_msgs.msg import Float64

from positioner_lab.closed_loop import WIDE_BAND_PCT
from positioner_lab.metrics import OVERSHOOT_LIMIT_PCT, step_metrics
from positioner_lab.virtual import identify_actuator
from positioner_msgs.msg import PositionerStatus
from positioner_runtime.names import COMMAND_TOPIC, SIM_NODE, STATUS_TOPIC
from positioner_runtime.timestamps import stamp_s
from positioner_sim.presets import load_preset

pytestmark = pytest.mark.ros

ACTUATOR = 'AT63SR5 Air Torque'
PERIOD_S = 1 / 400
#: Deep enough that a probe a moment behind on a busy machine loses no status of the step.
DEEP_QOS = QoSProfile(depth=2000)
#: Steps tried until one ran with every drive in time: a drive the loaded host delays past its
#: period leaves the stem under the old one for a period more (seen on CI: 0.75 % overshoot),
#: which is the host's doing, not the loop's. The last attempt is judged whatever its drives.
ATTEMPTS = 3
HAND_SET = {
    'kp': 24.0,
    'ti_s': 20.0,
    'td_s': 0.0056,
    'tr_s': 2.0,
}  # settles in 0.21 s in virtual time


def test_a_10_pct_step_on_at63sr5_is_tracked_without_overshoot(
    launch, fast_probe, namespace, wait, diagnostic_counts
):
    travel = identify_actuator(
        load_preset(ACTUATOR), noise=False
    )  # x1, x2 as the autotune would measure
    launch('positioner_sim', 'actuator_sim', '-p', f'actuator:={ACTUATOR}', namespace=namespace)
    settings = {
        **HAND_SET,
        'x1_mm': travel.x1_mm,
        'x2_mm': travel.x2_mm,
        'status_rate_hz': 0.0,
    }  # every cycle
    launch(
        'positioner_controller',
        'positioner_controller',
        *[arg for name, value in settings.items() for arg in ('-p', f'{name}:={float(value)!r}')],
        namespace=namespace,
    )
    # Every status of the 400 Hz loop (the events-executor probe keeps up; a probe that fell behind
    # would sample the step every few tens of ms and time its settling by the gaps).
    statuses: list[PositionerStatus] = []
    fast_probe.create_subscription(
        PositionerStatus, f'{namespace}/{STATUS_TOPIC}', statuses.append, DEEP_QOS
    )
    # (arrival, steps the simulator ran on an old drive in the second before)
    late = diagnostic_counts(fast_probe, f'{namespace}/{SIM_NODE}: actuator', 'late_drive_steps')
    command = fast_probe.create_publisher(Float64, f'{namespace}/{COMMAND_TOPIC}', 10)
    assert wait(lambda: len(statuses) > 100 and not statuses[-1].stale_input, 20.0), (
        'the loop did not start'
    )

    def stamps_span_s(since: int) -> float:
        """How much sensor time the statuses from index ``since`` on cover."""
        return (
            stamp_s(statuses[-1].header.stamp) - stamp_s(statuses[since].header.stamp)
            if len(statuses) > since
            else 0.0
        )

    for attempt in range(1, ATTEMPTS + 1):
        command.publish(Float64(data=50.0))
        assert wait(lambda: abs(statuses[-1].travel_pct - 50.0) < 0.5, 10.0), 'did not reach 50 %'
        rest = len(statuses)
        assert wait(lambda: stamps_span_s(rest) >= 1.0, 10.0), 'no second at rest at 50 %'
        start, stepped_at = len(statuses), time.monotonic()
        command.publish(Float64(data=60.0))
        assert wait(lambda: statuses[-1].command_pct == 60.0, 10.0), (
            'the command did not reach the controller'
        )
        assert wait(lambda: stamps_span_s(start) >= 4.0, 20.0), 'the loop stopped after the step'
        # The simulator's windows (one a second) from the step's on, over its first two seconds.
        assert wait(lambda: late and late[-1][0] > stepped_at + 2.0, 10.0), 'no diagnostics'
        late_steps = sum(n for at_s, n in late if at_s > stepped_at)
        if late_steps == 0:
            break
    # A status of the watchdog (a simulator stalled on a loaded machine) is stamped with the
    # controller's clock, not the sensor's: the step is measured on the samples, as positioner
    # analyze does.
    window = [s for s in statuses[start:] if not s.stale_input]
    t = np.array([stamp_s(s.header.stamp) for s in window])
    assert np.percentile(np.diff(t), 99) < 1.5 * PERIOD_S, (
        'statuses missing (a probe behind, a stalled simulator): the step would be timed by the '
        'gaps'
    )
    travel_pct = np.array([s.travel_pct for s in window])
    t0 = next(ti for ti, s in zip(t, window) if s.command_pct == 60.0)
    m = step_metrics(t, travel_pct, t0_s=t0, from_pct=50.0, to_pct=60.0)
    tried = f'attempt {attempt} of {ATTEMPTS}, {late_steps} steps on a late drive'
    print(tried, m)
    assert m.overshoot_pct < OVERSHOOT_LIMIT_PCT and m.aperiodic, (m, tried)
    assert abs(m.ss_error_pct) < 0.2, (m, tried)
    # Settled as the acceptance times it, into +-0.5 % (closed_loop.WIDE_BAND_PCT: whether the
    # travel stays in +-0.1 % is the sensor noise's and the integral dead band's call). The ramp
    # alone takes 0.2 s, the virtual cell 0.21 s, the live one 0.20-0.21 s with two cores busy:
    # 0.3 s leaves a loaded host a few late cycles.
    wide = step_metrics(t, travel_pct, t0_s=t0, from_pct=50.0, to_pct=60.0, band_pct=WIDE_BAND_PCT)
    assert wide.settle_s < 0.3, (wide, tried)
