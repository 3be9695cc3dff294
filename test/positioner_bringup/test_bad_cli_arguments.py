"""Bad command-line arguments: exit status 2 and one line naming the problem, before anything
starts; output paths that are not positioner's to write, refused the same way.

Values argparse can check by their type fail as argparse errors (`error: argument ...`); values
that need the package to judge them (presets, geometry, namespaces) as `positioner COMMAND: ...`.
test_analyze_command.py and test_fit_rules_command.py cover bad bags and expert tables.
"""

from __future__ import annotations

import shutil
from importlib import resources

import pytest

from positioner_autotune.rules import load_rules
from positioner_bringup.cli import main
from positioner_runtime.files import owner_kind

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
            ['cell', '-n', '1st_valve', '--foxglove'],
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


# --- output paths: new files or positioner's own, never over a foreign file or an input ---------
FOREIGN = b'my own notes: not written by positioner\n'


def foreign(path):
    path.write_bytes(FOREIGN)
    return path


def refused(capsys, argv, *named: str) -> str:
    """Run ``argv``: exit status 2, one line on stderr holding each of ``named``, nothing done."""
    capsys.readouterr()  # what the commands before printed
    assert main(argv) == 2
    out, err = capsys.readouterr()
    assert err.count('\n') == 1 and all(text in err for text in named), err
    assert out == '', out  # refused before any work
    return err


@pytest.fixture
def expert_csv(tmp_path):
    with resources.as_file(
        resources.files('positioner_autotune').joinpath('data/expert_default.csv')
    ) as shipped:
        return shutil.copy(shipped, tmp_path / 'expert.csv')


def test_fit_rules_writes_over_its_own_rules_only_and_over_a_foreign_file_only_forced(
    capsys, tmp_path, expert_csv
):
    """On main, -o wrote over whatever was there."""
    output = foreign(tmp_path / 'rules.yaml')
    refused(
        capsys,
        ['fit-rules', str(expert_csv), '-o', str(output)],
        f"positioner fit-rules: {output} exists and is not positioner's own rules file",
        'not overwritten (--force replaces it)',
    )
    assert output.read_bytes() == FOREIGN
    assert main(['fit-rules', str(expert_csv), '-o', str(output), '--force']) == 0
    assert owner_kind(output.read_bytes()) == 'rules' and load_rules(output)
    assert main(['fit-rules', str(expert_csv), '-o', str(output)]) == 0  # its own now
    output.write_text(output.read_text().replace('saturating', 'saturating ', 1))  # edited
    refused(capsys, ['fit-rules', str(expert_csv), '-o', str(output)], 'or it was edited since')


def test_fit_rules_never_writes_over_its_input_even_forced(capsys, expert_csv, tmp_path):
    table = expert_csv.read_bytes()
    link = tmp_path / 'link.yaml'
    link.symlink_to(expert_csv)
    for output in (expert_csv, link):
        refused(
            capsys,
            ['fit-rules', str(expert_csv), '-o', str(output), '--force'],
            f'{output} is the input {expert_csv}, or inside it: never written over',
        )
    assert expert_csv.read_bytes() == table and link.is_symlink()


def test_a_forced_output_replaces_a_link_and_never_the_file_it_points_to(
    capsys, expert_csv, tmp_path
):
    target = foreign(tmp_path / 'precious.yaml')
    link = tmp_path / 'rules.yaml'
    link.symlink_to(target)
    refused(capsys, ['fit-rules', str(expert_csv), '-o', str(link)], f'{link} exists and is not')
    assert main(['fit-rules', str(expert_csv), '-o', str(link), '--force']) == 0
    assert target.read_bytes() == FOREIGN and not link.is_symlink() and load_rules(link)


@pytest.mark.parametrize(
    ('option', 'name', 'kind'),
    [
        ('--out', 'rules.yaml', 'rules'),
        ('--expert-csv', 'expert.csv', 'expert table'),
        ('--plots', 'fig10_kp_vs_t_up.png', 'figure'),
    ],
)
def test_calibrate_refuses_a_foreign_output_before_calibrating(
    capsys, tmp_path, option, name, kind
):
    """Refused in well under a second, not after the minutes of the calibration."""
    path = foreign(tmp_path / name)
    given = tmp_path if option == '--plots' else path
    refused(
        capsys,
        ['calibrate', '--presets', '3271 Samson', '--no-check', option, str(given)],
        f"positioner calibrate: {path} exists and is not positioner's own {kind} file",
    )
    assert path.read_bytes() == FOREIGN


def test_calibrate_plots_must_be_a_folder(capsys, tmp_path):
    path = foreign(tmp_path / 'plots')
    refused(capsys, ['calibrate', '--plots', str(path)], f'--plots {path} is not a folder')
    assert path.read_bytes() == FOREIGN


def test_signature_refuses_a_foreign_plot_before_the_sweep(capsys, tmp_path):
    png = foreign(tmp_path / 'sig.png')
    refused(
        capsys,
        ['signature', '--virtual', '--actuator', '3271 Samson', '--plot', str(png)],
        f"positioner signature: {png} exists and is not positioner's own figure file",
    )
    assert png.read_bytes() == FOREIGN
