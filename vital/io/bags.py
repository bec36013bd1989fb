"""Episode bags: one rosbag2 bag (metadata.yaml version 9 + one MCAP file) per episode.

    bags/<task>/episode_0007/
        metadata.yaml          written last, atomically: its presence marks a finished episode
        episode_0007.mcap      ros2 profile, ros2msg schemas, CDR messages, zstd chunks
        recording.json         only while recording: the episode facts, for recovery after a kill

Both ``recorder_node`` (bytes straight off DDS) and ``vital collect`` (bytes from vital.io.messages)
write through ``EpisodeWriter``. The MCAP is written with the `mcap` package rather than the
`rosbags` Writer because the recorder needs to end a chunk and flush it to the OS every second,
so that a killed recorder loses at most the last second; `rosbags` gives no such control and names
its ``ros_distro`` "rosbags". ``recover`` streams the complete chunks of a killed episode into a
finished bag; ``scan`` finds the episodes that need it.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import struct
from dataclasses import dataclass
from pathlib import Path

import yaml
from mcap.exceptions import McapError
from mcap.records import Channel, Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from . import topics
from .messages import TYPESTORE

BAG_VERSION = 9
ROS_DISTRO = "jazzy"
FACTS_FILE = "recording.json"
METADATA_FILE = "metadata.yaml"
CHUNK_SECONDS = 1.0       # a chunk ends (and reaches the OS) after this much recorded time
CHUNK_BYTES = 8 * 2**20   # ... or this many uncompressed bytes
FACT_KEYS = ("task", "seed", "operator", "pad", "success")

# rosbag2 writes "infinite" durations (the DDS default) as this pair
_INFINITE = {"sec": 9223372036, "nsec": 854775807}


class IncompleteEpisode(ValueError):
    """An episode bag that has no metadata.yaml, or cannot be recovered (bad input: one-line errors)."""


class DamagedBag(ValueError):
    """A finished episode bag whose files do not read (corrupt, cut or foreign): the message names the
    bag and what the reader said."""


@contextlib.contextmanager
def _reading(path: Path):
    """Whatever the readers (rosbags, mcap, zstd, YAML) raise on a damaged bag, as one DamagedBag."""
    try:
        yield
    except (IncompleteEpisode, DamagedBag):
        raise
    except Exception as error:  # noqa: BLE001 - the libraries raise many kinds (checksums, overflows, YAML, ...)
        reason = f"{type(error).__name__}: {error}".splitlines()[0][:300]
        raise DamagedBag(f"episode bag {path} is damaged: {reason}") from None


def qos_profiles(qos: topics.Qos) -> list[dict]:
    """offered_qos_profiles as rosbag2 version 9 writes them."""
    return [{"history": qos.history, "depth": qos.depth, "reliability": qos.reliability,
             "durability": qos.durability, "deadline": dict(_INFINITE), "lifespan": dict(_INFINITE),
             "liveliness": "automatic", "liveliness_lease_duration": dict(_INFINITE),
             "avoid_ros_namespace_conventions": False}]


def episode_dir(root: Path, task: str) -> Path:
    """The next free ``root/<task>/episode_NNNN`` folder (not created)."""
    folder = Path(root) / task
    taken = [int(p.name.split("_")[1]) for p in folder.glob("episode_*") if p.name.split("_")[1].isdigit()]
    return folder / f"episode_{max(taken, default=-1) + 1:04d}"


@dataclass
class _Topic:
    channel_id: int
    msgtype: str
    qos: topics.Qos
    count: int = 0


class EpisodeWriter:
    """Writes one episode bag. ``write`` takes CDR bytes; ``close`` finishes the bag.

    ``facts`` (task, seed, operator, pad, ...) go to metadata ``custom_data``; ``close`` may add
    more (success). Any OSError (e.g. a full disk) propagates: the episode then stays unfinished,
    and ``recover`` can salvage its complete chunks later.
    """

    def __init__(self, path: Path, facts: dict) -> None:
        self.path = Path(path)
        if self.path.exists():
            raise FileExistsError(f"episode bag {self.path} already exists")
        self.path.mkdir(parents=True)
        self.facts = {key: str(value) for key, value in facts.items()}
        _write_atomic(self.path / FACTS_FILE, json.dumps(self.facts))
        self.mcap_name = f"{self.path.name}.mcap"
        self._file = open(self.path / self.mcap_name, "wb")
        self._mcap = Writer(self._file, chunk_size=CHUNK_BYTES, compression=CompressionType.ZSTD)
        self._mcap.start(profile="ros2", library="vital-lab")
        self._topics: dict[str, _Topic] = {}
        self._schemas: dict[str, int] = {}
        self.start_ns: int | None = None
        self.end_ns = 0
        self._chunk_start_ns: int | None = None
        self.closed = False

    def update_facts(self, **facts) -> None:
        """Correct episode facts while recording (kept for recovery too)."""
        self.facts.update({key: str(value) for key, value in facts.items()})
        _write_atomic(self.path / FACTS_FILE, json.dumps(self.facts))

    def write(self, topic: str, log_ns: int, data: bytes) -> None:
        entry = self._topics.get(topic) or self._add_topic(topic)
        if self._chunk_start_ns is not None and log_ns - self._chunk_start_ns > CHUNK_SECONDS * 1e9:
            self._mcap.flush()  # ends the chunk and hands it to the OS
            self._chunk_start_ns = None
        if self._chunk_start_ns is None:
            self._chunk_start_ns = log_ns
        self._mcap.add_message(entry.channel_id, log_time=log_ns, publish_time=log_ns, data=data,
                               sequence=entry.count)
        entry.count += 1
        self.start_ns = log_ns if self.start_ns is None else min(self.start_ns, log_ns)
        self.end_ns = max(self.end_ns, log_ns)

    def flush(self) -> None:
        """End the chunk in progress and hand it to the OS now (the recorder does every second of
        wall time too, so a paused graph's last messages reach the disk)."""
        if self._chunk_start_ns is not None:
            self._mcap.flush()
            self._chunk_start_ns = None

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self._topics.values())

    def close(self, **facts) -> Path:
        """Finish the MCAP, then write metadata.yaml (atomically) and drop the recovery facts."""
        self.facts.update({key: str(value) for key, value in facts.items()})
        metadata = self._metadata()
        self._mcap.add_metadata("rosbag2", {"serialized_metadata": yaml.safe_dump(metadata, sort_keys=False)})
        self._mcap.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        _write_atomic(self.path / METADATA_FILE, yaml.safe_dump({"rosbag2_bagfile_information": metadata},
                                                               sort_keys=False))
        (self.path / FACTS_FILE).unlink()
        self.closed = True
        return self.path

    def abort(self) -> None:
        """Close the file without finishing it (after a write error): the bag stays unfinished."""
        try:
            self._file.close()
        except OSError:
            pass  # the buffered tail could not be written either; recover() reads what is there
        self.closed = True

    def discard(self) -> None:
        """Drop the episode: close the file and delete the folder."""
        if not self._file.closed:
            self._file.close()
        shutil.rmtree(self.path)
        self.closed = True

    def _add_topic(self, topic: str) -> _Topic:
        msgtype = topics.topic_type(topic)
        qos = topics.QOS[topic]
        if msgtype not in self._schemas:
            msgdef, _ = TYPESTORE.generate_msgdef(msgtype, ros_version=2)
            self._schemas[msgtype] = self._mcap.register_schema(msgtype, "ros2msg", msgdef.encode())
        channel_id = self._mcap.register_channel(topic, "cdr", self._schemas[msgtype], metadata={
            "offered_qos_profiles": yaml.safe_dump(qos_profiles(qos), sort_keys=False),
            "topic_type_hash": TYPESTORE.hash_rihs01(msgtype),
        })
        self._topics[topic] = entry = _Topic(channel_id, msgtype, qos)
        return entry

    def _metadata(self) -> dict:
        start = self.start_ns or 0
        duration = self.end_ns - start if self.start_ns is not None else 0
        count = self.message_count
        return {
            "version": BAG_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": count,
            "topics_with_message_count": [
                {"topic_metadata": {"name": name, "type": t.msgtype, "serialization_format": "cdr",
                                    "offered_qos_profiles": qos_profiles(t.qos),
                                    "type_description_hash": TYPESTORE.hash_rihs01(t.msgtype)},
                 "message_count": t.count}
                for name, t in self._topics.items()],
            # rosbag2's own file/message compression is off; the MCAP chunks carry zstd
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [self.mcap_name],
            "files": [{"path": self.mcap_name, "starting_time": {"nanoseconds_since_epoch": start},
                       "duration": {"nanoseconds": duration}, "message_count": count}],
            "custom_data": dict(self.facts),
            "ros_distro": ROS_DISTRO,
        }


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    tmp.replace(path)
    folder = os.open(path.parent, os.O_RDONLY)  # the rename itself reaches the disk with the folder's entry
    try:
        os.fsync(folder)
    finally:
        os.close(folder)


