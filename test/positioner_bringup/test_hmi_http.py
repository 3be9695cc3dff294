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
from positioner_bringup.commands.signature import FIELDS as SIGNATURE_FIELDS
from positioner_bringup.hmi.model import Plant, StatusSample, done_future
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
SIGNATURE = dict.fromkeys(SIGNATURE_FIELDS, math.nan) | {
    'success': True,
    'message': 'ok',
    'hysteresis_pct': 1.5,
    'friction_kpa': 6.25,
    'friction_n': 19.5,
    'bench_low_kpa': 40.0,
    'bench_high_kpa': 160.0,
    'absent_reason': '',
    'controller_mode': 'auto',
    'plot': {
        branch: {'travel_pct': [0.0, 50.0, 100.0], 'pressure_kpa': [40.0, 100.0, 160.0]}
        for branch in ('rising', 'falling')
    },
}


class FakeBackend:
    """A plant of one cell /valve_01 whose writes succeed, and whose autotune and signature end
    when told."""

    def __init__(self) -> None:
        self.plant = Plant()
        self.plant.set_cells(['/valve_01'])
        self.mode, self.command, self.travel = 0, math.nan, 0.0  # before its first command
        self.status()
        self.calls: list[tuple] = []
        self.result: concurrent.futures.Future = concurrent.futures.Future()
        self.signature: concurrent.futures.Future = concurrent.futures.Future()

    def status(self, mode: int | None = None, command: float | None = None) -> None:
        """A status of the valve, with the mode and command given (else the last ones)."""
        self.mode = self.mode if mode is None else mode
        self.command = self.command if command is None else command
        self.plant.on_status(
            '/valve_01',
            StatusSample(
                time.time(),
                self.mode,
                self.command,
                self.command,
                self.travel,
                0.0,
                9.6,
                61,
                0.07,
                15.2,
                0,
            ),
        )

    async def follow(self, stop: asyncio.Event, tau_s: float = 0.1) -> None:
        """A controller in AUTO at 25 Hz whose travel follows the command, first order."""
        last = time.monotonic()
        while not stop.is_set():
            await asyncio.sleep(0.04)
            now = time.monotonic()
            if self.mode == 0 and math.isfinite(self.command):
                self.travel = self.command + (self.travel - self.command) * math.exp(
                    -(now - last) / tau_s
                )
            last = now
            self.status()

    def publish_setpoint(self, namespace, value):
        self.calls.append(('setpoint', namespace, value))
        self.status(command=value)
        return done_future()

    def set_parameters(self, namespace, values):
        self.calls.append(('parameters', namespace, values))
        return done_future('write protected: setting kp refused' if 'kp' in values else '')

    def start_autotune(self, namespace, method, apply):
        self.calls.append(('autotune', namespace, method, apply))
        self.plant.update_job(namespace, step={'step': 1, 'name': 'x1', 'travel_pct': None})
        return done_future(), self.result

    def cancel_autotune(self, namespace):
        return done_future()

    def start_signature(self, namespace, ramp_kpa_s, area_cm2):
        self.calls.append(('signature', namespace, ramp_kpa_s, area_cm2))
        return done_future(), self.signature

    def cancel_signature(self, namespace):
        self.calls.append(('cancel signature', namespace))
        return done_future()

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

    async def job_when(self, client: TestClient, predicate, timeout_s: float = 60.0) -> dict:
        """The valve's job once ``predicate(job)`` holds."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            job = (await (await client.get('/api/valve/valve_01')).json())['job']
            if predicate(job):
                return job
            await asyncio.sleep(0.01)
        raise AssertionError(f'not within {timeout_s:g} s: {job}')

    async def job_done(self, client: TestClient) -> dict:
        return await self.job_when(client, lambda job: job['state'] == 'done')

    async def __aexit__(self, *exc):
        await self.server.close()
        self.history.close()


async def write(client: TestClient, csrf: str | None, action: str, body: dict):
    """POST ``body`` to the valve's ``action`` with the CSRF token (none if None): (status, the
    JSON answer)."""
    headers = {} if csrf is None else {'X-CSRF-Token': csrf}
    response = await client.post(f'/api/valve/valve_01/{action}', json=body, headers=headers)
    return response.status, await response.json()


def run(coroutine):
    return asyncio.run(coroutine)


def test_an_unauthenticated_write_is_401_and_changes_nothing(tmp_path):
    async def main():
        async with Hmi(tmp_path / 'h.sqlite') as hmi:
            client = await hmi.client()
            for path, body in (
                ('autotune', {'method': 'quick'}),
                ('setpoint', {'value': 40}),
                ('signature', {'ramp_kpa_s': 100.0}),
                ('steptest', {}),
            ):
                status, answer = await write(client, None, path, body)
                assert status == 401, path
                assert 'sign in' in answer['error']
            assert hmi.backend.calls == [] and hmi.history.audit_log() == []
            viewed = await client.get('/api/cells')  # viewing needs nobody
            assert viewed.status == 200 and (await viewed.json())['cells'][0]['namespace']
            await client.close()

    run(main())


def test_an_operators_autotune_is_403_and_audited(tmp_path):
    async def main():
        async with Hmi(tmp_path / 'h.sqlite') as hmi:
            client, csrf = await hmi.signed_in('ann')
            for action in ('autotune', 'signature', 'steptest'):
                status, answer = await write(client, csrf, action, {})
                assert status == 403
                assert 'needs the role engineer' in answer['error']
                entry = hmi.history.audit_log()[-1]
                assert (entry['user'], entry['action']) == ('ann', action)
                assert entry['result'].startswith(f'refused: {action} needs the role engineer')
            assert hmi.backend.calls == []
            status, answer = await write(client, csrf, 'setpoint', {'value': 40})
            assert status == 200, answer
            assert hmi.history.audit_log()[-1]['detail'] == 'set point 40 %'
            await client.close()

    run(main())


def test_a_write_without_its_csrf_token_is_403(tmp_path):
    async def main():
        async with Hmi(tmp_path / 'h.sqlite') as hmi:
            client, csrf = await hmi.signed_in('bob')
            for action, body in (
                ('setpoint', {'value': 40}),
                ('signature', {}),
                ('steptest', {}),
            ):
                for token in (None, csrf[:-1] + 'x'):
                    status, answer = await write(client, token, action, body)
                    assert status == 403 and 'CSRF' in answer['error'], (action, answer)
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
            status, answer = await write(client, csrf, 'autotune', {'method': 'quick'})
            assert status == 202, answer
            status, answer = await write(client, csrf, 'autotune', {})
            assert status == 409 and 'running' in answer['error']
            hmi.backend.result.set_result(RESULT)
            job = await hmi.job_done(client)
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
            assert (
                'autotune result,"quick, apply","ok: T_up 0.110 s, T_down 0.210 s, kp 4.25"'
                in audit
            )
            await client.close()

    run(first())
    run(second())


def test_a_signature_shows_its_result_and_plot_and_is_kept_across_a_restart(tmp_path):
    db = tmp_path / 'h.sqlite'

    async def first():
        async with Hmi(db) as hmi:
            hmi.backend.plant.on_diagnostic(
                '/valve_01/actuator_sim: actuator', 0, 'ok', {}, 'R250 Polna'
            )
            client, csrf = await hmi.signed_in('bob')
            status, answer = await write(client, csrf, 'signature', {'ramp_kpa_s': 'fast'})
            assert status == 400 and 'ramp_kpa_s must be a number' in answer['error']
            status, answer = await write(client, csrf, 'signature', {'ramp_kpa_s': 50})
            assert status == 202, answer
            assert hmi.backend.calls == [('signature', '/valve_01', 50.0, 250.0)]  # the preset's
            assert all(isinstance(value, float) for value in hmi.backend.calls[0][2:])
            for action, body in (('autotune', {}), ('signature', {}), ('setpoint', {'value': 5})):
                status, answer = await write(client, csrf, action, body)
                assert status == 409 and 'a signature test' in answer['error'], answer
            job = (await (await client.get('/api/valve/valve_01')).json())['job']
            assert (job['kind'], job['state'], job['has_plot']) == ('signature', 'running', False)
            assert await write(client, csrf, 'cancel', {}) == (
                200,
                {'result': 'ok', 'job': {**job, 'state': 'cancelling'}},
            )
            assert hmi.backend.calls[-1] == ('cancel signature', '/valve_01')
            hmi.backend.signature.set_result(dict(SIGNATURE))
            job = await hmi.job_done(client)
            assert job['result']['friction_kpa'] == 6.25 and job['has_plot']
            assert 'plot' not in job['result']  # sent once, on its own
            plot = await (await client.get('/api/valve/valve_01/plot')).json()
            assert plot['id'] == job['id'] and plot['rising']['pressure_kpa'] == [40, 100, 160]
            await client.close()

    async def second():
        async with Hmi(db) as hmi:
            client = await hmi.client()
            history = await (await client.get('/api/valve/valve_01/history')).json()
            [kept] = history['signatures']
            assert kept['user'] == 'bob' and kept['success'] == 1
            assert math.isclose(kept['friction_n'], 19.5) and kept['bench_high_kpa'] == 160.0
            assert (await client.get('/api/valve/valve_01/plot')).status == 404  # not kept
            audit = [(a['action'], a['result']) for a in hmi.history.audit_log()]
            assert audit == [
                ('signature', 'started'),
                (
                    'autotune',
                    'refused: a signature test is running on /valve_01: wait for it or cancel it',
                ),
                (
                    'signature',
                    'refused: a signature test is running on /valve_01: wait for it or cancel it',
                ),
                (
                    'setpoint',
                    'refused: a signature test is running on /valve_01: wait for it or cancel it',
                ),
                ('cancel', 'ok'),
                ('signature result', 'ok: hysteresis 1.50 %, friction 6.25 kPa'),
            ]
            await client.close()

    run(first())
    run(second())


def test_a_step_test_steps_measures_and_restores_the_set_point(tmp_path):
    async def main():
        async with Hmi(tmp_path / 'h.sqlite') as hmi:
            client, csrf = await hmi.signed_in('bob')
            status, answer = await write(client, csrf, 'steptest', {})
            assert status == 409 and 'no set point yet' in answer['error']
            stop = asyncio.Event()
            plant = asyncio.get_running_loop().create_task(hmi.backend.follow(stop))
            try:
                assert (await write(client, csrf, 'setpoint', {'value': 42.5}))[0] == 200
                hmi.backend.status(mode=1)  # manual
                status, answer = await write(client, csrf, 'steptest', {})
                assert status == 409 and 'set the mode to auto' in answer['error']
                hmi.backend.status(mode=0)
                status, answer = await write(client, csrf, 'steptest', {})
                assert status == 202, answer
                job = await hmi.job_done(client)
                assert job['result']['success'], job['result']
                steps = job['result']['steps']
                assert [(s['from_pct'], s['to_pct']) for s in steps] == [
                    (10, 20),
                    (20, 90),
                    (90, 80),
                    (80, 90),
                    (90, 20),
                    (20, 10),
                ]
                for step in steps:  # first order, 0.1 s: no overshoot, in 0.5 % in ~0.5 s
                    assert step['meets'] and step['overshoot_pct'] < 0.01, step
                    assert 0.0 < step['settle_s'] < 1.5 and abs(step['ss_error_pct']) < 0.05
                assert job['result']['message'].endswith('set point 42.5 % restored')
                assert hmi.backend.command == 42.5
                sent = [c[2] for c in hmi.backend.calls if c[0] == 'setpoint']
                assert sent[1:] == [10, 20, 90, 80, 90, 20, 10, 42.5]
                plot = await (await client.get('/api/valve/valve_01/plot')).json()
                assert max(plot['travel_pct']) > 85 and plot['t_s'][0] == 0.0

                # cancelled during its second step: the set point of before again
                status, answer = await write(client, csrf, 'steptest', {})
                assert status == 202, answer
                await hmi.job_when(client, lambda job: len(job['steps']) >= 2)
                assert (await write(client, csrf, 'cancel', {}))[0] == 200
                job = await hmi.job_done(client)
                assert not job['result']['success']
                assert job['result']['message'] == 'cancelled; set point 42.5 % restored'
                assert hmi.backend.command == 42.5
            finally:
                stop.set()
                await plant
            audit = [(a['action'], a['result'][:9]) for a in hmi.history.audit_log()]
            assert audit[-2:] == [('cancel', 'ok'), ('steptest result', 'failed: c')]
            await client.close()

    async def stopped():  # the HMI stopped during a step test: the set point of before again
        backend = FakeBackend()
        stop = asyncio.Event()
        plant = asyncio.get_running_loop().create_task(backend.follow(stop))
        try:
            async with Hmi(tmp_path / 'h.sqlite', backend) as hmi:
                client, csrf = await hmi.signed_in('bob')
                assert (await write(client, csrf, 'setpoint', {'value': 33.0}))[0] == 200
                assert (await write(client, csrf, 'steptest', {}))[0] == 202
                await hmi.job_when(client, lambda job: len(job['steps']) >= 2)
                await client.close()
            assert backend.command == 33.0
        finally:
            stop.set()
            await plant

    run(main())
    run(stopped())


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
