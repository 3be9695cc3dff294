"""What a recording counted per topic: received, written, dropped before reaching it, and
discarded by it."""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

if TYPE_CHECKING:
    from collections.abc import Iterable

__all__ = ['TopicStats', 'format_stats']


class TopicStats(NamedTuple):
    """One topic's record: messages received, written to the bag, dropped before reaching us, and
    discarded.

    ``dropped`` counts gaps in the publisher's sequence numbers: messages it sent that never
    arrived (middleware history overflow, lost best-effort samples) while one publisher fed the
    topic. ``discarded`` counts messages received while the recording's queue to its writer was
    full (the disk could not keep up).
    """

    topic: str
    msgtype: str
    received: int
    written: int
    dropped: int
    discarded: int = 0


def format_stats(stats: Iterable[TopicStats]) -> str:
    """The counts as a table, one topic a line; a line after it names the topics that discarded
    messages, if any did."""
    stats = list(stats)
    rows = [('topic', 'type', 'received', 'written', 'dropped')]
    rows += [(s.topic, s.msgtype, str(s.received), str(s.written), str(s.dropped)) for s in stats]
    widths = [max(len(row[column]) for row in rows) for column in range(len(rows[0]))]
    lines = [
        '  '.join(
            cell.ljust(width) if column < 2 else cell.rjust(width)
            for column, (cell, width) in enumerate(zip(row, widths))
        ).rstrip()
        for row in rows
    ]
    if discarded := [f'{s.topic} {s.discarded}' for s in stats if s.discarded]:
        lines.append(f'discarded (the queue to the writer was full): {", ".join(discarded)}')
    return '\n'.join(lines)
