"""`positioner hmi`'s ROS-free cores: users, sessions, CSRF, roles, the sign-in throttle, the
rows of the plant and the history store."""

from __future__ import annotations

import math
import os
import stat
import subprocess

import pytest

from positioner_bringup.errors import UsersFileError
from positioner_bringup.hmi import auth
from positioner_bringup.hmi.auth import (
    ENGINEER,
    OPERATOR,
    Credentials,
    Sessions,
    SignInThrottle,
    add_user,
    authorize,
    load_users,
)
from positioner_bringup.hmi import steptest
from positioner_bringup.hmi.history import History
from positioner_bringup.hmi.model import Job, Plant, StatusSample, refusal


class Clock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def status(alarms: int = 0, mode: int = 0, command: float = 50.0) -> StatusSample:
    return StatusSample(1.0, mode, command, command, 49.0, 0.1, 9.6, 61.0, 0.07, 15.2, alarms)


def test_a_users_file_holds_salted_scrypt_hashes_readable_by_its_owner_only(tmp_path):
    path = tmp_path / 'users'
    assert add_user(path, 'ann', OPERATOR, 'secret one')
    assert add_user(path, 'bob', ENGINEER, 'secret one')
    assert not add_user(path, 'ann', ENGINEER, 'secret two')  # changed, not added
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    text = path.read_text()
    assert 'secret' not in text
    users = load_users(path)
    assert {u.name: u.role for u in users.values()} == {'ann': ENGINEER, 'bob': ENGINEER}
    assert users['ann'].password_hash != users['bob'].password_hash  # salted
    credentials = Credentials(users=users)
    assert credentials.check('ann', 'secret two').role == ENGINEER
    assert credentials.check('ann', 'secret one') is None
    assert credentials.check('nobody', 'secret one') is None


def test_a_bad_users_file_names_the_line_never_its_content(tmp_path):
    path = tmp_path / 'users'
    path.write_text('# users\nann operator scrypt$1$2$3$4$5\nhunter2-is-my-password\n')
    with pytest.raises(UsersFileError) as raised:
        load_users(path)
    assert 'line 3' in str(raised.value) and 'hunter2' not in str(raised.value)
    path.write_text('ann admin scrypt$1$2$3$4$5\n')
    with pytest.raises(UsersFileError, match='line 1: the role'):
        load_users(path)


