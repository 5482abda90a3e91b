"""The services' cores wired in one process, with no bus: for tests and for replay as fast as
possible. Delivery is depth-first: a message is fully propagated downstream before the next input
is taken, which is one of the orders the bus can produce; the stamp merge inside each CoreHost
makes every core's output independent of which."""
from __future__ import annotations

import io
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Sequence

from pipescan.graph import Graph, load_graph
from pipescan.log import ServiceLog
from pipescan.runtime import CoreHost, make_core
from schemas import Message
from schemas.codec import with_seq


@dataclass
class InProcessPipeline:
    services: Sequence[str]
    settings: dict[str, dict[str, Any]] = field(default_factory=dict)
    graph: Graph = field(default_factory=load_graph)
    on_output: Callable[[str, Message], None] | None = None
    log_stream: Any = None

    def __post_init__(self) -> None:
        unknown = [s for s in self.services if s not in self.graph.services]
        if unknown:
            raise KeyError(f"unknown services: {unknown}")
        order = [s for s in self.graph.topological_order() if s in self.services]
        self.order = order
        self.next_seq: dict[str, int] = {}
        self.outputs: list[tuple[str, Message]] = []
        sink = self.log_stream if self.log_stream is not None else io.StringIO()
        self.hosts: dict[str, CoreHost] = {}
        for name in order:
            core = make_core(name, self.settings.get(name))
            self.hosts[name] = CoreHost(self.graph.services[name], core, self._publish,
                                        ServiceLog(name, stream=sink))
        self._consumers: dict[str, list[CoreHost]] = {}
        for name in order:
            spec = self.graph.services[name]
            for stream in spec.all_inputs:
                self._consumers.setdefault(stream, []).append(self.hosts[name])

    def _publish(self, stream: str, message: Message) -> int:
        seq = self.next_seq.get(stream, 0)
        self.next_seq[stream] = seq + 1
        sent = with_seq(message, seq)
        self.outputs.append((stream, sent))
        if self.on_output is not None:
            self.on_output(stream, sent)
        self.feed(stream, sent)
        return seq

    def feed(self, stream: str, message: Message) -> None:
        for host in self._consumers.get(stream, ()):
            host.deliver(stream, message)

    def feed_bytes(self, key: str, stream: str, payload: bytes) -> None:
        for host in self._consumers.get(stream, ()):
            host.deliver_bytes(key, stream, payload)

    def feed_all(self, messages: Iterable[tuple[str, Message]]) -> None:
        for stream, message in messages:
            self.feed(stream, message)

    def finish(self) -> list[tuple[str, Message]]:
        for name in self.order:
            self.hosts[name].finish()
        return self.outputs

    def outputs_of(self, stream: str) -> list[Message]:
        return [m for s, m in self.outputs if s == stream]
