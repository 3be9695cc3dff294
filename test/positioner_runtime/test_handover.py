"""The intra-process handover of a host of whole cells' states: order, one wake-up a round,
bounds."""

from __future__ import annotations

from positioner_runtime.handover import MAX_PENDING, StateHandover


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
    handover, taken = StateHandover(), {ns: [] for ns in namespaces}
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
