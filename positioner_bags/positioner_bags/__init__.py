"""Rosbag2 bags as Jazzy's ``ros2 bag record`` writes them, through rosbags: a module a job.

``typestore`` (the Jazzy types plus positioner_msgs), ``metadata`` (metadata.yaml), ``directory``
(what a bag directory holds), ``storage`` (rosbags' MCAP and sqlite3 storages with what rosbag2
adds), ``writer`` (``BagWriter``), ``threaded_writer`` (a writer fed from any thread, flushed so
that a kill loses at most half a second), ``repair`` (what a kill left, made a complete bag),
``reader`` (``open_reader``, ``read_bag``), ``info`` (what ``ros2 bag info`` tells, as data),
``playback`` (the replay's timing core: when each message goes out, and on which topic), ``stats``
(a recording's counts per topic), ``selection`` (the topics a recording takes by regular
expression), ``errors``. Used by the live recorder, the bag commands
(positioner_bringup) and the offline analysis (positioner_lab).
"""

from __future__ import annotations

from positioner_bags.directory import remove_bag
from positioner_bags.errors import BagError
from positioner_bags.reader import open_reader
from positioner_bags.repair import RepairReport, repair_bag
from positioner_bags.selection import TopicSelection
from positioner_bags.stats import TopicStats, format_stats
from positioner_bags.storage import STORAGES
from positioner_bags.threaded_writer import ThreadedBagWriter
from positioner_bags.typestore import jazzy_typestore, share_directory
from positioner_bags.writer import BagWriter

__all__ = [
    'STORAGES',
    'BagError',
    'BagWriter',
    'RepairReport',
    'ThreadedBagWriter',
    'TopicSelection',
    'TopicStats',
    'format_stats',
    'jazzy_typestore',
    'open_reader',
    'remove_bag',
    'repair_bag',
    'share_directory',
]
