"""The figures a benchmark reports, in a form ``run_all.py`` reads without parsing the printout.

Each benchmark prints its own table as before and, given ``--json PATH``, also writes its headline
figures there: a name, the value, the goal it is held to (none where the benchmark states none) and
the baseline it measured in the same run (none where it measures none).
"""

from __future__ import annotations

import argparse
import json
import math
import operator
from dataclasses import asdict, dataclass

from positioner_runtime.files import write_atomic

GOAL_OPERATORS = {
    '<=': operator.le,
    '<': operator.lt,
    '>=': operator.ge,
    '>': operator.gt,
    '==': operator.eq,
}


@dataclass(frozen=True)
class Figure:
    name: str
    value: float
    goal: str = ''
    """'<= 0.5', '>= 100', '== 0' ...: one of GOAL_OPERATORS, a space, a number; '' for none."""
    baseline: float | None = None

    def __post_init__(self) -> None:
        if self.goal:
            op, _, number = self.goal.partition(' ')
            if op not in GOAL_OPERATORS:
                raise ValueError(
                    f'{self.name}: goal {self.goal!r} does not start with one of '
                    f'{", ".join(GOAL_OPERATORS)}'
                )
            float(number)

    def met(self) -> bool | None:
        """Whether the value meets the goal; None without a goal. A NaN value meets none."""
        if not self.goal:
            return None
        op, _, number = self.goal.partition(' ')
        return not math.isnan(self.value) and GOAL_OPERATORS[op](self.value, float(number))


def add_json_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        '--json', metavar='PATH', help='also write the headline figures to PATH as JSON'
    )


def write_json(path: str | None, figures: list[Figure]) -> None:
    """Write ``figures`` to ``path`` (nothing when None: the benchmark was run alone)."""
    if path:  # atomically: a benchmark killed meanwhile leaves no half file for run_all.py
        write_atomic(path, json.dumps([asdict(f) for f in figures]).encode('utf-8'))


def read_json(path: str) -> list[Figure]:
    with open(path, encoding='utf-8') as source:
        return [Figure(**figure) for figure in json.load(source)]