def test_adduser_takes_the_password_from_stdin(tmp_path):
    path = tmp_path / 'users'
    done = subprocess.run(
        ['positioner', 'hmi', 'adduser', str(path), 'eve', '--role', 'operator'],
        input='pass word\n',
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    assert Credentials(users=load_users(path)).check('eve', 'pass word').role == OPERATOR


def test_the_token_signs_in_as_engineer_and_nothing_else_does():
    credentials = Credentials(token='t0ken')
    assert credentials.check('', 't0ken').role == ENGINEER
    assert credentials.check('', 't0ke') is None


def test_writes_need_a_session_its_csrf_token_and_the_role():
    sessions = Sessions()
    _, operator = sessions.open(auth.User('ann', OPERATOR, ''))
    _, engineer = sessions.open(auth.User('bob', ENGINEER, ''))
    assert authorize(None, 'setpoint', None).status == 401
    assert authorize(operator, 'setpoint', None).status == 403
    assert authorize(operator, 'setpoint', 'forged').status == 403
    assert authorize(operator, 'setpoint', operator.csrf).allowed
    assert authorize(operator, 'mode', operator.csrf).allowed
    denied = authorize(operator, 'autotune', operator.csrf)
    assert denied.status == 403 and 'needs the role engineer' in denied.reason
    assert authorize(engineer, 'autotune', engineer.csrf).allowed
    assert authorize(engineer, 'settings', engineer.csrf).allowed


def test_sessions_expire_idle_and_at_their_age():
    clock = Clock()
    sessions = Sessions(clock)
    token, _ = sessions.open(auth.User('ann', OPERATOR, ''))
    clock.now += auth.IDLE_S - 1
    assert sessions.get(token) is not None
    clock.now += auth.IDLE_S + 1
    assert sessions.get(token) is None
    token, _ = sessions.open(auth.User('ann', OPERATOR, ''))
    for _ in range(int(auth.MAX_AGE_S / (auth.IDLE_S / 2)) + 1):
        clock.now += auth.IDLE_S / 2
        alive = sessions.get(token)
    assert alive is None


def test_failed_sign_ins_are_slowed_more_each_time_then_forgotten():
    clock = Clock()
    throttle = SignInThrottle(clock)
    delays = [throttle.failed('client 1', 'name ann') for _ in range(7)]
    assert delays[:3] == [1.0, 2.0, 4.0] and delays[-1] == auth.FAILED_SIGNIN_MAX_DELAY_S
    assert throttle.failed('client 2', 'name ann') == auth.FAILED_SIGNIN_MAX_DELAY_S  # the name
    clock.now += auth.FAILED_SIGNIN_MEMORY_S + 1
    assert throttle.failed('client 1') == 1.0


def test_rows_come_and_go_with_the_cells_and_carry_their_alarms_and_events():
    plant = Plant(wall=lambda: 5.0)
    plant.set_cells(['/a', '/b'])
    plant.on_diagnostic(
        '/a/actuator_sim: actuator', 0, 'simulating', {'drive_source': 'CONTROLLER'}, 'R250 Polna'
    )
    plant.on_diagnostic('/a/positioner_controller: supply_pressure', 2, 'lost', {}, '')
    plant.on_status('/a', status(alarms=4))
    row = plant.row('/a')
    assert row['actuator'] == 'R250 Polna' and row['fail_safe'] is False and row['in_alarm']
    assert row['alarms'] == [{'name': 'supply_pressure', 'severity': 'error', 'message': 'lost'}]
    assert row['mode'] == 'auto' and row['command_pct'] == 50.0
    plant.on_status('/a', status(alarms=0))
    events = plant.drain_events()
    assert [(e.alarm, e.severity, e.raised) for e in events] == [
        ('supply_pressure', 'error', True),
        ('supply_pressure', 'ok', False),
    ]
    assert plant.row('/b')['travel_pct'] is None  # NaN is no JSON
    plant.set_cells(['/b'])
    assert plant.namespaces() == ['/b'] and plant.row('/a') is None


def test_the_trend_keeps_a_minute_decimated():
    plant = Plant()
    plant.set_cells(['/a'])
    for k in range(25 * 120):  # two minutes at 25 Hz
        plant.on_status('/a', StatusSample(k / 25, 0, 1, 2, 3, 0, 1, 1, 0, 1, 0))
    points = plant.trend('/a')['status']
    end_s = (25 * 120 - 1) / 25
    assert end_s - 0.12 <= points[-1][0] <= end_s and points[0][0] >= points[-1][0] - 60.0
    assert 450 <= len(points) <= 601
    assert all(b[0] - a[0] >= 0.1 - 1e-9 for a, b in zip(points, points[1:]))
    assert len(plant.trend('/a', since_s=points[-3][0])['status']) == 2


def test_the_hmi_refuses_with_the_reason_what_the_cell_would_refuse():
    plant = Plant()
    plant.set_cells(['/a'])
    plant.on_status('/a', status(mode=2))
    row = plant.row('/a')
    assert 'out_of_service' in refusal(row, 'setpoint')
    assert 'out_of_service' in refusal(row, 'autotune')
    assert refusal(row, 'mode') == ''
    plant.on_status('/a', status(mode=0))
    plant.on_diagnostic(
        '/a/positioner_autotune: autotune', 0, 'ready', {'write_protect': 'true'}, ''
    )
    assert refusal(plant.row('/a'), 'autotune').startswith('write protected: ')
    plant.on_diagnostic('/a/positioner_autotune: autotune', 0, 'running', {'running': 'True'}, '')
    assert 'an autotune is running' in refusal(plant.row('/a'), 'setpoint')
    assert refusal(plant.row('/a'), 'cancel') == ''
    plant.start_job(Job('/a', 'bob', 'autotune', {'method': 'quick', 'apply': True}, 0.0))
    plant.update_job('/a', state='done', result={'success': True})
    assert refusal(plant.row('/a'), 'setpoint') == ''  # the result is in before the diagnostics


def test_one_experiment_at_a_time_and_a_step_test_only_in_auto():
    plant = Plant()
    plant.set_cells(['/a'])
    plant.on_status('/a', status(mode=1))
    assert 'set the mode to auto' in refusal(plant.row('/a'), 'steptest')
    assert refusal(plant.row('/a'), 'signature') == ''  # the signature takes MANUAL itself
    plant.on_status('/a', status(mode=2))
    for action in ('signature', 'steptest'):
        assert 'out_of_service' in refusal(plant.row('/a'), action)
    plant.on_status('/a', status(mode=0))
    assert refusal(plant.row('/a'), 'steptest') == ''
    assert 'nothing the HMI can cancel' in refusal(plant.row('/a'), 'cancel')
    signature = Job('/a', 'bob', 'signature', {}, 0.0, plot=None)
    assert plant.start_job(signature) == ''
    job = plant.job('/a')
    for action in ('autotune', 'signature', 'steptest', 'setpoint', 'settings'):
        assert refusal(plant.row('/a'), action, job).startswith('a signature test is running')
    assert refusal(plant.row('/a'), 'mode', job) == ''
    assert refusal(plant.row('/a'), 'cancel', job) == ''
    refused = plant.start_job(Job('/a', 'ann', 'steptest', {}, 0.0))
    assert refused == 'a signature test started by bob is running on /a'
    big = {'rising': {'travel_pct': [0.0] * 1000}}
    plant.update_job('/a', state='done', result={'success': True}, plot=big)
    assert plant.job('/a')['has_plot'] and 'plot' not in plant.job('/a')  # not in snapshots
    assert plant.job_plot('/a') == {'id': signature.id, **big}
    plant.on_diagnostic(
        '/a/positioner_autotune: autotune', 0, 'ready', {'write_protect': 'true'}, ''
    )
    for action in ('signature', 'steptest'):
        assert refusal(plant.row('/a'), action).startswith('write protected: the ')


def test_the_trend_carries_the_drive_and_a_step_test_records_every_status():
    plant = Plant()
    plant.set_cells(['/a'])
    plant.start_recording('/a')
    for k in range(50):
        plant.on_status('/a', StatusSample(k / 25, 0, 10, 9, 8, -0.25, 1, 1, 0, 1, 0))
    plant.on_status('/a', StatusSample(1.0, 0, 10, 9, 8, -0.25, 1, 1, 0, 1, 0))  # not newer
    assert plant.trend('/a')['status'][-1] == (1.92, 8, 9, 10, -0.25)  # t, travel, sp, cmd, drive
    assert len(plant.recorded('/a')) == 50 and len(plant.recorded('/a', since_s=1.9)) == 2
    assert plant.recorded('/a')[0] == (0.0, 10, 9, 8)  # t, command, set point, travel
    assert len(plant.stop_recording('/a')) == 50 and plant.recorded('/a') == []


def first_order(steps, tau_s=0.1, period_s=0.04, overshoot=0.0):
    """(t, command, set point, travel) of a first-order travel (with an optional overshoot
    bump) after each (t0, from, to, hold) step."""
    samples = []
    for t0, start, end, hold in steps:
        for k in range(int(hold / period_s)):
            t = k * period_s
            bump = overshoot * (end - start) * (t / tau_s / 3) * math.exp(1 - t / tau_s / 3)
            travel = end + (start - end) * math.exp(-t / tau_s) + bump
            samples.append((t0 + t, end, end, travel))
    return samples


def test_a_step_tests_plan_is_the_acceptances_and_its_figures_come_from_the_metrics():
    plan = steptest.plan(0.25, 1.0)  # the AT63SR5's T_down
    assert [s.to_pct for s in plan] == pytest.approx([10, 20, 90, 80, 90, 20, 10])
    assert plan[0].from_pct is None and plan[1].from_pct == pytest.approx(10)
    assert sum(s.timeout_s for s in plan) < 20.0  # a fast actuator's test
    assert plan[1].timeout_s == pytest.approx(1.0 + 0.1 * 1.0 + 0.25)  # ramp, 1 T_down, 1 s
    slow = steptest.plan(None, 0.0)  # no autotune known: the slowest preset's T_down
    assert max(s.timeout_s for s in slow) == steptest.MAX_STEP_S

    samples = first_order([(0.0, 10.0, 20.0, 2.0)])
    assert steptest.step_start(samples, 20.0, -1.0) == 0.0
    assert steptest.step_start(samples, 30.0, -1.0) is None
    assert not steptest.settled(samples[:10], 20.0, 0.0)  # 0.4 s: not long enough
    assert steptest.settled(samples, 20.0, 0.0)
    step = steptest.Step(10.0, 20.0, 2.0)
    clean = steptest.figures(samples, step, 0.0, samples[-1][0])
    # in +-0.5 % of a 10 % step: exp(-t / 0.1) < 0.05 from t = 0.30 s, sampled each 0.04 s
    assert clean['settle_s'] == pytest.approx(0.32, abs=0.041) and clean['meets']
    assert clean['overshoot_pct'] == pytest.approx(0.0, abs=1e-9)
    assert clean['settle_tight_s'] > clean['settle_s']
    bumped = first_order([(0.0, 10.0, 20.0, 2.0)], overshoot=0.2)  # ~1.5 % beyond at 0.3 s
    over = steptest.figures(bumped, step, 0.0, bumped[-1][0])
    assert 1.0 < over['overshoot_pct'] < 2.0 and not over['meets']
    stuck = [(t, c, s, 15.0) for t, c, s, _x in samples]  # never gets there
    missed = steptest.figures(stuck, step, 0.0, stuck[-1][0])
    assert math.isnan(missed['settle_s']) and not missed['meets']
    assert steptest.figures(samples[:2], step, 0.0, 0.04)['problem'].startswith('fewer than 3')
    line = steptest.summary([clean, over, missed])
    assert line.startswith('1 of 3 steps meet (c), (d)') and 'a step did not settle' in line
    plot = steptest.plot_data(first_order([(5.0, 10.0, 20.0, 1.0)]))
    assert plot['t_s'][0] == 0.0 and len(plot['travel_pct']) == 25


def test_the_history_keeps_autotunes_alarms_and_the_audit_across_a_reopen(tmp_path):
    db = tmp_path / 'hmi.sqlite'
    history = History(db, clock=lambda: 1_766_000_000.0)
    history.add_autotune(
        '/a', 'bob', 'full', True, {'success': True, 't_up_s': 0.11, 't_down_s': 0.2, 'kp': 3.0}
    )
    history.add_alarm('/a', 1.0, 'leak', 'warn', True)
    history.audit('bob', ENGINEER, '/a', 'mode', '=cmd|calc', 'ok')
    history.close()
    history = History(db)
    assert history.last_autotune('/a')['kp'] == 3.0 and history.last_autotune('/b') is None
    assert history.alarms('/a')[0]['alarm'] == 'leak'
    csv = history.audit_csv().splitlines()
    assert csv[0] == 'time_utc,user,role,valve,action,detail,result'
    assert csv[1].startswith('2025-12-17T') and "'=cmd|calc" in csv[1]  # no formula
    assert math.isclose(history.autotunes('/a')[0]['t_up_s'], 0.11)


def test_signatures_are_kept_with_absent_figures_as_null_and_bounded(tmp_path, monkeypatch):
    from positioner_bringup.hmi import history as module

    db = tmp_path / 'hmi.sqlite'
    history = History(db)
    history.add_signature(
        '/a',
        'bob',
        {
            'success': True,
            'hysteresis_pct': 1.25,
            'friction_kpa': 5.0,
            'friction_n': math.nan,
            'bench_low_kpa': 40.0,
            'bench_high_kpa': 160.0,
        },
    )
    history.add_signature('/a', 'bob', {'success': False, 'message': 'refused: busy'})
    history.close()
    history = History(db)
    ok, failed = history.signatures('/a')
    assert ok['friction_kpa'] == 5.0 and ok['friction_n'] is None and ok['success'] == 1
    assert failed['message'] == 'refused: busy' and failed['hysteresis_pct'] is None
    assert history.signatures('/b') == []
    monkeypatch.setattr(module, 'MAX_ROWS', 3)
    for k in range(5):
        history.add_signature('/a', 'bob', {'success': True, 'friction_kpa': float(k)})
    assert [s['friction_kpa'] for s in history.signatures('/a')] == [2.0, 3.0, 4.0]


def test_a_history_file_of_an_older_hmi_gets_the_new_columns(tmp_path):
    import sqlite3

    db = tmp_path / 'old.sqlite'
    old = sqlite3.connect(db)
    old.execute(
        'CREATE TABLE autotunes (id INTEGER PRIMARY KEY, at_s, valve, user, method, '
        'success, message, t_up_s, t_down_s, kp, ti_s, td_s, tr_s, applied)'
    )
    old.execute("INSERT INTO autotunes (at_s, valve, success, kp) VALUES (1.0, '/a', 1, 2.5)")
    old.commit()
    old.close()
    history = History(db)
    assert history.last_autotune('/a')['kp'] == 2.5
    history.add_autotune('/a', 'bob', 'full', True, {'success': True, 'kp': 3.0, 'x2_mm': 20.0})
    assert [(a['kp'], a['x2_mm']) for a in history.autotunes('/a')] == [(2.5, None), (3.0, 20.0)]
