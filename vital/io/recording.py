"""Episode recording off the caller's thread, with an exact account of what did not arrive.

The recorder node's executor only hands each message to ``EpisodeQueue.put``: a bounded queue (a few
seconds of every stream at full rate) that a writer thread drains into the episode's bag, so a slow
disk or a zstd chunk never stalls the subscriptions (a stalled reliable reader makes DDS publishers
overwrite what it has not taken yet). What is lost is counted, per topic:

- ``lost``: messages DDS never delivered, from gaps in the publisher's sequence numbers (exact for
  one publisher per topic, as in this graph; a topic whose numbers go backwards, a second publisher
  or a restart, starts counting afresh), plus messages the queue had no room for (exact; also
  ``overflowed_total``);
- ``gaps``: intervals between consecutive messages longer than 1.5 periods of the topic's rate.

Both go into the bag's ``custom_data`` (JSON, topics with nonzero counts) when the episode closes.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import json
import queue
import threading
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from sim_bridge import LabConfig

from . import bags
from . import topics as t

#: rmw's value for "this middleware does not number its messages"
SEQUENCE_UNSUPPORTED = 2**64 - 1
QUEUE_SECONDS = 5.0   # the queue holds this much of every recorded stream at its rate
STEP_HZ = float(LabConfig.control_hz)  # the rate of every stream that is not latched (the sim's steps)


def _libc_malloc_trim():
    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").malloc_trim
    except (OSError, AttributeError):  # not glibc: nothing to trim
        return None


_MALLOC_TRIM = _libc_malloc_trim()


def return_freed_memory() -> None:
    """Give the heap memory an episode's buffers freed back to the OS (glibc's malloc_trim), which
    glibc otherwise keeps: the recorder's RSS crept up over a 30-minute soak (docs/reliability.md)."""
    if _MALLOC_TRIM is not None:
        _MALLOC_TRIM(0)


@dataclass
class StreamAccount:
    """What one topic delivered to one episode."""

    received: int = 0
    lost: int = 0       # sequence-number gaps + queue overflow
    overflowed: int = 0  # of which the queue had no room for
    gaps: int = 0       # intervals longer than 1.5 periods
    # what the publisher had sent before the first message this episode got: sent before the episode
    # began, or before this reader had matched a new publisher (DDS gives a volatile reader nothing of that)
    before_first: int = 0
    last_sequence: int | None = None
    last_ns: int | None = None

    def arrived(self, log_ns: int, sequence: int | None, period_ns: float | None) -> None:
        self.received += 1
        if sequence is not None and sequence != SEQUENCE_UNSUPPORTED:
            if self.last_sequence is None:
                self.before_first = max(sequence - 1, 0)  # publisher sequence numbers start at 1
            elif sequence > self.last_sequence + 1:
                self.lost += sequence - self.last_sequence - 1
            self.last_sequence = sequence
        if period_ns and self.last_ns is not None and log_ns - self.last_ns > 1.5 * period_ns:
            self.gaps += 1
        self.last_ns = log_ns


@dataclass
class Episode:
    """One episode being recorded: its writer (used by the writer thread only) and its account."""

    writer: bags.EpisodeWriter
    accounts: dict[str, StreamAccount] = field(default_factory=lambda: defaultdict(StreamAccount))
    failed: threading.Event = field(default_factory=threading.Event)      # by a write error, or dropped
    discarded: threading.Event = field(default_factory=threading.Event)   # its folder is gone

    @property
    def path(self) -> Path:
        return self.writer.path

    def report(self) -> dict:
        """custom_data entries: lost, gaps and before_first per topic (JSON of the nonzero ones), and
        lost and gaps in total."""
        lost = {topic: a.lost for topic, a in sorted(self.accounts.items()) if a.lost}
        gaps = {topic: a.gaps for topic, a in sorted(self.accounts.items()) if a.gaps}
        before = {topic: a.before_first for topic, a in sorted(self.accounts.items()) if a.before_first}
        return {"lost": json.dumps(lost), "lost_total": sum(lost.values()), "gaps": json.dumps(gaps),
                "before_first": json.dumps(before),
                "gaps_total": sum(gaps.values()), "overflowed_total": sum(a.overflowed for a in self.accounts.values())}


class EpisodeQueue:
    """A writer thread and the bounded queue it drains. ``put`` messages of the open episode;
    ``close`` / ``discard`` / ``flush`` go through the same queue, so they apply in order.
    ``on_done(kind, episode, error)`` is called on the writer thread after a close ("saved"), a
    discard ("discarded") or a write error ("failed")."""

    def __init__(self, capacity: int, on_done: Callable[[str, Episode, BaseException | None], None]) -> None:
        self.capacity = capacity
        self._queue: queue.Queue = queue.Queue(maxsize=capacity)
        self._on_done = on_done
        self._thread = threading.Thread(target=self._run, name="episode-writer", daemon=True)
        self._thread.start()

    @staticmethod
    def capacity_for(topics: list[str]) -> int:
        """QUEUE_SECONDS of every stream recorded, at STEP_HZ (latched topics: one each)."""
        streams = sum(topic not in t.LATCHED_TOPICS for topic in topics)
        return max(64, int(streams * STEP_HZ * QUEUE_SECONDS) + len(topics))

    def put(self, episode: Episode, topic: str, log_ns: int, data: bytes, sequence: int | None = None) -> None:
        """Account for the message and queue it; with the queue full it is counted lost instead."""
        account = episode.accounts[topic]
        account.arrived(log_ns, sequence, None if topic in t.LATCHED_TOPICS else 1e9 / STEP_HZ)
        try:
            self._queue.put_nowait(("write", episode, (topic, log_ns, data)))
        except queue.Full:
            account.lost += 1
            account.overflowed += 1

    def close(self, episode: Episode, **facts) -> None:
        self._queue.put(("close", episode, facts))  # blocks only while the queue is full

    def update_facts(self, episode: Episode, **facts) -> None:
        self._queue.put(("facts", episode, facts))

    def discard(self, episode: Episode, timeout: float = 10.0) -> None:
        """Drop the episode; returns once its folder is gone (what is queued for it is skipped), so
        that the next episode can take its number."""
        episode.failed.set()
        self._queue.put(("discard", episode, None))
        episode.discarded.wait(timeout)

    def flush(self, episode: Episode) -> None:
        try:
            self._queue.put_nowait(("flush", episode, None))
        except queue.Full:
            pass  # the writer is busy with a backlog: its chunks end on size and time anyway

    def backlog(self) -> int:
        return self._queue.qsize()

    def stop(self) -> None:
        """Write everything queued, then end the thread."""
        self._queue.put(("stop", None, None))
        self._thread.join()

    def _run(self) -> None:
        while True:
            kind, episode, payload = self._queue.get()
            if kind == "stop":
                return
            if kind == "discard":
                episode.writer.discard()
                episode.discarded.set()
                self._on_done("discarded", episode, None)
                return_freed_memory()
                continue
            if episode.failed.is_set():
                continue  # a write error ended it, or it is being discarded: what follows for it is dropped
            try:
                if kind == "write":
                    episode.writer.write(*payload)
                elif kind == "flush":
                    episode.writer.flush()
                elif kind == "facts":
                    episode.writer.update_facts(**payload)
                elif kind == "close":
                    episode.writer.close(**payload, **episode.report())
                    self._on_done("saved", episode, None)
                    return_freed_memory()
            except OSError as error:
                episode.failed.set()
                episode.writer.abort()
                self._on_done("failed", episode, error)
