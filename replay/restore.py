"""State from the log: a service restarted mid-inspection rebuilds its core from the archive.

The core is a pure function of its inputs, so its state after input n is whatever feeding it
inputs 0..n produces. At start (subscriptions already declared, live inputs queuing) the runtime
asks the archiver for

  1. the last message of each of the service's output streams: what an earlier run of this
     service already published (its seq), and
  2. the whole history of its inputs, merged by stamp,

and feeds (2) through the service's CoreHost. Outputs whose seq was already published are not
published again (their seq is consumed, and the last one is compared with the archive's bytes as
a determinism check); anything beyond is published as usual. The output publishers then continue
at last seq + 1. Live inputs that the history already covered are dropped by seq; if a live
stream starts after a gap (published before our subscription, not yet archived when we asked),
the gap is fetched from the archive before the live message goes in.

A fresh service with an empty archive does nothing here; a service that starts late catches up
from the log the same way. Sources (services with serial devices) and the archiver never restore.
"""
from __future__ import annotations

import fnmatch
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from pipescan.errors import RejectedMessage
from schemas import decode, encode_json
from schemas.keys import data_key, model_for_stream

from .history import ArchiveClient, ArchiveError

if TYPE_CHECKING:
    from pipescan.runtime import ServiceNode

GAP_RETRY_S = 5.0
FIRST_ANSWER_WAIT_S = 5.0


@dataclass
class RestoreStats:
    history_in: int = 0
    regenerated_suppressed: int = 0
    published_during_restore: int = 0
    last_mismatch: list[str] = field(default_factory=list)
    short: dict[str, int] = field(default_factory=dict)
    overlap_dropped: int = 0
    gaps_filled: int = 0
    seconds: float = 0.0


def should_restore(node: "ServiceNode") -> bool:
    return (getattr(node, "restore_from_archive", True) and node.core is not None and not node.spec.serial
            and not node.spec.consumes_everything and bool(node.spec.outputs or node.spec.all_inputs)
            and node.config.restore_timeout_s > 0)


class ArchiveRestorer:
    def __init__(self, node: "ServiceNode") -> None:
        assert node.bus is not None and node.host is not None
        self.node = node
        # which archive: the site names its side's own (a robot service restores from the robot's)
        self.client = ArchiveClient(node.bus.session, node.config.robot, node.config.restore_timeout_s,
                                    archive=getattr(node.config, "restore_archive", ""))
        self.stats = RestoreStats()
        self.catching_up: set[str] = set()

    # -- at start ---------------------------------------------------------------------------------
    def restore(self) -> None:
        node, host, log = self.node, self.node.host, self.node.log
        assert host is not None
        t0 = time.monotonic()
        if not self.client.available():
            log.info("restore_skipped", reason="no archiver alive")
            return
        # The archiver declares its liveliness token before its history queryable, so a service
        # started together with it can see the token and ask before anyone answers (an empty
        # answer at once). Ask again, within a bound, before deciding there is nothing to restore.
        deadline = time.monotonic() + FIRST_ANSWER_WAIT_S
        while True:
            try:
                last_out = self.client.last(node.spec.outputs) if node.spec.outputs else {}
                break
            except ArchiveError as exc:
                if time.monotonic() >= deadline:
                    log.warning("restore_failed", stage="last outputs", error=str(exc))
                    return
                time.sleep(0.25)
        last_seq: dict[str, int] = {}
        for stream, data in last_out.items():
            last_seq[stream] = decode(data, model_for_stream(stream)).seq
        live_publish = host.publish
        stats = self.stats

        def publish_once(stream: str, message):
            pub = node.publishers[stream]
            if stream in last_seq and pub.next_seq <= last_seq[stream]:
                stamped = pub.stamp_seq(message)  # the seq it had when first published
                stats.regenerated_suppressed += 1
                if stamped.seq == last_seq[stream] and encode_json(stamped) != last_out[stream]:
                    stats.last_mismatch.append(stream)
                return stamped.seq
            stats.published_during_restore += 1
            return live_publish(stream, message)

        host.publish = publish_once
        robot = node.config.robot
        try:
            for stream, data in self.client.query(node.spec.all_inputs):
                stats.history_in += 1
                host.deliver_bytes(data_key(robot, stream), stream, data)
        except ArchiveError as exc:
            log.warning("restore_incomplete", error=str(exc), history_in=stats.history_in)
        finally:
            host.publish = live_publish
        for stream, last in last_seq.items():
            pub = node.publishers[stream]
            if pub.next_seq <= last:
                # fewer outputs than before: never reuse a published seq
                stats.short[stream] = last + 1 - pub.next_seq
                pub.next_seq = last + 1
        self.catching_up = {s for s in node.spec.all_inputs if s in host.last_seq_in}
        stats.seconds = round(time.monotonic() - t0, 3)
        event = "restored" if (stats.history_in or last_seq) else "restore_nothing"
        level = log.warning if (stats.last_mismatch or stats.short) else log.info
        level(event, history_in=stats.history_in, suppressed=stats.regenerated_suppressed,
              published=stats.published_during_restore, last_seq_out=last_seq,
              mismatched_last=stats.last_mismatch, short=stats.short, seconds=stats.seconds)

    # -- live inputs that overlap the history -------------------------------------------------------
    def intercept(self, key: str, stream: str, payload: bytes) -> bool:
        """True if this live payload was handled here (a duplicate of the history)."""
        if stream not in self.catching_up:
            return False
        host = self.node.host
        assert host is not None
        try:
            seq = decode(payload, model_for_stream(stream)).seq
        except RejectedMessage:
            return False  # the host counts and logs it
        last = host.last_seq_in.get(stream, -1)
        if seq <= last:
            self.stats.overlap_dropped += 1
            return True
        if seq > last + 1:
            self._fill_gap(stream, last, seq - 1)
        self.catching_up.discard(stream)
        return False

    def _fill_gap(self, stream: str, after_seq: int, to_seq: int) -> None:
        host = self.node.host
        assert host is not None
        self.stats.gaps_filled += fetch_missing(self.client, host, self.node.config.robot, stream, after_seq, to_seq,
                                                GAP_RETRY_S, 0.1, self.node.log, "restore_gap_query_failed")
        if host.last_seq_in.get(stream, -1) < to_seq:
            self.node.log.warning("restore_gap_left", stream=stream, missing_from=host.last_seq_in.get(stream, -1) + 1,
                                  missing_to=to_seq)


