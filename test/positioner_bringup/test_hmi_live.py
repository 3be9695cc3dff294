"""`positioner hmi` over real HTTP on live cells, signed in from a users file: an operator's set
point reaches the controller, an autotune, a signature or a step test is not an operator's, a step
test needs AUTO, out_of_service refuses set points and experiments with the reason, and a
write-protected cell's refusal comes back with its own."""

from __future__ import annotations

import http.cookiejar
import json
import subprocess
import urllib.error
import urllib.request
import uuid

import pytest
from hmi_process import start_hmi

from positioner_bringup.hmi.auth import ENGINEER, OPERATOR, add_user
from positioner_runtime.processes import stop_processes

pytestmark = pytest.mark.ros

START_S = 60.0


class Client:
    """One browser's worth of HTTP: its cookies and its CSRF token."""

    def __init__(self, url: str) -> None:
        self.url, self.csrf = url, ''
        self.opener = urllib.request.build_opener(
            urllib.request.HTTPCookieProcessor(http.cookiejar.CookieJar())
        )

    def request(self, path: str, body: dict | None = None) -> tuple[int, dict]:
        data = None if body is None else json.dumps(body).encode()
        request = urllib.request.Request(
            self.url + path,
            data=data,
            headers={'Content-Type': 'application/json', 'X-CSRF-Token': self.csrf},
        )
        try:
            with self.opener.open(request, timeout=30) as response:
                return response.status, json.load(response)
        except urllib.error.HTTPError as err:
            return err.code, json.load(err)

    def sign_in(self, name: str) -> None:
        status, answer = self.request('/api/login', {'name': name, 'password': f'{name} pw'})
        assert status == 200, answer
        self.csrf = answer['csrf']


