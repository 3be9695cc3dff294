"""`positioner hmi` at the HTTP level, on a fake plant (no ROS): who may write what (401, 403, the
CSRF token), the slowed sign-in, the refusals with their reasons, the audit, bounded bodies, and
the history kept across a restart of the HMI on the same database."""

from __future__ import annotations

import asyncio
import concurrent.futures
import math
import time

import pytest
from aiohttp.test_utils import TestClient, TestServer

from positioner_bringup.hmi import auth
from positioner_bringup.hmi.auth import ENGINEER, OPERATOR, Credentials, User, hash_password
from positioner_bringup.hmi.history import History
from positioner_bringup.hmi.model import Plant, StatusSample
from positioner_bringup.hmi.web import make_app

RESULT = {
    'success': True,
    'message': 'ok',
    'x1_mm': 0.0,
    'x2_mm': 20.0,
    't_up_s': 0.11,
    't_down_s': 0.21,
    'kp': 4.25,
    'ti_s': 1.0,
    'td_s': 0.01,
    'tr_s': 0.5,
    'duration_s': 3.0,
    'controller_mode': 'auto',
}


def done(value=''):
    future = concurrent.futures.Future()
    future.set_result(value)
    return future


class FakeBackend:
    """A plant of one cell /valve_01 whose writes succeed, and whose autotune ends when told."""

    def __init__(self) -> None:
        self.plant = Plant()
        self.plant.set_cells(['/valve_01'])
        self.status(mode=0, command=math.nan)  # a controller before its first command
        self.calls: list[tuple] = []
        self.result: concurrent.futures.Future = concurrent.futures.Future()

    def status(self, mode: int = 0, command: float = 0.0) -> None:
        self.plant.on_status(
            '/valve_01',
            StatusSample(time.time(), mode, command, command, 0.0, 0.0, 9.6, 61, 0.07, 15.2, 0),
        )

    def publish_setpoint(self, namespace, value):
        self.calls.append(('setpoint', namespace, value))
        self.status(command=value)
        return done()

    def set_parameters(self, namespace, values):
        self.calls.append(('parameters', namespace, values))
        return done('write protected: setting kp refused' if 'kp' in values else '')

    def start_autotune(self, namespace, method, apply):
        self.calls.append(('autotune', namespace, method, apply))
        self.plant.update_job(namespace, step={'step': 1, 'name': 'x1', 'travel_pct': None})
        return done(), self.result

    def cancel_autotune(self, namespace):
        return done()

    def watch_state(self, namespace, watching):
        pass


USERS = {
    'ann': User('ann', OPERATOR, hash_password('ann pass')),
    'bob': User('bob', ENGINEER, hash_password('bob pass')),
}


class Hmi:
    """One HMI on a fake backend, served on a free port of 127.0.0.1, with a client per user."""

    def __init__(self, db, backend=None) -> None:
        self.backend = backend or FakeBackend()
        self.history = History(db)
        self.app = make_app(self.backend, self.history, Credentials(users=USERS))

    async def __aenter__(self):
        self.server = TestServer(self.app, host='127.0.0.1')
        await self.server.start_server()
        return self

    async def client(self) -> TestClient:
        client = TestClient(self.server)
        await client.start_server()
        return client

    async def signed_in(self, name: str) -> tuple[TestClient, str]:
        client = await self.client()
        response = await client.post('/api/login', json={'name': name, 'password': f'{name} pass'})
        assert response.status == 200, await response.text()
        return client, (await response.json())['csrf']

    async def __aexit__(self, *exc):
        await self.server.close()
        self.history.close()


def run(coroutine):
    return asyncio.run(coroutine)


