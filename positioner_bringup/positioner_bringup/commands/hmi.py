"""``positioner hmi``: the plant's web page until Ctrl-C; ``positioner hmi adduser FILE NAME
--role ROLE`` adds a user to a users file."""

from __future__ import annotations

import argparse
import getpass
import ipaddress
import secrets
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from positioner_bringup.cell import namespace_path
from positioner_bringup.commands import check_port
from positioner_bringup.errors import CellError, CommandError, HmiError
from positioner_bringup.hmi.auth import ROLES

if TYPE_CHECKING:
    from positioner_bringup.hmi.auth import Credentials
    from positioner_bringup.hmi.history import History

DEFAULT_HOST = '127.0.0.1'
DEFAULT_PORT = 8080


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        'hmi',
        help="the plant's web page (overview, valve pages, history, audit) until Ctrl-C",
        description='Serve the cells found on the domain as a web page. Viewing needs no '
        'sign-in; every write needs a user of the right role (operator: set point, mode; '
        'engineer: also autotune and settings), from --users, or without it the access token '
        'printed at start.',
    )
    parser.add_argument(
        '--host',
        default=DEFAULT_HOST,
        help=f'address to bind (default {DEFAULT_HOST}: this machine only; another address '
        'needs --users)',
    )
    parser.add_argument(
        '--port',
        type=int,
        default=DEFAULT_PORT,
        help=f'port (default {DEFAULT_PORT}; 0: any free one)',
    )
    parser.add_argument(
        '-n', '--namespace', default='', help='show only the cells under this namespace'
    )
    parser.add_argument(
        '--db',
        type=Path,
        metavar='PATH',
        help='SQLite file of the history and the audit log (default: '
        '$XDG_STATE_HOME/positioner/hmi.sqlite)',
    )
    parser.add_argument(
        '--users',
        type=Path,
        metavar='FILE',
        help='users and roles (positioner hmi adduser); without it an access token is printed',
    )
    parser.set_defaults(run=run)
    tools = parser.add_subparsers(dest='tool', metavar='TOOL')
    adduser = tools.add_parser('adduser', help='add a user to a users file (or change one)')
    adduser.add_argument(
        'file', type=Path, metavar='FILE', help='the users file (created if absent)'
    )
    adduser.add_argument('name', metavar='NAME', help='letters, digits, _ . - (at most 32)')
    adduser.add_argument(
        '--role',
        choices=tuple(ROLES),
        required=True,
        help='operator: set point, mode; engineer: also autotune, settings',
    )
    adduser.description = 'The password is asked twice at a terminal, else read from stdin.'
    adduser.set_defaults(run=run_adduser)


def read_password(stdin=None) -> str:
    """The new password: asked twice at a terminal, else the first line of stdin."""
    stdin = stdin or sys.stdin
    if stdin.isatty():
        password = getpass.getpass('password: ')
        if getpass.getpass('again: ') != password:
            raise CommandError('the two passwords differ')
        return password
    return stdin.readline().rstrip('\r\n')


def run_adduser(args: argparse.Namespace) -> int:
    from positioner_bringup.hmi.auth import add_user

    try:
        new = add_user(args.file, args.name, args.role, read_password())
    except HmiError as err:
        raise CommandError(str(err)) from None
    print(f"{'added' if new else 'changed'} {args.name} ({args.role}) in {args.file}")
    return 0


def check_binding(host: str, users: Path | None) -> None:
    """Refuse a host that is no IP address, and one other than loopback without a users file: the
    token printed at start is no protection for a network."""
    try:
        address = ipaddress.ip_address(host)
    except ValueError:
        raise CommandError(f'--host {host!r} is not an IP address (e.g. 127.0.0.1)') from None
    if not address.is_loopback and users is None:
        raise CommandError(
            f'--host {host} would let anyone who reaches it sign in with one token: give '
            '--users FILE (positioner hmi adduser) to bind beyond this machine'
        )


def run(args: argparse.Namespace) -> int:
    check_binding(args.host, args.users)
    check_port(args.port)
    try:
        scope = namespace_path(args.namespace)
    except CellError as err:
        raise CommandError(str(err)) from None
    from positioner_bringup.hmi.auth import Credentials, load_users
    from positioner_bringup.hmi.history import History, default_path

    try:
        credentials = (
            Credentials(users=load_users(args.users))
            if args.users
            else Credentials(token=secrets.token_urlsafe(24))
        )
        if args.users and not credentials.users:
            raise CommandError(f'{args.users} has no user: add one (positioner hmi adduser)')
        history = History(args.db or default_path())
    except HmiError as err:
        raise CommandError(str(err)) from None
    try:
        return serve(args.host, args.port, scope, credentials, history)
    finally:
        history.close()


def serve(host: str, port: int, scope: str, credentials: Credentials, history: History) -> int:
    """Run the HMI until SIGINT or SIGTERM: the rclpy node in its thread, aiohttp in this one."""
    import asyncio
    import signal

    from aiohttp import web

    from positioner_bringup.hmi.model import Plant
    from positioner_bringup.hmi.node import RosBackend
    from positioner_bringup.hmi.web import make_app

    async def main() -> None:
        backend = RosBackend(Plant(), scope)
        backend.start()
        runner = web.AppRunner(make_app(backend, history, credentials), access_log=None)
        try:
            await runner.setup()
            site = web.TCPSite(runner, host, port)
            try:
                await site.start()
            except OSError as err:
                raise CommandError(f'cannot listen on {host}:{port}: {err.strerror}') from None
            bound = runner.addresses[0][1]
            url = f'http://{host}:{bound}'
            print(f'positioner hmi: serving {url}/ (cells under {scope})', flush=True)
            if credentials.token is not None:
                print(
                    f'positioner hmi: sign in as engineer with the token: {url}/login#token='
                    f'{credentials.token}',
                    flush=True,
                )
            stop = asyncio.Event()
            loop = asyncio.get_running_loop()
            for signum in (signal.SIGINT, signal.SIGTERM):
                loop.add_signal_handler(signum, stop.set)
            await stop.wait()
        finally:
            await runner.cleanup()
            backend.stop()

    asyncio.run(main())
    return 0
