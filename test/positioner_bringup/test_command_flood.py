"""A flood of set points against a running cell: any peer may publish ``positioner/command``, so
the controller takes the newest command once a control cycle, and the loop keeps its 400 Hz
whatever the commands' rate.

The flood comes from a process of its own (the test's nodes would share its interpreter otherwise),
one Python publisher as fast as it goes up to 20 kHz; the rate it reached is printed (``-s``). It
runs under SCHED_IDLE, on CPU time no other process wants: a peer floods from a machine of its own,
and on two cores a publisher flat out at normal priority takes the cell's core as well (seen: 5.3 %
missed, none without the flood), which measures the sharing of a CPU, not what the controller does
with 20 kHz of commands. Their reception in the cell's process (the middleware's threads) is not
favoured: that is the flood's cost to the cell. A machine without the idle core for it cannot show
the flood, and the test is skipped with the rate it reached.
The loop is first watched as long without a flood: a machine so loaded that the loop misses 1 % of
its cycles even then cannot show what a flood costs, and the test is skipped with its figures.
``benchmarks/bench_command_flood.py`` measures the same with the controller's CPU.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from std_msgs.msg import Float64

from positioner_bringup.cell import Cell, cell_nodes
from positioner_controller.controller_node import COMMAND_QOS
from positioner_msgs.msg import PositionerStatus
from positioner_runtime.diagnostics import values_of
from positioner_runtime.names import (
    COMMAND_TOPIC,
    CONTROLLER_NODE,
    DIAGNOSTICS_TOPIC,
    STATUS_TOPIC,
)

# alone: the flood stands in for a peer on a machine of its own, so it needs the idle core that
# the other pytest-xdist worker would take
pytestmark = [pytest.mark.ros, pytest.mark.alone]

FAST = 'AT63SR5 Air Torque'
FLOOD_RATE_HZ = 20_000.0
FLOOD_S = 10.0
FLOOD_MIN_RATE_HZ = 0.9 * FLOOD_RATE_HZ  # below this the flood shows too little
LAST_COMMAND_PCT = 37.25  # the flood's last command: none of the others is this


def flood(namespace: str) -> None:
    """Publish a new command each message, up to FLOOD_RATE_HZ for FLOOD_S once the controller
    matched, then LAST_COMMAND_PCT; print 'matched', then the messages published and the seconds
    they took."""
    import rclpy

    os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))  # any user may lower its own
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('command_flood', namespace=namespace, context=context)
    publisher = node.create_publisher(Float64, COMMAND_TOPIC, COMMAND_QOS)
    deadline = time.monotonic() + 30.0
    while publisher.get_subscription_count() == 0 and time.monotonic() < deadline:
        time.sleep(0.05)
    print('matched', flush=True)
    msg, sent = Float64(), 0
    start = time.monotonic()
    while (now := time.monotonic()) < start + FLOOD_S:
        if sent < (now - start) * FLOOD_RATE_HZ:  # never ahead of the rate; behind, flat out
            msg.data = 40.0 + (sent % 2000) * 0.01
            publisher.publish(msg)
            sent += 1
    took_s = time.monotonic() - start
    publisher.publish(Float64(data=LAST_COMMAND_PCT))
    print(sent, took_s, flush=True)
    time.sleep(1.0)  # the last one delivered (reliable) before the writer goes
    node.destroy_node()
    rclpy.try_shutdown(context=context)


def missed_pct(loops: list[tuple[float, dict[str, str]]], start_s: float, end_s: float):
    """(cycles run, cycles missed, % missed, statuses) over the control loop statuses that arrived
    from 1 s after ``start_s`` (each covers the second before it) to ``end_s``."""
    during = [values for at_s, values in loops if start_s + 1.0 <= at_s <= end_s]
    cycles = sum(int(values['cycles']) for values in during)
    missed = sum(int(values['missed_cycles']) for values in during)
    return cycles, missed, 100.0 * missed / max(1, cycles + missed), len(during)


def test_20_khz_of_commands_for_10_s_keep_missed_cycles_under_1_pct_and_the_last_one_wins(
    fast_probe, namespace, wait
):
    loops: list[tuple[float, dict[str, str]]] = []  # (arrival, values) of the control loop's
    statuses: list[PositionerStatus] = []
    loop_name = f'{namespace}/{CONTROLLER_NODE}: control loop'

    def on_diagnostics(msg: DiagnosticArray) -> None:
        loops.extend((time.monotonic(), values_of(s)) for s in msg.status if s.name == loop_name)

    fast_probe.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, on_diagnostics, 50)
    fast_probe.create_subscription(
        PositionerStatus, f'{namespace}/{STATUS_TOPIC}', statuses.append, 10
    )
    with Cell(cell_nodes({'actuator': FAST}), namespace=namespace):
        assert wait(lambda: statuses and not statuses[-1].stale_input, 30.0), 'no cell'
        quiet_start = time.monotonic()
        assert wait(lambda: loops and loops[-1][0] > quiet_start + FLOOD_S + 1.0, FLOOD_S + 10.0)
        quiet = missed_pct(loops, quiet_start, loops[-1][0])
        publisher = subprocess.Popen(
            [sys.executable, __file__, namespace], stdout=subprocess.PIPE, text=True
        )
        try:
            assert publisher.stdout.readline() == 'matched\n', 'the flood did not start'
            started = time.monotonic()
            sent_text, took_text = publisher.stdout.readline().split()
            sent, took_s = int(sent_text), float(took_text)
            ended = time.monotonic()
            assert wait(lambda: statuses and statuses[-1].command_pct == LAST_COMMAND_PCT, 10.0), (
                statuses[-1].command_pct
            )
            assert wait(lambda: loops[-1][0] > ended + 1.0, 5.0)  # the window after the flood
        finally:
            try:
                publisher.wait(timeout=10.0)
            finally:
                if publisher.poll() is None:
                    publisher.kill()
                    publisher.wait()
    cycles, missed, flooded_pct, seconds = missed_pct(loops, started, ended + 1.0)
    figures = (
        f'flood: {sent} commands in {took_s:.2f} s ({sent / took_s:.0f} Hz); the loop ran '
        f'{cycles} cycles and missed {missed} ({flooded_pct:.2f} %); without a flood before it '
        f'{quiet[0]} and {quiet[1]} ({quiet[2]:.2f} %)'
    )
    print(figures)
    if quiet[2] >= 1.0:
        pytest.skip(f'the machine misses cycles without a flood too: {figures}')
    if sent / took_s < FLOOD_MIN_RATE_HZ:
        pytest.skip(f'no idle core for the flood to reach {FLOOD_MIN_RATE_HZ:.0f} Hz: {figures}')
    assert cycles > 0.9 * 400.0 * seconds, figures  # the loop kept its rate, a status a second
    assert flooded_pct < 1.0, figures


if __name__ == '__main__':
    flood(sys.argv[1])
