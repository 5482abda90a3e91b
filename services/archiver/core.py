"""Pure core of the archiver: what goes into a recording, and when a chunk closes.

No files and no clocks here (`writer.py` does the I/O, `node.py` the bus):

    ChannelRegistry   topic -> schema and channel description, and a stable rank for ordering
    ArchiveCore       one received payload -> the records to write (validated, views derived)
    ChunkPolicy       when the open chunk must close: size, or sensor-time age

Inside a chunk, records are written sorted by (stamp, topic rank, seq): the chunk is the unit of
loss anyway, so sorting it costs nothing in crash safety and makes files written from the same
arrivals identical. A message is written in the codec's archive form: the bytes as received when
they came in that form (compact JSON, standard base64), else the lossless conversion of the bus
form (JSON header + raw blobs) into it.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Iterable

from pipescan.errors import RejectedMessage
from pipescan.graph import load_graph
from pipescan.runtime import Emit, ServiceCore
from schemas import Message, decode, encode_json, json_schema
from schemas.codec import is_bus_frame
from schemas.keys import HEALTH_PREFIX, STREAMS, model_for_stream

from . import foxglove

SCHEMA_ENCODING = "jsonschema"
MESSAGE_ENCODING = "json"


@dataclass(frozen=True)
class ChannelSpec:
    topic: str
    schema_name: str
    schema_data: bytes
    metadata: dict[str, str]
    rank: int


def _schema_bytes(schema: dict) -> bytes:
    return json.dumps(schema, separators=(",", ":"), sort_keys=True).encode()


@lru_cache(maxsize=None)
def _model_schema(model: type[Message]) -> bytes:
    return _schema_bytes(json_schema(model))  # pydantic's schema generation is slow; models are fixed


def stream_category(topic: str) -> str:
    if topic in STREAMS:
        return STREAMS[topic].category
    if topic.startswith(HEALTH_PREFIX + "/"):
        return "ops"
    if topic in foxglove.VIEWS:
        return "view"
    return "unknown"


class ChannelRegistry:
    """Every topic a recording can hold, in one fixed order: the streams of schemas.keys, the
    health of every service in the graph, then the Foxglove views. Topics outside it (the health
    of a service the graph does not know) are appended in order of first appearance."""

    def __init__(self, foxglove_views: bool = True) -> None:
        self._specs: dict[str, ChannelSpec] = {}
        for stream in STREAMS:
            self._add(stream)
        for service in load_graph().services:
            self._add(f"{HEALTH_PREFIX}/{service}")
        if foxglove_views:
            for topic in foxglove.VIEWS:
                self._add(topic)

    def _add(self, topic: str) -> ChannelSpec:
        category = stream_category(topic)
        if category == "view":
            source, schema_name = foxglove.VIEWS[topic]
            data = _schema_bytes(foxglove.SCHEMAS[schema_name])
            metadata = {"category": "view", "source": source}
        else:
            model = model_for_stream(topic)
            schema_name = model.SCHEMA
            data = _model_schema(model)
            metadata = {"category": category, "schema_version": str(model.VERSION)}
        spec = ChannelSpec(topic, schema_name, data, metadata, len(self._specs))
        self._specs[topic] = spec
        return spec

    def get(self, topic: str) -> ChannelSpec:
        spec = self._specs.get(topic)
        if spec is None:
            model_for_stream(topic)  # raises KeyError for anything that is not a pipescan stream
            spec = self._add(topic)
        return spec

    def __iter__(self):
        return iter(self._specs.values())

    def __contains__(self, topic: str) -> bool:
        return topic in self._specs


@dataclass
class ArchiveRecord:
    topic: str
    stamp_ns: int
    seq: int
    data: bytes
    # Sort stamp inside a chunk: the running maximum of the stream's stamps in arrival order, so a
    # stream whose stamps step back (a defect revised from an older ring) keeps its seq order.
    order_ns: int = -1

    def size(self) -> int:
        # what the record takes in an uncompressed chunk: opcode, length, channel id, sequence,
        # log and publish time, then the payload
        return 1 + 8 + 2 + 4 + 8 + 8 + len(self.data)


@dataclass
class ArchiveCore:
    """Validates what arrives and turns it into records. Raises RejectedMessage for what must not
    be written (reasons: unknown_stream, bad_json, wrong_schema, wrong_version, invalid, duplicate),
    so the shell can count and log it like any other service's rejects."""

    foxglove_views: bool = True
    last_seq: dict[str, int] = field(default_factory=dict)
    non_canonical: int = 0  # JSON that is valid but not our codec's bytes: replays would differ

    def accept(self, stream: str, payload: bytes, check_seq: bool = True) -> tuple[Message, list[ArchiveRecord]]:
        """`check_seq` False: the caller orders the stream itself (gaps.GapFiller)."""
        try:
            model = model_for_stream(stream)
        except KeyError:
            raise RejectedMessage("unknown_stream", f"no model for stream {stream!r}") from None
        message = decode(payload, model)
        # Health is paced by the wall clock and restarts its sequence with its service: only data
        # streams must be gap-free and unique.
        if check_seq and not stream.startswith(HEALTH_PREFIX + "/"):
            prev = self.last_seq.get(stream)
            if prev is not None and message.seq <= prev:
                raise RejectedMessage("duplicate", f"{stream}: seq {message.seq} after {prev}")
            self.last_seq[stream] = message.seq
        if is_bus_frame(payload):
            # a bus frame (packed, or JSON header + raw blobs): recordings hold the archive form, the
            # compact JSON with standard base64 that MCAP tools and digests read
            stored = encode_json(message)
        else:
            stored = bytes(payload)
            if encode_json(message) != stored:
                self.non_canonical += 1
        return message, self.records_for(stream, message, stored)

    def records_for(self, stream: str, message: Message, payload: bytes) -> list[ArchiveRecord]:
        """The record of a message whose bytes are `payload`, and of its Foxglove view if it has one.
        For writers that already hold the decoded message (the in-process replay)."""
        records = [ArchiveRecord(stream, message.stamp_ns, message.seq, payload)]
        if self.foxglove_views:
            view = foxglove.view_of(stream, message)
            if view is not None:
                records.append(ArchiveRecord(view[0], message.stamp_ns, message.seq, view[1]))
        return records


