"""Pure core of the archiver's gap filling: every message of a stream once, in seq order.

Every data stream carries a per-stream `seq` from 0 (the runtime assigns it). An archiver that
records streams published elsewhere (the base station's, for the robot's streams) can miss a
range of them when the link fails: Zenoh's recovery normally refills it, but not always (a
late-joiner history query caught by a partition delivers nothing and leaves no gap to recover;
docs/DEPLOYMENT.md). `GapFiller` notices such a range from the seqs themselves and asks for it
from another archive (the robot's) that holds the same stream:

    offer(stream, seq, stamp, item, origin)   a message, live or fetched -> what to write now, and
                                              the fetches to start
    fetch_done(stream, complete)              a fetch ended -> retry (bounded) or give the range up
    expect(stream, last_seq)                  the publisher said it published up to last_seq (its
                                              final health): a missing tail becomes a gap too
    give_up(stream) / release_all()           the shell's wall-clock bound, and the stop

In order per stream means the recording's file order: a stream's messages are written strictly
by seq. So while a range is missing, the messages after it are held here (bounded by
`max_held`) and written once the range has been filled or given up. Nothing here reads a clock or
a socket: the shell (node.py) does the fetching and the timing, and feeds the answers back in.

Counted: gaps seen, messages recovered (written from a fetch), gaps closed, gaps given up with
their messages still missing, live copies of already-recovered messages (overlap: normal, Zenoh's
own recovery sometimes delivers them after all), true duplicates, and late messages of a range
already given up (written, but out of seq order: counted, never dropped).
"""
from __future__ import annotations

import bisect
import fnmatch
from dataclasses import dataclass, field
from typing import Any, Literal

Origin = Literal["live", "fetch"]


class SeqRanges:
    """A set of ints as sorted disjoint closed ranges (a stream's recovered or abandoned seqs)."""

    def __init__(self) -> None:
        self._lo: list[int] = []
        self._hi: list[int] = []

    def add(self, lo: int, hi: int | None = None) -> None:
        hi = lo if hi is None else hi
        if hi < lo:
            return
        i = bisect.bisect_left(self._hi, lo - 1)  # first range that ends at or after lo - 1
        j = i
        while j < len(self._lo) and self._lo[j] <= hi + 1:
            lo, hi = min(lo, self._lo[j]), max(hi, self._hi[j])
            j += 1
        self._lo[i:j] = [lo]
        self._hi[i:j] = [hi]

    def discard(self, seq: int) -> None:
        i = bisect.bisect_left(self._hi, seq)
        if i == len(self._lo) or self._lo[i] > seq:
            return
        lo, hi = self._lo[i], self._hi[i]
        pieces = [(a, b) for a, b in ((lo, seq - 1), (seq + 1, hi)) if a <= b]
        self._lo[i:i + 1] = [a for a, _ in pieces]
        self._hi[i:i + 1] = [b for _, b in pieces]

    def __contains__(self, seq: int) -> bool:
        i = bisect.bisect_left(self._hi, seq)
        return i < len(self._lo) and self._lo[i] <= seq

    def count(self) -> int:
        return sum(h - l + 1 for l, h in zip(self._lo, self._hi))

    def ranges(self) -> list[tuple[int, int]]:
        return list(zip(self._lo, self._hi))


@dataclass(frozen=True)
class FetchRequest:
    """Ask the other archive for seqs after_seq+1..to_seq of a stream (to_seq None: to its end).
    from_ns/to_ns bound the read by stamp (a stream's stamps rise with its seq)."""

    stream: str
    after_seq: int
    to_seq: int | None
    from_ns: int | None
    to_ns: int | None
    attempt: int


@dataclass
class Offer:
    """What one offered message led to."""

    status: Literal["written", "held", "overlap", "duplicate", "late"]
    write: list[Any] = field(default_factory=list)          # items, in the order to write them
    fetch: list[FetchRequest] = field(default_factory=list)  # fetches to start


