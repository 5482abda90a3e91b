"""Zenoh shell of the archiver: every stream of its robot into MCAP, and its history on request.

    subscribes   pipescan/<robot>/**  (data and health)
    writes       settings.path (segments recording.mcap, recording-0001.mcap, ...)
    answers      pipescan/<robot>/archive/<stream>?from_ns=..;to_ns=..;after_seq=..;to_seq=..;last
                 pipescan/<robot>/archive?streams=a,b,c;...   (several streams, merged by stamp)
                 (a named archive, `archive: robot`: pipescan/<robot>/archives/robot/... instead,
                 with its own liveliness token pipescan/<robot>/archives/robot)
    fills        with `fill_from: robot`, a range of seqs missing from a stream (gaps.py) is fetched
                 from that archive on a worker thread; the stream's later messages wait for it, so
                 every stream is written once and in seq order

A reply carries a batch of lines `<stream>\\t<message JSON>\\n` with the batch number as its
attachment; the last reply's attachment is `end:<messages>`, so a client can tell a complete
answer from a cut one. Queries are answered on a worker thread; the writer is shared under a lock
(the query first closes the open chunk, so that everything received so far is in the files).
"""
from __future__ import annotations

import queue
import threading
import time
from pathlib import Path
from typing import Any, ClassVar

import zenoh

from pipescan.errors import RejectedMessage
from pipescan.runtime import ServiceNode
from replay.history import archive_alive_key, archive_filler_key, archive_prefix

from .gaps import FetchRequest, GapFiller, Offer
from .writer import RecordingInfo, RecordingWriter, existing_segments

# One reply fits in one Zenoh batch (64 KiB by default): a reply that must be fragmented can be
# dropped whole under congestion (Zenoh drops fragments after max_wait_before_drop_fragments),
# which on a slow link after a partition cut every large answer.
REPLY_BATCH_BYTES = 48 * 1024
# inbox keys of what the fetch worker hands the main thread (never a Zenoh key: no "pipescan/")
FILL_KEY = "archive-fill"
FILL_DONE_KEY = "archive-fill-done"


def parse_query(key: str, parameters: dict[str, str], robot: str, archive: str = "") -> dict[str, Any]:
    """Pure: a history query's key and parameters -> what to read. Raises ValueError."""
    prefix = archive_prefix(robot, archive)
    rest = key[len(prefix):].lstrip("/") if key.startswith(prefix) else ""
    streams = [s for s in parameters.get("streams", "").split(",") if s]
    if rest:
        streams = [rest] + [s for s in streams if s != rest]
    if not streams:
        raise ValueError("name a stream in the key (archive/<stream>) or in streams=a,b")

    def number(name: str) -> int | None:
        raw = parameters.get(name)
        if raw in (None, ""):
            return None
        try:
            return int(raw)
        except ValueError:
            raise ValueError(f"{name}={raw!r} is not an integer") from None

    return {"streams": streams, "from_ns": number("from_ns"), "to_ns": number("to_ns"),
            "after_seq": number("after_seq"), "to_seq": number("to_seq"), "last": "last" in parameters}


def history_lines(paths: list[Path], query: dict[str, Any]):
    """Pure over files: the (stream, stamp, seq, bytes) a parsed query asks for, merged by stamp."""
    from replay.recording import Recording

    last: dict[str, Any] = {}
    for path in paths:
        rec = Recording(path)
        for m in rec.iter_ordered(query["streams"], start_ns=query["from_ns"], end_ns=query["to_ns"]):
            if query["after_seq"] is not None and m.seq <= query["after_seq"]:
                continue
            if query["to_seq"] is not None and m.seq > query["to_seq"]:
                continue
            if query["last"]:
                last[m.topic] = m
            else:
                yield m
    if query["last"]:
        yield from sorted(last.values(), key=lambda m: (m.stamp_ns, m.topic))


