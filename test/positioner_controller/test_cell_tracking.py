"""actuator_sim + positioner_controller, as processes, track a 10 % step of the command."""
from __future__ import annotations

import time

import numpy as np
import pytest
from std_msgs.msg import Float64

from positioner_lab.closed_loop import WIDE_BAND_PCT
from positioner_lab.metrics import step_metrics
from positioner_lab.virtual import identify_actuator
from positioner_msgs.msg import PositionerStatus
from positioner_runtime.timestamps import stamp_s
from positioner_sim.presets import load_preset

pytestmark = pytest.mark.ros

ACTUATOR = 'AT63SR5 Air Torque'
HAND_SET = {'kp': 24.0, 'ti_s': 20.0, 'td_s': 0.0056, 'tr_s': 2.0}  # settles in 0.21 s in virtual time


def test_a_10_pct_step_on_at63sr5_is_tracked_without_overshoot(launch, probe, namespace, wait):
    travel = identify_actuator(load_preset(ACTUATOR), noise=False)  # x1, x2 as the autotune would measure
    launch('positioner_sim', 'actuator_sim', '-p', f'actuator:={ACTUATOR}', namespace=namespace)
    settings = {**HAND_SET, 'x1_mm': travel.x1_mm, 'x2_mm': travel.x2_mm, 'status_rate_hz': 0.0}  # every cycle
    launch('positioner_controller', 'positioner_controller',
           *[arg for name, value in settings.items() for arg in ('-p', f'{name}:={float(value)!r}')], namespace=namespace)
    statuses: list[PositionerStatus] = []
    probe.create_subscription(PositionerStatus, f'{namespace}/positioner/status', statuses.append, 100)
    command = probe.create_publisher(Float64, f'{namespace}/positioner/command', 10)
    assert wait(lambda: len(statuses) > 100 and not statuses[-1].stale_input, 20.0), 'the loop did not start'

    command.publish(Float64(data=50.0))
    assert wait(lambda: abs(statuses[-1].travel_pct - 50.0) < 0.5, 10.0), 'did not reach 50 %'
    time.sleep(1.0)
    start = len(statuses)
    command.publish(Float64(data=60.0))
    time.sleep(4.0)
    # A status of the watchdog (a simulator stalled on a loaded machine) is stamped with the controller's
    # clock, not the sensor's: the step is measured on the samples, as positioner analyze does.
    window = [s for s in statuses[start:] if not s.stale_input]
    t = np.array([stamp_s(s.header.stamp) for s in window])
    travel_pct = np.array([s.travel_pct for s in window])
    t0 = next(ti for ti, s in zip(t, window) if s.command_pct == 60.0)
    m = step_metrics(t, travel_pct, t0_s=t0, from_pct=50.0, to_pct=60.0)
    assert m.overshoot_pct < 0.5 and m.aperiodic, m
    assert abs(m.ss_error_pct) < 0.2, m
    # Settled as the acceptance times it, into +-0.5 % (closed_loop.WIDE_BAND_PCT: whether the travel stays
    # in +-0.1 % is the sensor noise's and the integral dead band's call); the ramp alone takes 0.2 s.
    wide = step_metrics(t, travel_pct, t0_s=t0, from_pct=50.0, to_pct=60.0, band_pct=WIDE_BAND_PCT)
    assert wide.settle_s < 0.5, wide
