"""The archiver's file side: MCAP segments written with the mcap Python writer.

Every closed chunk is flushed (and fsynced) at once, so a file cut by `kill -9` or a power loss
holds every chunk but the open one; `pipescan recover` turns it into a complete file. The open
chunk is held here, not in the mcap writer, so that it can be sorted before it is written.
"""
from __future__ import annotations

import json
import os
import subprocess
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import struct

from mcap._chunk_builder import ChunkBuilder
from mcap.data_stream import RecordBuilder
from mcap.records import MessageIndex
from mcap.writer import CompressionType, Writer

import pipescan
from schemas import Message, encode_json

from .core import (MESSAGE_ENCODING, SCHEMA_ENCODING, ArchiveCore, ArchiveRecord, ChannelRegistry,
                   ChunkPolicy, StreamOrder, chunk_order)

METADATA_NAME = "pipescan"
LIBRARY = f"pipescan/{pipescan.__version__}"
_NEVER = 1 << 62  # the mcap writer never closes a chunk on its own: ChunkPolicy does


class FastMessageIndex(MessageIndex):
    def write(self, stream: RecordBuilder) -> None:
        n = len(self.records)
        flat = [v for pair in self.records for v in pair]
        stream.write(struct.pack(f"<BQHI{2 * n}Q", 0x07, 6 + 16 * n, self.channel_id, 16 * n, *flat))


class FastChunkBuilder(ChunkBuilder):
    """The mcap writer's chunk builder, with messages packed by one struct call instead of a
    seek-and-patch per field: mcap 1.6 spends ~18 us a message there, which alone would cap an
    in-process replay near 250x real time. Same bytes, same indexes (tests read the files back
    with the mcap reader and the TypeScript @mcap/core reader)."""

    _HEAD = struct.Struct("<BQHIQQ")

    def __init__(self) -> None:
        super().__init__()
        self._parts: list[bytes] = []
        self._size = 0

    @property
    def count(self) -> int:
        return self._size

    def _records(self, write) -> None:
        rb = RecordBuilder()
        write(rb)
        data = rb.end()
        self._parts.append(data)
        self._size += len(data)

    def add_channel(self, channel) -> None:
        self._records(channel.write)

    def add_schema(self, schema) -> None:
        self._records(schema.write)

    def add_message(self, message) -> None:
        log_time = message.log_time
        if self.num_messages == 0:
            self.message_start_time = log_time
            self.message_end_time = log_time
        elif log_time < self.message_start_time:
            self.message_start_time = log_time
        elif log_time > self.message_end_time:
            self.message_end_time = log_time
        index = self.message_indices.get(message.channel_id)
        if index is None:
            index = self.message_indices[message.channel_id] = FastMessageIndex(channel_id=message.channel_id, records=[])
        index.records.append((log_time, self._size))
        data = message.data
        head = self._HEAD.pack(0x05, 22 + len(data), message.channel_id, message.sequence, log_time,
                               message.publish_time)
        self._parts.append(head)
        self._parts.append(data)
        self._size += len(head) + len(data)
        self.num_messages += 1

    def add_batch(self, messages: list[tuple[int, int, int, bytes]]) -> None:
        """(channel id, sequence, log time = publish time, data) of many messages at once."""
        if not messages:
            return
        pack = self._HEAD.pack
        parts = self._parts
        indices = self.message_indices
        size = self._size
        start = self.message_start_time if self.num_messages else messages[0][2]
        end = self.message_end_time if self.num_messages else messages[0][2]
        for cid, seq, log_time, data in messages:
            if log_time < start:
                start = log_time
            elif log_time > end:
                end = log_time
            index = indices.get(cid)
            if index is None:
                index = indices[cid] = FastMessageIndex(channel_id=cid, records=[])
            index.records.append((log_time, size))
            parts.append(pack(0x05, 22 + len(data), cid, seq, log_time, log_time))
            parts.append(data)
            size += 31 + len(data)
        self._size = size
        self.message_start_time, self.message_end_time = start, end
        self.num_messages += len(messages)

    def end(self) -> bytes:
        data = b"".join(self._parts)
        self._parts = []
        self._size = 0
        return data

    def reset(self) -> None:
        super().reset()
        self._parts = []
        self._size = 0


