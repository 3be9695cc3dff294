"""A bag written from the subscription callbacks of a live recorder: ``ThreadedBagWriter``.

It takes serialized messages from any thread, hands them to its writer thread through a queue
bounded in bytes, and counts per topic what arrived, what was written, what the publisher's
sequence numbers say was lost and what a full queue discarded. The writer thread owns a
:class:`positioner_bags.writer.BagWriter` and flushes it every ``FLUSH_PERIOD_S``, which is what
makes a recording survive a kill (and :func:`positioner_bags.repair.repair_bag` complete it). The
first write or flush that fails (a full disk) stops the writing at once and is exposed as
``error``, so that the recorder reports it while it happens, not at close; closing then leaves the
bag as a kill would, everything flushed before the error on the disk for repair to complete. No
ROS here: the recorder node (positioner_bringup) only wires its subscriptions to ``receive``.
"""

from __future__ import annotations

import functools
import queue
import threading
import time
from concurrent.futures import Future
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

from positioner_bags.errors import BagError
from positioner_bags.stats import TopicStats
from positioner_bags.writer import BagWriter

if TYPE_CHECKING:
    from collections.abc import Callable, Sequence

    from rosbags.interfaces import Qos

__all__ = ['FLUSH_PERIOD_S', 'QUEUE_BYTES', 'QUEUE_ITEM_OVERHEAD_BYTES', 'ThreadedBagWriter']

# A recording commits (sqlite3) or closes its MCAP chunk and syncs the file at least this often,
# also when no message comes: a kill, or a power loss, loses at most about this much.
FLUSH_PERIOD_S = 0.5
# The default bound of the queue to the writer thread: a cell's recording (about 100 kB/s) can
# wait 10 minutes for a slow disk; a flood of large messages cannot take more memory than this.
QUEUE_BYTES = 64 * 2**20
# What a queued message costs besides its bytes: the Python objects that carry it (measured: a
# tuple of 5, a bytes header, 3 ints, about 200 bytes).
QUEUE_ITEM_OVERHEAD_BYTES = 200


@dataclass
class _TopicCount:
    """Running counts of one topic, updated by the thread that receives its messages."""

    msgtype: str
    received: int = 0
    dropped: int = 0
    discarded: int = 0
    last_sequence: int | None = None

    def receive(self, sequence: int | None) -> None:
        """Count one message; a sequence number beyond the next expected one means the ones between
        were lost."""
        self.received += 1
        if (
            sequence is not None
            and self.last_sequence is not None
            and sequence > self.last_sequence + 1
        ):
            self.dropped += sequence - self.last_sequence - 1
        self.last_sequence = sequence


class _Call(NamedTuple):
    """Work for the writer thread whose outcome the caller waits for."""

    future: Future
    function: Callable[[], Any]


