"""Writing a recording without holding up the control loop: a bounded queue, one writer thread, sinks.

The control loop hands `Recorder.submit` a job (a function that encodes one tick's values into entries)
and goes on: it never waits on the disk or on a viewer. When the queue is full the job is dropped and
counted (`dropped`), and a replay then reports the gap. The simulator, which runs faster than real time
and has no deadline, submits with `lossless=True` and waits for room instead.

`McapSink` writes chunked MCAP: messages collect in a chunk that reaches the disk whole (and fsync'd)
when it is full or `flush_interval_s` after its first message, so a file cut by SIGKILL or a power loss
reads back up to its last complete chunk (`reading.read_recording`). Metadata (the drone's config) is
written at the start of every file, so each file replays on its own. `FoxgloveSink` serves the same
channels live with Foxglove's WebSocket server.
"""

from __future__ import annotations

import logging
import os
import queue
import threading
import time
from pathlib import Path
from typing import Callable, Iterable, Mapping, Protocol, Sequence

from mcap.writer import CompressionType, Writer

from .channels import GROUPS, ChannelSpec, Entry

log = logging.getLogger("pacnav.recorder")

Job = Callable[[], Iterable[Entry]]
_STOP = object()


Metadata = Mapping[str, Mapping[str, str]]


class Sink(Protocol):
    def write(self, entries: Sequence[Entry]) -> None: ...
    def tick(self, now_s: float) -> None: ...
    def close(self, metadata: Metadata) -> None: ...


class Recorder:
    """Runs submitted jobs in order on its own thread and hands their entries to every sink."""

    def __init__(self, sinks: Sequence[Sink], queue_size: int = 4096, lossless: bool = False,
                 tick_s: float = 0.2) -> None:
        self.sinks = list(sinks)
        self.lossless = lossless
        self.submitted = self.dropped = self.entries = self.errors = 0
        self.last_error = ""
        self._queue: queue.Queue = queue.Queue(maxsize=queue_size)
        self._tick_s = tick_s
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._closed = False
        self._thread.start()

    def submit(self, job: Job) -> bool:
        """Queue `job`; False (and counted) when the queue was full and the job was dropped."""
        if self._closed:
            return False
        self.submitted += 1
        if self.lossless:
            self._queue.put(job)
            return True
        try:
            self._queue.put_nowait(job)
            return True
        except queue.Full:
            self.dropped += 1
            return False

    def stats(self) -> dict[str, str]:
        return {"submitted": str(self.submitted), "dropped": str(self.dropped), "entries": str(self.entries),
                "errors": str(self.errors), "last_error": self.last_error}

    def close(self, metadata: Metadata | None = None) -> None:
        """Write what is queued, close every sink (finishing the files, with `metadata` and the
        recorder's counts as `pacnav.recorder` at their end) and stop the thread."""
        if self._closed:
            return
        self._closed = True
        self._final = dict(metadata or {})
        self._queue.put(_STOP)
        self._thread.join()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _run(self) -> None:
        while True:
            try:
                job = self._queue.get(timeout=self._tick_s)
            except queue.Empty:
                job = None
            if job is _STOP:
                break
            if job is not None:
                try:
                    entries = list(job())
                    for sink in self.sinks:
                        sink.write(entries)
                    self.entries += len(entries)
                except Exception as exc:   # a failing encoder or disk must not stop the recorder's caller
                    self.errors += 1
                    self.last_error = f"{type(exc).__name__}: {exc}"
                    if self.errors == 1:
                        log.error("recorder: %s", self.last_error, exc_info=exc)
            now = time.monotonic()
            for sink in self.sinks:
                try:
                    sink.tick(now)
                except Exception as exc:
                    self.errors += 1
                    self.last_error = f"{type(exc).__name__}: {exc}"
        for sink in self.sinks:
            try:
                sink.close({**self._final, "pacnav.recorder": self.stats()})
            except Exception as exc:
                log.error("recorder: closing %s: %s", type(sink).__name__, exc)


class _DurableFile:
    """The stream under the MCAP writer: every write goes to the kernel at once (the writer calls it
    for whole chunks), and is fsync'd so a power loss keeps it too."""

    def __init__(self, path: Path, fsync: bool) -> None:
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._fsync = self.sync_each_write = fsync
        self._position = 0

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        while view:
            written = os.write(self._fd, view)
            view = view[written:]
        self._position += len(data)
        if self.sync_each_write and data:
            os.fsync(self._fd)
        return len(data)

    def tell(self) -> int:
        return self._position

    def flush(self) -> None:
        pass

    def close(self) -> None:
        """Sync once and close: the summary's dozen small writes need no sync of their own."""
        if self._fsync:
            os.fsync(self._fd)
        os.close(self._fd)