def _fast_writer(stream) -> Writer:
    writer = Writer(stream, chunk_size=_NEVER, compression=CompressionType.ZSTD)
    if isinstance(getattr(writer, "_Writer__chunk_builder", None), ChunkBuilder):
        writer._Writer__chunk_builder = FastChunkBuilder()  # a private slot; fall back if it moves
    return writer


def segment_path(base: str | Path, index: int) -> Path:
    """recording.mcap, recording-0001.mcap, recording-0002.mcap, ..."""
    base = Path(base)
    if index == 0:
        return base
    return base.with_name(f"{base.stem}-{index:04d}{base.suffix}")


def existing_segments(base: str | Path) -> list[Path]:
    paths = []
    index = 0
    while segment_path(base, index).exists():
        paths.append(segment_path(base, index))
        index += 1
    return paths


def software_commit() -> str:
    """The git commit of this checkout (operational metadata; never an input to any computation)."""
    if os.environ.get("PIPESCAN_GIT_COMMIT"):
        return os.environ["PIPESCAN_GIT_COMMIT"]
    root = Path(pipescan.__file__).resolve().parent.parent
    if not (root / ".git").exists():
        return "unknown"
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                              text=True, timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + ("-dirty" if dirty else "")


@dataclass
class RecordingInfo:
    """What goes into the `pipescan` metadata record of every segment."""

    robot: str = ""
    recorder: str = "archiver"
    scenario: str = ""
    pipe_nominal_diameter_mm: float | None = None
    run_config: dict[str, Any] = field(default_factory=dict)
    extra: dict[str, str] = field(default_factory=dict)

    def metadata(self, segment: int, chunk_policy: dict[str, Any]) -> dict[str, str]:
        data = {
            "robot": self.robot,
            "recorder": self.recorder,
            "scenario": self.scenario,
            "pipe_nominal_diameter_mm": "" if self.pipe_nominal_diameter_mm is None else repr(self.pipe_nominal_diameter_mm),
            "software_version": pipescan.__version__,
            "git_commit": software_commit(),
            "segment": str(segment),
            "chunk_policy": json.dumps(chunk_policy, sort_keys=True),
            "run_config": json.dumps(self.run_config, sort_keys=True, default=str),
        }
        data.update(self.extra)
        return data