# --- reading -------------------------------------------------------------------------------------

def is_finished(path: Path) -> bool:
    return (Path(path) / METADATA_FILE).is_file()


def read_metadata(path: Path) -> dict:
    """The ``rosbag2_bagfile_information`` of a finished episode bag."""
    meta = Path(path) / METADATA_FILE
    if not meta.is_file():
        raise IncompleteEpisode(f"episode bag {path} has no {METADATA_FILE}: unfinished (run `vital bags --recover`)")
    with _reading(path):
        info = yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
        if not isinstance(info, dict):
            raise TypeError(f"{METADATA_FILE}'s rosbag2_bagfile_information is {type(info).__name__}, not a mapping")
        return info


def read_messages(path: Path, topic_names=None):
    """(topic, log time ns, message) of a finished bag in time order, decoded with the Jazzy typestore."""
    from rosbags.highlevel import AnyReader

    read_metadata(path)  # a clear error for an unfinished bag
    with _reading(path), AnyReader([Path(path)], default_typestore=TYPESTORE) as reader:
        connections = [c for c in reader.connections if topic_names is None or c.topic in topic_names]
        for connection, log_ns, data in reader.messages(connections=connections):
            yield connection.topic, log_ns, reader.deserialize(data, connection.msgtype)


def scan(root: Path) -> dict[str, list[Path]]:
    """Episode bags under ``root`` split into "finished" and "unfinished"."""
    found = {"finished": [], "unfinished": []}
    for folder in sorted(Path(root).glob("**/episode_*")):
        if folder.is_dir() and not folder.name.endswith(".cut") and ".recovering" not in folder.parts:
            found["finished" if is_finished(folder) else "unfinished"].append(folder)
    return found