def rotated_path(path: Path, index: int) -> Path:
    """The index-th file of a recording: FILE.mcap, then FILE-001.mcap, FILE-002.mcap, …"""
    return path if index == 0 else path.with_name(f"{path.stem}-{index:03d}{path.suffix}")


class McapSink:
    """Chunked MCAP files, rotated after `rotate_bytes` (0 = never), with `metadata` at the start of each."""

    def __init__(self, path: str | Path, metadata: Mapping[str, Mapping[str, str]] | None = None,
                 groups: Sequence[str] = GROUPS, chunk_bytes: int = 256 * 1024, rotate_bytes: int = 0,
                 flush_interval_s: float = 1.0, fsync: bool = True) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.metadata = dict(metadata or {})
        self.groups = frozenset(groups)
        self.chunk_bytes, self.rotate_bytes = chunk_bytes, rotate_bytes
        self.flush_interval_s, self.fsync = flush_interval_s, fsync
        self.paths: list[Path] = []
        self._pending_since: float | None = None
        self._open()

    def _open(self) -> None:
        path = rotated_path(self.path, len(self.paths))
        self.paths.append(path)
        self._file = _DurableFile(path, self.fsync)
        self._writer = Writer(self._file, chunk_size=self.chunk_bytes, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="pacnav-onboard")
        for name, data in self.metadata.items():
            self._writer.add_metadata(name, dict(data))
        self._schemas: dict[tuple[str, str, bytes], int] = {}
        self._channels: dict[ChannelSpec, int] = {}

    def _channel(self, spec: ChannelSpec) -> int:
        channel = self._channels.get(spec)
        if channel is None:
            key = (spec.schema_name, spec.schema_encoding, spec.schema_data)
            schema = self._schemas.get(key)
            if schema is None:
                schema = self._schemas[key] = self._writer.register_schema(*key)
            channel = self._channels[spec] = self._writer.register_channel(
                spec.topic, spec.message_encoding, schema, {"group": spec.group})
        return channel

    def write(self, entries: Sequence[Entry]) -> None:
        wrote = False
        for e in entries:
            if e.channel.group in self.groups:
                self._writer.add_message(self._channel(e.channel), e.log_time_ns, e.data, e.log_time_ns)
                wrote = True
        if wrote and self._pending_since is None:
            self._pending_since = time.monotonic()
        if self.rotate_bytes and self._file.tell() >= self.rotate_bytes:
            self._finish({})
            self._open()

    def tick(self, now_s: float) -> None:
        if self._pending_since is not None and now_s - self._pending_since >= self.flush_interval_s:
            self._writer.flush()   # ends the chunk in progress: at most this much is lost to a cut
            self._pending_since = None

    def _finish(self, metadata: Metadata) -> None:
        for name, data in metadata.items():
            self._writer.add_metadata(name, dict(data))
        self._file.sync_each_write = False
        self._writer.finish()
        self._file.close()
        self._pending_since = None

    def close(self, metadata: Metadata) -> None:
        self._finish(metadata)


def parse_endpoint(value: str, default_host: str = "127.0.0.1") -> tuple[str, int]:
    """"HOST:PORT" or "PORT" (loopback) → (host, port); raises ValueError."""
    host, _, port = value.rpartition(":")
    number = int(port)
    if not 0 <= number <= 65535:
        raise ValueError(f"port {number} out of range")
    return host or default_host, number


class FoxgloveSink:
    """Foxglove's WebSocket server (foxglove-sdk) on `host:port`, one channel per recorded channel."""

    def __init__(self, endpoint: str, name: str = "pacnav", groups: Sequence[str] = GROUPS) -> None:
        import foxglove

        self._foxglove = foxglove
        host, port = parse_endpoint(endpoint)
        self.groups = frozenset(groups)
        self.context = foxglove.Context()
        self.server = foxglove.start_server(name=name, host=host, port=port, context=self.context)
        self.port = self.server.port
        self._channels: dict[ChannelSpec, object] = {}

    def write(self, entries: Sequence[Entry]) -> None:
        for e in entries:
            if e.channel.group not in self.groups:
                continue
            channel = self._channels.get(e.channel)
            if channel is None:
                spec = e.channel
                channel = self._channels[spec] = self._foxglove.Channel(
                    spec.topic, message_encoding=spec.message_encoding, context=self.context,
                    schema=self._foxglove.Schema(name=spec.schema_name, encoding=spec.schema_encoding,
                                                 data=spec.schema_data))
            channel.log(e.data, log_time=e.log_time_ns)

    def tick(self, now_s: float) -> None:
        pass

    def close(self, metadata: Metadata) -> None:
        self.server.stop()
