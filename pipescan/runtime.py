"""The service runtime: a pure core inside a thin Zenoh shell.

    core    (services/<name>/core.py)  typed messages in, typed messages out; no I/O, no clock
    host    (CoreHost, here)           decode, count and reject, merge inputs in stamp order, call
                                       the core, check its outputs; shared by the bus shell and the
                                       in-process pipeline, so both behave the same
    shell   (ServiceNode, here; a service's node.py may extend it)
                                       Zenoh session, subscriptions, publishers, health, liveliness,
                                       signals, drain on stop
"""
from __future__ import annotations

import faulthandler
import heapq
import importlib
import queue
import signal
import threading
import time
import traceback
from dataclasses import dataclass
from typing import Any, Callable, ClassVar, Iterable, Sequence

from pydantic import BaseModel

from pipescan.bus import Bus, TypedPublisher
from pipescan.config import ServiceConfig, Settings, load_service_config
from pipescan.errors import ConfigError, RejectedMessage
from pipescan.graph import ServiceSpec, load_graph
from pipescan.log import ServiceLog
from schemas import Health, Message, decode
from schemas.keys import HEALTH_PREFIX, model_for_stream, split_key

Emit = tuple[str, Message]
_NEVER = float("inf")  # a bound past every stamp and rank


class ServiceCore:
    """Base of every service core. Subclasses implement `on_message` (and `on_finish` if they hold
    state worth flushing). A core never reads a clock, a socket or a global: everything it knows
    arrived in a message, so the same inputs give the same outputs."""

    def __init__(self, settings: Settings) -> None:
        self.settings = settings

    def on_message(self, stream: str, message: Message) -> Iterable[Emit]:
        raise NotImplementedError

    def on_finish(self) -> Iterable[Emit]:
        return ()


class OutOfOrder(RejectedMessage):
    pass


class StampMerger:
    """Merges several input streams into one deterministic order: (stamp, input rank, seq).

    A message is released once no stream can still deliver something that sorts before it: each
    stream is in stamp order on its own, so its last stamp bounds what it can still send. If one
    stream falls more than `max_skew_ns` behind the others (a dead sensor), messages are released
    anyway and the stream's later, older messages are refused as late; both are counted.
    """

    def __init__(self, streams: Sequence[str], max_skew_ns: int = 5_000_000_000) -> None:
        self.rank = {s: i for i, s in enumerate(streams)}
        self.last_stamp: dict[str, int] = {s: -1 for s in streams}
        self.released_until = -1
        self.max_skew_ns = max_skew_ns
        self.skew_releases = 0
        # (stamp, rank, seq, arrival, stream, message): arrival is unique, so tuple comparison
        # never reaches the message (plain tuples: this is on every message's path)
        self._heap: list[tuple[int, int, int, int, str, Message]] = []
        self._arrivals = 0

    def __len__(self) -> int:
        return len(self._heap)

    @property
    def newest_stamp(self) -> int:
        return max(self.last_stamp.values(), default=-1)

    def push(self, stream: str, message: Message) -> list[Emit]:
        stamp = message.stamp_ns
        last = self.last_stamp[stream]
        if stamp < last:
            raise OutOfOrder("out_of_order", f"{stream}: stamp {stamp} after {last}")
        if stamp < self.released_until:
            raise OutOfOrder("late", f"{stream}: stamp {stamp} older than released {self.released_until}")
        self.last_stamp[stream] = stamp
        self._arrivals += 1
        heapq.heappush(self._heap, (stamp, self.rank[stream], message.seq, self._arrivals, stream, message))
        return self._release()

    def _safe(self, stamp: int, rank: int, stream: str) -> bool:
        ranks = self.rank
        for s, last in self.last_stamp.items():
            if s != stream and (last < stamp or (last == stamp and ranks[s] < rank)):
                return False
        return True

    def _release(self) -> list[Emit]:
        # A message (stamp, rank) is safe when every other stream's (last stamp, rank) sorts after
        # it (_safe). Nothing changes the last stamps during one release, so the two smallest
        # bounds are found once: a message is held back by the smallest unless that is its own
        # stream's, then by the second smallest. Same decisions as _safe, without a loop a message.
        out: list[Emit] = []
        heap = self._heap
        if not heap:
            return out
        ranks = self.rank
        first = second = (_NEVER, _NEVER)
        first_stream = None
        newest = -1
        for s, last in self.last_stamp.items():
            if last > newest:
                newest = last
            bound = (last, ranks[s])
            if bound < first:
                first, second, first_stream = bound, first, s
            elif bound < second:
                second = bound
        max_skew = self.max_skew_ns
        while heap:
            stamp, rank, _seq, _arr, stream, message = heap[0]
            if (stamp, rank) >= (second if stream == first_stream else first):
                if newest - stamp <= max_skew:
                    break
                self.skew_releases += 1
            heapq.heappop(heap)
            self.released_until = stamp
            out.append((stream, message))
        return out

    def flush(self) -> list[Emit]:
        out: list[Emit] = []
        while self._heap:
            stamp, _rank, _seq, _arr, stream, message = heapq.heappop(self._heap)
            self.released_until = stamp
            out.append((stream, message))
        return out


