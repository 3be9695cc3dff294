"""Rules R1-R8 of the heterogenic autotuner: controller settings from one identified time constant.

Section 5.2 of the paper, fitted to an expert's tuning of ten actuators: R1 log kp linear in log
T_up, R2 kp proportional to T_down, R3/R4 Ti proportional to T_up/T_down, R5/R6 Td proportional to
T_up/T_down, R7 Tr exponential in T_up, R8 Tr proportional to T_down. A rules file holds the
coefficients for one positioner (they depend on its I/P transducer), the clamp ranges of the
controller's parameters and where the numbers came from.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
import yaml

from positioner_autotune.errors import RulesError
from positioner_runtime.files import FileError, read_text, write_owned

__all__ = [
    'BASES',
    'DEFAULT_MODEL',
    'EXPERT_TABLE_KIND',
    'ExpertRow',
    'FitQuality',
    'FitStat',
    'LAWS',
    'Law',
    'MODELS',
    'RULE_NAMES',
    'RULES_CAP_BYTES',
    'RULES_KIND',
    'Rules',
    'RulesError',
    'SETTINGS',
    'TunedSettings',
    'default_expert_rows',
    'default_rules',
    'dump_rules',
    'fit_rules',
    'load_rules',
    'read_expert_csv',
]

SETTINGS = ('kp', 'ti_s', 'td_s', 'tr_s')
#: The model of the shipped rules, and what fitting and calibrating use unless told otherwise.
DEFAULT_MODEL = 'saturating'
BASES = ('up', 'down', 'both')  # which identified time constant(s) the settings come from
LAWS = ('proportional', 'power', 'exponential', 'saturating')
# The law of every rule, per model: 'paper' is section 5.2; 'power' fits every rule log-log;
# 'saturating' is 'power' with kp proportional to T below a corner time and level above it.
_SATURATING_KP = {'kp': 'saturating', 'ti_s': 'power', 'td_s': 'power', 'tr_s': 'power'}
MODELS: dict[str, dict[str, dict[str, str]]] = {
    'paper': {
        'up': {
            'kp': 'power',
            'ti_s': 'proportional',
            'td_s': 'proportional',
            'tr_s': 'exponential',
        },
        'down': dict.fromkeys(SETTINGS, 'proportional'),
    },
    'power': {'up': dict.fromkeys(SETTINGS, 'power'), 'down': dict.fromkeys(SETTINGS, 'power')},
    'saturating': {'up': dict(_SATURATING_KP), 'down': dict(_SATURATING_KP)},
}
RULE_NAMES = {
    ('up', 'kp'): 'R1',
    ('down', 'kp'): 'R2',
    ('up', 'ti_s'): 'R3',
    ('down', 'ti_s'): 'R4',
    ('up', 'td_s'): 'R5',
    ('down', 'td_s'): 'R6',
    ('up', 'tr_s'): 'R7',
    ('down', 'tr_s'): 'R8',
}
EXPERT_COLUMNS = ('actuator', 't_up_s', 't_down_s') + SETTINGS
_TOP_KEYS = ('model', 'provenance', 'up', 'down', 'limits')
#: The most a rules file may be: the shipped one is under 2 kB, so this leaves room for comments
#: and bounds what a path set by anyone (the autotune's rules_file) can make the node read.
RULES_CAP_BYTES = 64 * 1024
#: The most an expert table may be: ten thousand actuators.
EXPERT_TABLE_CAP_BYTES = 1024 * 1024
#: The kinds of file positioner_runtime.files marks them with: a rules file, an expert table.
RULES_KIND = 'rules'
EXPERT_TABLE_KIND = 'expert table'


def _check_model(model: object) -> None:
    if not isinstance(model, str) or model not in MODELS:
        raise RulesError(f"model: expected one of {', '.join(MODELS)}, got {model!r}")


def _found(value: object) -> str:
    """What a value read from a file is, by its type alone: an error never echoes a file's
    content (a path set by a peer could name any file of the host)."""
    if value is None:
        return 'nothing'
    if value == '':
        return 'an empty text'
    for types, name in (
        (bool, 'true or false'),
        ((int, float), 'a number'),
        (str, 'a text'),
        (list, 'a list'),
        (dict, 'a mapping'),
    ):
        if isinstance(value, types):
            return name
    return f'a {type(value).__name__}'  # a date, a timestamp, !!binary bytes


@dataclass(frozen=True)
class Law:
    """One rule: proportional y = a T, power y = a T^b, exponential y = a exp(b T), saturating y =
    a T / (T + b) (T in s): a saturating law is a at T >> b and falls as (a / b) T below the corner
    b."""

    kind: str
    a: float
    b: float = 1.0

    def __call__(self, t_s: float) -> float:
        """The law at T = t_s > 0; inf where a float overflows (the settings clamp it to their
        limit)."""
        if self.a == 0.0:
            return 0.0
        try:
            if self.kind == 'proportional':
                return self.a * t_s
            if self.kind == 'power':
                return self.a * t_s**self.b
            if self.kind == 'saturating':
                return self.a * (t_s / (t_s + self.b))
            return self.a * math.exp(self.b * t_s)
        except OverflowError:
            return math.inf


@dataclass(frozen=True)
class TunedSettings:
    """Controller settings, already clamped to the controller's ranges."""

    kp: float
    ti_s: float
    td_s: float
    tr_s: float