class RecordingWriter:
    """Appends records to MCAP segments under a chunk policy, with optional rotation.

    `add` takes received bytes (validated by ArchiveCore), `add_message` decoded messages (the
    in-process replay); both end up as the same records.
    """

    def __init__(self, path: str | Path, info: RecordingInfo | None = None, *,
                 chunk_max_bytes: int = 1 << 20, chunk_max_age_s: float = 1.0, fsync: bool = False,
                 rotate_max_bytes: int = 0, rotate_max_span_s: float = 0.0, foxglove: bool = True,
                 overwrite: bool = True, on_segment: Callable[[Path], None] | None = None) -> None:
        self.base = Path(path)
        self.info = info or RecordingInfo()
        self.core = ArchiveCore(foxglove_views=foxglove)
        self.foxglove = foxglove
        self.policy = ChunkPolicy(chunk_max_bytes, int(chunk_max_age_s * 1e9))
        self.fsync = fsync
        self.rotate_max_bytes = rotate_max_bytes
        self.rotate_max_span_ns = int(rotate_max_span_s * 1e9)
        self.on_segment = on_segment
        self.pending: list[ArchiveRecord] = []
        self.order = StreamOrder()
        self.segments: list[Path] = []
        self.messages_written = 0
        self.chunks_written = 0
        if overwrite:
            for stale in existing_segments(self.base)[1:]:
                stale.unlink()  # later segments of an earlier run would read as part of this one
        self._next_index = 0 if overwrite else len(existing_segments(self.base))
        self._file = None
        self._writer: Writer | None = None
        self._open_segment()

    # -- segments ------------------------------------------------------------------------------
    def _open_segment(self) -> None:
        path = segment_path(self.base, self._next_index)
        path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(path, "wb")
        self._writer = _fast_writer(self._file)
        self._writer.start(profile="", library=LIBRARY)
        self.registry = ChannelRegistry(self.foxglove)
        self._channel_ids: dict[str, int] = {}
        self._schema_ids: dict[str, int] = {}
        # Every known channel up front: they land in the segment's first chunk, so a reader of a
        # cut file learns them all before it needs them.
        for spec in self.registry:
            self._channel(spec.topic)
        policy = {"chunk_max_bytes": self.policy.max_bytes, "chunk_max_age_s": self.policy.max_age_ns / 1e9}
        self._writer.add_metadata(METADATA_NAME, self.info.metadata(self._next_index, policy))
        self._file.flush()
        self._segment_started_ns = -1
        self.segments.append(path)
        self._next_index += 1
        if self.on_segment is not None:
            self.on_segment(path)

    def _channel(self, topic: str) -> int:
        cid = self._channel_ids.get(topic)
        if cid is not None:
            return cid
        assert self._writer is not None
        spec = self.registry.get(topic)
        key = spec.schema_name
        sid = self._schema_ids.get(key)
        if sid is None:
            sid = self._writer.register_schema(spec.schema_name, SCHEMA_ENCODING, spec.schema_data)
            self._schema_ids[key] = sid
        cid = self._writer.register_channel(topic, MESSAGE_ENCODING, sid, spec.metadata)
        self._channel_ids[topic] = cid
        return cid

    @property
    def path(self) -> Path:
        return self.segments[-1]

    # -- records -------------------------------------------------------------------------------
    def add(self, stream: str, payload: bytes) -> Message:
        """Validate and append received bytes; raises RejectedMessage (nothing written)."""
        message, records = self.core.accept(stream, payload)
        self._append(records)
        return message

    def add_message(self, stream: str, message: Message, payload: bytes | None = None) -> None:
        """Append a decoded message; `payload` are its archive-form bytes if known (else encoded here)."""
        self._append(self.core.records_for(stream, message, encode_json(message) if payload is None else payload))

    def add_bytes_unchecked(self, stream: str, stamp_ns: int, seq: int, payload: bytes) -> None:
        """Append bytes already validated elsewhere (a replay copying its input stream)."""
        self._append([ArchiveRecord(stream, stamp_ns, seq, payload)])

    def append_records(self, records: list[ArchiveRecord]) -> None:
        """Append the records of one message that ArchiveCore.accept has already validated."""
        self._append(records)

    def _append(self, records: list[ArchiveRecord]) -> None:
        self.order.assign(records)
        close = False
        for record in records:
            self.pending.append(record)
            close = self.policy.add(record) or close
        if close:
            self.flush_chunk()

    def flush_chunk(self) -> int:
        """Write the open chunk (sorted) and push it to the disk. Returns the records written."""
        if not self.pending:
            return 0
        assert self._writer is not None and self._file is not None
        records = chunk_order(self.pending, self.registry)
        batch = [(self._channel(r.topic), r.seq, r.stamp_ns, r.data) for r in records]
        builder = getattr(self._writer, "_Writer__chunk_builder", None)
        stats = getattr(self._writer, "_Writer__statistics", None)
        if isinstance(builder, FastChunkBuilder) and stats is not None:
            # the writer's own add_message, for a whole chunk at once: its statistics, our builder
            stamps = [b[2] for b in batch]
            lo, hi = min(stamps), max(stamps)
            stats.message_start_time = lo if stats.message_count == 0 else min(lo, stats.message_start_time)
            stats.message_end_time = max(hi, stats.message_end_time)
            stats.message_count += len(batch)
            for cid, _, _, _ in batch:
                stats.channel_message_counts[cid] += 1
            builder.add_batch(batch)
        else:
            for cid, seq, stamp, data in batch:
                self._writer.add_message(cid, stamp, data, stamp, seq)
        self._writer.flush()
        if self.fsync:
            os.fsync(self._file.fileno())
        n = len(records)
        self.messages_written += n
        self.chunks_written += 1
        first = records[0].stamp_ns
        if self._segment_started_ns < 0:
            self._segment_started_ns = first
        newest = self.policy.watermark_ns
        self.pending = []
        self.policy.reset()
        if (self.rotate_max_bytes and self._file.tell() >= self.rotate_max_bytes) or \
                (self.rotate_max_span_ns and newest - self._segment_started_ns >= self.rotate_max_span_ns):
            self._close_segment()
            self._open_segment()
        return n

    def _close_segment(self) -> None:
        assert self._writer is not None and self._file is not None
        self._writer.finish()
        self._file.flush()
        if self.fsync:
            os.fsync(self._file.fileno())
        self._file.close()
        self._writer = None
        self._file = None

    def close(self) -> None:
        if self._writer is None:
            return
        self.flush_chunk()
        self._close_segment()

    def __enter__(self) -> "RecordingWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