def test_an_unauthenticated_write_is_401_and_changes_nothing(tmp_path):
    async def main():
        async with Hmi(tmp_path / 'h.sqlite') as hmi:
            client = await hmi.client()
            for path, body in (('autotune', {'method': 'quick'}), ('setpoint', {'value': 40})):
                response = await client.post(f'/api/valve/valve_01/{path}', json=body)
                assert response.status == 401, path
                assert 'sign in' in (await response.json())['error']
            assert hmi.backend.calls == []
            viewed = await client.get('/api/cells')  # viewing needs nobody
            assert viewed.status == 200 and (await viewed.json())['cells'][0]['namespace']
            await client.close()

    run(main())


def test_an_operators_autotune_is_403_and_audited(tmp_path):
    async def main():
        async with Hmi(tmp_path / 'h.sqlite') as hmi:
            client, csrf = await hmi.signed_in('ann')
            response = await client.post(
                '/api/valve/valve_01/autotune', json={}, headers={'X-CSRF-Token': csrf}
            )
            assert response.status == 403
            assert 'needs the role engineer' in (await response.json())['error']
            assert hmi.backend.calls == []
            entry = hmi.history.audit_log()[-1]
            assert (entry['user'], entry['action']) == ('ann', 'autotune')
            assert entry['result'].startswith('refused: autotune needs the role engineer')
            ok = await client.post(
                '/api/valve/valve_01/setpoint', json={'value': 40}, headers={'X-CSRF-Token': csrf}
            )
            assert ok.status == 200, await ok.text()
            assert hmi.history.audit_log()[-1]['detail'] == 'set point 40 %'
            await client.close()

    run(main())


def test_a_write_without_its_csrf_token_is_403(tmp_path):
    async def main():
        async with Hmi(tmp_path / 'h.sqlite') as hmi:
            client, csrf = await hmi.signed_in('bob')
            for headers in ({}, {'X-CSRF-Token': csrf[:-1] + 'x'}):
                response = await client.post(
                    '/api/valve/valve_01/setpoint', json={'value': 40}, headers=headers
                )
                assert response.status == 403
                assert 'CSRF' in (await response.json())['error']
            assert hmi.backend.calls == []
            await client.close()

    run(main())


def test_a_wrong_password_is_refused_after_a_delay_that_grows(tmp_path):
    async def main():
        async with Hmi(tmp_path / 'h.sqlite') as hmi:
            client = await hmi.client()
            took = []
            for _ in range(2):
                started = time.monotonic()
                response = await client.post(
                    '/api/login', json={'name': 'bob', 'password': 'guess'}
                )
                took.append(time.monotonic() - started)
                assert response.status == 401 and 'positioner_hmi_session' not in response.cookies
            assert took[0] >= auth.FAILED_SIGNIN_DELAY_S
            assert took[1] >= 2 * auth.FAILED_SIGNIN_DELAY_S
            session = await (await client.get('/api/session')).json()
            assert session['user'] is None
            await client.close()

    run(main())


def test_refusals_come_back_with_their_reason(tmp_path):
    async def main():
        async with Hmi(tmp_path / 'h.sqlite') as hmi:
            client, csrf = await hmi.signed_in('bob')
            headers = {'X-CSRF-Token': csrf}
            written = await client.post(
                '/api/valve/valve_01/settings', json={'kp': 3.0}, headers=headers
            )
            assert written.status == 409
            assert (await written.json())['error'].startswith('write protected:')
            hmi.backend.status(mode=2)  # out_of_service
            response = await client.post(
                '/api/valve/valve_01/setpoint', json={'value': 10}, headers=headers
            )
            assert response.status == 409 and 'out_of_service' in (await response.json())['error']
            big = await client.post(
                '/api/valve/valve_01/mode',
                data=b'{"mode": "' + b'x' * 20_000 + b'"}',
                headers={**headers, 'Content-Type': 'application/json'},
            )
            assert big.status == 413
            bad = await client.post(
                '/api/valve/valve_01/mode',
                data=b'{"mode": "secret-file-content',
                headers={**headers, 'Content-Type': 'application/json'},
            )
            assert bad.status == 400 and 'secret' not in await bad.text()
            unknown = await client.post(
                '/api/valve/nope/mode', json={'mode': 'auto'}, headers=headers
            )
            assert unknown.status == 404
            await client.close()

    run(main())


