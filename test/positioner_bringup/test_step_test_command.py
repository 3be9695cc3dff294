"""``positioner step-test``: the acceptance of one actuator, as a table or JSON, with its verdict
as exit status."""

from __future__ import annotations

import json

import pytest

from positioner_bringup.cli import main

AT63 = ['--actuator', 'AT63SR5 Air Torque']
GOOD = ['--kp', '18', '--ti-s', '114', '--td-s', '0.01', '--tr-s', '0.19']


def test_step_test_prints_every_scenario_and_passes_good_settings(capsys):
    assert main(['step-test', *AT63, *GOOD]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith('AT63SR5 Air Torque: x1 19.')
    assert lines[1] == 'settings (as given): kp 18, ti_s 114, td_s 0.01, tr_s 0.19'
    assert lines[2].split() == [
        'scenario',
        'overshoot_pct',
        'ss_error_pct',
        'settle_s',
        'aperiodic',
        'pass',
    ]
    rows = lines[3 : 3 + 28]
    assert rows[0].startswith('supply 80 %, nominal settings') and rows[-1].startswith(
        'supply 100 %, nominal settings'
    )
    assert all(row.split()[-1] == 'yes' for row in rows)
    assert lines[-1] == 'pass: yes (27 scenarios)'


def test_step_test_json_holds_the_figures_of_every_step(capsys):
    assert main(['step-test', *AT63, *GOOD, '--json', '--replicas', '1']) == 0
    report = json.loads(capsys.readouterr().out)
    assert report['pass'] is True and report['autotune'] is False
    assert report['settings'] == {'kp': 18.0, 'ti_s': 114.0, 'td_s': 0.01, 'tr_s': 0.19}
    assert len(report['scenarios']) == 27
    first = report['scenarios'][0]
    assert set(first) >= {
        'scenario',
        'overshoot_pct',
        'ss_error_pct',
        'settle_s',
        'aperiodic',
        'pass',
        'steps',
    }
    assert [(s['from_pct'], s['to_pct']) for s in first['steps']] == [
        (10.0, 20.0),
        (20.0, 90.0),
        (90.0, 80.0),
        (80.0, 90.0),
        (90.0, 20.0),
        (20.0, 10.0),
    ]


def test_step_test_fails_weak_settings_with_exit_status_1(capsys):
    weak = ['--kp', '2', '--ti-s', '5000', '--td-s', '0', '--tr-s', '0']
    assert main(['step-test', *AT63, *weak, '--replicas', '1']) == 1
    assert capsys.readouterr().out.splitlines()[-1] == 'pass: NO (27 scenarios)'


def test_step_test_autotunes_an_actuator_given_by_its_geometry(capsys):
    assert (
        main(
            [
                'step-test',
                '--stroke-mm',
                '16',
                '--area-cm2',
                '50',
                '--volume-dm3',
                '0.08',
                '--supply-kpa',
                '500',
                '--bench-kpa',
                '100',
                '300',
                '--autotune',
            ]
        )
        == 0
    )
    out = capsys.readouterr().out.splitlines()
    assert (
        out[1].startswith('settings (autotune with the rules): kp ')
        and out[-1] == 'pass: yes (27 scenarios)'
    )


@pytest.mark.parametrize(
    ('args', 'message'),
    [
        (['--kp', '18'], 'give --ti-s, --td-s, --tr-s too, or --autotune'),
        (['--autotune', '--kp', '18'], '--autotune sets the settings itself; drop --kp'),
        ([*GOOD, '--rules', 'x.yaml'], '--rules needs --autotune'),
        (
            ['--autotune', '--rules', '/nonexistent.yaml'],
            'rules file /nonexistent.yaml: cannot read it',
        ),
        ([*GOOD, '--replicas', '0'], r'replicas=0 must be >= 1'),
    ],
)
def test_step_test_names_what_is_wrong_with_its_options(args, message, capsys):
    assert main(['step-test', *AT63, *args]) == 2
    assert message in capsys.readouterr().err
