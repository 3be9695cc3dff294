"""What a recording counted per topic: received, written, and dropped before reaching it."""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

if TYPE_CHECKING:
    from collections.abc import Iterable

__all__ = ['TopicStats', 'format_stats']


class TopicStats(NamedTuple):
    """One topic's record: messages received, written to the bag, and dropped before reaching us.

    ``dropped`` counts gaps in the publisher's sequence numbers: messages it sent that never
    arrived (middleware history overflow, lost best-effort samples) while one publisher fed the
    topic.
    """

    topic: str
    msgtype: str
    received: int
    written: int
    dropped: int


def format_stats(stats: Iterable[TopicStats]) -> str:
    """The counts as a table, one topic a line."""
    rows = [('topic', 'type', 'received', 'written', 'dropped')]
    rows += [(s.topic, s.msgtype, str(s.received), str(s.written), str(s.dropped)) for s in stats]
    widths = [max(len(row[column]) for row in rows) for column in range(len(rows[0]))]
    return '\n'.join(
        '  '.join(
            cell.ljust(width) if column < 2 else cell.rjust(width)
            for column, (cell, width) in enumerate(zip(row, widths))
        ).rstrip()
        for row in rows
    )
