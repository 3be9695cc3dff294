"""`positioner demo` end to end on a fast preset: cell + recorder, autotune, steps, analysis of the
bag."""

from __future__ import annotations

import json
import subprocess

import pytest

from positioner_bags import BagWriter
from positioner_bringup.demo import OUTPUT_MARKER, await_tunable, note_output, prepare_output
from positioner_bringup.errors import DemoError
from positioner_lab.bag_analysis import analyze
from positioner_runtime.names import STATE_TOPIC

pytestmark = pytest.mark.ros

PNG_SIGNATURE = b'\x89PNG\r\n\x1a\n'


def test_demo_writes_bag_summary_and_plots_and_the_bag_agrees_with_the_live_autotune(tmp_path):
    output = tmp_path / 'demo_output'
    done = subprocess.run(
        ['positioner', 'demo', '--actuator', 'AT63SR5 Air Torque', '-o', str(output)],
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert 'T_up s' in done.stdout and 'aperiodic' in done.stdout
    summary = json.loads((output / 'summary.json').read_text())
    report = analyze(output / 'bag')  # the bag itself opens and holds the whole session
    live, offline = summary['live'], summary['offline']
    assert offline is not None, (
        'no experiment of the bag replayed: '
        f'{[(e.t_start_s, e.t_end_s, e.message) for e in report.experiments]}',
        done.stdout,
    )
    for key in ('t_up_s', 't_down_s'):
        assert offline[key] == pytest.approx(live[key], rel=0.01), key  # same core, same samples
        assert live[key] == pytest.approx(summary['table2'][key], rel=0.05), key
    assert live['duration_s'] <= summary['fig21_duration_s']
    assert (
        len(summary['steps']) == 9
    )  # 8 staircase steps of 10 % (the first command is no step) + the large one
    for figure in summary['figures']:
        assert open(figure, 'rb').read(8) == PNG_SIGNATURE
    assert report.counts[STATE_TOPIC] > 400 * 10 and report.experiments[0].ok
    # Everything the demo wrote is in its marker: a second demo may replace it all.
    prepare_output(output)
    assert [path.name for path in output.iterdir()] == [OUTPUT_MARKER]


def test_with_no_cell_the_demo_gives_up_naming_everything_it_waited_for(context, namespace):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    node = rclpy.create_node('demo', namespace=namespace, context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        with pytest.raises(DemoError) as raised:
            await_tunable(node, executor, timeout_s=0.5)
    finally:
        node.destroy_node()
    assert str(raised.value) == (
        'the cell did not become tunable within 0.5 s; still waiting for the autotune action '
        "server; a status of the controller hearing the actuator; the recorder's first "
        'actuator/state and positioner/status'
    )


def test_the_demo_refuses_an_output_folder_it_did_not_create_and_leaves_it_alone(tmp_path):
    output = tmp_path / 'results'
    output.mkdir()
    (output / 'thesis.tex').write_text('years of work')
    done = subprocess.run(
        ['positioner', 'demo', '-o', str(output)], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 2
    assert done.stderr == (
        f'positioner demo: --output {output} exists and positioner demo did not create it (no '
        f'{OUTPUT_MARKER} in it); not touching it: name another folder, or empty it yourself\n'
    )
    assert [path.name for path in output.iterdir()] == ['thesis.tex']


def previous_output(output) -> None:
    """What a demo leaves: its marker, a bag, the summary, a figure."""
    output.mkdir()
    note_output(output, 'bag', 'summary.json', 'steps.png')
    BagWriter(output / 'bag').close()
    (output / 'summary.json').write_text('{}')
    (output / 'steps.png').write_bytes(PNG_SIGNATURE)


def test_the_demo_replaces_its_own_previous_output_but_nothing_it_did_not_write(tmp_path):
    output = tmp_path / 'demo_output'
    previous_output(output)
    prepare_output(output)
    assert [path.name for path in output.iterdir()] == [OUTPUT_MARKER]

    previous_output(mixed := tmp_path / 'mixed')
    (mixed / 'notes.txt').write_text('mine')
    (mixed / 'bag' / 'notes.txt').write_text('mine too')
    with pytest.raises(
        DemoError,
        match=r'holds what positioner demo did not write \(notes\.txt\); not touching it',
    ):
        prepare_output(mixed)
    (mixed / 'notes.txt').unlink()
    with pytest.raises(DemoError, match=r'bag is not a rosbag2 bag directory .*; not removing it'):
        prepare_output(mixed)
    assert (mixed / 'bag' / 'notes.txt').read_text() == 'mine too'

    empty = tmp_path / 'empty'
    empty.mkdir()
    prepare_output(empty)  # nothing to delete: taken
    assert [path.name for path in empty.iterdir()] == [OUTPUT_MARKER]
