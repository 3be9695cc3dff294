"""The intra-process handover of a host of whole cells' states: order, one wake-up a round,
bounds."""

from __future__ import annotations

from positioner_runtime.handover import MAX_PENDING, CellHandover


class Executor:
    """Stands for the controllers' executor: keeps the tasks it is given until run."""

    def __init__(self, ready: bool = True) -> None:
        self.ready = ready
        self.tasks: list = []

    def wake(self, task) -> bool:
        if not self.ready:
            return False
        self.tasks.append(task)
        return True

    def run(self) -> None:
        tasks, self.tasks = self.tasks, []
        for task in tasks:
            task()


def connected(executor: Executor, *namespaces: str):
    handover, taken = CellHandover(), {ns: [] for ns in namespaces}
    for ns in namespaces:
        handover.connect(ns, taken[ns].append, executor.wake)
    return handover, taken


def test_each_cell_gets_its_own_states_in_order_from_one_wake_up_per_round():
    executor = Executor()
    handover, taken = connected(executor, '/a', '/b')
    handover.put('/a', b'a1')
    handover.put('/b', b'b1')
    handover.put('/a', b'a2')  # a catch-up: two states of one simulator in a round
    handover.round_done()
    handover.round_done()  # not drained yet: no second wake-up
    assert len(executor.tasks) == 1
    executor.run()
    assert taken == {'/a': [b'a1', b'a2'], '/b': [b'b1']}
    handover.round_done()  # nothing waits
    assert executor.tasks == []
    handover.put('/b', b'b2')
    handover.round_done()
    executor.run()
    assert taken == {'/a': [b'a1', b'a2'], '/b': [b'b1', b'b2']}


def test_an_executor_not_yet_spinning_is_asked_again_next_round():
    executor = Executor(ready=False)
    handover, taken = connected(executor, '/a')
    handover.put('/a', b'a1')
    handover.round_done()
    assert executor.tasks == []
    executor.ready = True
    handover.put('/a', b'a2')
    handover.round_done()
    executor.run()
    assert taken['/a'] == [b'a1', b'a2']


def test_a_stalled_executor_gets_the_newest_states_as_a_keep_last_reader_would():
    executor = Executor()
    handover, taken = connected(executor, '/a')
    sent = [f'{k}'.encode() for k in range(MAX_PENDING + 3)]
    for data in sent:
        handover.put('/a', data)
    handover.round_done()
    executor.run()
    assert taken['/a'] == sent[-MAX_PENDING:]


def test_states_of_a_cell_without_a_controller_here_are_not_kept():
    executor = Executor()
    handover, taken = connected(executor, '/a')
    handover.put('/b', b'b1')
    handover.round_done()
    assert executor.tasks == []
    handover.disconnect('/a')
    handover.put('/a', b'a1')
    handover.round_done()
    executor.run()
    assert taken['/a'] == [] and executor.tasks == []


def test_a_tap_gets_every_state_after_the_controller_in_the_same_task_until_untapped():
    executor, handover = Executor(), CellHandover()
    order: list[tuple[str, bytes]] = []
    handover.connect('/a', lambda data: order.append(('controller', data)), executor.wake)

    class Sampler:
        def on_state(self, data: bytes) -> None:
            order.append(('tap', data))

    sampler = Sampler()
    handover.put('/a', b'a0')  # before the tap: the controller's only
    assert handover.tap('/a', sampler.on_state, depth=100)
    handover.put('/a', b'a1')
    handover.put('/a', b'a2')
    handover.round_done()
    assert len(executor.tasks) == 1
    executor.run()
    assert order == [
        ('controller', b'a0'),
        ('controller', b'a1'),
        ('controller', b'a2'),
        ('tap', b'a1'),
        ('tap', b'a2'),
    ]
    handover.untap('/a', sampler.on_state)  # a bound method made anew is the same consumer
    handover.put('/a', b'a3')
    handover.round_done()
    executor.run()
    assert order[-1] == ('controller', b'a3') and len(order) == 6


def test_a_tap_keeps_its_own_depth_when_the_executor_stalls():
    executor = Executor()
    handover, taken = connected(executor, '/a')
    tapped: list[bytes] = []
    assert handover.tap('/a', tapped.append, depth=3 * MAX_PENDING)
    sent = [f'{k}'.encode() for k in range(4 * MAX_PENDING)]
    for data in sent:
        handover.put('/a', data)
    handover.round_done()
    executor.run()
    assert taken['/a'] == sent[-MAX_PENDING:]
    assert tapped == sent[-3 * MAX_PENDING :]


def test_no_tap_where_no_controller_takes_the_cells_states_nor_after_it_left():
    executor = Executor()
    handover, _ = connected(executor, '/a')
    assert not handover.tap('/b', [].append, depth=10)
    tapped: list[bytes] = []
    assert handover.tap('/a', tapped.append, depth=10)
    handover.disconnect('/a')  # the cell's controller destroyed: its taps go with it
    handover.put('/a', b'a1')
    handover.round_done()
    executor.run()
    assert tapped == [] and executor.tasks == []


def test_a_simulator_takes_the_newest_drive_of_its_own_controller_once():
    handover = CellHandover()
    assert handover.take_drive('/a') is None  # no controller has driven yet
    handover.put_drive('/a', b'd1')
    handover.put_drive('/a', b'd2')  # two cycles before a step: the newest counts
    handover.put_drive('/b', b'b1')
    assert handover.take_drive('/a') == b'd2'
    assert handover.take_drive('/a') is None  # taken: no fresh drive until the next is put
    assert handover.take_drive('/b') == b'b1'
