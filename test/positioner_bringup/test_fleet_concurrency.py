"""How many cells `positioner autotune --all` strokes at once when not told: measured from the
host's idle CPU and the cells' late drive steps (fleet.measure_load, fleet.choose_concurrency)."""

from __future__ import annotations

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from positioner_bringup.fleet import (
    LATE_STEPS_LIMIT,
    RESERVE_CORES,
    STROKE_CORES,
    HostLoad,
    choose_concurrency,
    measure_load,
)
from positioner_runtime.names import SIM_NODE, SIM_STATUS


def load(idle_cores: float | None, late_steps: float | None = 0.0) -> HostLoad:
    return HostLoad(idle_cores=idle_cores, cores=2, late_steps=late_steps, sample_s=2.0)


@pytest.mark.parametrize(
    ('idle_cores', 'expected'),
    [
        (1.2, 8),  # room for 19: all 8
        (RESERVE_CORES + 3 * STROKE_CORES, 3),  # exactly three strokes beside the reserve
        (0.42, 3),
        (RESERVE_CORES, 1),  # no room beyond the reserve: still one at a time, never none
        (0.0, 1),  # a saturated host
    ],
)
def test_the_idle_cpu_holds_as_many_strokes_as_fit_beside_the_reserve(idle_cores, expected):
    concurrency, why = choose_concurrency(8, load(idle_cores))
    assert concurrency == expected
    assert why.startswith(f'{idle_cores:.2f} of 2 cores idle over 2 s; 0.0 % of simulator steps')
    assert f'at {STROKE_CORES:g} core each beside {RESERVE_CORES:g} core kept free' in why


def test_a_plant_already_late_strokes_one_cell_at_a_time_whatever_the_idle_cpu():
    concurrency, why = choose_concurrency(8, load(1.5, late_steps=2 * LATE_STEPS_LIMIT))
    assert concurrency == 1
    assert why == (
        'the plant is behind already: 4.0 % of its simulator steps ran on a late drive over 2 s '
        '(more than 2 %)'
    )


def test_nothing_measurable_strokes_all_at_once_and_says_so():
    assert choose_concurrency(5, load(None, late_steps=None)) == (
        5,
        'host load not measurable here: all at once',
    )


class FakeGraph:
    """A node and its spin on a fake clock: each spin delivers one /diagnostics array with the
    simulator statuses of ``statuses`` (namespace -> (steps, late_drive_steps))."""

    def __init__(self, statuses: dict[str, tuple[int, int]]) -> None:
        self.now_s, self.statuses, self.callback, self.destroyed = 0.0, statuses, None, False

    def create_subscription(self, msg_type, topic, callback, depth):
        assert (msg_type, topic) == (DiagnosticArray, '/diagnostics')
        self.callback = callback
        return 'subscription'

    def destroy_subscription(self, subscription) -> None:
        self.destroyed = subscription == 'subscription'

    def spin_once(self) -> None:
        self.now_s += 1.0
        self.callback(
            DiagnosticArray(
                status=[
                    DiagnosticStatus(
                        name=f'{ns}/{SIM_NODE}: {SIM_STATUS}',
                        values=[
                            KeyValue(key='steps', value=str(steps)),
                            KeyValue(key='late_drive_steps', value=str(late)),
                        ],
                    )
                    for ns, (steps, late) in self.statuses.items()
                ]
            )
        )


def test_the_late_steps_are_summed_over_the_fleets_own_simulators_only():
    graph = FakeGraph({'/valve_01': (400, 4), '/valve_02': (400, 12), '/other': (400, 400)})
    measured = measure_load(
        graph, graph.spin_once, ['/valve_01', 'valve_02/'], sample_s=2.0, clock=lambda: graph.now_s
    )
    assert measured.late_steps == pytest.approx(32 / 1600)  # two spins, two simulators each
    assert measured.sample_s == pytest.approx(2.0)
    assert measured.idle_cores is None or 0.0 <= measured.idle_cores <= measured.cores
    assert graph.destroyed


def test_no_simulator_reporting_leaves_the_late_steps_unmeasured():
    graph = FakeGraph({})
    measured = measure_load(graph, graph.spin_once, ['/valve_01'], clock=lambda: graph.now_s)
    assert measured.late_steps is None
