"""Who may do what on the HMI: users and their roles, password hashes, sessions with a CSRF
token each, and the slowing of failed sign-ins. Plain Python, no aiohttp, no ROS.

Viewing needs nobody; every write needs a signed-in user whose role allows it (:data:`ACTIONS`),
checked by :func:`authorize` on the server, so a hidden button is never the protection. A users
file holds one ``NAME ROLE HASH`` line per user, the hash salted scrypt (stdlib ``hashlib``), so a
stolen file gives no password without a brute force of scrypt. Without a users file the HMI makes
one random access token at start (as Jupyter does), which signs in as :data:`ENGINEER`.
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import os
import re
import secrets
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from positioner_bringup.errors import UsersFileError
from positioner_runtime.errors import FileError
from positioner_runtime.files import read_text, write_atomic

OPERATOR, ENGINEER = 'operator', 'engineer'
#: Each role's rank: a role may do what any role of a lower or equal rank may.
ROLES = {OPERATOR: 1, ENGINEER: 2}
#: The role each write needs: an operator runs the valve, an engineer also tunes and tests it.
ACTIONS = {
    'setpoint': OPERATOR,
    'mode': OPERATOR,
    'cancel': OPERATOR,  # stopping a stroke is an operator's to do, whoever started it
    'autotune': ENGINEER,
    'settings': ENGINEER,
    'signature': ENGINEER,
    'steptest': ENGINEER,
}
#: The name the access token signs in as.
TOKEN_USER = 'token'
NAME_PATTERN = re.compile(r'[A-Za-z0-9_.-]{1,32}')
#: A users file is a few lines; anything larger is not one.
USERS_FILE_CAP_BYTES = 64 * 1024
#: scrypt's cost: 16 MiB and ~50 ms a check here, which a brute force pays per guess.
SCRYPT_N, SCRYPT_R, SCRYPT_P = 2**14, 8, 1
MAX_PASSWORD_CHARS = 1024
#: A session ends after this long without a request, and after MAX_AGE_S whatever happens.
IDLE_S = 30 * 60.0
MAX_AGE_S = 12 * 3600.0
#: At most so many sessions at once (the oldest goes first): a sign-in costs the server memory.
MAX_SESSIONS = 1000
#: A failed sign-in is answered after at least this, doubled with each recent failure from the
#: same client or for the same name, up to FAILED_SIGNIN_MAX_DELAY_S.
FAILED_SIGNIN_DELAY_S = 1.0
FAILED_SIGNIN_MAX_DELAY_S = 16.0
#: Failures older than this are forgotten.
FAILED_SIGNIN_MEMORY_S = 15 * 60.0
MAX_THROTTLED_KEYS = 10_000


@dataclass(frozen=True)
class User:
    name: str
    role: str
    password_hash: str


def hash_password(password: str) -> str:
    """``scrypt$N$r$p$salt$hash`` (base64) of ``password`` with a new random salt."""
    salt = secrets.token_bytes(16)
    digest = hashlib.scrypt(
        password.encode(), salt=salt, n=SCRYPT_N, r=SCRYPT_R, p=SCRYPT_P, maxmem=64 * 2**20
    )
    b64 = base64.b64encode
    return f'scrypt${SCRYPT_N}${SCRYPT_R}${SCRYPT_P}${b64(salt).decode()}${b64(digest).decode()}'


def verify_password(password: str, password_hash: str) -> bool:
    """Whether ``password`` is the one ``password_hash`` was made from (constant-time compare).
    The cost comes from the hash, bounded by ``maxmem``: a users file cannot make it exhaust the
    server."""
    try:
        kind, n, r, p, salt, digest = password_hash.split('$')
        expected = base64.b64decode(digest, validate=True)
        got = hashlib.scrypt(
            password.encode(),
            salt=base64.b64decode(salt, validate=True),
            n=int(n),
            r=int(r),
            p=int(p),
            maxmem=64 * 2**20,
            dklen=len(expected),
        )
    except ValueError:
        return False
    return kind == 'scrypt' and hmac.compare_digest(got, expected)


def parse_users(text: str, path: str | Path) -> dict[str, User]:
    """The users of a file's ``text``; UsersFileError naming the line and the fault, never its
    content."""
    users: dict[str, User] = {}
    for number, line in enumerate(text.splitlines(), 1):
        if not line.strip() or line.lstrip().startswith('#'):
            continue
        fields = line.split()
        if len(fields) != 3:
            raise UsersFileError(
                f'{path}: line {number}: expected NAME ROLE HASH, got {len(fields)} fields'
            )
        name, role, password_hash = fields
        if not NAME_PATTERN.fullmatch(name):
            raise UsersFileError(f'{path}: line {number}: the name is not {NAME_PATTERN.pattern}')
        if role not in ROLES:
            raise UsersFileError(f"{path}: line {number}: the role is not {' or '.join(ROLES)}")
        if not password_hash.startswith('scrypt$') or password_hash.count('$') != 5:
            raise UsersFileError(f'{path}: line {number}: the hash is not a scrypt$... hash')
        if name in users:
            raise UsersFileError(f'{path}: line {number}: a second line for the same name')
        users[name] = User(name, role, password_hash)
    return users


def load_users(path: str | Path) -> dict[str, User]:
    """The users of the file at ``path`` (read with the project's bounded reader)."""
    try:
        return parse_users(read_text(path, USERS_FILE_CAP_BYTES), path)
    except FileError as err:
        raise UsersFileError(str(err)) from None


def add_user(path: str | Path, name: str, role: str, password: str) -> bool:
    """Add ``name`` (or replace its role and password) in the users file at ``path``, created if
    absent, readable by its owner only; whether the name was new."""
    if not NAME_PATTERN.fullmatch(name):
        raise UsersFileError(f'the name must match {NAME_PATTERN.pattern}')
    if role not in ROLES:
        raise UsersFileError(f"the role must be {' or '.join(ROLES)}")
    if not password or len(password) > MAX_PASSWORD_CHARS:
        raise UsersFileError(f'the password must be 1 to {MAX_PASSWORD_CHARS} characters')
    path = Path(path)
    users = load_users(path) if path.exists() else {}
    new = name not in users
    users[name] = User(name, role, hash_password(password))
    text = '# positioner hmi users: NAME ROLE scrypt-hash (positioner hmi adduser)\n' + ''.join(
        f'{u.name} {u.role} {u.password_hash}\n' for u in users.values()
    )
    old_umask = os.umask(0o077)  # the temporary file is never readable by others, not even briefly
    try:
        write_atomic(path, text.encode(), new=not path.exists())
        os.chmod(path, 0o600)
    except (FileError, OSError) as err:
        raise UsersFileError(f'{path}: cannot write it: {err}') from None
    finally:
        os.umask(old_umask)
    return new


class Credentials:
    """What signs a user in: the users of a file, or (without one) the access token."""

    def __init__(self, users: dict[str, User] | None = None, token: str | None = None) -> None:
        if (users is None) == (token is None):
            raise ValueError('either users or a token')
        self.users, self.token = users, token
        # checked for a name nobody has: an unknown name costs the time of a wrong password
        self._nobody = hash_password(secrets.token_urlsafe(16)) if users is not None else ''

    def check(self, name: str, password: str) -> User | None:
        """The user ``name`` if ``password`` is theirs (or, without users, the token); else None.
        Costs one scrypt either way."""
        if self.token is not None:
            ok = hmac.compare_digest(password.encode(), self.token.encode())
            return User(TOKEN_USER, ENGINEER, '') if ok else None
        user = self.users.get(name)
        ok = verify_password(password, user.password_hash if user else self._nobody)
        return user if ok and user else None


@dataclass
class Session:
    """A signed-in user. ``csrf`` must come back in the X-CSRF-Token header of every write: a page
    of another site can make the browser send the session cookie, never read this token."""

    user: str
    role: str
    csrf: str
    created_s: float
    seen_s: float


class Sessions:
    """The signed-in sessions by their cookie value, in memory (a restart signs everyone out)."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self._clock = clock
        self._sessions: OrderedDict[str, Session] = OrderedDict()

    def open(self, user: User) -> tuple[str, Session]:
        now = self._clock()
        token = secrets.token_urlsafe(32)
        self._sessions[token] = Session(user.name, user.role, secrets.token_urlsafe(32), now, now)
        while len(self._sessions) > MAX_SESSIONS:
            self._sessions.popitem(last=False)
        return token, self._sessions[token]

    def get(self, token: str | None) -> Session | None:
        """The live session of ``token`` (its idle time restarts), None if none or expired."""
        session = self._sessions.get(token or '')
        if session is None:
            return None
        now = self._clock()
        if now - session.seen_s > IDLE_S or now - session.created_s > MAX_AGE_S:
            del self._sessions[token]
            return None
        session.seen_s = now
        return session

    def close(self, token: str | None) -> None:
        self._sessions.pop(token or '', None)


@dataclass(frozen=True)
class Decision:
    """An HTTP status (200: allowed) and why not."""

    status: int
    reason: str = ''

    @property
    def allowed(self) -> bool:
        return self.status == 200


def authorize(session: Session | None, action: str, csrf: str | None) -> Decision:
    """May the holder of ``session`` do ``action``, sending ``csrf``? 401 without a session, 403
    without its CSRF token or with too low a role."""
    needed = ACTIONS[action]
    if session is None:
        roles = ' or '.join(role for role, rank in ROLES.items() if rank >= ROLES[needed])
        return Decision(401, f'sign in as {roles} to {action}')
    if not csrf or not hmac.compare_digest(csrf.encode(), session.csrf.encode()):
        return Decision(403, 'missing or wrong CSRF token: reload the page')
    if ROLES[session.role] < ROLES[needed]:
        return Decision(403, f'{action} needs the role {needed}; {session.user} is {session.role}')
    return Decision(200)


class SignInThrottle:
    """How long to hold the answer to a failed sign-in: FAILED_SIGNIN_DELAY_S doubled with each
    recent failure of the same key (a client address, a name), so that guessing costs time."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self._clock = clock
        self._failures: OrderedDict[str, tuple[int, float]] = OrderedDict()

    def failed(self, *keys: str) -> float:
        """Record a failure of each key; the delay to answer it with."""
        now, worst = self._clock(), 0
        for key in keys:
            count, last_s = self._failures.pop(key, (0, now))
            count = 1 if now - last_s > FAILED_SIGNIN_MEMORY_S else count + 1
            self._failures[key] = (count, now)
            worst = max(worst, count)
        while len(self._failures) > MAX_THROTTLED_KEYS:
            self._failures.popitem(last=False)
        return min(FAILED_SIGNIN_DELAY_S * 2 ** (worst - 1), FAILED_SIGNIN_MAX_DELAY_S)

    def succeeded(self, *keys: str) -> None:
        for key in keys:
            self._failures.pop(key, None)