class CoreHost:
    """Everything between received bytes and a core, the same on the bus and in process."""

    def __init__(self, spec: ServiceSpec, core: ServiceCore, publish: Callable[[str, Message], int],
                 log: ServiceLog, max_skew_ns: int = 5_000_000_000) -> None:
        self.spec = spec
        self.core = core
        self.publish = publish
        self.log = log
        self.merger = StampMerger(spec.inputs, max_skew_ns) if spec.inputs else None
        self.messages_in: dict[str, int] = {}
        self.messages_out: dict[str, int] = {}
        self.rejected: dict[str, int] = {}
        self.last_seq_in: dict[str, int] = {}
        self.last_seq_out: dict[str, int] = {}
        self.newest_in_ns = 0
        self.watermark_ns = 0
        self.outputs_allowed = set(spec.outputs)
        # (stream, last seq in, the seq that arrived): fetch what lies between and deliver it
        # (ServiceNode binds it to an archive; in process and in replays nothing is missing)
        self.fill_gap: Callable[[str, int, int], None] | None = None

    # -- inputs --------------------------------------------------------------------------------
    def deliver_bytes(self, key: str, stream: str, payload: bytes) -> None:
        try:
            message = decode(payload, model_for_stream(stream))
        except RejectedMessage as rej:
            self.reject(rej.reason, key=key, detail=rej.detail)
            return
        self.deliver(stream, message, key=key)

    def deliver(self, stream: str, message: Message, key: str = "") -> None:
        prev = self.last_seq_in.get(stream)
        if prev is not None and message.seq > prev + 1 and self.fill_gap is not None:
            self.fill_gap(stream, prev, message.seq)  # delivers what it finds, in order
            prev = self.last_seq_in.get(stream, prev)
        if prev is not None and message.seq != prev + 1:
            if message.seq <= prev:  # (also: the message itself came back with the fetched ones)
                self.reject("duplicate", key=key or stream, detail=f"seq {message.seq} after {prev}")
                return
            self.count(self.rejected, "gap")
            self.log.warning("sequence_gap", key=key or stream, expected=prev + 1, got=message.seq)
        self.last_seq_in[stream] = message.seq
        if message.stamp_ns > self.newest_in_ns:
            self.newest_in_ns = message.stamp_ns
        merger = self.merger
        if merger is not None and stream in merger.rank:
            try:
                released = merger.push(stream, message)
            except OutOfOrder as rej:
                self.reject(rej.reason, key=key or stream, detail=rej.detail)
                return
            for s, m in released:
                self._run(s, m)
        else:
            self._run(stream, message)

    def reject(self, reason: str, key: str, detail: str) -> None:
        self.count(self.rejected, reason)
        self.log.warning("rejected", key=key, reason=reason, detail=detail[:500])

    @staticmethod
    def count(table: dict[str, int], name: str) -> None:
        table[name] = table.get(name, 0) + 1

    # -- core ----------------------------------------------------------------------------------
    def _run(self, stream: str, message: Message) -> None:
        counts = self.messages_in
        counts[stream] = counts.get(stream, 0) + 1
        if self.merger is not None and stream in self.merger.rank and message.stamp_ns > self.watermark_ns:
            self.watermark_ns = message.stamp_ns
        try:
            outputs = list(self.core.on_message(stream, message))
        except Exception as exc:  # a bad input must not take the service down; count and log it
            self.reject("core_error", key=stream, detail=f"{type(exc).__name__}: {exc}")
            self.log.error("core_error", stream=stream, seq=message.seq, traceback=traceback.format_exc())
            return
        self._emit(outputs)

    def _emit(self, outputs: Iterable[Emit]) -> None:
        counts = self.messages_out
        for out_stream, out in outputs:
            if out_stream not in self.outputs_allowed:
                raise ConfigError(f"{self.spec.name} emitted {out_stream!r}, not among its outputs in graph.yaml")
            seq = self.publish(out_stream, out)
            counts[out_stream] = counts.get(out_stream, 0) + 1
            self.last_seq_out[out_stream] = seq

    def finish(self) -> None:
        if self.merger is not None:
            for s, m in self.merger.flush():
                self._run(s, m)
        try:
            outputs = list(self.core.on_finish())
        except Exception as exc:
            self.reject("core_error", key="finish", detail=f"{type(exc).__name__}: {exc}")
            self.log.error("core_error", stream="finish", traceback=traceback.format_exc())
            return
        self._emit(outputs)

    def health_fields(self) -> dict[str, Any]:
        rejected = dict(self.rejected)
        if self.merger is not None and self.merger.skew_releases:
            rejected["skew_release"] = self.merger.skew_releases
        return dict(
            messages_in=dict(self.messages_in), messages_out=dict(self.messages_out), rejected=rejected,
            last_seq_out=dict(self.last_seq_out), input_watermark_ns=self.watermark_ns,
            lag_ns=max(0, self.newest_in_ns - self.watermark_ns) if self.merger is not None else 0,
            queue_depth=len(self.merger) if self.merger is not None else 0)