@pytest.fixture
def live(tmp_path):
    """``live(*plant_options, actuator=...)``: a plant of one cell and an HMI of it with the
    users ann (operator) and bob (engineer); (the HMI's url, the cell's namespace, the plant's
    process)."""
    users = tmp_path / 'users'
    add_user(users, 'ann', OPERATOR, 'ann pw')
    add_user(users, 'bob', ENGINEER, 'bob pw')
    started = []

    def start(*options: str, actuator: str = 'AT63SR5 Air Torque'):
        scope = f'/l{uuid.uuid4().hex[:6]}'
        plant_file = tmp_path / f'{scope[1:]}.yaml'
        plant_file.write_text(f'{scope[1:]}/valve: {actuator}\n')
        started.append(
            subprocess.Popen(
                ['positioner', 'plant', '--file', str(plant_file), *options],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
        )
        hmi, url, _token = start_hmi(
            ['-n', scope, '--users', str(users), '--db', str(tmp_path / f'{scope[1:]}.sqlite')],
            tmp_path / f'{scope[1:]}.log',
        )
        started.append(hmi)
        return url, f'{scope}/valve', started[-2]

    yield start
    stop_processes(reversed(started))


def row_when(client: Client, namespace: str, wait, predicate) -> dict:
    rows: list[dict] = []

    def found() -> bool:
        rows[:] = [
            r for r in client.request('/api/cells')[1]['cells'] if r['namespace'] == namespace
        ]
        return bool(rows) and predicate(rows[0])

    assert wait(found, START_S), rows
    return rows[0]


def started(client: Client, path: str, body: dict, wait) -> tuple[int, dict]:
    """POST an experiment until the HMI has found the cell's action server: until then it answers
    409 "no ... action at", which on a loaded host came after the status showed the cell up (seen
    with another core busy). Any other answer ends the wait; the last one."""
    answers: list[tuple[int, dict]] = []

    def answered() -> bool:
        answers.append(client.request(path, body))
        status, answer = answers[-1]
        return not (status == 409 and ' action at ' in answer.get('error', ''))

    assert wait(answered, START_S, poll_s=0.5), answers[-1]
    return answers[-1]


def test_roles_and_out_of_service_on_a_live_cell(live, wait):
    url, valve, plant = live()
    ann, bob = Client(url), Client(url)
    row_when(ann, valve, wait, lambda r: r['mode'] == 'auto' and r['actuator'])
    ann.sign_in('ann')
    bob.sign_in('bob')
    api = f'/api/valve{valve}'
    assert ann.request(f'{api}/setpoint', {'value': 30.0}) == (
        200,
        {'result': 'ok', 'job': None},
    )
    assert row_when(ann, valve, wait, lambda r: r['command_pct'] == 30.0)
    for action in ('autotune', 'signature', 'steptest'):
        status, answer = ann.request(f'{api}/{action}', {})
        assert status == 403 and 'needs the role engineer' in answer['error'], action
    assert ann.request(f'{api}/mode', {'mode': 'manual'})[0] == 200
    row_when(ann, valve, wait, lambda r: r['mode'] == 'manual')
    status, answer = bob.request(f'{api}/steptest', {})
    assert status == 409 and 'set the mode to auto' in answer['error'], answer
    assert ann.request(f'{api}/mode', {'mode': 'out_of_service'})[0] == 200
    row_when(ann, valve, wait, lambda r: r['mode'] == 'out_of_service')
    status, answer = ann.request(f'{api}/setpoint', {'value': 40.0})
    assert status == 409 and 'out_of_service' in answer['error']
    for action in ('autotune', 'signature', 'steptest'):
        status, answer = bob.request(f'{api}/{action}', {})
        assert status == 409 and 'out_of_service' in answer['error'], action
    assert ann.request(f'{api}/mode', {'mode': 'auto'})[0] == 200
    audit = ann.request('/api/audit')[1]['audit']
    assert [(a['user'], a['action'], a['result'][:7]) for a in audit] == [
        ('ann', 'setpoint', 'ok'),
        ('ann', 'autotune', 'refused'),
        ('ann', 'signature', 'refused'),
        ('ann', 'steptest', 'refused'),
        ('ann', 'mode', 'ok'),
        ('bob', 'steptest', 'refused'),
        ('ann', 'mode', 'ok'),
        ('ann', 'setpoint', 'refused'),
        ('bob', 'autotune', 'refused'),
        ('bob', 'signature', 'refused'),
        ('bob', 'steptest', 'refused'),
        ('ann', 'mode', 'ok'),
    ]
    stop_processes([plant])  # the cell leaves the domain: its row goes
    assert wait(lambda: ann.request('/api/cells')[1]['cells'] == [], START_S)
    assert ann.request(f'{api}/setpoint', {'value': 10.0})[0] == 404


def test_a_write_protected_cell_refuses_with_its_own_reason(live, wait):
    url, valve, _plant = live('--write-protect')
    bob = Client(url)
    row_when(bob, valve, wait, lambda r: r['write_protect'] and r['mode'] == 'auto')
    bob.sign_in('bob')
    api = f'/api/valve{valve}'
    status, answer = bob.request(f'{api}/mode', {'mode': 'manual'})
    assert status == 409 and answer['error'].startswith('write protected: setting mode'), answer
    status, answer = bob.request(f'{api}/settings', {'kp': 2.0})
    assert status == 409 and answer['error'].startswith('write protected: setting kp'), answer
    for action in ('autotune', 'signature', 'steptest'):
        status, answer = bob.request(f'{api}/{action}', {})
        assert status == 409 and answer['error'].startswith('write protected:'), answer
    assert bob.request(f'{api}/setpoint', {'value': 20.0})[0] == 200  # stays operable


def test_an_autotune_and_a_signature_cancelled_from_the_hmi_end_as_cancelled_and_are_kept(
    live, wait
):
    url, valve, _plant = live(actuator='R1-400 Polna')  # its autotune takes about 20 s
    bob = Client(url)
    row_when(bob, valve, wait, lambda r: r['mode'] == 'auto' and r['actuator'])
    bob.sign_in('bob')
    api = f'/api/valve{valve}'
    status, answer = started(bob, f'{api}/autotune', {'method': 'full', 'apply': True}, wait)
    assert status == 202, answer

    def job() -> dict:
        return bob.request(api)[1]['job']

    assert wait(lambda: len(job()['steps']) >= 2, 30.0), job()
    status, answer = bob.request(f'{api}/setpoint', {'value': 10.0})
    assert status == 409 and 'an autotune is running' in answer['error']
    assert bob.request(f'{api}/cancel', {})[0] == 200
    assert wait(lambda: job()['state'] == 'done', 30.0), job()
    assert not job()['result']['success']
    kept = bob.request(f'{api}/history')[1]['autotunes']
    assert [a['success'] for a in kept] == [False]
    assert row_when(bob, valve, wait, lambda r: r['mode'] == 'auto')  # restored by the cell

    # a signature at the default ramp (the supply over 60 s: minutes), cancelled once the cell
    # has taken the controller to MANUAL for it
    status, answer = bob.request(f'{api}/signature', {})
    assert status == 202, answer
    assert job()['kind'] == 'signature'
    row_when(bob, valve, wait, lambda r: r['mode'] == 'manual')
    assert bob.request(f'{api}/cancel', {})[0] == 200
    assert wait(lambda: job()['state'] == 'done', 30.0), job()
    result = job()['result']
    assert not result['success'] and 'cancel' in result['message'], result
    assert row_when(bob, valve, wait, lambda r: r['mode'] == 'auto')  # restored by the cell
    [signature] = bob.request(f'{api}/history')[1]['signatures']
    assert not signature['success'] and signature['friction_kpa'] is None
    audit = [(a['action'], a['result'][:6]) for a in bob.request('/api/audit')[1]['audit']]
    assert audit[-3:] == [
        ('signature', 'starte'),
        ('cancel', 'ok'),
        ('signature result', 'failed'),
    ]