@dataclass(frozen=True)
class Rules:
    """The eight rules of one positioner model, the clamp ranges and their provenance."""

    model: str
    up: Mapping[str, Law]  # R1, R3, R5, R7: settings from T_up
    down: Mapping[str, Law]  # R2, R4, R6, R8: settings from T_down
    limits: Mapping[str, tuple[float, float]]  # (lowest, highest) of each setting
    provenance: str

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise :class:`RulesError` naming the first law or limit that does not fit the model
        (not its numbers: rules loaded from a file are checked here too, and no error quotes a
        file)."""
        _check_model(self.model)
        for basis in ('up', 'down'):
            laws = getattr(self, basis)
            if sorted(laws) != sorted(SETTINGS):
                raise RulesError(
                    f"{basis}: expected the settings {', '.join(SETTINGS)}, got {', '.join(laws)}"
                )
            for setting, law in laws.items():
                expected = MODELS[self.model][basis][setting]
                if law.kind != expected:
                    raise RulesError(
                        f'{basis}.{setting}: model {self.model!r} needs a {expected} law, got '
                        f'{law.kind}'
                    )
                if not (math.isfinite(law.a) and math.isfinite(law.b) and law.a >= 0):
                    raise RulesError(f'{basis}.{setting}: coefficients must be finite with a >= 0')
                if law.kind == 'proportional' and law.b != 1.0:
                    raise RulesError(
                        f'{basis}.{setting}: a proportional law has no b (it must be 1)'
                    )
                if law.kind == 'saturating' and not law.b > 0:
                    raise RulesError(
                        f'{basis}.{setting}: a saturating law needs a corner time b > 0 s'
                    )
        if sorted(self.limits) != sorted(SETTINGS):
            raise RulesError(
                f"limits: expected the settings {', '.join(SETTINGS)}, got "
                f"{', '.join(self.limits)}"
            )
        for setting, (lowest, highest) in self.limits.items():
            if not (math.isfinite(lowest) and math.isfinite(highest) and 0 <= lowest <= highest):
                raise RulesError(f'limits.{setting}: expected finite 0 <= low <= high')

    def settings(
        self, t_up_s: float | None, t_down_s: float | None, basis: str = 'both'
    ) -> TunedSettings:
        """Settings from T_up ('up': R1, R3, R5, R7), T_down ('down': R2, R4, R6, R8) or both.

        'both' takes the geometric mean of the two, sqrt(up * down): the rules are fits in log
        space or ratios, so the mean of logs is the neutral compromise. Each setting is then
        clamped to its limits.
        """
        if basis not in BASES:
            raise RulesError(f"basis: expected one of {', '.join(BASES)}, got {basis!r}")
        values = {}
        for name, t_s in (('up', t_up_s), ('down', t_down_s)):
            if basis in (name, 'both'):
                if t_s is None or not (math.isfinite(t_s) and t_s > 0):
                    raise RulesError(f'basis {basis!r} needs a finite t_{name}_s > 0, got {t_s!r}')
                laws = getattr(self, name)
                values[name] = {setting: laws[setting](t_s) for setting in SETTINGS}
        clamped = {}
        for setting in SETTINGS:
            if (
                basis == 'both'
            ):  # as sqrt(up) sqrt(down), so that up * down cannot overflow; 0 * inf is 0
                up, down = values['up'][setting], values['down'][setting]
                value = math.sqrt(up) * math.sqrt(down) if up and down else 0.0
            else:
                value = values[basis][setting]
            lowest, highest = self.limits[setting]
            clamped[setting] = min(max(value, lowest), highest)
        return TunedSettings(**clamped)


# --- files
# ----------------------------------------------------------------------------------------
def _number(value: object, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise RulesError(f'{key}: expected a finite number, got {_found(value)}')
    if not math.isfinite(value):
        raise RulesError(f'{key}: expected a finite number, got an infinite or NaN one')
    return float(value)


def _mapping(value: object, key: str, allowed: Sequence[str]) -> Mapping[str, object]:
    """``value`` if it is a mapping of exactly the keys ``allowed``; the error names the keys
    expected, never one found (a key is the file's content too)."""
    if not isinstance(value, dict):
        raise RulesError(f'{key}: expected a mapping, got {_found(value)}')
    unknown = sum(name not in allowed for name in value)
    if unknown:
        raise RulesError(
            f"{key}: {unknown} unknown key{'s' if unknown > 1 else ''} (expected "
            f"{', '.join(allowed)})"
        )
    missing = [name for name in allowed if name not in value]
    if missing:
        raise RulesError(f"{key}: missing {', '.join(missing)}")
    return value


def _rules_from(data: object) -> Rules:
    top = _mapping(data, 'rules', _TOP_KEYS)
    model, provenance = top['model'], top['provenance']
    if not isinstance(model, str) or model not in MODELS:  # as _check_model, quoting nothing
        found = 'another name' if isinstance(model, str) else _found(model)
        raise RulesError(f"model: expected one of {', '.join(MODELS)}, got {found}")
    if not isinstance(provenance, str) or not provenance.strip():
        raise RulesError(f'provenance: expected a non-empty text, got {_found(provenance)}')
    laws = {}
    for basis in ('up', 'down'):
        entries = _mapping(top[basis], basis, SETTINGS)
        laws[basis] = {}
        for setting in SETTINGS:
            kind = MODELS[model][basis][setting]
            key = f'{basis}.{setting}'
            entry = _mapping(
                entries[setting], key, ('a',) if kind == 'proportional' else ('a', 'b')
            )
            coefficients = {name: _number(value, f'{key}.{name}') for name, value in entry.items()}
            laws[basis][setting] = Law(kind, **coefficients)
    limits = {}
    for setting, pair in _mapping(top['limits'], 'limits', SETTINGS).items():
        if not isinstance(pair, list) or len(pair) != 2:
            found = f'a list of {len(pair)}' if isinstance(pair, list) else _found(pair)
            raise RulesError(f'limits.{setting}: expected [low, high], got {found}')
        limits[setting] = (
            _number(pair[0], f'limits.{setting}[0]'),
            _number(pair[1], f'limits.{setting}[1]'),
        )
    return Rules(model, laws['up'], laws['down'], limits, provenance)


# What each error of PyYAML means, in words of ours: its own messages quote what they found.
_YAML_PROBLEMS = (
    (yaml.scanner.ScannerError, 'a character or token YAML cannot read'),
    (yaml.parser.ParserError, 'a structure YAML cannot parse'),
    (yaml.composer.ComposerError, 'an anchor undefined or defined twice'),
    (yaml.constructor.ConstructorError, 'a tag or value safe YAML does not construct'),
)


def _parse_rules(text: str, where: str) -> Rules:
    """The rules in ``text``; RulesError saying where and what is wrong, in terms of the keys and
    types expected and the line and column, never quoting ``text``."""
    try:
        data = yaml.safe_load(text)
    except yaml.MarkedYAMLError as err:
        mark = err.problem_mark or err.context_mark
        at = f' at line {mark.line + 1}, column {mark.column + 1}' if mark else ''
        problem = next(
            (words for kind, words in _YAML_PROBLEMS if isinstance(err, kind)), 'an error'
        )
        raise RulesError(f'{where}: not valid YAML{at}: {problem}') from None
    except yaml.reader.ReaderError as err:
        raise RulesError(
            f'{where}: not valid YAML: character {err.position} is one YAML does not allow'
        ) from None
    except yaml.YAMLError:
        raise RulesError(f'{where}: not valid YAML') from None
    except RecursionError:
        raise RulesError(f'{where}: not valid rules: nested too deeply') from None
    except ValueError:  # a constructor's own: a number of thousands of digits, a bad date
        raise RulesError(f'{where}: not valid YAML: a value safe YAML cannot construct') from None
    try:
        return _rules_from(data)
    except RulesError as err:
        raise RulesError(f'{where}: {err}') from None


def load_rules(path: str | Path) -> Rules:
    """Read and strictly validate a rules YAML file (unknown or missing keys, non-numbers are
    errors). Only a regular file of at most RULES_CAP_BYTES is read, and no error quotes it: the
    autotune node reads whatever path its rules_file parameter is set to."""
    try:
        text = read_text(path, RULES_CAP_BYTES)
    except FileError as err:
        raise RulesError(f'rules file {err}') from None
    return _parse_rules(text, f'rules file {path}')


def default_rules() -> Rules:
    """The packaged rules (data/rules_default.yaml): fitted to the simulated expert by `positioner
    calibrate`."""
    text = (
        resources.files('positioner_autotune')
        .joinpath('data/rules_default.yaml')
        .read_text(encoding='utf-8')
    )
    return _parse_rules(text, 'packaged rules_default.yaml')


def default_expert_rows() -> list[ExpertRow]:
    """The expert table the packaged rules were fitted to (data/expert_default.csv, written by
    `positioner calibrate --expert-csv` in the same run): the packaged rules' evidence, and a start
    for fitting other rule shapes with `positioner fit-rules`."""
    with resources.as_file(
        resources.files('positioner_autotune').joinpath('data/expert_default.csv')
    ) as path:
        return read_expert_csv(path)


class _Dumper(yaml.SafeDumper):
    """Safe YAML with multi-line text as literal blocks."""


_Dumper.add_representer(
    str,
    lambda dumper, text: dumper.represent_scalar(
        'tag:yaml.org,2002:str', text, style='|' if '\n' in text else None
    ),
)


def dump_rules(
    rules: Rules, path: str | Path, *, force: bool = False, inputs: Sequence[str | Path] = ()
) -> None:
    """Write ``rules`` as a YAML file that :func:`load_rules` reads back equal, marked as
    positioner's rules: over a file only if positioner wrote it as rules (or ``force``), never over
    one of ``inputs`` (positioner_runtime.files.write_owned; its FileError otherwise)."""

    def law(entry: Law) -> dict[str, float]:
        return {'a': entry.a} if entry.kind == 'proportional' else {'a': entry.a, 'b': entry.b}

    data = {
        'model': rules.model,
        'provenance': rules.provenance,
        'up': {setting: law(rules.up[setting]) for setting in SETTINGS},
        'down': {setting: law(rules.down[setting]) for setting in SETTINGS},
        'limits': {setting: list(rules.limits[setting]) for setting in SETTINGS},
    }
    header = ''.join(
        [
            '# positioner_autotune rules R1-R8, T in s.\n',
            '# Laws: proportional y = a*T, power y = a*T^b, exponential y = a*exp(b*T), '
            'saturating y = a*T/(T+b).\n',
            f'# Model {rules.model!r}:\n',
        ]
        + [
            f'#   {RULE_NAMES[basis, setting]} {basis}.{setting}: '
            f'{MODELS[rules.model][basis][setting]}\n'
            for setting in SETTINGS
            for basis in ('up', 'down')
        ]
    )
    text = header + yaml.dump(data, Dumper=_Dumper, sort_keys=False)
    write_owned(path, text, RULES_KIND, force=force, inputs=inputs)


# --- fitting
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ExpertRow:
    """One actuator as the expert tuned it, with its identified time constants."""

    actuator: str
    t_up_s: float
    t_down_s: float
    kp: float
    ti_s: float
    td_s: float
    tr_s: float


@dataclass(frozen=True)
class FitStat:
    """How well one rule fits the expert: r2 in the space it was fitted in (log y for power and
    exponential laws, y for proportional ones, about the mean), rms of (rule - expert) / expert
    over the rows with a nonzero setting, and the number of rows."""

    rule: str
    basis: str
    setting: str
    law: str
    n: int
    r2: float
    rms_rel_error: float


@dataclass(frozen=True)
class FitQuality:
    """Fit statistics of R1..R8, in that order."""

    stats: tuple[FitStat, ...]

    def stat(self, basis: str, setting: str) -> FitStat:
        for entry in self.stats:
            if (entry.basis, entry.setting) == (basis, setting):
                return entry
        raise RulesError(f'no fit statistic for basis {basis!r}, setting {setting!r}')


def _fit_saturating(t: np.ndarray, log_y: np.ndarray) -> tuple[float, float]:
    """Least squares of log y = log a + log T - log(T + b): for each corner b the best log a is a
    mean, so only b is searched, on a log grid around the data's times and then by golden
    section."""

    def fitted(log_b: float) -> tuple[float, np.ndarray]:
        shape = np.log(t) - np.log(t + math.exp(log_b))
        log_a = float(np.mean(log_y - shape))
        return log_a, log_a + shape

    def cost(log_b: float) -> float:
        return float(np.sum((log_y - fitted(log_b)[1]) ** 2))

    grid = np.linspace(math.log(t.min()) - 6.0, math.log(t.max()) + 6.0, 241)
    best = int(np.argmin([cost(value) for value in grid]))
    low, high = grid[max(best - 1, 0)], grid[min(best + 1, grid.size - 1)]
    ratio = (math.sqrt(5.0) - 1.0) / 2.0
    for _ in range(60):
        left, right = high - ratio * (high - low), low + ratio * (high - low)
        low, high = (low, right) if cost(left) < cost(right) else (left, high)
    log_b = (low + high) / 2.0
    return math.exp(fitted(log_b)[0]), math.exp(log_b)


def _fit_law(kind: str, t: np.ndarray, y: np.ndarray, what: str) -> tuple[Law, float]:
    """Least squares in the law's own space; return the law and r2 in that space."""
    if kind == 'proportional':  # through the origin: a = sum(t y) / sum(t^2)
        law = Law(kind, float(t @ y / (t @ t)))
        fitted, observed = law.a * t, y
    else:
        if np.any(y <= 0):
            raise RulesError(f'{what}: a {kind} law needs settings > 0, got {y[y <= 0][0]:g}')
        observed = np.log(y)
        if kind == 'saturating':
            law = Law(kind, *_fit_saturating(t, observed))
            fitted = np.log([law(value) for value in t])
        else:
            u = np.log(t) if kind == 'power' else t  # log y = log a + b u
            b, log_a = np.polyfit(u, observed, 1)
            law = Law(kind, float(math.exp(log_a)), float(b))
            fitted = log_a + b * u
    total = float(np.sum((observed - observed.mean()) ** 2))
    r2 = 1.0 - float(np.sum((observed - fitted) ** 2)) / total if total > 0 else math.nan
    return law, r2


def fit_rules(
    rows: Sequence[ExpertRow],
    *,
    limits: Mapping[str, tuple[float, float]],
    model: str = DEFAULT_MODEL,
    source: str = 'expert rows',
) -> tuple[Rules, FitQuality]:
    """Fit the eight rules of ``model`` to the expert's settings; the rules clamp their settings to
    ``limits``."""
    _check_model(model)
    if len(rows) < 3:
        raise RulesError(f'fitting needs at least 3 expert rows, got {len(rows)}')
    laws: dict[str, dict[str, Law]] = {'up': {}, 'down': {}}
    stats = []
    for setting in SETTINGS:
        y = np.array([getattr(row, setting) for row in rows])
        for basis in ('up', 'down'):
            t = np.array([getattr(row, f't_{basis}_s') for row in rows])
            kind = MODELS[model][basis][setting]
            rule = RULE_NAMES[basis, setting]
            law, r2 = _fit_law(kind, t, y, f'{rule} ({basis}.{setting})')
            predicted = np.array([law(value) for value in t])
            nonzero = y != 0
            relative = (predicted[nonzero] - y[nonzero]) / y[nonzero]
            rms = float(np.sqrt(np.mean(relative**2))) if relative.size else math.nan
            laws[basis][setting] = law
            stats.append(FitStat(rule, basis, setting, kind, len(rows), r2, rms))
    stats.sort(key=lambda entry: int(entry.rule[1:]))
    provenance = (
        f'least-squares fit of model {model!r} to {len(rows)} rows of {source} '
        f"({', '.join(row.actuator for row in rows)}) by positioner_autotune.rules.fit_rules"
    )
    rules = Rules(model, laws['up'], laws['down'], dict(limits), provenance)
    return rules, FitQuality(tuple(stats))


def read_expert_csv(path: str | Path) -> list[ExpertRow]:
    """Read an expert table: a header with the columns of :class:`ExpertRow` (others ignored), one
    actuator a line; lines starting with '#' are comments. Times and kp, ti_s must be > 0, td_s and
    tr_s >= 0. At most EXPERT_TABLE_CAP_BYTES of a regular file is read; errors name the line and
    column, never what the file holds."""
    try:
        text = read_text(path, EXPERT_TABLE_CAP_BYTES)
    except FileError as err:
        raise RulesError(f'expert table {err}') from None
    lines = [
        (number, line)
        for number, line in enumerate(io.StringIO(text, newline=''), 1)
        if line.strip() and not line.lstrip().startswith('#')
    ]
    if not lines:
        raise RulesError(f'expert table {path} is empty')
    records = list(csv.reader(line for _, line in lines))
    header = [name.strip() for name in records[0]]
    missing = [name for name in EXPERT_COLUMNS if name not in header]
    if missing:
        raise RulesError(f"expert table {path}: missing column(s) {', '.join(missing)}")
    duplicated = [name for name in EXPERT_COLUMNS if header.count(name) > 1]
    if duplicated:
        raise RulesError(f"expert table {path}: duplicated column(s) {', '.join(duplicated)}")
    rows = []
    for (number, _), record in zip(lines[1:], records[1:]):
        where = f'expert table {path} line {number}'
        if len(record) != len(header):
            raise RulesError(f'{where}: {len(record)} fields, the header has {len(header)}')
        cells = {name: record[header.index(name)].strip() for name in EXPERT_COLUMNS}
        if not cells['actuator']:
            raise RulesError(f'{where}: empty actuator name')
        values = {}
        for name in EXPERT_COLUMNS[1:]:
            try:
                value = float(cells[name])
            except ValueError:
                raise RulesError(f'{where}: {name} is not a number') from None
            positive = name in ('t_up_s', 't_down_s', 'kp', 'ti_s')
            if not math.isfinite(value) or value < 0 or (positive and value == 0):
                raise RulesError(
                    f'{where}: {name} must be finite and {"> 0" if positive else ">= 0"}'
                )
            values[name] = value
        rows.append(ExpertRow(cells['actuator'], **values))
    if not rows:
        raise RulesError(f'expert table {path} has a header but no rows')
    return rows
