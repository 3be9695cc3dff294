"""Which topics a recording takes beyond those it names: ``TopicSelection``, rosbag2's ``--regex``
and ``--exclude-regex``.

Regular expressions (Python's ``re``), each matched against a topic's whole absolute name, so that
``/valve_0[1-4]/.*`` takes four cells and ``.*/actuator/drive`` leaves out every cell's drive; a
name matched only in part is not taken. No ROS here: the recorder node asks for each name it sees.
"""

from __future__ import annotations

import re

from positioner_bags.errors import BagError

__all__ = ['TopicSelection']


def _compile(pattern: str, option: str) -> re.Pattern[str] | None:
    try:
        return re.compile(pattern) if pattern else None
    except re.error as err:
        raise BagError(f'{option} {pattern!r} is not a regular expression: {err}') from None


class TopicSelection:
    """Topics taken by the regular expression ``include`` ('' = none beyond the named ones) and
    left out by ``exclude`` ('' = none), both matched against the whole absolute name."""

    def __init__(self, include: str = '', exclude: str = '') -> None:
        self._include = _compile(include, 'the topic regex')
        self._exclude = _compile(exclude, 'the exclude regex')

    def excluded(self, name: str) -> bool:
        """``name`` is left out, named or not."""
        return self._exclude is not None and self._exclude.fullmatch(name) is not None

    def included(self, name: str) -> bool:
        """``name``, seen in the graph, is to be recorded though not named."""
        return (
            self._include is not None
            and self._include.fullmatch(name) is not None
            and not self.excluded(name)
        )
