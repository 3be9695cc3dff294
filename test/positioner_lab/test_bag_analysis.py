"""Bags of a virtual-time cell (autotune, closed-loop steps, a sweep) analysed as recorded bags
are."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from positioner_autotune.identification import FailureReason, identify_samples
from positioner_autotune.rules import TunedSettings
from positioner_lab.bag_analysis import (
    analyze,
    find_experiments,
    find_steps,
    normalised_responses,
    static_characteristic,
)
from positioner_lab.errors import BagAnalysisError
from positioner_lab.metrics import step_metrics
from positioner_lab.recording import (
    Recording,
    StateSeries,
    StatusSeries,
    ValueSeries,
    load_recording,
    write_recording,
)
from positioner_lab.session import simulate_session
from positioner_runtime.names import STATE_TOPIC
from positioner_sim.model import SENSOR_BITS, DriveSource, Faults
from positioner_sim.presets import load_preset

ACTUATOR = load_preset('AT63SR5 Air Torque')
# The settings of the paper's Fig. 20 without the ramp: aperiodic on this actuator, steps settle in
# 2 s.
SETTINGS = TunedSettings(kp=9.6, ti_s=61.0, td_s=0.07, tr_s=0.0)
STEPS = [(50.0, 2.0), (60.0, 2.0), (40.0, 2.0), (45.0, 2.0)]
# A slow sweep in 1 % stairs of 0.2 s: 46 -> 70 -> 30 -> 50 %. No stair is a step.
SWEEP = (
    [(float(c), 0.2) for c in range(46, 71)]
    + [(float(c), 0.2) for c in range(69, 29, -1)]
    + [(float(c), 0.2) for c in range(31, 51)]
)


@pytest.fixture(scope='module')
def session():
    return simulate_session(ACTUATOR, STEPS + SWEEP, settings=SETTINGS)


@pytest.fixture(scope='module', params=['mcap', 'sqlite3'])
def bag(request, session, tmp_path_factory) -> Path:
    return write_recording(
        session.recording, tmp_path_factory.mktemp('bags') / request.param, storage=request.param
    )


@pytest.fixture(scope='module')
def recording(bag) -> Recording:
    return load_recording(bag)


def cut(rec: Recording, t_start_s: float = -math.inf, t_end_s: float = math.inf) -> Recording:
    """The part of ``rec`` stamped within [t_start_s, t_end_s]."""

    def part(series):
        return series.select((series.t_s >= t_start_s) & (series.t_s <= t_end_s))

    return dataclasses.replace(
        rec,
        states=part(rec.states),
        status=part(rec.status),
        commands=part(rec.commands),
        drives=part(rec.drives),
    )


def copy_bag(target: Path, sources: dict[Path, str]) -> Path:
    """One MCAP bag holding the topics of every source bag, each renamed under its namespace."""
    with Writer(target, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        for source, namespace in sources.items():
            with AnyReader([source]) as reader:
                added = {
                    c.id: writer.add_connection(
                        namespace + c.topic, c.msgtype, msgdef=c.msgdef.data, rihs01=c.digest
                    )
                    for c in reader.connections
                }
                for connection, timestamp_ns, raw in reader.messages():
                    writer.write(added[connection.id], timestamp_ns, raw)
    return target


def forced_span(rec: Recording) -> tuple[int, int]:
    """Index of the first and one past the last state with a forced drive (there is one
    experiment)."""
    forced = np.flatnonzero(rec.states.drive_source != DriveSource.CONTROLLER)
    return int(forced[0]), int(forced[-1]) + 1


# --- reading ------------------------------------------------------------------------------------
def test_a_recording_reads_back_from_its_bag_as_it_was_written(session, recording):
    for name in ('states', 'status', 'commands', 'drives'):
        written, read = getattr(session.recording, name), getattr(recording, name)
        for field in dataclasses.fields(written):
            np.testing.assert_allclose(
                getattr(read, field.name),
                getattr(written, field.name),
                rtol=0,
                atol=1e-9,
                err_msg=f'{name}.{field.name}',
            )
    assert recording.namespace == ''
    assert recording.counts()[STATE_TOPIC] == len(session.recording.states) > 10_000


def test_the_storage_file_itself_opens_like_its_bag_directory(bag, recording):
    (storage_file,) = (path for path in bag.iterdir() if path.name != 'metadata.yaml')
    assert load_recording(storage_file).counts() == recording.counts()


def test_the_namespace_of_the_only_cell_is_found_and_one_of_two_cells_must_be_named(
    session, tmp_path
):
    cell = write_recording(cut(session.recording, t_end_s=0.5), tmp_path / 'cell')
    right = copy_bag(tmp_path / 'right', {cell: '/right'})
    assert load_recording(right).namespace == '/right'
    both = copy_bag(tmp_path / 'two', {cell: '/left', right: ''})
    with pytest.raises(
        BagAnalysisError, match=r'holds 2 cells \(/left, /right\); name the namespace'
    ):
        load_recording(both)
    rec = load_recording(both, 'right/')
    assert rec.namespace == '/right' and len(rec.states) == len(load_recording(cell).states)
    with pytest.raises(
        BagAnalysisError, match="no cell in namespace '/middle'; its cells: /left, /right"
    ):
        load_recording(both, '/middle')


def test_out_of_order_stamps_are_dropped_as_the_live_nodes_drop_them(session, tmp_path):
    rec = cut(session.recording, t_end_s=0.1)
    replayed = rec.states.select(np.r_[0:20, 10:15, 20 : len(rec.states)])  # five recorded twice
    read = load_recording(
        write_recording(dataclasses.replace(rec, states=replayed), tmp_path / 'late')
    )
    np.testing.assert_allclose(read.states.t_s, rec.states.t_s, rtol=0, atol=1e-9)


def write_empty(path: Path) -> None:
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP):
        pass


def write_foreign(path: Path) -> None:
    store = get_typestore(Stores.ROS2_JAZZY)
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connection = writer.add_connection('/chatter', 'std_msgs/msg/String', typestore=store)
        writer.write(
            connection,
            1,
            store.serialize_cdr(
                store.types['std_msgs/msg/String'](data='hi'), 'std_msgs/msg/String'
            ),
        )


def write_without_states(path: Path, rec: Recording) -> None:
    short = cut(rec, t_end_s=1.0)
    write_recording(dataclasses.replace(short, states=short.states.select(slice(0))), path)


def damage(storage: str, how: str):
    """A writer of a bag of the session's first second, then damaged: cut in half or overwritten in
    the middle."""

    def write(path: Path, rec: Recording) -> None:
        write_recording(cut(rec, t_end_s=1.0), path, storage=storage)
        data_file = next(path.glob('*.mcap' if storage == 'mcap' else '*.db3'))
        data = bytearray(data_file.read_bytes())
        if how == 'cut':
            del data[len(data) // 2 :]
        else:
            middle = len(data) // 2
            data[middle : middle + 1024] = b'\xff' * 1024  # over whole records, not one payload
        data_file.write_bytes(bytes(data))

    return write


@pytest.mark.parametrize(
    ('make', 'match'),
    [
        (None, r'no bag at .*nothing'),
        (
            lambda path, rec: path.mkdir(),
            r'is not a rosbag2 bag: no metadata.yaml and no .mcap or .db3 file',
        ),
        (lambda path, rec: write_empty(path), r'holds no messages'),
        (
            lambda path, rec: write_foreign(path),
            r'is not a positioner cell recording: no positioner_msgs/msg/ActuatorState topic '
            r'NS/actuator/state; '
            r'it holds /chatter \(std_msgs/msg/String\)',
        ),
        (write_without_states, r'/actuator/state holds no messages'),
        (
            damage('mcap', 'cut'),
            r'nothing\.mcap was not closed \(a recorder that was killed\?\); '
            r'`positioner bag repair .*nothing` completes it',
        ),
        (damage('mcap', 'overwrite'), r'is truncated or corrupt: reading it failed with \w+'),
        (
            damage('sqlite3', 'cut'),
            r'not a readable rosbag2 bag \(truncated or corrupt\?\).*malformed',
        ),
    ],
    ids=[
        'missing',
        'not-a-bag',
        'empty',
        'foreign',
        'no-states',
        'mcap-truncated',
        'mcap-overwritten',
        'sqlite3-truncated',
    ],
)
def test_every_bad_bag_gives_its_own_clear_error(session, tmp_path, make, match):
    path = tmp_path / 'nothing'
    if make is not None:
        make(path, session.recording)
    with pytest.raises(BagAnalysisError, match=match):
        load_recording(path)


# --- identification experiments -----------------------------------------------------------------
def test_identification_from_a_bag_equals_identify_samples_on_the_same_samples_and_the_live_result(
    session, recording
):
    experiments = find_experiments(recording)
    assert len(experiments) == 1 and experiments[0].ok
    first, stop = forced_span(recording)
    s = recording.states
    samples = np.column_stack((s.t_s, s.travel_mm, s.chamber_pressure_kpa))[first - 1 : stop]
    assert experiments[0].result == identify_samples(samples)
    assert (experiments[0].t_start_s, experiments[0].t_end_s) == (s.t_s[first], s.t_s[stop - 1])
    got, live = experiments[0].result, session.result
    np.testing.assert_allclose([got.t_up_s, got.t_down_s], [live.t_up_s, live.t_down_s], rtol=0.01)
    quantum_mm = (
        ACTUATOR.sensor_span_mm / 2**SENSOR_BITS
    )  # the ends are travel readings: within 2 ADC steps
    np.testing.assert_allclose(
        [got.x1_mm, got.x2_mm], [live.x1_mm, live.x2_mm], rtol=0, atol=2 * quantum_mm
    )


def test_a_quick_experiment_in_a_bag_is_recognised_and_replayed_as_quick(tmp_path):
    quick = simulate_session(ACTUATOR, STEPS, settings=SETTINGS, method='quick')
    assert quick.result.method == 'quick'
    recording = load_recording(write_recording(quick.recording, tmp_path / 'quick'))
    (experiment,) = find_experiments(recording)
    assert experiment.ok and experiment.result.method == 'quick'
    first, stop = forced_span(recording)
    s = recording.states
    samples = np.column_stack((s.t_s, s.travel_mm, s.chamber_pressure_kpa))[first - 1 : stop]
    assert experiment.result == identify_samples(samples, method='quick')
    got, live = experiment.result, quick.result
    np.testing.assert_allclose(
        [got.t_up_s, got.t_down_s, got.duration_s],
        [live.t_up_s, live.t_down_s, live.duration_s],
        rtol=0.01,
    )


def test_a_full_experiment_released_while_discharging_is_not_taken_for_a_quick_one(session):
    # Released in step 6 (35 % -> 5 %): its drives end discharge, charge, discharge as a quick
    # one's do.
    first, stop = forced_span(session.recording)
    states = session.recording.states
    t_release_s = (
        states.t_s[first]
        + sum(session.result.step_durations_s[:5])
        + 0.5 * session.result.step_durations_s[5]
    )
    sources = np.where(
        states.t_s > t_release_s, DriveSource.CONTROLLER, states.drive_source
    ).astype(np.uint8)
    released = dataclasses.replace(
        session.recording, states=dataclasses.replace(states, drive_source=sources)
    )
    (experiment,) = find_experiments(released)
    assert not experiment.ok and experiment.failure is FailureReason.INCOMPLETE
    assert 'ends in step 6' in experiment.message


def test_a_failed_experiment_reports_the_reason_and_message_of_the_live_identifier():
    failed = simulate_session(ACTUATOR, faults=Faults(supply_factor=0.0))
    (experiment,) = find_experiments(failed.recording)
    assert not experiment.ok and experiment.result is None
    assert experiment.failure is FailureReason.SUPPLY_LOST is failed.error.reason
    assert experiment.message == failed.error.message


def test_a_bag_cut_inside_an_experiment_reports_it_incomplete_at_either_end(session):
    first, stop = forced_span(session.recording)
    middle_s = float(session.recording.states.t_s[(first + stop) // 2])
    (late,) = find_experiments(cut(session.recording, t_start_s=middle_s))
    assert (
        late.failure is FailureReason.INCOMPLETE
        and 'starts during this experiment' in late.message
    )
    (early,) = find_experiments(cut(session.recording, t_end_s=middle_s))
    assert (
        early.failure is FailureReason.INCOMPLETE and 'the recording ends in step' in early.message
    )


def test_the_normalised_responses_run_from_their_onset_toward_the_far_end_of_x1_x2(recording):
    (experiment,) = find_experiments(recording)
    charge, discharge = normalised_responses(recording, experiment)
    for response in (charge, discharge):
        assert response.t_s[0] < 0.0 and response.dead_time_s > 0.0
        before = response.t_s < 0.0
        assert np.all(np.abs(response.fraction[before] - response.fraction[0]) < 0.01)
        assert response.fraction[np.flatnonzero(~before)[0]] - response.fraction[0] >= 0.01
    assert charge.fraction[-1] == pytest.approx(1.0, abs=0.01)  # step 3 charges to x2
    assert (
        0.95 <= discharge.fraction[-1] < 0.98
    )  # step 6 discharges to 5 % of x1..x2, then charges
    failed = find_experiments(
        simulate_session(ACTUATOR, faults=Faults(supply_factor=0.0)).recording
    )[0]
    with pytest.raises(BagAnalysisError, match=r'failed \(supply_lost\): it has no x1..x2'):
        normalised_responses(recording, failed)


# --- steps and the static characteristic --------------------------------------------------------
def test_step_metrics_of_the_recorded_steps_equal_step_metrics_on_the_arrays(recording):
    # The first status of a command is stamped when it was issued (the bag's receive time of the
    # command).
    issued_s = recording.commands.t_s - 1e-6
    st = recording.status
    expected = []
    for number in range(1, len(STEPS)):
        window = (st.t_s >= issued_s[number]) & (st.t_s < issued_s[number + 1])
        expected.append(
            step_metrics(
                st.t_s[window],
                st.travel_pct[window],
                t0_s=float(st.t_s[window][0]),
                from_pct=STEPS[number - 1][0],
                to_pct=STEPS[number][0],
            )
        )
    steps = find_steps(recording)
    assert len(steps) == len(STEPS) - 1  # the sweep's 1 % stairs of 0.2 s are no steps
    for step, metrics in zip(steps, expected):
        np.testing.assert_allclose(
            dataclasses.astuple(step.metrics), dataclasses.astuple(metrics), rtol=1e-12
        )
        assert (step.kp, step.ti_s, step.td_s, step.tr_s) == pytest.approx(
            dataclasses.astuple(SETTINGS)
        )
    assert all(step.metrics.aperiodic for step in steps)


def test_steps_are_measured_on_the_400_hz_states_whatever_the_status_rate(recording):
    # As the controller publishes it by default: 25 Hz, and a status at each command change.
    command = recording.status.command_pct
    changed = np.flatnonzero(np.concatenate(([True], command[1:] != command[:-1])))
    keep = np.union1d(np.arange(0, len(command), 16), changed)
    sparse = dataclasses.replace(recording, status=recording.status.select(keep))
    full, thinned = find_steps(recording), find_steps(sparse)
    assert (
        [s.metrics.to_pct for s in thinned]
        == [s.metrics.to_pct for s in full]
        == [60.0, 40.0, 45.0]
    )
    for a, b in zip(full, thinned):
        assert b.metrics.t63_s == pytest.approx(a.metrics.t63_s, abs=0.0025)
        assert b.metrics.overshoot_pct == pytest.approx(a.metrics.overshoot_pct, abs=1e-9)


def stair_recording(hysteresis_pct: float, low: int = 20, high: int = 80) -> Recording:
    """A controller status whose travel sits hysteresis/2 below a rising command and above a
    falling one."""
    commands = list(range(low, high + 1)) + list(range(high - 1, low - 1, -1))
    rows = []
    for level, command in enumerate(commands):
        rising = level == 0 or command > commands[level - 1]
        travel = command - hysteresis_pct / 2 if rising else command + hysteresis_pct / 2
        rows += [(level + k / 10, command, travel) for k in range(10)]
    t, command, travel = (np.array(column, dtype=float) for column in zip(*rows))
    ones = np.ones_like(t)
    status = StatusSeries(
        t_s=t,
        mode=np.zeros(len(t), dtype=np.uint8),
        command_pct=command,
        setpoint_pct=command,
        travel_pct=travel,
        error_pct=command - travel,
        drive=0 * ones,
        kp=ones,
        ti_s=ones,
        td_s=0 * ones,
        tr_s=0 * ones,
        x1_mm=0 * ones,
        x2_mm=100 * ones,
        action=np.zeros(len(t), dtype=np.uint8),
        stale_input=np.zeros(len(t), dtype=bool),
    )
    states = StateSeries(
        t_s=t,
        travel_mm=travel,
        chamber_pressure_kpa=ones,
        supply_pressure_kpa=ones,
        drive=0 * ones,
        drive_source=np.zeros(len(t), dtype=np.uint8),
    )
    no_values = ValueSeries(np.empty(0), np.empty(0))
    return Recording(None, '', states, status, no_values, no_values)


def test_the_static_characteristic_of_known_branches_has_their_hysteresis_and_deviation():
    static = static_characteristic(stair_recording(0.6))
    assert (len(static.command_up_pct), len(static.command_down_pct)) == (
        60,
        60,
    )  # the first level has no direction
    assert static.hysteresis_pct == pytest.approx(0.6, abs=1e-12)
    assert static.max_deviation_pct == pytest.approx(0.3, abs=1e-12)
    np.testing.assert_allclose(static.travel_up_pct - static.command_up_pct, -0.3, atol=1e-12)


def test_a_positioner_masks_most_of_its_actuators_hysteresis_in_the_simulated_sweep(recording):
    static = static_characteristic(recording)
    assert (
        static is not None and min(len(static.command_up_pct), len(static.command_down_pct)) >= 40
    )
    assert static.command_down_pct[0] == 30.0 and static.command_up_pct[-1] == 70.0
    assert (
        static.hysteresis_pct < 0.5 * 100.0 * ACTUATOR.hysteresis
    )  # the actuator's own loop: 4 %


def test_steps_without_a_sweep_have_no_static_characteristic(session):
    before_sweep_s = session.recording.commands.t_s[len(STEPS)]
    assert static_characteristic(cut(session.recording, t_end_s=before_sweep_s)) is None


def test_the_report_is_plain_json_with_nan_as_null(bag):
    document = json.loads(json.dumps(analyze(bag).as_dict(), allow_nan=False))
    assert set(document) == {
        'bag',
        'namespace',
        'start_s',
        'duration_s',
        'messages',
        'skipped_messages',
        'experiments',
        'steps',
        'static',
    }
    assert document['experiments'][0]['ok'] and document['experiments'][0]['failure'] is None
    assert [step['to_pct'] for step in document['steps']] == [60.0, 40.0, 45.0]
    assert document['static']['levels_up'] >= 40
