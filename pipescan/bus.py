"""A thin typed layer over Zenoh sessions.

Peer mode on loopback by default, multicast scouting off; mode and endpoints come from a config
file section, a Zenoh JSON5 file, or the environment (PIPESCAN_ZENOH_*). Publishers are reliable and
block under congestion: on an inspection nothing may be dropped silently.

Store and forward (off by default): streams named in `store_forward.publish` are published with a
Zenoh AdvancedPublisher (a cache of the last `cache_samples` messages, sequence numbers and
heartbeats); streams named in `store_forward.subscribe` are received with an AdvancedSubscriber that
detects a gap and fetches the missing messages from the publisher's cache, delivering them in order
and once. The robot side publishes its raw streams that way, the base station subscribes that way,
so a link that stalls, resets or is cut for less than the cache horizon loses nothing.
"""
from __future__ import annotations

import fnmatch
import json
import os
import socket
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Literal

import zenoh
from pydantic import BaseModel, ConfigDict, Field

from pipescan.errors import RejectedMessage
from schemas import Message, alive_key, data_key, health_key, robot_prefix
from schemas.codec import decoder_for, stamped_encoder_for, with_seq
from schemas.keys import STREAMS, model_for_stream
from schemas.packed import plan_for

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


class StoreForwardConfig(BaseModel):
    """Which streams cross a lossy link with Zenoh's cache and recovery (zenoh.ext)."""

    model_config = ConfigDict(extra="forbid")

    publish: list[str] = Field(default_factory=list, description="stream patterns, e.g. ['raw/*']")
    subscribe: list[str] = Field(default_factory=list, description="stream patterns, e.g. ['raw/*']")
    cache_samples: int = Field(20000, ge=1, description="messages kept per stream for recovery; "
                               "the horizon is cache_samples / rate (20000 at 100 Hz: 200 s)")
    heartbeat_s: float = Field(0.5, gt=0, description="period of the publisher's last-seq heartbeat")
    late_joiner_history: bool = Field(
        False, description="on discovering a publisher (also again after a partition) fetch what its "
        "cache holds, so messages published before the first contact are not missed")
    history_max_age_s: float | None = Field(
        None, gt=0, description="limit that fetch to messages younger than this (None: the whole cache)")

    def publishes(self, stream: str) -> bool:
        return any(fnmatch.fnmatchcase(stream, p) for p in self.publish)

    def subscribes(self, stream: str) -> bool:
        return any(fnmatch.fnmatchcase(stream, p) for p in self.subscribe)


class BusConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    mode: Literal["peer", "client", "router"] = Field("peer", description="Zenoh session mode")
    connect: list[str] = Field(default_factory=lambda: [DEFAULT_ENDPOINT], description="endpoints to connect to")
    listen: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:0"],
                              description="endpoints to listen on; peers need one to mesh with each other "
                                          "(a peer without a listener gets no peer traffic through a router)")
    multicast_scouting: bool = Field(False, description="UDP multicast discovery (off: endpoints only)")
    zenoh_config_file: str | None = Field(
        None, description="a Zenoh JSON5 file; its settings come first, the fields above override")
    overrides: dict[str, object] = Field(
        default_factory=dict, description="extra Zenoh settings by path, e.g. {'transport/link/tx/lease': 3000}")
    store_forward: StoreForwardConfig = Field(default_factory=StoreForwardConfig)

    @classmethod
    def from_env(cls, base: "BusConfig | None" = None) -> "BusConfig":
        """Apply PIPESCAN_ZENOH_{MODE,CONNECT,LISTEN,CONFIG,MULTICAST} on top of `base`."""
        data = (base or cls()).model_dump()
        env = os.environ
        if env.get("PIPESCAN_ZENOH_MODE"):
            data["mode"] = env["PIPESCAN_ZENOH_MODE"]
        if "PIPESCAN_ZENOH_CONNECT" in env:
            data["connect"] = [e for e in env["PIPESCAN_ZENOH_CONNECT"].split(",") if e]
        if "PIPESCAN_ZENOH_LISTEN" in env:
            data["listen"] = [e for e in env["PIPESCAN_ZENOH_LISTEN"].split(",") if e]
        if env.get("PIPESCAN_ZENOH_CONFIG"):
            data["zenoh_config_file"] = env["PIPESCAN_ZENOH_CONFIG"]
        if env.get("PIPESCAN_ZENOH_MULTICAST"):
            data["multicast_scouting"] = env["PIPESCAN_ZENOH_MULTICAST"].lower() in ("1", "true", "yes")
        return cls.model_validate(data)

    def to_zenoh(self) -> zenoh.Config:
        conf = zenoh.Config.from_file(self.zenoh_config_file) if self.zenoh_config_file else zenoh.Config()
        conf.insert_json5("mode", json.dumps(self.mode))
        if self.connect or not self.zenoh_config_file:
            conf.insert_json5("connect/endpoints", json.dumps(self.connect))
        if self.listen or not self.zenoh_config_file:
            conf.insert_json5("listen/endpoints", json.dumps(self.listen))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
        for path, value in self.overrides.items():
            conf.insert_json5(path, json.dumps(value))
        return conf


