"""The HMI's memory in one SQLite file: every autotune result, signature and alarm event per
valve, and the audit log of every write (who, when, which valve, what, the result). It outlives
the HMI: a restart on the same file shows the history and the audit as they were; a file of an
older HMI gets the columns added since.

One connection, used from the asyncio loop's thread only (its writes are a row each, well under a
millisecond). Each table keeps its newest MAX_ROWS rows, so a long-running plant cannot fill the
disk through it.
"""

from __future__ import annotations

import csv
import io
import math
import os
import sqlite3
import time
from pathlib import Path

from positioner_bringup.errors import HmiError
from positioner_bringup.fleet import RESULT_FIELDS

#: Rows each table keeps (the oldest go first).
MAX_ROWS = 100_000
#: Rows a page or an export reads at most.
MAX_READ = 10_000
AUDIT_COLUMNS = ('at_s', 'user', 'role', 'valve', 'action', 'detail', 'result')
#: Every field of the autotune's result, and who asked for it how.
AUTOTUNE_COLUMNS = ('at_s', 'valve', 'user', 'method', 'applied', *RESULT_FIELDS)
#: The signature's figures a valve's wear shows in (positioner_msgs/srv/Signature).
SIGNATURE_FIGURES = (
    'hysteresis_pct',
    'friction_kpa',
    'friction_n',
    'bench_low_kpa',
    'bench_high_kpa',
)
SIGNATURE_COLUMNS = ('at_s', 'valve', 'user', 'success', 'message', *SIGNATURE_FIGURES)
ALARM_COLUMNS = ('at_s', 'valve', 'alarm', 'severity', 'raised')
TABLES = {
    'audit': AUDIT_COLUMNS,
    'autotunes': AUTOTUNE_COLUMNS,
    'signatures': SIGNATURE_COLUMNS,
    'alarms': ALARM_COLUMNS,
}
SCHEMA = ''.join(
    f"CREATE TABLE IF NOT EXISTS {table} (id INTEGER PRIMARY KEY, {', '.join(columns)});\n"
    for table, columns in TABLES.items()
) + ''.join(
    f'CREATE INDEX IF NOT EXISTS {table}_valve ON {table} (valve, id);\n'
    for table in ('autotunes', 'signatures', 'alarms')
)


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
            self._add_missing_columns()
        except sqlite3.Error as err:
            raise HmiError(f'{path}: cannot open the history database: {err}') from None
        except OSError as err:
            raise HmiError(f'{path}: cannot create its folder: {err.strerror}') from None

    def close(self) -> None:
        self._db.close()

    def _add_missing_columns(self) -> None:
        """A file of an older HMI lacks the columns added since: they are added (empty)."""
        for table, columns in TABLES.items():
            have = {row[1] for row in self._db.execute(f'PRAGMA table_info({table})')}
            for column in columns:
                if column not in have:
                    self._db.execute(f'ALTER TABLE {table} ADD COLUMN {column}')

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
        """An autotune's result (the action's result fields)."""
        return self._add_result('autotunes', valve, user, result, method=method, applied=applied)

    def _add_result(self, table: str, valve: str, user: str, result: dict, **asked) -> dict:
        """A row of ``table``: when, the valve, who, what was ``asked``, and the rest of its
        columns from ``result`` (None where absent or not finite)."""
        columns = TABLES[table]
        record = {'at_s': self._clock(), 'valve': valve, 'user': user, **asked}
        record |= _figures(result, [c for c in columns if c not in record])
        self._insert(table, columns, record)
        return record

    def autotunes(self, valve: str, limit: int = MAX_READ) -> list[dict]:
        return self._select('autotunes', AUTOTUNE_COLUMNS, 'WHERE valve = ?', (valve,), limit)

    def last_autotune(self, valve: str) -> dict | None:
        rows = self._select(
            'autotunes', AUTOTUNE_COLUMNS, 'WHERE valve = ? AND success', (valve,), 1
        )
        return rows[0] if rows else None

    def add_signature(self, valve: str, user: str, result: dict) -> dict:
        """A signature's outcome (the service's response fields)."""
        return self._add_result('signatures', valve, user, result)

    def signatures(self, valve: str, limit: int = MAX_READ) -> list[dict]:
        return self._select('signatures', SIGNATURE_COLUMNS, 'WHERE valve = ?', (valve,), limit)

    def add_alarm(self, valve: str, at_s: float, alarm: str, severity: str, raised: bool) -> None:
        self._insert(
            'alarms',
            ALARM_COLUMNS,
            {'at_s': at_s, 'valve': valve, 'alarm': alarm, 'severity': severity, 'raised': raised},
        )

    def alarms(self, valve: str, limit: int = MAX_READ) -> list[dict]:
        return self._select('alarms', ALARM_COLUMNS, 'WHERE valve = ?', (valve,), limit)


def _figures(result: dict, names) -> dict:
    """``result``'s ``names``, each None when absent or not finite; success a bool, message
    text."""
    record = {}
    for name in names:
        value = result.get(name)
        if isinstance(value, float) and not math.isfinite(value):
            value = None
        record[name] = value
    record['success'] = bool(result.get('success'))
    record['message'] = str(result.get('message') or '')
    return record


def _cell(value: object) -> object:
    text = str(value)
    return f"'{text}" if text[:1] in ('=', '+', '-', '@') else value