def recover(path: Path) -> Path:
    """Turn an episode cut short by a kill into a finished bag of its complete chunks.

    The bag keeps its facts with ``success: unknown`` and ``recovered: true``. Raises
    IncompleteEpisode when not a single complete chunk is there.
    """
    path = Path(path)
    if is_finished(path):
        return path
    facts_file = path / FACTS_FILE
    facts = json.loads(facts_file.read_text()) if facts_file.is_file() else {}
    mcaps = sorted(path.glob("*.mcap"))
    if not mcaps:
        raise IncompleteEpisode(f"episode bag {path} has no MCAP file")
    records = list(_complete_messages(mcaps[0]))
    if not records:
        raise IncompleteEpisode(f"episode bag {path} was cut short before its first chunk was written")
    # rewrite beside the cut bag, under the same folder name so that the MCAP's name matches
    salvage = path.parent / ".recovering" / path.name
    if salvage.exists():
        shutil.rmtree(salvage)
    writer = EpisodeWriter(salvage, {**facts, "success": "unknown", "recovered": "true"})
    for topic, log_ns, data in records:
        writer.write(topic, log_ns, data)
    writer.close()
    cut = path.with_name(path.name + ".cut")
    path.rename(cut)
    salvage.rename(path)
    shutil.rmtree(cut)
    salvage.parent.rmdir()
    return path


def damage(path: Path) -> str | None:
    """Why a finished bag does not read whole (every message through the reader), or None if it does."""
    try:
        read_episode(path)
    except ValueError as error:
        return str(error)
    return None


def salvageable(path: Path) -> int:
    """How many messages of an unfinished episode bag lie in complete chunks (what ``recover`` keeps)."""
    mcaps = sorted(Path(path).glob("*.mcap"))
    return sum(1 for _ in _complete_messages(mcaps[0])) if mcaps else 0


def _complete_messages(mcap_path: Path):
    """(topic, log time, data) of every message in the file's complete chunks, streaming from the start."""
    channels: dict[int, Channel] = {}
    with open(mcap_path, "rb") as f:
        reader = StreamReader(f, skip_magic=False, emit_chunks=True, validate_crcs=True)
        try:
            for record in reader.records:
                inner = breakup_chunk(record, validate_crc=True) if isinstance(record, Chunk) else [record]
                for item in inner:
                    if isinstance(item, Channel):
                        channels[item.id] = item
                    elif isinstance(item, Message) and item.channel_id in channels:
                        yield channels[item.channel_id].topic, item.log_time, item.data
        except (McapError, EOFError, ValueError, struct.error):
            return  # the cut: everything before it was complete


def read_episode(path: Path, topic_names=None) -> tuple[dict, list[tuple[str, int, bytes]]]:
    """A finished bag's facts (custom_data) and its raw messages in time order, as replay_node plays
    it; IncompleteEpisode or DamagedBag (ValueErrors naming the bag) when it cannot."""
    return read_facts(path), list(read_raw_messages(path, topic_names))


def read_facts(path: Path) -> dict:
    """The episode's facts (metadata custom_data: task, seed, operator, success, ...); DamagedBag if
    they are not a mapping."""
    facts = read_metadata(path).get("custom_data") or {}
    if not isinstance(facts, dict):
        raise DamagedBag(f"episode bag {path} is damaged: its custom_data is {type(facts).__name__}, not a mapping")
    return facts


def read_raw_messages(path: Path, topic_names=None):
    """(topic, log time ns, CDR bytes) of a finished bag in time order."""
    from rosbags.highlevel import AnyReader

    read_metadata(path)
    with _reading(path), AnyReader([Path(path)], default_typestore=TYPESTORE) as reader:
        connections = [c for c in reader.connections if topic_names is None or c.topic in topic_names]
        for connection, log_ns, data in reader.messages(connections=connections):
            yield connection.topic, log_ns, bytes(data)