def free_tcp_endpoint(host: str = "127.0.0.1") -> str:
    """A loopback endpoint on a port that was free a moment ago (for tests and the demo)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return f"tcp/{host}:{s.getsockname()[1]}"


def encoding_for(model: type[Message]) -> zenoh.Encoding:
    """What a stream's samples say they hold: the models sent as packed frames (schemas/packed.py)
    are binary, every other model's bus form is its JSON."""
    kind = zenoh.Encoding.APPLICATION_OCTET_STREAM if plan_for(model) is not None else zenoh.Encoding.APPLICATION_JSON
    return kind.with_schema(f"{model.SCHEMA}/{model.VERSION}")


class TypedPublisher:
    """Publishes one stream's model; assigns consecutive sequence numbers from 0."""

    def __init__(self, session: zenoh.Session, key: str, model: type[Message],
                 store_forward: StoreForwardConfig | None = None) -> None:
        self.key = key
        self.model = model
        self.next_seq = 0
        self._encode = stamped_encoder_for(model)
        self.advanced = store_forward is not None
        if store_forward is None:
            self._publisher = session.declare_publisher(
                key,
                encoding=encoding_for(model),
                congestion_control=zenoh.CongestionControl.BLOCK,
                reliability=zenoh.Reliability.RELIABLE,
            )
        else:
            from zenoh import ext

            self._publisher = ext.declare_advanced_publisher(
                session, key,
                encoding=encoding_for(model),
                congestion_control=zenoh.CongestionControl.BLOCK,
                reliability=zenoh.Reliability.RELIABLE,
                cache=ext.CacheConfig(store_forward.cache_samples, replies_config=ext.RepliesConfig(
                    congestion_control=zenoh.CongestionControl.BLOCK)),
                sample_miss_detection=ext.MissDetectionConfig(heartbeat=store_forward.heartbeat_s),
                publisher_detection=True,
            )
            # zenoh.ext.AdvancedPublisher has no matching status in the Python binding (1.10): a
            # plain publisher on the same key, never put on, answers `has_matching_subscribers`
            self._matching = session.declare_publisher(key, encoding=encoding_for(model))

    def stamp_seq(self, message: Message) -> Message:
        """The message as it will travel: with this stream's next sequence number."""
        if not isinstance(message, self.model):
            raise TypeError(f"{self.key} carries {self.model.__name__}, not {type(message).__name__}")
        stamped = with_seq(message, self.next_seq)
        self.next_seq += 1
        return stamped

    def put(self, message: Message) -> int:
        """Publish the message with this stream's next sequence number; returns that number.
        The frame gets the number as it is encoded: no stamped copy of the message is made."""
        if type(message) is not self.model and not isinstance(message, self.model):
            raise TypeError(f"{self.key} carries {self.model.__name__}, not {type(message).__name__}")
        seq = self.next_seq
        self._publisher.put(self._encode(message, seq))
        self.next_seq = seq + 1
        return seq

    def has_matching_subscribers(self) -> bool:
        """Whether a subscriber somewhere matches this key (Zenoh matching status)."""
        publisher = self._matching if self.advanced else self._publisher
        return bool(publisher.matching_status.matching)

    def put_bytes(self, payload: bytes) -> None:
        """Publish already-encoded bytes as they are (replay of a recording)."""
        self._publisher.put(payload)

    def undeclare(self) -> None:
        self._publisher.undeclare()
        if self.advanced:
            self._matching.undeclare()


