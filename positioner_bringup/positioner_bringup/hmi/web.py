"""The HMI's aiohttp shell: pages, JSON, Server-Sent Events and the writes, each write checked by
:func:`positioner_bringup.hmi.auth.authorize` on the server and entered in the audit log.

It talks to the plant through a :class:`Backend` (the rclpy shell, or a fake in the tests) whose
calls run in the ROS thread and answer with ``concurrent.futures.Future``; reads come from the
thread-safe :class:`~positioner_bringup.hmi.model.Plant`. The browser is served at its own pace:
each event stream sends a snapshot every OVERVIEW_PERIOD_S (VALVE_PERIOD_S) if anything changed,
never one message per status, so a slow client costs nothing but its own socket.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import json
import math
import sys
import time
from collections.abc import Callable
from importlib import resources
from typing import Protocol

from aiohttp import web

from positioner_bringup.hmi.auth import (
    Credentials,
    Session,
    Sessions,
    SignInThrottle,
    authorize,
)
from positioner_bringup.hmi import steptest
from positioner_bringup.hmi.history import History
from positioner_bringup.hmi.model import MODES, Job, Plant, done_future, refusal
from positioner_sim.presets import load_preset, preset_names

#: Request bodies are a few fields of JSON.
MAX_BODY_BYTES = 16 * 1024
OVERVIEW_PERIOD_S = 0.25
VALVE_PERIOD_S = 0.2
#: Event streams open at once (each is a coroutine and a socket).
MAX_STREAMS = 64
#: Sign-ins checked at once (each a scrypt of 16 MiB in a worker thread).
MAX_SIGNIN_CHECKS = 4
#: How long a cell may take to answer a write or accept a goal.
ANSWER_WAIT_S = 10.0
#: How long a set point may take to show in the cell's status, published again each RESEND_S.
SETPOINT_CONFIRM_S = 3.0
SETPOINT_RESEND_S = 0.5
COOKIE = 'positioner_hmi_session'
SETTINGS = ('kp', 'ti_s', 'td_s', 'tr_s')
#: A signature's ramp rate at most (kPa/s): the whole supply in well under a second.
MAX_RAMP_KPA_S = 10_000.0
#: How often a step test looks at the recorded travel.
STEP_POLL_S = 0.05
#: How long a stopping HMI waits for its step tests to send back their set points.
RESTORE_WAIT_S = SETPOINT_CONFIRM_S + 1.0
STATIC_FILES = {
    'uPlot.iife.min.js': 'application/javascript',
    'uPlot.min.css': 'text/css',
    'app.js': 'application/javascript',
    'style.css': 'text/css',
    'LICENSE.uPlot': 'text/plain',
}
PAGES = ('overview', 'valve', 'history', 'audit', 'login')
SECURITY_HEADERS = {
    'Content-Security-Policy': "default-src 'self'; script-src 'self'; style-src 'self' "
    "'unsafe-inline'; img-src 'self' data:; frame-ancestors 'none'; form-action 'self'",
    'X-Content-Type-Options': 'nosniff',
    'X-Frame-Options': 'DENY',
    'Referrer-Policy': 'no-referrer',
}


class Backend(Protocol):
    """What the web shell asks of the plant; each call answers '' (done) or why not."""

    plant: Plant

    def publish_setpoint(self, namespace: str, value: float) -> concurrent.futures.Future: ...

    def set_parameters(self, namespace: str, values: dict) -> concurrent.futures.Future: ...

    def start_autotune(
        self, namespace: str, method: str, apply: bool
    ) -> tuple[concurrent.futures.Future, concurrent.futures.Future]:
        """(accepted: '' or the reason, result: the Autotune result fields)."""

    def cancel_autotune(self, namespace: str) -> concurrent.futures.Future: ...

    def start_signature(
        self, namespace: str, ramp_kpa_s: float, area_cm2: float
    ) -> tuple[concurrent.futures.Future, concurrent.futures.Future]:
        """(sent: '' or the reason, result: the Signature response fields, its branches under
        ``plot``)."""

    def cancel_signature(self, namespace: str) -> concurrent.futures.Future: ...

    def watch_state(self, namespace: str, watching: bool) -> None: ...


class HttpRefusal(Exception):
    """A request the HMI does not take: ``status`` and a message that is the answer (never the
    body's content)."""

    status = 400


class NotFound(HttpRefusal):
    status = 404


def make_app(
    backend: Backend,
    history: History,
    credentials: Credentials,
    *,
    clock: Callable[[], float] = time.monotonic,
) -> web.Application:
    """The HMI's application; see the module docstring."""
    hmi = Hmi(backend, history, credentials, clock)
    app = web.Application(client_max_size=MAX_BODY_BYTES, middlewares=[security_headers])
    page = hmi.page
    app.router.add_get('/', page('overview'))
    app.router.add_get('/login', page('login'))
    app.router.add_get('/audit', page('audit'))
    app.router.add_get('/valve/{ns:.+}/history', page('history'))
    app.router.add_get('/valve/{ns:.+}', page('valve'))
    app.router.add_get('/static/{name}', hmi.static)
    app.router.add_get('/favicon.ico', no_icon)
    app.router.add_get('/api/session', hmi.session_info)
    app.router.add_post('/api/login', hmi.login)
    app.router.add_post('/api/logout', hmi.logout)
    app.router.add_get('/api/cells', hmi.cells)
    app.router.add_get('/api/audit', hmi.audit)
    app.router.add_get('/audit.csv', hmi.audit_csv)
    app.router.add_get('/events', hmi.overview_events)
    app.router.add_get('/events/valve/{ns:.+}', hmi.valve_events)
    app.router.add_get('/api/valve/{ns:.+}/history', hmi.valve_history)
    app.router.add_get('/api/valve/{ns:.+}/plot', hmi.job_plot)
    app.router.add_post('/api/valve/{ns:.+}/setpoint', hmi.setpoint)
    app.router.add_post('/api/valve/{ns:.+}/mode', hmi.mode)
    app.router.add_post('/api/valve/{ns:.+}/settings', hmi.settings)
    app.router.add_post('/api/valve/{ns:.+}/autotune', hmi.autotune)
    app.router.add_post('/api/valve/{ns:.+}/signature', hmi.signature)
    app.router.add_post('/api/valve/{ns:.+}/steptest', hmi.step_test)
    app.router.add_post('/api/valve/{ns:.+}/cancel', hmi.cancel)
    app.router.add_get('/api/valve/{ns:.+}', hmi.valve)
    app.on_startup.append(hmi.startup)
    app.on_shutdown.append(hmi.shutdown)
    return app


@web.middleware
async def security_headers(request: web.Request, handler):
    try:
        response = await handler(request)
    except HttpRefusal as err:
        response = error(err.status, str(err))
    response.headers.update(SECURITY_HEADERS)
    response.headers.setdefault('Cache-Control', 'no-store')
    return response


async def no_icon(_request: web.Request) -> web.Response:
    """No favicon: a browser asks for one on every page."""
    return web.Response(status=204)


def json_safe(value: object) -> object:
    """``value`` with every NaN and infinity as None: JSON has neither (a status before its
    first command has a NaN command)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {key: json_safe(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(item) for item in value]
    return value


def dumps(value: object) -> str:
    return json.dumps(json_safe(value), allow_nan=False)


def reply(data: object, status: int = 200) -> web.Response:
    return web.json_response(data, status=status, dumps=dumps)


def error(status: int, reason: str) -> web.Response:
    return reply({'error': reason}, status)


def actuator_area_cm2(actuator: str) -> float:
    """The diaphragm area of the cell's actuator if it is a preset the HMI knows, else 0
    (unknown: the signature's friction is then in kPa only); a float (Table 1 gives 400 for the
    R1-400: an int in a float64 field of a request crashed rclpy's conversion)."""
    return float(load_preset(actuator).area_cm2) if actuator in preset_names() else 0.0


def finite(value: object, what: str, low: float = -math.inf, high: float = math.inf) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise HttpRefusal(f'{what} must be a number')
    if not low <= value <= high:
        raise HttpRefusal(f'{what} must be in [{low:g}, {high:g}]')
    return float(value)


class Hmi:
    """The application's handlers and what they share: the sessions, the sign-in throttle, the
    count of open streams, the background tasks (alarm events into the history, the results of
    the experiments, the step tests)."""

    def __init__(
        self,
        backend: Backend,
        history: History,
        credentials: Credentials,
        clock: Callable[[], float],
    ) -> None:
        self.backend, self.plant, self.history = backend, backend.plant, history
        self.credentials, self.sessions = credentials, Sessions(clock)
        self.throttle = SignInThrottle(clock)
        self._signin_checks = asyncio.Semaphore(MAX_SIGNIN_CHECKS)
        self._streams = 0
        self._tasks: set[asyncio.Task] = set()
        self._step_tests: set[asyncio.Task] = set()
        self._stopping = asyncio.Event()
        root = resources.files('positioner_bringup.hmi') / 'static'
        self._static = {name: (root / name).read_bytes() for name in STATIC_FILES}
        self._pages = {name: (root / f'{name}.html').read_bytes() for name in PAGES}

    async def startup(self, _app) -> None:
        self.watch(self.store_events())

    async def shutdown(self, _app) -> None:
        """Stop the streams and background tasks; a running step test first sends its valve's
        set point back (for at most RESTORE_WAIT_S)."""
        self._stopping.set()
        if self._step_tests:
            await asyncio.wait(self._step_tests, timeout=RESTORE_WAIT_S)
        for task in list(self._tasks):
            task.cancel()

    # --- helpers
    def session(self, request: web.Request) -> Session | None:
        return self.sessions.get(request.cookies.get(COOKIE))

    def known(self, request: web.Request) -> str:
        """The valve of the request's path, if it is a cell on the graph (else 404)."""
        namespace = '/' + request.match_info['ns'].strip('/')
        if self.plant.row(namespace) is None:
            raise NotFound(f'no cell {namespace} on the domain')
        return namespace

    async def body(self, request: web.Request) -> dict:
        if request.content_type != 'application/json':
            raise HttpRefusal('send JSON (Content-Type: application/json)')
        try:
            data = json.loads(await request.read())
        except (ValueError, UnicodeDecodeError):
            raise HttpRefusal('the body is not JSON') from None
        if not isinstance(data, dict):
            raise HttpRefusal('the body must be a JSON object')
        return data

    async def answer(self, future: concurrent.futures.Future, what: str) -> str:
        try:
            return await asyncio.wait_for(asyncio.wrap_future(future), ANSWER_WAIT_S)
        except TimeoutError:
            return f'{what}: no answer from the cell within {ANSWER_WAIT_S:g} s'

    def watch(self, coroutine) -> asyncio.Task:
        task = asyncio.get_running_loop().create_task(coroutine)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)
        return task

    async def write(self, request: web.Request, action: str, run) -> web.Response:
        """The frame of every write: the cell known, the session's right to ``action`` (401,
        403), the body read, the HMI's own refusal (409), then ``run(namespace, body, session)``
        -> (status, detail, result) whose outcome goes to the audit log with the refusals."""
        namespace = self.known(request)
        session = self.session(request)
        decision = authorize(session, action, request.headers.get('X-CSRF-Token'))
        if not decision.allowed:
            if session is not None:
                self.history.audit(
                    session.user,
                    session.role,
                    namespace,
                    action,
                    '',
                    f'refused: {decision.reason}',
                )
            return error(decision.status, decision.reason)
        body = await self.body(request)
        row = self.plant.row(namespace)
        if row is None:
            raise NotFound(f'{namespace} left the domain')
        reason = refusal(row, action, self.plant.job(namespace))
        if reason:
            self.history.audit(
                session.user, session.role, namespace, action, '', f'refused: {reason}'
            )
            return error(409, reason)
        status, detail, result = await run(namespace, body, session)
        self.history.audit(session.user, session.role, namespace, action, detail, result)
        if status != 200 and status != 202:
            return error(status, result.removeprefix('refused: '))
        return reply({'result': result, 'job': self.plant.job(namespace)}, status=status)

    # --- pages and reads
    def page(self, name: str):
        async def handler(_request: web.Request) -> web.Response:
            return web.Response(body=self._pages[name], content_type='text/html', charset='utf-8')

        return handler

    async def static(self, request: web.Request) -> web.Response:
        name = request.match_info['name']
        if name not in self._static:
            raise NotFound(f'no file {name}')
        response = web.Response(body=self._static[name], content_type=STATIC_FILES[name])
        response.headers['Cache-Control'] = 'max-age=3600'
        return response

    async def session_info(self, request: web.Request) -> web.Response:
        session = self.session(request)
        return reply(
            {
                'user': session and session.user,
                'role': session and session.role,
                'csrf': session and session.csrf,
                'token_sign_in': self.credentials.token is not None,
            }
        )

    async def cells(self, _request: web.Request) -> web.Response:
        return reply({'cells': self.plant.rows()})

    async def valve(self, request: web.Request) -> web.Response:
        namespace = self.known(request)
        return reply(
            {
                'row': self.plant.row(namespace),
                'job': self.plant.job(namespace),
                'trend': self.plant.trend(namespace),
            }
        )

    async def valve_history(self, request: web.Request) -> web.Response:
        namespace = self.known(request)
        return reply(
            {
                'autotunes': self.history.autotunes(namespace),
                'signatures': self.history.signatures(namespace),
                'alarms': self.history.alarms(namespace),
            }
        )

    async def job_plot(self, request: web.Request) -> web.Response:
        """The plot of the valve's last experiment (a signature's branches, a step test's
        response), sent once rather than in every snapshot: ``{'id': the job's, ...}``."""
        namespace = self.known(request)
        plot = self.plant.job_plot(namespace)
        if plot is None:
            raise NotFound(f'no plot of an experiment on {namespace}')
        return reply(plot)

    async def audit(self, _request: web.Request) -> web.Response:
        return reply({'audit': self.history.audit_log()})

    async def audit_csv(self, _request: web.Request) -> web.Response:
        response = web.Response(text=self.history.audit_csv(), content_type='text/csv')
        response.headers['Content-Disposition'] = 'attachment; filename="positioner_audit.csv"'
        return response

    # --- live
    async def stream(self, request: web.Request, period_s: float, snapshot) -> web.StreamResponse:
        """Server-Sent Events: ``snapshot(first)`` every ``period_s`` while the plant changed."""
        if self._streams >= MAX_STREAMS:
            return error(503, f'at most {MAX_STREAMS} live views at once')
        self._streams += 1
        try:
            response = web.StreamResponse(headers={'Content-Type': 'text/event-stream'})
            response.headers.update(SECURITY_HEADERS)
            response.headers['Cache-Control'] = 'no-store'
            await response.prepare(request)
            seen, first = -1, True
            while not self._stopping.is_set():
                version = self.plant.version
                if version != seen:
                    seen = version
                    data = dumps(snapshot(first))
                    await response.write(f'data: {data}\n\n'.encode())
                    first = False
                try:
                    await asyncio.wait_for(self._stopping.wait(), period_s)
                except TimeoutError:
                    pass
            return response
        except ConnectionResetError:  # the page was closed
            return response
        finally:
            self._streams -= 1

    async def overview_events(self, request: web.Request) -> web.StreamResponse:
        return await self.stream(
            request, OVERVIEW_PERIOD_S, lambda _first: {'cells': self.plant.rows()}
        )

    async def valve_events(self, request: web.Request) -> web.StreamResponse:
        """The valve page's stream: its row, job and the trend points since the last message;
        the 400 Hz state is subscribed while at least one such stream is open."""
        namespace = self.known(request)
        sent = {'status': -math.inf, 'state': -math.inf}  # the newest point sent of each

        def snapshot(_first: bool) -> dict:
            view = {
                'row': self.plant.row(namespace),
                'job': self.plant.job(namespace),
                'trend': self.plant.trend(namespace, sent['status'], sent['state']),
            }
            for kind, points in (view['trend'] or {}).items():
                if points:
                    sent[kind] = points[-1][0]
            return view

        self.backend.watch_state(namespace, True)
        try:
            return await self.stream(request, VALVE_PERIOD_S, snapshot)
        finally:
            self.backend.watch_state(namespace, False)

    # --- sign-in
    async def login(self, request: web.Request) -> web.Response:
        body = await self.body(request)
        name, password = body.get('name', ''), body.get('password', '')
        if not isinstance(name, str) or not isinstance(password, str) or len(password) > 1024:
            raise HttpRefusal('name and password must be text')
        async with self._signin_checks:
            user = await asyncio.get_running_loop().run_in_executor(
                None, self.credentials.check, name, password
            )
        keys = (f'client {request.remote}', f'name {name[:64]}')
        if user is None:
            await asyncio.sleep(self.throttle.failed(*keys))
            return error(401, 'wrong name or password')
        self.throttle.succeeded(*keys)
        token, session = self.sessions.open(user)
        response = reply({'user': user.name, 'role': user.role, 'csrf': session.csrf})
        response.set_cookie(COOKIE, token, httponly=True, samesite='Strict', path='/')
        return response

    async def logout(self, request: web.Request) -> web.Response:
        self.sessions.close(request.cookies.get(COOKIE))
        response = reply({'user': None})
        response.del_cookie(COOKIE, path='/')
        return response

    # --- writes
    async def setpoint(self, request: web.Request) -> web.Response:
        async def run(namespace: str, body: dict, _session: Session):
            value = finite(body.get('value'), 'value', 0.0, 100.0)
            detail = f'set point {value:g} %'
            status, result = await self.send_setpoint(namespace, value)
            return status, detail, result

        return await self.write(request, 'setpoint', run)

    async def send_setpoint(self, namespace: str, value: float) -> tuple[int, str]:
        """Publish the set point until the controller's status shows it (each SETPOINT_RESEND_S,
        for at most SETPOINT_CONFIRM_S): (200, 'ok') or the status and why not."""
        deadline = time.monotonic() + SETPOINT_CONFIRM_S
        while time.monotonic() < deadline:
            reason = await self.answer(
                self.backend.publish_setpoint(namespace, value), f'set point {value:g} %'
            )
            if reason:
                return 409, f'refused: {reason}'
            if await self.until(
                lambda: abs((self.plant.row(namespace) or {}).get('command_pct') - value) < 1e-9,
                SETPOINT_RESEND_S,
            ):
                return 200, 'ok'
        return 504, f'not seen in the status within {SETPOINT_CONFIRM_S:g} s'

    async def until(self, predicate, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                if predicate():
                    return True
            except TypeError:  # no status yet (None)
                pass
            await asyncio.sleep(0.02)
        return False

    async def mode(self, request: web.Request) -> web.Response:
        async def run(namespace: str, body: dict, _session: Session):
            mode = body.get('mode')
            if mode not in MODES:
                raise HttpRefusal(f"mode must be one of {', '.join(MODES)}")
            return await self.parameters(namespace, {'mode': mode}, f'mode {mode}')

        return await self.write(request, 'mode', run)

    async def settings(self, request: web.Request) -> web.Response:
        async def run(namespace: str, body: dict, _session: Session):
            unknown = set(body) - set(SETTINGS)
            if unknown or not body:
                raise HttpRefusal(f"settings are {', '.join(SETTINGS)}")
            values = {key: finite(body[key], key, 0.0) for key in SETTINGS if key in body}
            detail = ', '.join(f'{k} {v:g}' for k, v in values.items())
            return await self.parameters(namespace, values, detail)

        return await self.write(request, 'settings', run)

    async def parameters(self, namespace: str, values: dict, detail: str):
        reason = await self.answer(self.backend.set_parameters(namespace, values), detail)
        return (409, detail, f'refused: {reason}') if reason else (200, detail, 'ok')

    async def experiment(
        self, namespace: str, session: Session, kind: str, options: dict, detail: str, start
    ):
        """The frame of every experiment: one at a time per valve (:meth:`Plant.start_job`),
        ``start()`` -> (accepted: a future of '' or the reason, the result: an awaitable of
        its fields), then :meth:`experiment_result` in the background: (status, detail, result)
        for :meth:`write`."""
        job = Job(namespace, session.user, kind, options, time.time())
        reason = self.plant.start_job(job)
        if reason:
            return 409, detail, f'refused: {reason}'
        accepted, result = start(job)
        reason = await self.answer(accepted, f'the {kind}')
        if reason:
            self.plant.update_job(
                namespace, state='done', result={'success': False, 'message': reason}
            )
            return 409, detail, f'refused: {reason}'
        self.plant.update_job(namespace, state='running')
        task = self.watch(self.experiment_result(job, session.role, detail, result))
        if kind == 'steptest':  # a stopping HMI lets it send the set point back
            self._step_tests.add(task)
            task.add_done_callback(self._step_tests.discard)
        return 202, detail, 'started'

    async def experiment_result(self, job: Job, role: str, detail: str, result) -> None:
        """Wait for an experiment's end: store it, audit it, show it."""
        try:
            fields = await result
        except asyncio.CancelledError:
            raise
        except Exception as err:  # noqa: BLE001 - the job ends with the reason, the HMI goes on
            fields = {'success': False, 'message': f'the HMI failed: {type(err).__name__}: {err}'}
        plot = fields.pop('plot', None)
        outcome = self.store_result(job, fields)
        self.history.audit(job.user, role, job.namespace, f'{job.kind} result', detail, outcome)
        self.plant.update_job(job.namespace, state='done', result=fields, plot=plot)

    def store_result(self, job: Job, fields: dict) -> str:
        """Keep an experiment's result in the history; the audit's outcome line of it."""
        ok = bool(fields.get('success'))
        if job.kind == 'autotune':
            self.history.add_autotune(
                job.namespace, job.user, job.options['method'], job.options['apply'], fields
            )
            self.plant.set_last_autotune(job.namespace, self.history.last_autotune(job.namespace))
            return (
                f"ok: T_up {fields['t_up_s']:.3f} s, T_down {fields['t_down_s']:.3f} s, "
                f"kp {fields['kp']:.4g}"
                if ok
                else f"failed: {fields.get('message', '')}"
            )
        if job.kind == 'signature':
            self.history.add_signature(job.namespace, job.user, fields)
            return (
                f"ok: hysteresis {fields['hysteresis_pct']:.2f} %, friction "
                f"{fields['friction_kpa']:.2f} kPa"
                if ok
                else f"failed: {fields.get('message', '')}"
            )
        return f"{'ok' if ok else 'failed'}: {fields.get('message', '')}"

    async def autotune(self, request: web.Request) -> web.Response:
        async def run(namespace: str, body: dict, session: Session):
            method, apply = body.get('method', 'full'), body.get('apply', True)
            if method not in ('full', 'quick') or not isinstance(apply, bool):
                raise HttpRefusal('method must be full or quick, apply true or false')

            def start(_job):
                accepted, result = self.backend.start_autotune(namespace, method, apply)
                return accepted, asyncio.wrap_future(result)

            detail = f"{method}{', apply' if apply else ', report only'}"
            options = {'method': method, 'apply': apply}
            return await self.experiment(namespace, session, 'autotune', options, detail, start)

        return await self.write(request, 'autotune', run)

    async def signature(self, request: web.Request) -> web.Response:
        async def run(namespace: str, body: dict, session: Session):
            ramp = finite(body.get('ramp_kpa_s', 0.0), 'ramp_kpa_s', 0.0, MAX_RAMP_KPA_S)
            area = actuator_area_cm2((self.plant.row(namespace) or {}).get('actuator', ''))

            def start(_job):
                sent, result = self.backend.start_signature(namespace, ramp, area)
                return sent, asyncio.wrap_future(result)

            detail = (
                f"ramp {f'{ramp:g} kPa/s' if ramp else 'the supply over 60 s'}, "
                f"area {f'{area:g} cm2' if area else 'unknown'}"
            )
            options = {'ramp_kpa_s': ramp, 'area_cm2': area}
            return await self.experiment(namespace, session, 'signature', options, detail, start)

        return await self.write(request, 'signature', run)

    async def step_test(self, request: web.Request) -> web.Response:
        async def run(namespace: str, _body: dict, session: Session):
            row = self.plant.row(namespace) or {}
            before = row.get('command_pct')
            if before is None:
                return (
                    409,
                    'step test',
                    (
                        f'refused: {namespace} has had no set point yet, so there is none to come '
                        'back to: set one first'
                    ),
                )
            last = self.history.last_autotune(namespace) or {}
            plan = steptest.plan(last.get('t_down_s'), row.get('tr_s') or 0.0)
            detail = f'{len(plan) - 1} steps, then the set point {before:g} % again'

            def start(job: Job):
                return done_future(), self.run_step_test(job, plan, before)

            options = {'restore_pct': before, 'steps': len(plan) - 1}
            return await self.experiment(namespace, session, 'steptest', options, detail, start)

        return await self.write(request, 'steptest', run)

    async def run_step_test(self, job: Job, plan, before_pct: float) -> dict:
        """Send the plan's set points one by one, each until it settled or its timeout, then the
        set point of before, whatever happened (the last step, a cancel, the mode leaving AUTO,
        the cell leaving, the HMI stopping); the result's fields, its response under ``plot``."""
        namespace = job.namespace
        self.plant.start_recording(namespace)
        steps: list[dict] = []
        why = ''
        try:
            why = await self.step_sequence(job, plan, steps)
        finally:
            status, restored = await self.send_setpoint(namespace, before_pct)
            samples = self.plant.stop_recording(namespace)
        back = (
            f'set point {before_pct:g} % restored'
            if status == 200
            else f'the set point {before_pct:g} % NOT confirmed: {restored}'
        )
        measured = [step for step in steps if step['from_pct'] is not None]
        message = f"{why or steptest.summary(measured)}; {back}"
        return {
            'success': not why and status == 200,
            'message': message,
            'steps': measured,
            'plot': steptest.plot_data(samples),
        }

    async def step_sequence(self, job: Job, plan, steps: list[dict]) -> str:
        """The steps of :meth:`run_step_test`; why it stopped early ('' if it did not)."""
        namespace = job.namespace

        def interrupted() -> str:
            row, current = self.plant.row(namespace), self.plant.job(namespace)
            if self._stopping.is_set():
                return 'stopped: the HMI is stopping'
            if row is None:
                return f'stopped: {namespace} left the domain'
            if current is None or current['state'] == 'cancelling':
                return 'cancelled'
            if row['mode'] != 'auto':
                return f"stopped: the controller left AUTO (now {row['mode']})"
            return ''

        for step in plan:
            if why := interrupted():
                return why
            sent_s = (self.plant.row(namespace) or {}).get('status_stamp_s') or 0.0
            status, reason = await self.send_setpoint(namespace, step.to_pct)
            if status != 200:
                return f'stopped: the set point {step.to_pct:g} %: {reason}'
            # the status that showed the set point is in the recording (one lock feeds both)
            t0 = steptest.step_start(self.plant.recorded(namespace), step.to_pct, sent_s)
            if t0 is None:  # its stamp was not newer than the last one recorded
                t0 = (self.plant.row(namespace) or {}).get('status_stamp_s') or sent_s
            deadline = time.monotonic() + step.timeout_s
            while time.monotonic() < deadline and not (why := interrupted()):
                if steptest.settled(self.plant.recorded(namespace, t0), step.to_pct, t0):
                    break
                await asyncio.sleep(STEP_POLL_S)
            samples = self.plant.recorded(namespace)
            figures = steptest.figures(samples, step, t0, samples[-1][0] if samples else t0)
            steps.append(figures)
            self.plant.update_job(namespace, step=figures)
            if why:
                return why
        return ''

    async def cancel(self, request: web.Request) -> web.Response:
        async def run(namespace: str, _body: dict, _session: Session):
            job = self.plant.job(namespace)
            kind = job['kind'] if job is not None and job['state'] != 'done' else 'autotune'
            if kind == 'steptest':
                reason = ''
            else:
                cancel = (
                    self.backend.cancel_signature
                    if kind == 'signature'
                    else self.backend.cancel_autotune
                )
                reason = await self.answer(cancel(namespace), 'cancel')
            detail = f'cancel {kind}'
            if reason:
                return 409, detail, f'refused: {reason}'
            self.plant.update_job(namespace, state='cancelling')
            return 200, detail, 'ok'

        return await self.write(request, 'cancel', run)

    # --- fed from the loop: alarm events into the history
    async def store_events(self, period_s: float = 0.5) -> None:
        """Move the plant's alarm events into the history, and show new cells' last autotune."""
        known: set[str] = set()
        dropped = 0
        while not self._stopping.is_set():
            if self.plant.events_dropped > dropped:
                print(
                    f'positioner hmi: {self.plant.events_dropped - dropped} alarm events dropped '
                    '(more than the pending bound in half a second), not in the history',
                    file=sys.stderr,
                    flush=True,
                )
                dropped = self.plant.events_dropped
            for event in self.plant.drain_events():
                self.history.add_alarm(
                    event.namespace, event.at_s, event.alarm, event.severity, event.raised
                )
            namespaces = set(self.plant.namespaces())
            for namespace in namespaces - known:
                self.plant.set_last_autotune(namespace, self.history.last_autotune(namespace))
            known = namespaces
            try:
                await asyncio.wait_for(self._stopping.wait(), period_s)
            except TimeoutError:
                pass