class ThreadedBagWriter:
    """A bag fed from any thread: messages queue, up to ``queue_bytes``, to one writer thread.

    That thread owns the ``BagWriter`` from opening to closing (rosbags' sqlite3 storage works only
    in the thread that opened it); opening and ``add_topic`` wait for it and raise its errors. It
    flushes the bag every ``flush_period_s``, also while no message comes, so that a kill loses at
    most that much. A message that would take the queue beyond ``queue_bytes`` (its bytes plus
    QUEUE_ITEM_OVERHEAD_BYTES each) is discarded and counted. ``receive`` for one topic must come
    from one thread at a time (the subscription callbacks of a node in one callback group).
    ``close`` writes what is queued, then finalises the bag; after a write error it only closes the
    file, and raises that error.
    """

    def __init__(
        self,
        path: Path | str,
        *,
        flush_period_s: float = FLUSH_PERIOD_S,
        queue_bytes: int = QUEUE_BYTES,
        **writer_options: Any,
    ) -> None:
        self._queue: queue.SimpleQueue[_Call | tuple[str, bytes, int, int | None] | None] = (
            queue.SimpleQueue()
        )
        self._counts: dict[str, _TopicCount] = {}
        self._error: Exception | None = None
        self._closed = False
        self._flush_period_s = flush_period_s
        self._queue_bytes = queue_bytes
        self._queued_bytes = 0
        self._queued_lock = threading.Lock()
        self._writer: BagWriter | None = None
        self._thread = threading.Thread(target=self._serve, name=f'bag writer {path}', daemon=True)
        self._thread.start()
        try:
            self._writer = self._call(BagWriter, path, **writer_options)
        except BaseException:
            self._queue.put(None)
            self._thread.join()
            raise

    @property
    def writer(self) -> BagWriter:
        assert self._writer is not None
        return self._writer

    def add_topic(self, topic: str, msgtype: str, offered_qos: Sequence[Qos] = ()) -> None:
        """Open ``topic`` in the bag; call before its first message. Refused after a write
        error."""
        if self._error is not None:
            raise BagError(f'writing {self.writer.path} failed: {self._error}')
        self._call(self.writer.add_topic, topic, msgtype, offered_qos)
        self._counts[topic] = _TopicCount(msgtype)

    def receive(
        self,
        topic: str,
        data: bytes,
        timestamp_ns: int,
        sequence: int | None = None,
        publish_time_ns: int | None = None,
    ) -> None:
        """Queue one serialized message received at ``timestamp_ns`` and sent at
        ``publish_time_ns``.

        ``sequence`` is the publisher's sequence number, or None when it cannot be attributed to
        one publisher (several publish on the topic, or the middleware does not say). Discarded
        (counted) if the queue is full; after a write error, only counted as received.
        """
        count = self._counts[topic]
        count.receive(sequence)
        if self._error is not None:
            return
        cost = len(data) + QUEUE_ITEM_OVERHEAD_BYTES
        with self._queued_lock:
            if self._queued_bytes + cost > self._queue_bytes:
                count.discarded += 1
                return
            self._queued_bytes += cost
        self._queue.put((topic, data, timestamp_ns, publish_time_ns))

    @property
    def received(self) -> int:
        """Messages received on all topics."""
        return sum(count.received for count in self._counts.values())

    @property
    def error(self) -> Exception | None:
        """The write or flush that failed, if one did: nothing is written after it."""
        return self._error

    @property
    def queued_bytes(self) -> int:
        """What the queue to the writer holds now, counted as against ``queue_bytes``."""
        return self._queued_bytes

    def stats(self) -> tuple[TopicStats, ...]:
        """Counts per topic, in the order the topics were added."""
        return tuple(
            TopicStats(
                topic,
                count.msgtype,
                count.received,
                self.writer.count(topic),
                count.dropped,
                count.discarded,
            )
            for topic, count in self._counts.items()
        )

    def close(self) -> tuple[TopicStats, ...]:
        """Write what is queued, finalise the bag and return the counts; closing again only returns
        them. After a write error: close the file as it is (what was flushed stays there for
        :func:`positioner_bags.repair.repair_bag`) and raise the error."""
        if not self._closed:
            self._closed = True
            try:
                self._call(self._finish)
            finally:
                self._queue.put(None)
                self._thread.join()
            if self._error is not None:
                written = sum(stats.written for stats in self.stats())
                raise BagError(
                    f'writing {self.writer.path} failed after {written} of {self.received} '
                    f'messages: {self._error}; what was written before is kept: '
                    f'`positioner bag repair {self.writer.path}` completes it'
                ) from self._error
        return self.stats()

    def _finish(self) -> None:
        """On the writer thread, after everything queued: finalise the bag, or, after an error,
        leave it as a kill would (finalising on a full disk could only write a broken index)."""
        if self._error is None:
            try:
                self.writer.close()
                return
            except BagError as err:
                self._error = err
        self.writer.abort()

    def _call(self, function: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        """Run ``function`` on the writer thread, after everything queued before, and return its
        result."""
        future: Future = Future()
        self._queue.put(_Call(future, functools.partial(function, *args, **kwargs)))
        return future.result()

    def _serve(self) -> None:
        flush_at = time.monotonic() + self._flush_period_s
        while True:
            try:
                item = self._queue.get(timeout=max(0.0, flush_at - time.monotonic()))
            except queue.Empty:
                item = _FLUSH
            if item is None:
                return
            if isinstance(item, _Call):
                try:
                    item.future.set_result(item.function())
                except BaseException as err:  # noqa: BLE001 - raised again in the waiting caller
                    item.future.set_exception(err)
            elif item is not _FLUSH:
                topic, data, timestamp_ns, publish_time_ns = item
                if self._error is None:
                    self._guard(self.writer.write, topic, data, timestamp_ns, publish_time_ns)
                with self._queued_lock:
                    self._queued_bytes -= len(data) + QUEUE_ITEM_OVERHEAD_BYTES
            if time.monotonic() >= flush_at:
                if self._writer is not None and not self._closed and self._error is None:
                    self._guard(self._writer.flush)
                flush_at = time.monotonic() + self._flush_period_s

    def _guard(self, function: Callable[..., None], *args: Any) -> None:
        """Run a write or flush; its error is kept (``error``, then close() raises it), and stops
        the writing: the queue keeps draining."""
        try:
            function(*args)
        except Exception as err:  # noqa: BLE001 - reported by error and close()
            self._error = err


# What the writer thread does when the flush period ends with nothing queued.
_FLUSH = object()