class Node(ServiceNode):
    restore_from_archive: ClassVar[bool] = False  # it is the archive

    def __init__(self, spec, config, core) -> None:
        super().__init__(spec, config, core)
        self.writer: RecordingWriter | None = None
        self.lock = threading.Lock()
        self.history_paths: list[Path] = []
        self._chunk_opened_wall: float | None = None
        self._queryable = None
        self._query_thread: threading.Thread | None = None
        self.queries_answered = 0
        s = config.settings
        self.filler = GapFiller(s.fill_streams, max_held=s.fill_max_held, max_attempts=s.fill_max_attempts,
                                fill_from_zero=s.fill_from_zero) if s.fill_from else None
        self._fetches: queue.SimpleQueue[tuple[float, FetchRequest]] = queue.SimpleQueue()
        self._fetch_thread: threading.Thread | None = None
        self._fetch_stop = threading.Event()
        self._gap_since: dict[str, float] = {}
        self._expected: dict[str, int] = {}
        self._archive_token = None
        self._filler_token = None
        self._filler_watch = None
        self._fillers: set[str] = set()  # archives filling from this one, alive now
        self._fillers_lock = threading.Lock()

    def default_instance(self) -> str:
        # the robot's and the base station's archivers: two rows in `pipescan status`, not one
        return self.config.settings.archive

    # -- life cycle ------------------------------------------------------------------------------
    def on_start(self) -> None:
        s = self.config.settings
        info = RecordingInfo(robot=self.config.robot, recorder="archiver", scenario=s.scenario,
                             pipe_nominal_diameter_mm=s.pipe_nominal_diameter_mm, run_config=dict(s.run_config))
        # An archiver restarted in the same run keeps what its predecessor wrote: new segments only.
        before = existing_segments(s.path) if s.existing == "continue" else []
        self.writer = RecordingWriter(
            s.path, info, chunk_max_bytes=s.chunk_max_bytes, chunk_max_age_s=s.chunk_max_age_s,
            fsync=s.fsync, rotate_max_bytes=s.rotate_max_bytes, rotate_max_span_s=s.rotate_max_span_s,
            foxglove=s.foxglove, overwrite=s.existing == "overwrite", on_segment=self._segment_opened)
        self.history_paths = before + [p for p in self.writer.segments if p not in before]
        if before:
            self.log.warning("kept_earlier_segments", segments=[str(p) for p in before],
                             writing=str(self.writer.path))
            if self.filler is not None:
                self._seed_filler(before)
        assert self.bus is not None
        if s.serve_history:
            # complete: it answers the whole key space of its archive (a named archive has its own,
            # so the robot's and the base station's archivers never answer for each other)
            self._queryable = self.bus.session.declare_queryable(
                f"{archive_prefix(self.config.robot, s.archive)}/**", complete=True)
            self._query_thread = threading.Thread(target=self._serve, name="archive-queries", daemon=True)
            self._query_thread.start()
        if s.archive:
            # after the queryable: whoever sees the token can ask at once
            self._archive_token = self.bus.session.liveliness().declare_token(
                archive_alive_key(self.config.robot, s.archive))
            # archives that fill their gaps from this one: a stop waits for them (see _drained)
            self._filler_watch = self.bus.session.liveliness().declare_subscriber(
                archive_filler_key(self.config.robot, s.archive, "*"), self._on_filler, history=True)
        if self.filler is not None:
            self._fetch_thread = threading.Thread(target=self._fetch_worker, name="archive-fill", daemon=True)
            self._fetch_thread.start()
        self.log.info("recording", path=str(self.writer.path), chunk_max_bytes=s.chunk_max_bytes,
                      chunk_max_age_s=s.chunk_max_age_s, flush_interval_s=s.flush_interval_s,
                      archive=s.archive, fill_from=s.fill_from)

    def _seed_filler(self, paths: list[Path]) -> None:
        """A restarted archiver: what its predecessor wrote is not missing."""
        from replay.recording import Recording

        assert self.filler is not None
        last: dict[str, tuple[int, int]] = {}
        for path in paths:
            for m in Recording(path).iter_file_order():
                if self.filler.tracks(m.topic) and m.seq >= last.get(m.topic, (-1, 0))[0]:
                    last[m.topic] = (m.seq, m.stamp_ns)
        for stream, (seq, stamp) in last.items():
            self.filler.seed(stream, seq, stamp)
        self.log.info("fill_seeded", last_seq=[f"{k}:{v[0]}" for k, v in sorted(last.items())])

    def _on_filler(self, sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._fillers_lock:
            (self._fillers.add if sample.kind == zenoh.SampleKind.PUT else self._fillers.discard)(name)

    def _drained(self) -> bool:
        """Also: no archive that fills its gaps from this one has a gap open (its token is up
        while it has). When both sides stop together, the robot's archive must outlive the base's
        last fetches; a filler that goes away (stopped, or the link is down) no longer holds the
        stop, and the drain timeout bounds the wait."""
        if not super()._drained():
            return False
        with self._fillers_lock:
            waiting = sorted(self._fillers)
        if waiting and not getattr(self, "_logged_filler_wait", False):
            self._logged_filler_wait = True
            self.log.info("drain_waits_for_fillers", fillers=waiting)
        return not waiting

    def _segment_opened(self, path: Path) -> None:
        if path not in self.history_paths:
            self.history_paths.append(path)
        self.log.info("segment_opened", path=str(path))

    def on_raw(self, key: str, stream: str, payload: bytes) -> None:
        host = self.host
        assert host is not None and self.writer is not None
        filler = self.filler
        if filler is not None:
            if key == FILL_DONE_KEY:
                self._apply(filler.fetch_done(stream, payload == b"1"), stream)
                return
            if key == FILL_KEY or filler.tracks(stream):
                self._offer(key, stream, payload)
                return
        try:
            with self.lock:
                had_pending = bool(self.writer.pending)
                message = self.writer.add(stream, payload)
                if not had_pending and self.writer.pending:
                    self._chunk_opened_wall = time.monotonic()
        except RejectedMessage as rej:
            host.reject(rej.reason, key=key, detail=rej.detail)
            return
        host.count(host.messages_in, stream)
        host.last_seq_in[stream] = message.seq
        host.newest_in_ns = max(host.newest_in_ns, message.stamp_ns)
        host.watermark_ns = host.newest_in_ns
        self._flush_if_old()

    def on_idle(self) -> None:
        if self.filler is not None:
            self._check_gaps()
        self._flush_if_old()

    # -- gap filling (main thread; the fetches run on the worker) ---------------------------------
    def _offer(self, key: str, stream: str, payload: bytes) -> None:
        host = self.host
        assert host is not None and self.writer is not None and self.filler is not None
        try:
            message, records = self.writer.core.accept(stream, payload, check_seq=False)
        except RejectedMessage as rej:
            host.reject(rej.reason, key=key, detail=rej.detail)
            return
        origin = "fetch" if key == FILL_KEY else "live"
        offer = self.filler.offer(stream, message.seq, message.stamp_ns, records, origin)
        if offer.status == "duplicate":
            host.reject("duplicate", key=key, detail=f"{stream}: seq {message.seq} again")
            return
        if offer.status == "overlap":
            return  # a copy of a recovered message: counted by the filler
        host.count(host.messages_in, stream)
        host.newest_in_ns = max(host.newest_in_ns, message.stamp_ns)
        host.watermark_ns = host.newest_in_ns
        if offer.status == "late":
            self.log.warning("gap_message_late", stream=stream, seq=message.seq, origin=origin)
        self._apply(offer, stream)

    def _apply(self, offer: Offer, stream: str) -> None:
        """Write what the filler released, start the fetches it asked for."""
        host = self.host
        assert host is not None and self.writer is not None and self.filler is not None
        if offer.write:
            with self.lock:
                for records in offer.write:
                    had_pending = bool(self.writer.pending)
                    self.writer.append_records(records)
                    if not had_pending and self.writer.pending:
                        self._chunk_opened_wall = time.monotonic()
            host.last_seq_in[stream] = self.filler.last_written(stream)
        now = time.monotonic()
        if offer.fetch:
            self._announce_filling(True)
        for request in offer.fetch:
            if request.attempt == 1:
                self._gap_since.setdefault(request.stream, now)
                self.log.warning("gap_seen", stream=request.stream, after_seq=request.after_seq,
                                 to_seq=request.to_seq, fetch_from=self.config.settings.fill_from)
            # again after a failed fetch: back off (the link may still be down), doubling to 30 s
            delay = 0.0 if request.attempt == 1 else min(30.0, self.config.settings.fill_retry_s * 2 ** (request.attempt - 2))
            self._fetches.put((now + delay, request))

    def _check_gaps(self) -> None:
        assert self.filler is not None
        # the tail: a publisher's final health says how far its streams went
        with self._status_lock:
            finals = [dict(h.last_seq_out) for h in self._final.values()]
        for last_seq_out in finals:
            for stream, last in last_seq_out.items():
                if self.filler.tracks(stream) and last > self._expected.get(stream, -1):
                    self._expected[stream] = last
                    self._apply(self.filler.expect(stream, last), stream)
        open_gaps = self.filler.open_gaps()
        self._announce_filling(bool(open_gaps))
        now = time.monotonic()
        for stream in list(self._gap_since):
            if stream not in open_gaps:
                since = self._gap_since.pop(stream)
                self.log.info("gap_closed", stream=stream, after_s=round(now - since, 2),
                              recovered=self.filler.per_stream.get(stream, {}).get("recovered", 0))
            elif now - self._gap_since[stream] > self.config.settings.fill_max_hold_s:
                first, last = open_gaps[stream]
                self.log.warning("gap_given_up", stream=stream, missing_from=first, missing_to=last,
                                 reason="fill_max_hold_s")
                del self._gap_since[stream]
                self._apply(self.filler.give_up(stream), stream)

    def _announce_filling(self, filling: bool) -> None:
        """A liveliness token, while gaps are open, that asks the archive we fill from to keep
        serving if it is told to stop (its _drained waits for it)."""
        assert self.bus is not None
        if filling and self._filler_token is None:
            s = self.config.settings
            self._filler_token = self.bus.session.liveliness().declare_token(
                archive_filler_key(self.config.robot, s.fill_from, s.archive))
        elif not filling and self._filler_token is not None:
            self._filler_token.undeclare()
            self._filler_token = None

    def _fetch_worker(self) -> None:
        from replay.history import ArchiveClient, ArchiveError

        assert self.bus is not None
        s = self.config.settings
        client = ArchiveClient(self.bus.session, self.config.robot, timeout_s=s.fill_timeout_s, archive=s.fill_from)
        while not self._fetch_stop.is_set():
            try:
                not_before, request = self._fetches.get(timeout=0.2)
            except queue.Empty:
                continue
            while time.monotonic() < not_before and not self._fetch_stop.is_set():
                time.sleep(0.05)
            if self._fetch_stop.is_set():
                break
            t0 = time.monotonic()
            got = 0
            complete = False
            error = ""
            try:
                for stream, data in client.query([request.stream], from_ns=request.from_ns, to_ns=request.to_ns,
                                                 after_seq=request.after_seq, to_seq=request.to_seq):
                    if stream == request.stream:
                        self.inbox.put((FILL_KEY, stream, data))
                        got += 1
                complete = True
            except ArchiveError as exc:
                error = str(exc)
            except Exception as exc:  # a Zenoh error on a dying link: the gap is tried again
                error = f"{type(exc).__name__}: {exc}"
            self.inbox.put((FILL_DONE_KEY, request.stream, b"1" if complete else b"0"))
            (self.log.info if complete else self.log.warning)(
                "gap_fetch", stream=request.stream, after_seq=request.after_seq, to_seq=request.to_seq,
                attempt=request.attempt, messages=got, complete=complete, seconds=round(time.monotonic() - t0, 2),
                error=error)

    def _flush_if_old(self) -> None:
        """Wall-clock backstop of the chunk age: data must not wait in memory while sensor time stalls."""
        interval = self.config.settings.flush_interval_s
        opened = self._chunk_opened_wall
        if interval <= 0 or opened is None or time.monotonic() - opened < interval:
            return
        with self.lock:
            assert self.writer is not None
            self.writer.flush_chunk()
            self._chunk_opened_wall = None

    def on_stop(self) -> None:
        self._fetch_stop.set()
        if self._fetch_thread is not None:
            self._fetch_thread.join(timeout=5)
        if self.filler is not None:
            # what still waits behind an open gap is written now; the gap is counted as given up
            open_gaps = self.filler.open_gaps()
            if open_gaps:
                self.log.warning("gaps_open_at_stop", gaps={k: list(v) for k, v in open_gaps.items()})
            held = self.filler.release_all()
            with self.lock:
                for records in held:
                    self.writer.append_records(records)  # type: ignore[union-attr]
            self.log.info("gap_fill_summary", **self.filler.stats.as_dict(), per_stream=self.filler.per_stream)
        if self._filler_token is not None:
            self._filler_token.undeclare()
        if self._filler_watch is not None:
            self._filler_watch.undeclare()
        if self._archive_token is not None:
            self._archive_token.undeclare()
        if self._queryable is not None:
            self._queryable.undeclare()
        if self._query_thread is not None:
            self._query_thread.join(timeout=5)
        with self.lock:
            if self.writer is not None:
                self.writer.close()
                self.log.info("closed", segments=[str(p) for p in self.writer.segments],
                              messages=self.writer.messages_written, chunks=self.writer.chunks_written,
                              non_canonical=self.writer.core.non_canonical)

    def extra_health(self) -> dict[str, Any]:
        w = self.writer
        if w is None:
            return {}
        counters = {"file": w.path.name, "chunks": w.chunks_written, "written": w.messages_written,
                    "non_canonical": w.core.non_canonical, "queries": self.queries_answered}
        depth = len(w.pending)
        if self.filler is not None:
            # gaps seen, messages recovered, gaps still open (and what they hold back)
            counters.update({f"fill_{k}": v for k, v in self.filler.stats.as_dict().items()})
            counters["fill_gaps_open"] = len(self.filler.open_gaps())
            counters["fill_held"] = self.filler.held_count()
            depth += self.filler.held_count()
        return {"queue_depth": depth, "counters": counters}

    # -- history queries ---------------------------------------------------------------------------
    def _serve(self) -> None:
        assert self._queryable is not None
        try:
            for query in self._queryable:
                try:
                    self._answer(query)
                except Exception as exc:  # a bad query must not take the archive down
                    self.log.warning("query_failed", key=str(query.key_expr), error=f"{type(exc).__name__}: {exc}")
                    try:
                        query.reply_err(f"{type(exc).__name__}: {exc}".encode())
                    except Exception:
                        pass
                finally:
                    query.drop()
        except Exception as exc:
            self.log.debug("query_worker_stopped", error=str(exc))

    def _answer(self, query) -> None:
        params = {k: v for k, v in dict(query.parameters).items()}
        try:
            parsed = parse_query(str(query.key_expr), params, self.config.robot, self.config.settings.archive)
        except ValueError as exc:
            query.reply_err(str(exc).encode())
            return
        with self.lock:
            assert self.writer is not None
            self.writer.flush_chunk()
            self._chunk_opened_wall = None
            paths = list(self.history_paths)
        batch: list[bytes] = []
        size = 0
        index = 0
        count = 0
        for m in history_lines(paths, parsed):
            line = m.topic.encode() + b"\t" + m.data + b"\n"
            batch.append(line)
            size += len(line)
            count += 1
            if size >= REPLY_BATCH_BYTES:
                query.reply(query.key_expr, b"".join(batch), attachment=str(index).encode(),
                            congestion_control=zenoh.CongestionControl.BLOCK)
                index += 1
                batch, size = [], 0
        # BLOCK: an answer is never dropped on a congested link (the default, DROP, loses replies
        # silently: the client sees the query end without them); the answer waits for the link
        if batch:
            query.reply(query.key_expr, b"".join(batch), attachment=str(index).encode(),
                        congestion_control=zenoh.CongestionControl.BLOCK)
        query.reply(query.key_expr, b"", attachment=f"end:{count}".encode(),
                    congestion_control=zenoh.CongestionControl.BLOCK)
        self.queries_answered += 1
        self.log.info("query_answered", key=str(query.key_expr), streams=parsed["streams"], messages=count)