def test_an_autotune_is_kept_in_the_history_across_a_restart_of_the_hmi(tmp_path):
    db = tmp_path / 'h.sqlite'

    async def first():
        async with Hmi(db) as hmi:
            client, csrf = await hmi.signed_in('bob')
            response = await client.post(
                '/api/valve/valve_01/autotune',
                json={'method': 'quick', 'apply': True},
                headers={'X-CSRF-Token': csrf},
            )
            assert response.status == 202, await response.text()
            again = await client.post(
                '/api/valve/valve_01/autotune', json={}, headers={'X-CSRF-Token': csrf}
            )
            assert again.status == 409 and 'running' in (await again.json())['error']
            hmi.backend.result.set_result(RESULT)
            for _ in range(200):
                job = (await (await client.get('/api/valve/valve_01')).json())['job']
                if job['state'] == 'done':
                    break
                await asyncio.sleep(0.01)
            assert job['result']['kp'] == 4.25 and job['steps'][0]['name'] == 'x1'
            await client.close()

    async def second():
        async with Hmi(db) as hmi:
            client = await hmi.client()
            history = await (await client.get('/api/valve/valve_01/history')).json()
            assert [a['kp'] for a in history['autotunes']] == [4.25]
            cells = await (await client.get('/api/cells')).json()
            assert cells['cells'][0]['last_autotune']['t_up_s'] == 0.11
            audit = await (await client.get('/audit.csv')).text()
            assert 'bob,engineer,/valve_01,autotune,"quick, apply",started' in audit
            assert 'autotune result,quick,"ok: T_up 0.110 s, T_down 0.210 s, kp 4.25"' in audit
            await client.close()

    run(first())
    run(second())


def test_pages_and_assets_are_served_locally_with_a_strict_policy(tmp_path):
    async def main():
        async with Hmi(tmp_path / 'h.sqlite') as hmi:
            client = await hmi.client()
            for path in ('/', '/valve/valve_01', '/valve/valve_01/history', '/audit', '/login'):
                response = await client.get(path)
                assert response.status == 200, path
                policy = response.headers['Content-Security-Policy']
                assert "script-src 'self'" in policy and 'http' not in await response.text()
            for name in ('uPlot.iife.min.js', 'uPlot.min.css', 'LICENSE.uPlot', 'app.js'):
                assert (await client.get(f'/static/{name}')).status == 200
            assert (await client.get('/static/..%2Fweb.py')).status == 404
            valve = await (await client.get('/api/valve/valve_01')).json()  # NaN: null
            assert valve['row']['command_pct'] is None
            assert valve['trend']['status'][0][3] is None
            await client.close()

    run(main())


@pytest.mark.parametrize(
    ('argv', 'message'),
    [
        (['--host', '0.0.0.0'], '--host 0.0.0.0 would let anyone who reaches it sign in'),
        (['--host', '192.168.1.5'], 'give --users FILE'),
        (['--host', 'localhost'], "--host 'localhost' is not an IP address"),
        (['--port', '70000'], '--port must be in [0, 65535]'),
        (['-n', '1bad'], "namespace '1bad' is not a ROS namespace"),
        (['--users', '/nonexistent/users'], '/nonexistent/users: cannot read it'),
    ],
)
def test_a_start_it_cannot_make_safely_is_refused_in_one_line(capsys, argv, message):
    from positioner_bringup.cli import main

    assert main(['hmi', *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith('positioner hmi: ') and message in err and err.count('\n') == 1, err


def test_a_users_file_with_a_bad_line_is_refused_without_quoting_it(capsys, tmp_path):
    from positioner_bringup.cli import main

    users = tmp_path / 'users'
    users.write_text('ann operator my-secret-password\n')
    assert main(['hmi', '--users', str(users)]) == 2
    err = capsys.readouterr().err
    assert 'line 1: the hash is not a scrypt' in err and 'my-secret' not in err, err