@dataclass(frozen=True)
class ServiceParts:
    """Where a service's pieces live: services/<name>/{core,config,node}.py."""

    name: str
    core_class: type[ServiceCore] | None
    config_class: type[ServiceConfig]
    node_class: type["ServiceNode"]


def load_service(name: str) -> ServiceParts:
    graph = load_graph()
    if name not in graph.services:
        raise ConfigError(f"unknown service {name!r}; known: {', '.join(graph.services)}")
    config_mod = importlib.import_module(f"services.{name}.config")
    core_mod = importlib.import_module(f"services.{name}.core")
    node_mod = importlib.import_module(f"services.{name}.node")
    return ServiceParts(name=name, core_class=getattr(core_mod, "Core", None),
                        config_class=config_mod.Config, node_class=getattr(node_mod, "Node", ServiceNode))


def make_core(name: str, settings: dict[str, Any] | BaseModel | None = None) -> ServiceCore:
    """A service's core with its default settings, optionally overridden (tests, in-process replay)."""
    parts = load_service(name)
    settings_model = parts.config_class.model_fields["settings"].annotation
    if isinstance(settings, BaseModel):
        value = settings
    else:
        from pipescan.config import validate
        value = validate(settings_model, dict(settings or {}), f"{name}.settings")
    if parts.core_class is None:
        raise ConfigError(f"service {name!r} has no pure core")
    return parts.core_class(value)