def fetch_missing(client: ArchiveClient, host, robot: str, stream: str, after_seq: int, to_seq: int,
                  wait_s: float, pause_s: float, log, failed_event: str) -> int:
    """Ask the archive for `stream` after the last seq `host` has (`after_seq` if none) up to
    `to_seq`, and deliver what comes through `host`, in order; ask again every `pause_s` (the
    archiver may not have written them yet, or is out of reach) until `to_seq` is in or `wait_s`
    has passed. A failed query is logged as `failed_event`. Returns the messages delivered."""
    deadline = time.monotonic() + wait_s
    got = 0
    while True:
        try:
            for s, data in client.query([stream], after_seq=host.last_seq_in.get(stream, after_seq), to_seq=to_seq):
                if s == stream:
                    host.deliver_bytes(data_key(robot, s), s, data)
                    got += 1
        except ArchiveError as exc:
            log.warning(failed_event, stream=stream, error=str(exc))
        if host.last_seq_in.get(stream, after_seq) >= to_seq or time.monotonic() >= deadline:
            return got
        time.sleep(pause_s)


class LiveGapFiller:
    """Mid-run gaps, live: an input stream whose next message skips sequence numbers (a link fault
    longer than the bus's own recovery covers, on the base station's side of a robot link) has
    the missing messages fetched from an archive (config `fill_gaps_archive`: the robot's) and
    delivered, in order, before the message that showed the gap. The archive may not have written
    them yet, so it is asked again for up to `fill_gaps_wait_s`; what it still lacks then is a gap,
    counted and logged as before. The service's main thread waits meanwhile: its inputs must go
    to the core in order, and a stream that skips is useless to it until the hole is filled."""

    def __init__(self, node: "ServiceNode") -> None:
        assert node.bus is not None and node.host is not None
        self.node = node
        cfg = node.config
        self.client = ArchiveClient(node.bus.session, cfg.robot, timeout_s=max(1.0, cfg.fill_gaps_wait_s),
                                    archive=cfg.fill_gaps_archive)
        self.patterns = list(cfg.fill_gaps_streams)
        self.wait_s = cfg.fill_gaps_wait_s
        self.gaps_seen = 0
        self.recovered = 0
        self.missing_left = 0
        self._filling = False

    def tracks(self, stream: str) -> bool:
        return any(fnmatch.fnmatchcase(stream, p) for p in self.patterns)

    def fill(self, stream: str, last_seq: int, arrived_seq: int) -> None:
        if not self.tracks(stream) or self._filling:
            return  # a hole in what the archive returned is the archive's too: not asked again
        self._filling = True
        try:
            self._fill(stream, last_seq, arrived_seq)
        finally:
            self._filling = False

    def _fill(self, stream: str, last_seq: int, arrived_seq: int) -> None:
        host, log = self.node.host, self.node.log
        assert host is not None
        self.gaps_seen += 1
        t0 = time.monotonic()
        got = fetch_missing(self.client, host, self.node.config.robot, stream, last_seq, arrived_seq - 1,
                            self.wait_s, 0.2, log, "gap_fetch_failed")
        self.recovered += got
        left = max(0, arrived_seq - 1 - host.last_seq_in.get(stream, last_seq))
        self.missing_left += left
        (log.warning if left else log.info)(
            "gap_filled" if not left else "gap_left", stream=stream, after_seq=last_seq, to_seq=arrived_seq - 1,
            recovered=got, missing=left, archive=self.node.config.fill_gaps_archive,
            seconds=round(time.monotonic() - t0, 3))

    def stats(self) -> dict[str, int]:
        return {"gaps_seen": self.gaps_seen, "recovered": self.recovered, "missing_left": self.missing_left}
