"""Messages no live node would publish, as a peer on the domain can make the recorder keep them:
``positioner analyze`` skips and counts each (saying so in its report), and never gives a
traceback, whatever the values."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rosbags.highlevel import AnyReader

from positioner_autotune.rules import TunedSettings
from positioner_bags import BagWriter
from positioner_bringup.cli import main
from positioner_lab.recording import Recording, load_recording, write_recording
from positioner_lab.session import simulate_session
from positioner_runtime.names import STATE_TOPIC, STATUS_TOPIC
from positioner_sim.presets import load_preset


@pytest.fixture(scope='module')
def recording() -> Recording:
    """An autotune, then two steps in AUTO."""
    return simulate_session(
        load_preset('3271 Samson'),
        [(50.0, 1.5), (60.0, 1.5)],
        settings=TunedSettings(kp=9.6, ti_s=61.0, td_s=0.07, tr_s=0.0),
    ).recording


def with_values(series, index: int, **values):
    """``series`` with sample ``index`` holding ``values``."""
    columns = {}
    for name, value in values.items():
        column = getattr(series, name).copy()
        column[index] = value
        columns[name] = column
    return dataclasses.replace(series, **columns)


def add_undecodable(bag: Path, target: Path, topics: dict[str, int]) -> None:
    """A copy of ``bag`` with, on each topic of ``topics``, that many messages cut to 6 bytes of
    CDR."""
    with AnyReader([bag]) as reader, BagWriter(target) as writer:
        for connection in reader.connections:
            writer.add_topic(connection.topic, connection.msgtype)
        for connection, timestamp_ns, raw in reader.messages():
            writer.write(connection.topic, raw, timestamp_ns)
            if topics.get(connection.topic, 0):
                topics[connection.topic] -= 1
                writer.write(connection.topic, raw[:6], timestamp_ns)


def test_malformed_messages_are_skipped_counted_and_reported(recording, tmp_path, capsys):
    status, states = recording.status, recording.states
    late = len(status) - 100  # in the last step, after the autotune
    status = with_values(status, late, action=2)  # neither direct nor reverse
    status = with_values(status, late + 10, x2_mm=float(status.x1_mm[late + 10]))  # no span
    status = with_values(status, late + 20, mode=7)
    states = with_values(states, len(states) - 30, drive_source=9)
    written = write_recording(
        dataclasses.replace(recording, status=status, states=states), tmp_path / 'written'
    )
    bag = tmp_path / 'bag'
    add_undecodable(written, bag, {f'/{STATUS_TOPIC}': 1, f'/{STATE_TOPIC}': 2})

    read = load_recording(bag)
    assert read.skipped == {STATUS_TOPIC: 4, STATE_TOPIC: 3}
    assert (len(read.status), len(read.states)) == (len(status) - 3, len(states) - 1)
    assert main(['analyze', str(bag)]) == 0
    out, err = capsys.readouterr()
    assert err == ''
    assert (
        'skipped  7 malformed messages (not decodable or holding values no live node '
        'publishes): actuator/state 3, positioner/status 4'
    ) in out.splitlines()
    assert main(['analyze', str(bag), '--json']) == 0
    document = json.loads(capsys.readouterr().out)
    assert document['skipped_messages'] == {STATUS_TOPIC: 4, STATE_TOPIC: 3}
    # What the malformed messages were not part of is analysed as before.
    assert document['experiments'][0]['ok']
    assert [(s['from_pct'], s['to_pct']) for s in document['steps']] == [(50.0, 60.0)]


FLOATS = st.floats(allow_nan=True, allow_infinity=True)
# Times within what a header stamp holds (int32 seconds) and a bag's log time (write_recording
# logs a message at its stamp), which is never before 1970.
TIMES = st.floats(0.0, 2.0e9)
STATE_FIELDS = {
    't_s': TIMES,
    'travel_mm': FLOATS,
    'chamber_pressure_kpa': FLOATS,
    'supply_pressure_kpa': FLOATS,
    'drive': FLOATS,
    'drive_source': st.integers(0, 255),
}
STATUS_FIELDS = {
    't_s': TIMES,
    'mode': st.integers(0, 255),
    'command_pct': FLOATS,
    'setpoint_pct': FLOATS,
    'travel_pct': FLOATS,
    'kp': FLOATS,
    'ti_s': FLOATS,
    'x1_mm': FLOATS,
    'x2_mm': FLOATS,
    'action': st.integers(0, 255),
}


def changes(fields: dict) -> st.SearchStrategy:
    """(where in the series, values of some of its fields) for one message."""
    return st.tuples(
        st.floats(0.0, 1.0, exclude_max=True), st.fixed_dictionaries({}, optional=fields)
    )


@settings(
    max_examples=25,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(
    state_changes=st.lists(changes(STATE_FIELDS), max_size=3),
    status_changes=st.lists(changes(STATUS_FIELDS), max_size=3),
)
def test_no_values_in_a_message_give_a_traceback(
    recording, tmp_path_factory, capsys, state_changes, status_changes
):
    states, status = recording.states, recording.status
    for where, values in state_changes:
        states = with_values(states, int(where * len(states)), **values)
    for where, values in status_changes:
        status = with_values(status, int(where * len(status)), **values)
    bag = write_recording(
        dataclasses.replace(recording, states=states, status=status),
        tmp_path_factory.mktemp('hostile') / 'bag',
    )
    for output in ([], ['--json']):
        assert main(['analyze', str(bag), *output]) in (0, 2)
        out, err = capsys.readouterr()
        assert 'Traceback' not in err and len(err.splitlines()) <= 1
        if output and out:
            json.loads(out, parse_constant=lambda name: pytest.fail(f'{name} in the JSON'))


def test_values_the_live_nodes_take_are_not_skipped(recording, tmp_path):
    """Sensor readings out of range (a NaN travel: a failed sensor) are data, not malformed."""
    states = with_values(recording.states, 10, travel_mm=math.nan, supply_pressure_kpa=-1.0)
    bag = write_recording(dataclasses.replace(recording, states=states), tmp_path / 'bag')
    read = load_recording(bag)
    assert read.skipped == {} and np.isnan(read.states.travel_mm[10])