@dataclass
class _Stream:
    next_seq: int                       # everything below is written or given up
    last_stamp_ns: int | None = None    # stamp of the last message written
    held: dict[int, tuple[int, Any, Origin]] = field(default_factory=dict)  # seq -> (stamp, item, origin)
    expected_last: int = -1             # the publisher's final last seq, if it told us
    pending: FetchRequest | None = None
    attempts: int = 0                   # fetches of the current gap so far
    gap_start: int | None = None        # first seq of the gap being filled
    recovered: SeqRanges = field(default_factory=SeqRanges)
    given_up: SeqRanges = field(default_factory=SeqRanges)


@dataclass
class GapStats:
    gaps_seen: int = 0
    gaps_closed: int = 0
    gaps_given_up: int = 0
    recovered: int = 0
    missing_given_up: int = 0
    overlap: int = 0
    duplicates: int = 0
    late_written: int = 0
    fetches: int = 0
    fetches_failed: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


class GapFiller:
    def __init__(self, patterns: list[str], *, max_held: int = 50000, max_attempts: int = 5,
                 fill_from_zero: bool = True) -> None:
        self.patterns = list(patterns)
        self.max_held = max_held
        self.max_attempts = max_attempts
        self.fill_from_zero = fill_from_zero
        self.streams: dict[str, _Stream] = {}
        self.stats = GapStats()
        self.per_stream: dict[str, dict[str, int]] = {}

    def tracks(self, stream: str) -> bool:
        return any(fnmatch.fnmatchcase(stream, p) for p in self.patterns)

    def seed(self, stream: str, last_seq: int, last_stamp_ns: int | None = None) -> None:
        """What an earlier archive segment of this run already holds (an archiver restarted)."""
        self.streams[stream] = _Stream(next_seq=last_seq + 1, last_stamp_ns=last_stamp_ns)

    def _count(self, stream: str, name: str, n: int = 1) -> None:
        setattr(self.stats, name, getattr(self.stats, name) + n)
        table = self.per_stream.setdefault(stream, {})
        table[name] = table.get(name, 0) + n

    # -- messages ---------------------------------------------------------------------------------
    def offer(self, stream: str, seq: int, stamp_ns: int, item: Any, origin: Origin = "live") -> Offer:
        st = self.streams.get(stream)
        if st is None:
            st = self.streams[stream] = _Stream(next_seq=0 if self.fill_from_zero else seq)
        if seq < st.next_seq:
            if seq in st.given_up:
                # a message of a range given up arrives after all: keep it, out of seq order
                st.given_up.discard(seq)
                self._count(stream, "late_written")
                self._count(stream, "missing_given_up", -1)
                if origin == "fetch":
                    st.recovered.add(seq)
                    self._count(stream, "recovered")
                return Offer("late", write=[item])
            return self._again(stream, st, seq, origin)
        if seq in st.held:
            return self._again(stream, st, seq, origin)
        st.held[seq] = (stamp_ns, item, origin)
        out = Offer("held")
        self._release(stream, st, out)
        if seq < st.next_seq:
            out.status = "written"
        self._plan(stream, st, out)
        return out

    def _again(self, stream: str, st: _Stream, seq: int, origin: Origin) -> Offer:
        """A seq we already have: a copy of a recovered message (either way round) is expected
        (the fetch and Zenoh's recovery can both deliver it); two live copies are a duplicate."""
        held = st.held.get(seq)
        if origin == "fetch" or seq in st.recovered or (held is not None and held[2] == "fetch"):
            self._count(stream, "overlap")
            return Offer("overlap")
        self._count(stream, "duplicates")
        return Offer("duplicate")

    def _release(self, stream: str, st: _Stream, out: Offer) -> None:
        while st.next_seq in st.held:
            stamp, item, origin = st.held.pop(st.next_seq)
            if origin == "fetch":
                st.recovered.add(st.next_seq)
                self._count(stream, "recovered")
            out.write.append(item)
            st.last_stamp_ns = stamp
            st.next_seq += 1
        if st.gap_start is not None and not self._has_gap(st):
            self._count(stream, "gaps_closed")
            st.gap_start = None
            st.attempts = 0

    @staticmethod
    def _has_gap(st: _Stream) -> bool:
        return bool(st.held) or st.expected_last >= st.next_seq

    def _gap_end(self, st: _Stream) -> tuple[int | None, int | None]:
        """Last missing seq of the first gap and the stamp of the message after it (None: a tail)."""
        if st.held:
            first_held = min(st.held)
            return first_held - 1, st.held[first_held][0]
        return st.expected_last, None

    def _plan(self, stream: str, st: _Stream, out: Offer) -> None:
        if not self._has_gap(st):
            return
        if st.gap_start != st.next_seq:
            if st.gap_start is None:
                self._count(stream, "gaps_seen")
            st.gap_start = st.next_seq
            st.attempts = 0
        if len(st.held) > self.max_held:
            self._abandon(stream, st, out)
            return
        if st.pending is None:
            out.fetch.append(self._request(stream, st))

    def _request(self, stream: str, st: _Stream) -> FetchRequest:
        to_seq, to_ns = self._gap_end(st)
        st.attempts += 1
        self._count(stream, "fetches")
        st.pending = FetchRequest(stream, st.next_seq - 1, to_seq, st.last_stamp_ns, to_ns, st.attempts)
        return st.pending

    def _abandon(self, stream: str, st: _Stream, out: Offer) -> None:
        """Give the first gap up: its seqs are counted missing, what was held behind it is written."""
        to_seq, _ = self._gap_end(st)
        assert to_seq is not None and to_seq >= st.next_seq
        st.given_up.add(st.next_seq, to_seq)
        self._count(stream, "gaps_given_up")
        self._count(stream, "missing_given_up", to_seq - st.next_seq + 1)
        st.next_seq = to_seq + 1
        st.gap_start = None
        st.attempts = 0
        st.pending = None
        if st.expected_last < st.next_seq:
            st.expected_last = -1
        self._release(stream, st, out)
        self._plan(stream, st, out)

    # -- fetches ----------------------------------------------------------------------------------
    def fetch_done(self, stream: str, complete: bool) -> Offer:
        """The fetch of `stream` has ended (`complete`: the other archive's whole answer arrived).
        The gap closed meanwhile, or another fetch is planned, or after max_attempts it is given up."""
        st = self.streams[stream]
        out = Offer("written")
        st.pending = None
        if not complete:
            self._count(stream, "fetches_failed")
        if not self._has_gap(st):
            return out
        if st.attempts >= self.max_attempts:
            self._abandon(stream, st, out)
        else:
            self._plan(stream, st, out)
        return out

    def expect(self, stream: str, last_seq: int) -> Offer:
        """The publisher's last seq (from its final health): anything missing up to it is a gap."""
        st = self.streams.get(stream)
        if st is None:
            st = self.streams[stream] = _Stream(next_seq=0 if self.fill_from_zero else last_seq + 1)
        out = Offer("written")
        if last_seq > st.expected_last:
            st.expected_last = last_seq
        self._plan(stream, st, out)
        return out

    def give_up(self, stream: str) -> Offer:
        """The shell's bound on how long a gap may hold its stream back."""
        st = self.streams[stream]
        out = Offer("written")
        if self._has_gap(st):
            self._abandon(stream, st, out)
        return out

    def release_all(self) -> list[Any]:
        """At stop: give every open gap up and return everything still held, stream by stream."""
        items: list[Any] = []
        for stream, st in self.streams.items():
            st.expected_last = -1
            while st.held:
                out = Offer("written")
                self._abandon(stream, st, out)
                items.extend(out.write)
                st.pending = None
        return items

    # -- state --------------------------------------------------------------------------------------
    def open_gaps(self) -> dict[str, tuple[int, int | None]]:
        """Stream -> (first missing seq, last missing seq or None for a tail) of each open gap."""
        out = {}
        for stream, st in self.streams.items():
            if self._has_gap(st):
                out[stream] = (st.next_seq, self._gap_end(st)[0])
        return out

    def held_count(self) -> int:
        return sum(len(st.held) for st in self.streams.values())

    def last_written(self, stream: str) -> int:
        st = self.streams.get(stream)
        return -1 if st is None else st.next_seq - 1

    def pending(self, stream: str) -> FetchRequest | None:
        st = self.streams.get(stream)
        return None if st is None else st.pending
