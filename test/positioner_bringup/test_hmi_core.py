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
from positioner_bringup.hmi.history import History
from positioner_bringup.hmi.model import AutotuneJob, Plant, StatusSample, refusal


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
    plant.start_job(AutotuneJob('/a', 'bob', 'quick', True, 0.0))
    plant.update_job('/a', state='done', result={'success': True})
    assert refusal(plant.row('/a'), 'setpoint') == ''  # the result is in before the diagnostics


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