class ServiceNode:
    """The Zenoh shell of a service. Inputs are queued by Zenoh's threads and handled on the main
    thread, so a core never needs a lock. On SIGINT/SIGTERM the node drains: it keeps receiving
    until every upstream service has stopped and everything it announced has arrived (or has died,
    or the drain timeout passes), flushes the core, publishes a final health and closes."""

    idle_poll_s: ClassVar[float] = 0.05
    # Rebuild the core's state from the archive at start (replay/restore.py). Sources (services
    # with serial devices) and the archiver never do; a node class may also opt out.
    restore_from_archive: ClassVar[bool] = True

    def __init__(self, spec: ServiceSpec, config: ServiceConfig, core: ServiceCore | None) -> None:
        self.spec = spec
        self.config = config
        self.core = core
        # what health, liveliness and `pipescan status` call this process: the service, and which
        # one when a service runs twice on the bus
        instance = config.instance or self.default_instance()
        self.instance_name = f"{spec.name}.{instance}" if instance else spec.name
        self.log = ServiceLog(spec.name, config.log_level)
        self.stop_requested = threading.Event()
        self.inbox: queue.SimpleQueue[tuple[str, str, bytes]] = queue.SimpleQueue()
        self.started_wall = time.monotonic()
        self.state = "starting"
        self.publishers: dict[str, TypedPublisher] = {}
        self.upstream = load_graph().upstream_of(spec.name)
        self._alive: dict[str, bool] = {}
        self._final: dict[str, Health] = {}
        self._lost_at: dict[str, float] = {}
        self._status_lock = threading.Lock()
        self.bus: Bus | None = None
        self.host: CoreHost | None = None
        self.gap_filler: Any = None  # replay.restore.LiveGapFiller, with config fill_gaps
        self.restorer: Any = None

    # -- hooks for services with their own I/O (bridge, archiver) ------------------------------
    def on_start(self) -> None:
        """Called with the bus open and subscriptions declared."""

    def on_idle(self) -> None:
        """Called on the main thread whenever the inbox is empty for a poll interval."""

    def on_raw(self, key: str, stream: str, payload: bytes) -> None:
        """Handle one received payload; the default decodes it for the core."""
        assert self.host is not None
        self.host.deliver_bytes(key, stream, payload)

    def on_stop(self) -> None:
        """Called after the drain, before the final health, to flush files and devices."""

    def extra_health(self) -> dict[str, Any]:
        return {}

    def default_instance(self) -> str:
        """The instance name when the configuration gives none ('': the service's name alone)."""
        return ""

    def drain_also_waits_for(self) -> list[str]:
        """Services beyond the ordered upstream that a stop must wait for right now: a core held
        at a barrier on an async input (the controller waiting for a verdict) would otherwise stop
        before the input that releases it, and its last outputs would depend on timing."""
        return []

    # -- plumbing -------------------------------------------------------------------------------
    def publish(self, stream: str, message: Message) -> int:
        """Send one output; returns the sequence number it went with."""
        return self.publishers[stream].put(message)

    def _enqueue(self, key: str, payload: bytes) -> None:
        try:
            _, stream = split_key(key)
        except ValueError:
            return
        self.inbox.put((key, stream, payload))

    def _on_health(self, key: str, payload: bytes) -> None:
        try:
            health = decode(payload, Health)
        except RejectedMessage:
            return  # a malformed health from elsewhere is not ours to count
        if health.state == "stopped":
            with self._status_lock:
                self._final[health.service] = health

    def _on_alive(self, service: str, alive: bool) -> None:
        with self._status_lock:
            self._alive[service] = alive
            if not alive:
                self._lost_at[service] = time.monotonic()

    def health(self, state: str | None = None) -> Health:
        fields = self.host.health_fields() if self.host else {}
        fields.update(self.extra_health())
        if self.gap_filler is not None:
            fields["counters"] = dict(fields.get("counters", {}), gap_fill=self.gap_filler.stats())
        stamp = self.host.watermark_ns if self.host else 0
        return Health(stamp_ns=stamp, service=self.instance_name, state=state or self.state,
                      uptime_s=round(time.monotonic() - self.started_wall, 3), **fields)

    def _restore(self) -> None:
        """State from the log: feed the archived history of the inputs through the host before the
        first live input, without publishing again what was already published (replay/restore.py)."""
        from replay.restore import ArchiveRestorer, should_restore

        if should_restore(self):
            self.restorer = ArchiveRestorer(self)
            self.restorer.restore()

    def _drained(self) -> bool:
        assert self.host is not None
        now = time.monotonic()
        with self._status_lock:
            for up in self.upstream + [s for s in self.drain_also_waits_for() if s not in self.upstream]:
                final = self._final.get(up)
                if final is not None:
                    for stream, last in final.last_seq_out.items():
                        if stream in self._subscribed_streams and self.host.last_seq_in.get(stream, -1) < last:
                            return False
                    continue
                if self._alive.get(up):
                    return False
                lost = self._lost_at.get(up)
                if lost is not None and now - lost < 1.0:
                    return False  # gone a moment ago: its final health may still be in flight
        return True

    @property
    def _subscribed_streams(self) -> set[str]:
        if self.spec.consumes_everything:
            return set(load_graph().all_streams())
        return set(self.spec.all_inputs)

    def _install_signals(self) -> None:
        def handler(signum: int, _frame: Any) -> None:
            self.stop_requested.set()

        signal.signal(signal.SIGTERM, handler)
        signal.signal(signal.SIGINT, handler)

    def _process_inbox(self, timeout: float) -> bool:
        try:
            key, stream, payload = self.inbox.get(timeout=timeout)
        except queue.Empty:
            return False
        if stream.startswith(HEALTH_PREFIX + "/") and not self.spec.consumes_everything:
            return True
        if self.restorer is not None and self.restorer.intercept(key, stream, payload):
            return True  # already fed from the archive while restoring
        self.on_raw(key, stream, payload)
        return True

    def run(self) -> int:
        self._install_signals()
        with Bus(self.config.bus, self.config.robot) as bus:
            self.bus = bus
            for stream in self.spec.outputs:
                self.publishers[stream] = bus.publisher(stream)
            health_pub = bus.health_publisher(self.instance_name)
            self.host = CoreHost(self.spec, self.core or _NoCore(self.spec.name), self.publish, self.log,
                                 int(self.config.max_skew_s * 1e9))
            if self.config.fill_gaps:
                from replay.restore import LiveGapFiller

                self.gap_filler = LiveGapFiller(self)
                self.host.fill_gap = self.gap_filler.fill
            if self.spec.consumes_everything:
                bus.subscribe_all(self._enqueue)
            else:
                for stream in self.spec.all_inputs:
                    bus.subscribe_stream(stream, self._enqueue)
            bus.subscribe_raw(f"pipescan/{self.config.robot}/{HEALTH_PREFIX}/*", self._on_health)
            bus.watch_alive(self._on_alive)
            bus.declare_alive(self.instance_name)
            self.on_start()
            self._restore()
            self.state = "running"
            self.log.info("started", inputs=list(self.spec.all_inputs), outputs=list(self.spec.outputs),
                          upstream=self.upstream)
            next_health = time.monotonic()
            drain_deadline: float | None = None
            while True:
                if not self._process_inbox(self.idle_poll_s):
                    self.on_idle()
                now = time.monotonic()
                if now >= next_health:
                    health_pub.put(self.health())
                    next_health = now + self.config.health_period_s
                if self.stop_requested.is_set():
                    if drain_deadline is None:
                        self.state = "draining"
                        drain_deadline = now + self.config.drain_timeout_s
                        self.log.info("draining", upstream=self.upstream)
                    if self.inbox.empty() and (self._drained() or now >= drain_deadline):
                        if now >= drain_deadline and not self._drained():
                            self.log.warning("drain_timeout", waited_s=self.config.drain_timeout_s)
                        break
            self.host.finish()
            while not self.inbox.empty():  # anything that raced in during finish still counts
                self._process_inbox(0)
            self.on_stop()
            self.state = "stopped"
            final = self.health("stopped")
            health_pub.put(final)
            self.log.info("stopped", messages_in=final.messages_in, messages_out=final.messages_out,
                          rejected=final.rejected)
            time.sleep(0.3)  # let Zenoh put the last messages on the wire before the session closes
        return 0


class _NoCore(ServiceCore):
    def __init__(self, name: str) -> None:
        self.name = name

    def on_message(self, stream: str, message: Message) -> Iterable[Emit]:
        return ()


def run_service(name: str, config_path: str | None = None,
                overrides: dict[str, Any] | None = None) -> int:
    # SIGUSR1 dumps every thread's stack to stderr (the service's log): what the launcher sends
    # a service that does not stop before it kills it
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    parts = load_service(name)
    config = load_service_config(parts.config_class, name, config_path, overrides)
    core = parts.core_class(config.settings) if parts.core_class is not None else None
    node = parts.node_class(load_graph().services[name], config, core)
    return node.run()
