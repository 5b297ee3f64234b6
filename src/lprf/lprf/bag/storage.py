"""Reading and writing bags without ROS running: a rosbag2 folder (metadata.yaml + <name>_0.mcap).

A bag being written lives in `<folder>.part/` and is renamed to `<folder>` when closed, so a folder under
the final name is always a complete bag."""

from __future__ import annotations

import shutil
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import yaml
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Schema
from mcap.writer import CompressionType, Writer
from zstandard import ZstdError

from lprf.errors import LprfError

from .msgdef import schema_text, split_type

METADATA = "metadata.yaml"
# What the MCAP reader raises on a corrupt or truncated file (lz4 raises RuntimeError; a record length
# corrupted to exabytes, MemoryError from the allocation it asks for, or OverflowError from its size).
READ_ERRORS = (
    MemoryError,
    OverflowError,
    McapError,
    ValueError,
    EOFError,
    OSError,
    KeyError,
    AssertionError,
    struct.error,
    ZstdError,
    RuntimeError,
)
# The QoS rosbag2 records when none is known: reliable, volatile, keep last.
DEFAULT_QOS = {"history": 1, "depth": 10, "reliability": 1, "durability": 2}
_INFINITE = {"sec": 2147483647, "nsec": 4294967295}


class BagError(LprfError):
    pass


@dataclass
class TopicInfo:
    name: str
    type: str  # e.g. sensor_msgs/msg/Image
    message_count: int = 0
    qos: dict | None = None
    schema: str = ""  # its ros2msg definition as the bag stores it ("" where it was not read)


@dataclass
class BagMessage:
    topic: str
    type: str
    data: bytes  # CDR-serialised message
    log_time: int  # ns
    publish_time: int  # ns


def qos_yaml(qos: dict | None) -> str:
    """rosbag2's offered_qos_profiles string for one publisher's QoS."""
    q = dict(DEFAULT_QOS, **(qos or {}))
    profile = {
        "history": q["history"],
        "depth": q["depth"],
        "reliability": q["reliability"],
        "durability": q["durability"],
        "deadline": _INFINITE,
        "lifespan": _INFINITE,
        "liveliness": 1,
        "liveliness_lease_duration": _INFINITE,
        "avoid_ros_namespace_conventions": False,
    }
    return yaml.safe_dump([profile], sort_keys=False)


class BagWriter:
    def __init__(self, folder: str | Path, compression: str = "none", chunk_size: int = 4 * 1024 * 1024) -> None:
        self.folder = Path(folder)
        if self.folder.exists():
            raise BagError(f"{self.folder} exists already; choose another output folder or remove it")
        self.part = self.folder.with_name(self.folder.name + ".part")
        if self.part.exists():
            shutil.rmtree(self.part)
        self.part.mkdir(parents=True)
        self.file_name = f"{self.folder.name}_0.mcap"
        self._file = open(self.part / self.file_name, "wb")
        kind = {"none": CompressionType.NONE, "zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4}[compression]
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=kind)
        self._writer.start(profile="ros2", library="lprf")
        self._channels: dict = {}
        self.topics: dict = {}
        self._first = None
        self._last = None
        self.message_count = 0

    def add_topic(self, name: str, type_name: str, qos: dict | None = None) -> None:
        if name in self._channels:
            return
        package, msg = split_type(type_name)
        full_type = f"{package}/msg/{msg}"
        schema = self._writer.register_schema(full_type, "ros2msg", schema_text(full_type).encode())
        self._channels[name] = self._writer.register_channel(
            name, "cdr", schema, {"offered_qos_profiles": qos_yaml(qos)}
        )
        self.topics[name] = TopicInfo(name, full_type, 0, qos)

    def write(self, topic: str, data: bytes, log_time: int, publish_time: int | None = None) -> None:
        if topic not in self._channels:
            raise BagError(f"topic {topic} was not added to the bag before writing to it")
        info = self.topics[topic]
        self._writer.add_message(
            self._channels[topic],
            log_time,
            data,
            log_time if publish_time is None else publish_time,
            info.message_count,
        )
        info.message_count += 1
        self.message_count += 1
        self._first = log_time if self._first is None else min(self._first, log_time)
        self._last = log_time if self._last is None else max(self._last, log_time)

    def close(self) -> Path:
        self._writer.finish()
        self._file.close()
        start = self._first or 0
        duration = (self._last or 0) - start
        meta = {
            "rosbag2_bagfile_information": {
                "version": 8,
                "storage_identifier": "mcap",
                "duration": {"nanoseconds": duration},
                "starting_time": {"nanoseconds_since_epoch": start},
                "message_count": self.message_count,
                "topics_with_message_count": [
                    {
                        "topic_metadata": {
                            "name": t.name,
                            "type": t.type,
                            "serialization_format": "cdr",
                            "offered_qos_profiles": qos_yaml(t.qos),
                            "type_description_hash": "",
                        },
                        "message_count": t.message_count,
                    }
                    for t in self.topics.values()
                ],
                "compression_format": "",
                "compression_mode": "",
                "relative_file_paths": [self.file_name],
                "files": [
                    {
                        "path": self.file_name,
                        "starting_time": {"nanoseconds_since_epoch": start},
                        "duration": {"nanoseconds": duration},
                        "message_count": self.message_count,
                    }
                ],
                "custom_data": {},
                "ros_distro": "jazzy",
            }
        }
        (self.part / METADATA).write_text(yaml.safe_dump(meta, sort_keys=False))
        self.part.rename(self.folder)
        return self.folder

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:  # keep what was written, under the .part name, for inspection
            self._file.close()