class TypedSubscription:
    """One stream, received and validated on the caller's thread.

    Zenoh queues the samples in its own FIFO (in Rust, bounded: when it is full Zenoh stops reading
    the link, so a reliable blocking publisher slows down rather than anything being dropped). No
    Python callback thread runs per sample, so nothing competes with the consumer for the GIL: with
    a callback and a queue between two Python threads, the handoff costs more than the decode.
    A payload that fails validation is counted by reason in `rejected`, handed to `on_reject(key,
    reason, detail)` and skipped; `receive` goes on to the next one.
    """

    def __init__(self, session: zenoh.Session, key: str, model: type[Message], capacity: int = 1024,
                 on_reject: Callable[[str, str, str], None] | None = None) -> None:
        self.key = key
        self.model = model
        self.on_reject = on_reject
        self.received = 0
        self.rejected: dict[str, int] = {}
        self._decode_bytes = decoder_for(model)
        self._subscriber = session.declare_subscriber(key, zenoh.handlers.FifoChannel(capacity))
        self._try_recv = self._subscriber.try_recv

    def _decode(self, sample: zenoh.Sample) -> Message | None:
        self.received += 1
        try:
            return self._decode_bytes(sample.payload.to_bytes())
        except RejectedMessage as rej:
            self.rejected[rej.reason] = self.rejected.get(rej.reason, 0) + 1
            if self.on_reject is not None:
                self.on_reject(str(sample.key_expr), rej.reason, rej.detail)
            return None

    def try_receive(self) -> Message | None:
        """The next valid message already queued, or None."""
        while (sample := self._try_recv()) is not None:
            message = self._decode(sample)
            if message is not None:
                return message
        return None

    def receive(self, timeout_s: float | None = None) -> Message | None:
        """The next valid message, waiting up to `timeout_s` (None: for ever); None on timeout.
        While the FIFO holds samples this never sleeps; when it runs dry it polls with a backoff
        from 50 us to 2 ms (Zenoh's blocking recv cannot be interrupted to stop a service)."""
        sample = self._try_recv()
        if sample is not None:  # the common case under load: no clock read, no loop set-up
            message = self._decode(sample)
            if message is not None:
                return message
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        pause = 50e-6
        while True:
            sample = self._try_recv()
            if sample is not None:
                message = self._decode(sample)
                if message is not None:
                    return message
                continue
            if deadline is not None and time.monotonic() >= deadline:
                return None
            time.sleep(pause)
            pause = min(pause * 2, 2e-3)

    def undeclare(self) -> None:
        self._subscriber.undeclare()


RawCallback = Callable[[str, bytes], None]


