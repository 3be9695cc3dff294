"""``positioner analyze``: the report of a virtual-time cell bag, as text and JSON, and its
one-line errors."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from positioner_autotune.rules import TunedSettings
from positioner_controller.diagnostics import ALARM_BITS
from positioner_bags import BagWriter
from positioner_bringup.cli import main
from positioner_lab.recording import load_recording, write_recording
from positioner_lab.session import simulate_session
from positioner_runtime.files import owner_kind
from positioner_runtime.names import COMMAND_TOPIC, DRIVE_TOPIC, STATE_TOPIC, STATUS_TOPIC
from positioner_sim.presets import load_preset

STEPS = [(50.0, 1.5), (60.0, 1.5), (45.0, 1.5)]
SWEEP = [(float(c), 0.15) for c in range(46, 71)] + [(float(c), 0.15) for c in range(69, 44, -1)]


@pytest.fixture(scope='module')
def bag(tmp_path_factory) -> Path:
    session = simulate_session(
        load_preset('3271 Samson'),
        STEPS + SWEEP,
        settings=TunedSettings(kp=9.6, ti_s=61.0, td_s=0.07, tr_s=0.0),
    )
    return write_recording(session.recording, tmp_path_factory.mktemp('bags') / 'cell')


def analyze_json(capsys, *args: str) -> dict:
    assert main(['analyze', *args, '--json']) == 0
    out = capsys.readouterr().out
    assert 'NaN' not in out  # strict JSON: figures never reached are null
    return json.loads(out)


def test_analyze_prints_json_with_the_expected_keys(bag, capsys):
    document = analyze_json(capsys, str(bag))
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
        'diagnostics',
    }
    assert document['bag'] == str(bag) and document['namespace'] == '/'
    assert set(document['messages']) == {STATE_TOPIC, STATUS_TOPIC, COMMAND_TOPIC, DRIVE_TOPIC}
    (experiment,) = document['experiments']
    assert {
        't_start_s',
        'ok',
        'failure',
        'message',
        'x1_mm',
        'x2_mm',
        't_up_s',
        't_down_s',
    } <= set(experiment)
    assert experiment['ok'] and experiment['t_up_s'] == pytest.approx(
        0.14, rel=0.05
    )  # Table 2: 0.14 s
    assert [(step['from_pct'], step['to_pct']) for step in document['steps']] == [
        (50.0, 60.0),
        (60.0, 45.0),
    ]
    assert {'overshoot_pct', 'ss_error_pct', 't63_s', 'settle_s', 'aperiodic', 'passes'} <= set(
        document['steps'][0]
    )
    assert {'hysteresis_pct', 'max_deviation_pct', 'levels_up', 'levels_down'} <= set(
        document['static']
    )


def test_analyze_prints_a_readable_report(bag, capsys):
    assert main(['analyze', str(bag)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert any('T_up 0.1' in line and 'x1 ' in line and 'x2 ' in line for line in lines)
    header = next(number for number, line in enumerate(lines) if 'overshoot %' in line)
    rows = [line.split() for line in lines[header + 1 : header + 3]]
    assert [row[2:5] for row in rows] == [['50.0', '->', '60.0'], ['60.0', '->', '45.0']]
    assert any(line.strip().startswith('hysteresis') for line in lines)


def test_analyze_names_a_quick_experiment_quick(capsys, tmp_path):
    session = simulate_session(
        load_preset('3271 Samson'),
        STEPS[:2],
        method='quick',
        settings=TunedSettings(kp=9.6, ti_s=61.0, td_s=0.07, tr_s=0.0),
    )
    bag = write_recording(session.recording, tmp_path / 'quick')
    (experiment,) = analyze_json(capsys, str(bag))['experiments']
    assert experiment['ok'] and experiment['method'] == 'quick'
    assert experiment['t_up_s'] == pytest.approx(session.result.t_up_s, rel=0.01)
    assert main(['analyze', str(bag)]) == 0
    assert any(
        'T_up 0.1' in line and '(quick, ' in line for line in capsys.readouterr().out.splitlines()
    )


def test_analyze_plot_writes_the_figures_beside_the_path_given(bag, capsys, tmp_path):
    document = analyze_json(capsys, str(bag), '--plot', str(tmp_path / 'cell.png'))
    assert document['figures'] == [
        str(tmp_path / name) for name in ('cell.png', 'cell_responses.png', 'cell_static.png')
    ]
    assert all(Path(path).stat().st_size > 10_000 for path in document['figures'])


FOREIGN = b'my own picture: not drawn by positioner\n'


def test_analyze_plot_writes_over_its_own_figures_only_and_a_foreign_one_only_forced(
    bag, capsys, tmp_path
):
    """On main --plot wrote over P and its siblings, whatever they were."""
    figures = [tmp_path / name for name in ('cell.png', 'cell_responses.png', 'cell_static.png')]
    sibling = figures[2]
    sibling.write_bytes(FOREIGN)
    assert main(['analyze', str(bag), '--plot', str(figures[0])]) == 2
    err = capsys.readouterr().err
    assert err == (
        f"positioner analyze: {sibling} exists and is not positioner's own figure file (or it "
        'was edited since): not overwritten (--force replaces it)\n'
    )
    assert sibling.read_bytes() == FOREIGN
    assert not figures[0].exists()  # every path checked before the first figure is drawn
    for force in (['--force'], []):  # forced over the foreign one, then over its own
        assert analyze_json(capsys, str(bag), '--plot', str(figures[0]), *force)['figures'] == [
            str(path) for path in figures
        ]
        assert all(owner_kind(path.read_bytes()) == 'figure' for path in figures)


def test_analyze_never_draws_over_or_into_the_bag_it_reads_even_forced(bag, capsys, tmp_path):
    """On main `--plot x.mcap` overwrote the bag it had just read."""
    copied = shutil.copytree(bag, tmp_path / 'run')
    storage = next(copied.glob('*.mcap'))
    before = {path.name: path.read_bytes() for path in copied.iterdir()}
    for source, plot in (
        (storage, storage),
        (copied, storage),
        (copied, copied / 'metadata.yaml'),
        (copied, copied / 'plot.png'),
    ):
        assert main(['analyze', str(source), '--plot', str(plot), '--force']) == 2
        out, err = capsys.readouterr()
        assert (
            err
            == (
                f'positioner analyze: {plot} is the input {source}, or inside it: never written '
                'over\n'
            )
            and out == ''
        )
    assert {path.name: path.read_bytes() for path in copied.iterdir()} == before


def rewritten(bag, target, **writer_options):
    """``target``: every message of ``bag`` written again by the recorder's BagWriter with
    ``writer_options`` (storage, compression, splitting)."""
    with AnyReader([bag]) as reader, BagWriter(target, **writer_options) as writer:
        for connection in reader.connections:
            writer.add_topic(connection.topic, connection.msgtype)
        for connection, timestamp_ns, raw in reader.messages():
            writer.write(connection.topic, raw, timestamp_ns)
    return target


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_a_bag_the_recorders_writer_compressed_analyses_like_the_plain_one(
    bag, capsys, tmp_path, storage
):
    compressed = rewritten(bag, tmp_path / 'zstd', storage=storage, compress=True)
    plain, packed = analyze_json(capsys, str(bag)), analyze_json(capsys, str(compressed))
    assert {**packed, 'bag': None} == {**plain, 'bag': None}


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_a_bag_the_writer_split_analyses_as_one_recording_like_the_one_file_bag(
    bag, capsys, tmp_path, storage
):
    split = rewritten(
        bag, tmp_path / 'split', storage=storage, compress=True, max_file_duration_s=2.0
    )
    files = sorted(path.name for path in split.iterdir() if path.name != 'metadata.yaml')
    assert len(files) >= 5 and f'split_0.{"mcap" if storage == "mcap" else "db3"}' in files
    plain, parts = analyze_json(capsys, str(bag)), analyze_json(capsys, str(split))
    assert {**parts, 'bag': None} == {**plain, 'bag': None}


def test_bad_bags_exit_2_with_one_line_naming_the_problem(bag, capsys, tmp_path):
    assert main(['analyze', str(tmp_path / 'missing')]) == 2
    assert capsys.readouterr().err == f'positioner analyze: no bag at {tmp_path / "missing"}\n'
    truncated = tmp_path / 'truncated'
    truncated.mkdir()
    for source in bag.iterdir():
        data = source.read_bytes()
        (truncated / source.name).write_bytes(
            data[: len(data) // 2] if source.suffix == '.mcap' else data
        )
    assert main(['analyze', str(truncated)]) == 2
    assert capsys.readouterr().err == (
        f'positioner analyze: {truncated / "cell.mcap"} was not closed (a recorder '
        f'that was killed?); `positioner bag repair {truncated}` completes it\n'
    )


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_a_bag_opens_by_its_directory_or_storage_file_whatever_their_names(
    bag, capsys, tmp_path, storage
):
    """rosbags reads every path named *.bag as ROS 1; rosbag2 (and so the analysis) has no such
    rule."""
    source = (
        bag
        if storage == 'mcap'
        else write_recording(load_recording(bag), tmp_path / 'cell', storage='sqlite3')
    )
    plain = analyze_json(capsys, str(source))
    named = shutil.copytree(source, tmp_path / 'run.bag')
    storage_file = tmp_path / 'loose' / ('x.mcap' if storage == 'mcap' else 'y.db3')
    storage_file.parent.mkdir()
    shutil.copy(next(source.glob('cell.*[!l]')), storage_file)  # not metadata.yaml
    for path in (named, storage_file):
        assert {**analyze_json(capsys, str(path)), 'bag': None} == {**plain, 'bag': None}
    assert main(['analyze', str(bag), '--namespace', 'elsewhere']) == 2
    assert "no cell in namespace '/elsewhere'" in capsys.readouterr().err


@pytest.fixture(scope='module')
def supply_lost_bag(tmp_path_factory) -> tuple[Path, float]:
    """A cell bag whose supply readings drop to 0 at SUPPLY_LOST_AT_S after the first state, while
    it holds."""
    session = simulate_session(load_preset('3271 Samson'), STEPS)
    rec = session.recording
    lost_s = rec.start_s + SUPPLY_LOST_AT_S
    supply = np.where(rec.states.t_s >= lost_s, 0.0, rec.states.supply_pressure_kpa)
    states = dataclasses.replace(rec.states, supply_pressure_kpa=supply)
    return write_recording(
        dataclasses.replace(rec, states=states), tmp_path_factory.mktemp('bags') / 'lost'
    ), lost_s


SUPPLY_LOST_AT_S = 4.0


def test_analyze_replays_the_diagnostics_and_reports_the_supply_loss_with_its_time(
    supply_lost_bag, bag, capsys
):
    path, lost_s = supply_lost_bag
    document = analyze_json(capsys, str(path))
    events = document['diagnostics']['events']
    raised = [e for e in events if e['level'] != 'OK']
    assert [(e['detector'], e['level']) for e in raised] == [('supply_pressure', 'ERROR')], events
    # supply_time_s (0.2 s) after the drop, to the sample
    assert raised[0]['t_s'] - lost_s == pytest.approx(0.2, abs=0.01)
    assert raised[0]['at_s'] == pytest.approx(SUPPLY_LOST_AT_S + 0.2, abs=0.01)
    assert 'supply lost' in raised[0]['message']
    assert document['diagnostics']['alarm_bits'] == ALARM_BITS['supply_pressure']
    assert main(['analyze', str(path)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert any(
        'supply_pressure' in line and 'ERROR' in line and 'supply lost' in line for line in lines
    ), lines
    # and the fault-free bag of the other tests raises nothing
    clean = analyze_json(capsys, str(bag))['diagnostics']
    assert not [e for e in clean['events'] if e['level'] != 'OK'] and clean['alarm_bits'] == 0