def schema_data(schema: Schema | None) -> str:
    """An MCAP schema's ros2msg text; "" for a schema of another encoding, or none."""
    if schema is None or schema.encoding != "ros2msg":
        return ""
    return schema.data.decode(errors="replace")


class BagReader:
    """Reads a bag folder (or a bare .mcap file). Errors name the file and how much of it was readable."""

    def __init__(self, path: str | Path) -> None:
        path = Path(path)
        if not path.exists():
            raise BagError(f"{path} does not exist; give a bag folder (with {METADATA}) or an .mcap file")
        if path.is_dir():
            files = sorted(path.glob("*.mcap"))
            if not files:
                raise BagError(f"{path} holds no .mcap file; is it a bag folder?")
            self.files = files
        else:
            self.files = [path]
        self.path = path
        self.topics = self._scan_topics()

    def _scan_topics(self) -> dict:
        topics: dict = {}
        for file in self.files:
            with open(file, "rb") as f:
                try:
                    summary = make_reader(f).get_summary()
                except READ_ERRORS:
                    summary = None
            if summary is None:
                # No summary (truncated or written without one): stream the whole file to count.
                for msg in self._stream(file):
                    t = topics.setdefault(msg.topic, TopicInfo(msg.topic, msg.type))
                    t.message_count += 1
                continue
            counts = summary.statistics.channel_message_counts if summary.statistics else {}
            for cid, channel in summary.channels.items():
                schema = summary.schemas.get(channel.schema_id)
                t = topics.setdefault(
                    channel.topic,
                    TopicInfo(channel.topic, schema.name if schema else "", schema=schema_data(schema)),
                )
                t.message_count += counts.get(cid, 0)
        return topics

    def _stream(self, file: Path, topics=None):
        size = file.stat().st_size
        count = 0
        with open(file, "rb") as f:
            try:
                reader = NonSeekingReader(f, validate_crcs=True)
                for schema, channel, message in reader.iter_messages(topics=topics):
                    count += 1
                    yield BagMessage(
                        channel.topic,
                        schema.name if schema else "",
                        message.data,
                        message.log_time,
                        message.publish_time,
                    )
            except READ_ERRORS as exc:
                readable = f.tell() if not f.closed else 0
                raise BagError(
                    f"{file} is corrupt or truncated ({type(exc).__name__}: {exc}); "
                    f"{count} message(s) in the first {readable} of {size} bytes were readable"
                ) from None

    def messages(self, topics: list[str] | None = None) -> Iterator[BagMessage]:
        """Every message in log-time order (within each file), optionally only the given topics."""
        if topics is not None:
            unknown = sorted(set(topics) - set(self.topics))
            if unknown:
                raise BagError(
                    f"the bag has no topic {', '.join(unknown)}; its topics: "
                    f"{', '.join(sorted(self.topics)) or '(none)'}"
                )
        for file in self.files:
            yield from self._stream(file, topics)

    @property
    def message_count(self) -> int:
        return sum(t.message_count for t in self.topics.values())