@dataclass
class Bus:
    """One Zenoh session bound to one robot's key space."""

    config: BusConfig
    robot: str
    _session: zenoh.Session | None = field(default=None, init=False)
    _subscribers: list = field(default_factory=list, init=False)
    _tokens: list = field(default_factory=list, init=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, init=False)

    def __enter__(self) -> "Bus":
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def open(self) -> None:
        if self._session is None:
            self._session = zenoh.open(self.config.to_zenoh())

    @property
    def session(self) -> zenoh.Session:
        if self._session is None:
            raise RuntimeError("bus is not open")
        return self._session

    def publisher(self, stream: str) -> TypedPublisher:
        sf = self.config.store_forward
        return TypedPublisher(self.session, data_key(self.robot, stream), STREAMS[stream].model,
                              sf if sf.publishes(stream) else None)

    def health_publisher(self, service: str) -> TypedPublisher:
        from schemas import Health

        return TypedPublisher(self.session, health_key(self.robot, service), Health)

    def subscribe_raw(self, key_expr: str, callback: RawCallback) -> None:
        """Subscribe to a key expression; `callback(key, payload)` runs on a Zenoh thread."""

        def on_sample(sample: zenoh.Sample) -> None:
            callback(str(sample.key_expr), sample.payload.to_bytes())

        self._subscribers.append(self.session.declare_subscriber(key_expr, on_sample))

    def typed_subscription(self, stream: str, capacity: int = 1024,
                           on_reject: Callable[[str, str, str], None] | None = None) -> TypedSubscription:
        """Receive one stream's validated messages on the caller's thread (see TypedSubscription)."""
        sub = TypedSubscription(self.session, data_key(self.robot, stream), STREAMS[stream].model, capacity, on_reject)
        self._subscribers.append(sub)
        return sub

    def subscribe_recovering(self, key_expr: str, callback: RawCallback) -> None:
        """An AdvancedSubscriber: gaps from an AdvancedPublisher are fetched from its cache and
        delivered in order, each message once."""
        from zenoh import ext

        sf = self.config.store_forward

        def on_sample(sample: zenoh.Sample) -> None:
            callback(str(sample.key_expr), sample.payload.to_bytes())

        self._subscribers.append(ext.declare_advanced_subscriber(
            self.session, key_expr, on_sample,
            recovery=ext.RecoveryConfig(heartbeat=True),
            history=ext.HistoryConfig(detect_late_publishers=True, max_age=sf.history_max_age_s)
            if sf.late_joiner_history else None))

    def subscribe_stream(self, stream: str, callback: RawCallback) -> None:
        """Like subscribe_raw for one stream; the key is bound once rather than read per sample.
        A stream named in store_forward.subscribe gets a recovering subscriber instead."""
        key = data_key(self.robot, stream)
        if self.config.store_forward.subscribes(stream):
            self.subscribe_recovering(key, callback)
            return

        def on_sample(sample: zenoh.Sample) -> None:
            callback(key, sample.payload.to_bytes())

        self._subscribers.append(self.session.declare_subscriber(key, on_sample))

    def subscribe_all(self, callback: RawCallback) -> None:
        sf = self.config.store_forward
        recovering = {data_key(self.robot, s) for s in STREAMS if sf.subscribes(s)}
        if not recovering:
            self.subscribe_raw(f"{robot_prefix(self.robot)}/**", callback)
            return
        for key in sorted(recovering):
            self.subscribe_recovering(key, callback)

        def the_rest(key: str, payload: bytes) -> None:
            if key not in recovering:  # those arrive through their recovering subscriber
                callback(key, payload)

        self.subscribe_raw(f"{robot_prefix(self.robot)}/**", the_rest)

    def declare_alive(self, service: str) -> None:
        self._tokens.append(self.session.liveliness().declare_token(alive_key(self.robot, service)))

    def watch_alive(self, callback: Callable[[str, bool], None]) -> None:
        """`callback(service, alive)` for every liveliness change, including tokens already present."""
        prefix = alive_key(self.robot, "")

        def on_sample(sample: zenoh.Sample) -> None:
            service = str(sample.key_expr)[len(prefix):]
            callback(service, sample.kind == zenoh.SampleKind.PUT)

        self._subscribers.append(
            self.session.liveliness().declare_subscriber(alive_key(self.robot, "*"), on_sample, history=True))

    def close(self) -> None:
        with self._lock:
            if self._session is None:
                return
            for token in self._tokens:
                token.undeclare()
            for sub in self._subscribers:
                sub.undeclare()
            self._tokens.clear()
            self._subscribers.clear()
            self._session.close()
            self._session = None


__all__ = ["Bus", "BusConfig", "StoreForwardConfig", "TypedPublisher", "TypedSubscription", "free_tcp_endpoint", "encoding_for", "model_for_stream"]