@dataclass
class ChunkPolicy:
    """Closes a chunk at `max_bytes` of records, or once the newest stamp the archive has seen is
    `max_age_ns` past the newest stamp seen when the chunk got its first record. The age runs on
    the archive's sensor-time watermark, not on the records' own stamps, so a derived stream that
    lags far behind (the classifier's) does not close a chunk with every late message."""

    max_bytes: int
    max_age_ns: int
    size: int = 0
    count: int = 0
    watermark_ns: int = -1
    opened_at_ns: int = -1

    def add(self, record: ArchiveRecord) -> bool:
        """Account for one record; True if the chunk should close now."""
        self.watermark_ns = max(self.watermark_ns, record.stamp_ns)
        if self.count == 0:
            self.opened_at_ns = self.watermark_ns
        self.size += record.size()
        self.count += 1
        return self.size >= self.max_bytes or self.watermark_ns - self.opened_at_ns >= self.max_age_ns

    def reset(self) -> None:
        self.size = 0
        self.count = 0


class StreamOrder:
    """Assigns each record its sort stamp (see ArchiveRecord.order_ns); a view sorts with its source."""

    def __init__(self) -> None:
        self._running: dict[str, int] = {}

    def assign(self, records: list[ArchiveRecord]) -> None:
        source = records[0]
        order = max(source.stamp_ns, self._running.get(source.topic, -1))
        self._running[source.topic] = order
        for r in records:
            r.order_ns = order


def chunk_order(records: list[ArchiveRecord], registry: ChannelRegistry) -> list[ArchiveRecord]:
    """Records of one chunk in file order: sort stamp, then topic rank, then seq."""
    return sorted(records, key=lambda r: (r.order_ns, registry.get(r.topic).rank, r.seq))


class Core(ServiceCore):
    """The archiver derives no stream, so its ServiceCore is a sink (in process it emits nothing);
    the archiving itself is I/O and lives in node.py and writer.py on top of the pieces above."""

    def on_message(self, stream: str, message: Message) -> Iterable[Emit]:
        return ()
