"""Bad command-line arguments: exit status 2 and one line naming the problem, before anything
starts.

Values argparse can check by their type fail as argparse errors (`error: argument ...`); values
that need the package to judge them (presets, geometry, namespaces) as `positioner COMMAND: ...`.
test_analyze_command.py and test_fit_rules_command.py cover bad bags and expert tables.
"""

from __future__ import annotations

import pytest

from positioner_bringup.cli import main

GEOMETRY = ['--area-cm2', '31.2', '--volume-dm3', '0.063', '--supply-kpa', '600']


@pytest.mark.parametrize(
    ('argv', 'message'),
    [
        (['identify', '--seed', '-1'], 'argument --seed: must be an integer >= 0, got -1'),
        (['identify', '--seed', '1.5'], "argument --seed: invalid seed value: '1.5'"),
        (['identify', '--stroke-mm', 'abc'], "argument --stroke-mm: invalid float value: 'abc'"),
        (
            ['autotune', '--timeout', '-1'],
            'argument --timeout: must be a number of seconds > 0, got -1',
        ),
        (
            ['autotune', '--timeout', 'nan'],
            'argument --timeout: must be a number of seconds > 0, got nan',
        ),
        (
            ['autotune', '--timeout', 'inf'],
            'argument --timeout: must be a number of seconds > 0, got inf',
        ),
        (['autotune', '--basis', 'sideways'], "argument --basis: invalid choice: 'sideways'"),
        (['record', '--storage', 'tape'], "argument --storage: invalid choice: 'tape'"),
        (['cell', '--storage', 'tape'], "argument --storage: invalid choice: 'tape'"),
        (['demo', '--storage', 'tape'], "argument --storage: invalid choice: 'tape'"),
        (['bag'], 'the following arguments are required: TOOL'),
        (['cell', '--action', 'sideways'], "argument --action: invalid choice: 'sideways'"),
        (['calibrate-everything'], "argument COMMAND: invalid choice: 'calibrate-everything'"),
        ([], 'the following arguments are required: COMMAND'),
        (['presets', '--bogus'], 'unrecognized arguments: --bogus'),
    ],
    ids=lambda value: ' '.join(value) if isinstance(value, list) else None,
)
def test_a_value_of_the_wrong_form_is_an_argparse_error(capsys, argv, message):
    with pytest.raises(SystemExit) as exited:
        main(argv)
    assert exited.value.code == 2
    err = capsys.readouterr().err
    assert message in err.splitlines()[-1], err
    assert 'Traceback' not in err


@pytest.mark.parametrize(
    ('argv', 'message'),
    [
        (
            ['cell', '--real-time-factor', '0'],
            'positioner cell: --real-time-factor must be in [0.01, 20], got 0',
        ),
        (
            ['cell', '--real-time-factor', 'nan'],
            'positioner cell: --real-time-factor must be in [0.01, 20], got nan',
        ),
        (
            ['demo', '--real-time-factor', '25'],
            'positioner demo: --real-time-factor must be in [0.01, 20], got 25',
        ),
        (['demo', '--actuator', 'Nope'], "positioner demo: unknown preset 'Nope'"),
        (['cell', '--actuator', 'Nope'], "positioner cell: unknown preset 'Nope'"),
        (
            ['identify', '--actuator', 'R250 Polna', '--stroke-mm', '20'],
            "positioner identify: give either a preset ('R250 Polna') or geometry (stroke_mm), "
            "not both",
        ),
        (['identify', '--stroke-mm', '20'], 'needs area_cm2, volume_dm3, supply_kpa too'),
        (['identify', '--stroke-mm', 'nan', *GEOMETRY], 'stroke_mm=nan must be > 0'),
        (['identify', '--stroke-mm', '-5', *GEOMETRY], 'stroke_mm=-5.0 must be > 0'),
        (['identify', '--stroke-mm', 'inf', *GEOMETRY], 'stops inf..inf mm must satisfy'),
        (
            ['identify', '--stroke-mm', '20', *GEOMETRY, '--bench-kpa', '100', '20'],
            'bench_kpa=(100.0, 20.0) must be',
        ),
        (
            ['cell', '-n', 'valve 01!'],
            "positioner cell: namespace 'valve 01!' is not a ROS namespace",
        ),
        (
            ['cell', '-n', '1st_valve'],
            "positioner cell: namespace '1st_valve' is not a ROS namespace",
        ),
        (
            ['autotune', '-n', 'valve 01!'],
            "positioner autotune: namespace 'valve 01!' is not a ROS namespace",
        ),
        (
            ['record', '-n', 'valve 01!'],
            "positioner record: namespace 'valve 01!' is not a ROS namespace",
        ),
        (
            ['record', 'state:positioner_msgs/ActuatorState'],
            "is not NAME or NAME:package/msg/Type",
        ),
        (
            ['bag', 'repair', '/nonexistent/run.bag'],
            'positioner bag repair: no rosbag2 bag directory or storage file (.mcap, .db3) at '
            '/nonexistent/run.bag',
        ),
    ],
    ids=lambda value: ' '.join(value) if isinstance(value, list) else None,
)
def test_a_value_the_package_refuses_is_one_line_naming_it(capsys, argv, message):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and message in err, err
