"""Print the fail-position table of the Table 1 presets, or write it into docs/safety.md (--write).

Usage: python tools/fail_positions.py [--write]   (with ./env.sh sourced)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from positioner_lab.fail_positions import markdown_table
from positioner_runtime.files import write_atomic

DOC = Path(__file__).resolve().parents[1] / 'docs' / 'safety.md'
BEGIN, END = (
    '<!-- fail-positions: begin (tools/fail_positions.py --write) -->',
    '<!-- fail-positions: end -->',
)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument(
        '--write', action='store_true', help=f'replace the table between the markers of {DOC}'
    )
    table = markdown_table()
    if not parser.parse_args().write:
        print(table, end='')
        return 0
    text = DOC.read_text(encoding='utf-8')
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    # Only the table between the markers is this tool's; the rest is kept as it was read.
    write_atomic(DOC, f'{head}{BEGIN}\n{table}{END}{tail}'.encode('utf-8'))
    return 0


if __name__ == '__main__':
    sys.exit(main())
