"""Reading a recording back with the `mcap` library, including one cut mid-write.

A file that was not closed (SIGKILL, power loss) ends inside a chunk or a record: the stream reader stops
there, and every message of the complete chunks before the cut is returned, with `complete` false.
"""

from __future__ import annotations

import struct
import zlib
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import orjson
from mcap.exceptions import McapError
from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader


@dataclass(frozen=True, eq=False)
class RecordedMessage:
    topic: str
    log_time_ns: int
    schema_name: str
    schema_encoding: str
    message_encoding: str
    data: bytes

    def json(self):
        return orjson.loads(self.data)


@dataclass(eq=False)
class Recording:
    path: Path
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    messages: list[RecordedMessage] = field(default_factory=list)
    complete: bool = False          # the file ends with its footer (it was closed)
    error: str = ""                 # why reading stopped early, when it did

    def topics(self) -> list[str]:
        return sorted({m.topic for m in self.messages})

    def on(self, topic: str) -> Iterator[RecordedMessage]:
        return (m for m in self.messages if m.topic == topic)

    def uavs(self) -> list[str]:
        """The drones whose pipeline was recorded (from the config metadata)."""
        return sorted((name.split("/", 1)[1] for name in self.metadata if name.startswith("pacnav.config/")),
                      key=lambda u: (len(u), u))


def iter_records(path: str | Path) -> Iterator[object]:
    """Every record of the file in order (chunks opened), stopping quietly where a cut file ends; the
    generator's return value is the error that stopped it ("" at the footer)."""
    with open(path, "rb") as stream:
        reader = StreamReader(stream, validate_crcs=True)
        try:
            for record in reader.records:
                yield record
        except (McapError, EOFError, struct.error, zlib.error, ValueError) as exc:
            return f"{type(exc).__name__}: {exc}" or type(exc).__name__
    return ""


def read_recording(path: str | Path) -> Recording:
    recording = Recording(Path(path))
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    records = iter_records(path)
    while True:
        try:
            record = next(records)
        except StopIteration as stop:
            recording.error = stop.value or ""
            break
        except Exception as exc:   # a chunk cut in its compressed data fails to decompress
            recording.error = f"{type(exc).__name__}: {exc}"
            break
        if isinstance(record, Message):
            channel = channels[record.channel_id]
            schema = schemas.get(channel.schema_id)
            recording.messages.append(RecordedMessage(
                channel.topic, record.log_time, schema.name if schema else "", schema.encoding if schema else "",
                channel.message_encoding, record.data))
        elif isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            channels[record.id] = record
        elif isinstance(record, Metadata):
            recording.metadata[record.name] = dict(record.metadata)
        elif isinstance(record, Footer):
            recording.complete = True
    return recording


@dataclass(frozen=True)
class ChannelStats:
    topic: str
    schema_name: str
    message_encoding: str
    count: int
    first_ns: int
    last_ns: int

    @property
    def rate_hz(self) -> float:
        span_s = (self.last_ns - self.first_ns) / 1e9
        return (self.count - 1) / span_s if self.count > 1 and span_s > 0 else 0.0


def channel_stats(recording: Recording) -> list[ChannelStats]:
    """Message count and rate per channel (rate: messages after the first over the span they cover)."""
    seen: dict[str, list] = defaultdict(list)
    for m in recording.messages:
        seen[m.topic].append(m)
    stats = []
    for topic, messages in sorted(seen.items()):
        times = [m.log_time_ns for m in messages]
        stats.append(ChannelStats(topic, messages[0].schema_name, messages[0].message_encoding, len(messages),
                                  min(times), max(times)))
    return stats
