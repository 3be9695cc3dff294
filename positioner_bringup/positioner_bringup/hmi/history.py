"""The HMI's memory in one SQLite file: every autotune result and alarm event per valve, and the
audit log of every write (who, when, which valve, what, the result). It outlives the HMI: a
restart on the same file shows the history and the audit as they were.

One connection, used from the asyncio loop's thread only (its writes are a row each, well under a
millisecond). Each table keeps its newest MAX_ROWS rows, so a long-running plant cannot fill the
disk through it.
"""

from __future__ import annotations

import csv
import io
import os
import sqlite3
import time
from pathlib import Path

from positioner_bringup.errors import HmiError

#: Rows each table keeps (the oldest go first).
MAX_ROWS = 100_000
#: Rows a page or an export reads at most.
MAX_READ = 10_000
AUDIT_COLUMNS = ('at_s', 'user', 'role', 'valve', 'action', 'detail', 'result')
AUTOTUNE_COLUMNS = (
    'at_s',
    'valve',
    'user',
    'method',
    'success',
    'message',
    't_up_s',
    't_down_s',
    'kp',
    'ti_s',
    'td_s',
    'tr_s',
    'applied',
)
ALARM_COLUMNS = ('at_s', 'valve', 'alarm', 'severity', 'raised')
SCHEMA = f"""
CREATE TABLE IF NOT EXISTS audit (id INTEGER PRIMARY KEY, {', '.join(AUDIT_COLUMNS)});
CREATE TABLE IF NOT EXISTS autotunes (id INTEGER PRIMARY KEY, {', '.join(AUTOTUNE_COLUMNS)});
CREATE TABLE IF NOT EXISTS alarms (id INTEGER PRIMARY KEY, {', '.join(ALARM_COLUMNS)});
CREATE INDEX IF NOT EXISTS autotunes_valve ON autotunes (valve, id);
CREATE INDEX IF NOT EXISTS alarms_valve ON alarms (valve, id);
"""


def default_path() -> Path:
    """``$XDG_STATE_HOME/positioner/hmi.sqlite`` (``~/.local/state`` without it)."""
    state = os.environ.get('XDG_STATE_HOME') or Path.home() / '.local' / 'state'
    return Path(state) / 'positioner' / 'hmi.sqlite'


class History:
    def __init__(self, path: str | Path, clock=time.time) -> None:
        self._clock = clock
        path = Path(path)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._db = sqlite3.connect(path, isolation_level=None)
            self._db.execute('PRAGMA journal_mode=WAL')
            self._db.executescript(SCHEMA)
        except sqlite3.Error as err:
            raise HmiError(f'{path}: cannot open the history database: {err}') from None
        except OSError as err:
            raise HmiError(f'{path}: cannot create its folder: {err.strerror}') from None

    def close(self) -> None:
        self._db.close()

    def _insert(self, table: str, columns: tuple[str, ...], values: dict) -> None:
        marks = ', '.join('?' for _ in columns)
        self._db.execute(
            f"INSERT INTO {table} ({', '.join(columns)}) VALUES ({marks})",
            [values[c] for c in columns],
        )
        self._db.execute(
            f'DELETE FROM {table} WHERE id <= (SELECT MAX(id) FROM {table}) - ?', (MAX_ROWS,)
        )

    def _select(self, table: str, columns, where: str = '', args=(), limit: int = MAX_READ):
        rows = self._db.execute(
            f"SELECT {', '.join(columns)} FROM {table} {where} ORDER BY id DESC LIMIT ?",
            (*args, min(limit, MAX_READ)),
        ).fetchall()
        return [dict(zip(columns, row)) for row in reversed(rows)]

    # --- the audit log
    def audit(
        self, user: str, role: str, valve: str, action: str, detail: str, result: str
    ) -> None:
        self._insert(
            'audit',
            AUDIT_COLUMNS,
            {
                'at_s': self._clock(),
                'user': user,
                'role': role,
                'valve': valve,
                'action': action,
                'detail': detail,
                'result': result,
            },
        )

    def audit_log(self, limit: int = MAX_READ) -> list[dict]:
        return self._select('audit', AUDIT_COLUMNS, limit=limit)

    def audit_csv(self) -> str:
        """The audit log as CSV, oldest first, times in UTC ISO 8601. A cell that a spreadsheet
        would run as a formula (``=``, ``+``, ``-``, ``@`` first) is quoted with a ``'``."""
        out = io.StringIO()
        writer = csv.writer(out)
        writer.writerow(('time_utc', *AUDIT_COLUMNS[1:]))
        for entry in self.audit_log():
            at = time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime(entry['at_s']))
            writer.writerow((at, *(_cell(entry[c]) for c in AUDIT_COLUMNS[1:])))
        return out.getvalue()

    # --- per valve
    def add_autotune(self, valve: str, user: str, method: str, applied: bool, result: dict):
        record = {
            'at_s': self._clock(),
            'valve': valve,
            'user': user,
            'method': method,
            'applied': applied,
            **{k: result.get(k) for k in AUTOTUNE_COLUMNS if k in result},
        }
        record['success'] = bool(result.get('success'))
        record.setdefault('message', '')
        for key in AUTOTUNE_COLUMNS:
            record.setdefault(key, None)
        self._insert('autotunes', AUTOTUNE_COLUMNS, record)
        return record

    def autotunes(self, valve: str, limit: int = MAX_READ) -> list[dict]:
        return self._select('autotunes', AUTOTUNE_COLUMNS, 'WHERE valve = ?', (valve,), limit)

    def last_autotune(self, valve: str) -> dict | None:
        rows = self._select(
            'autotunes', AUTOTUNE_COLUMNS, 'WHERE valve = ? AND success', (valve,), 1
        )
        return rows[0] if rows else None

    def add_alarm(self, valve: str, at_s: float, alarm: str, severity: str, raised: bool) -> None:
        self._insert(
            'alarms',
            ALARM_COLUMNS,
            {'at_s': at_s, 'valve': valve, 'alarm': alarm, 'severity': severity, 'raised': raised},
        )

    def alarms(self, valve: str, limit: int = MAX_READ) -> list[dict]:
        return self._select('alarms', ALARM_COLUMNS, 'WHERE valve = ?', (valve,), limit)


def _cell(value: object) -> object:
    text = str(value)
    return f"'{text}" if text[:1] in ('=', '+', '-', '@') else value
