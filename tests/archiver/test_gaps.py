"""The archiver's gap filling, pure (services/archiver/gaps.py): synthetic seqs, no network."""
import random

from services.archiver.gaps import GapFiller, SeqRanges

S = "raw/tvs"


def stamp(seq):
    return 1_000_000 * (seq + 1)


class Archive:
    """Drives a GapFiller like the node does: writes in order, answers fetches from `source`."""

    def __init__(self, filler, source=None, answer=lambda req: True):
        self.f = filler
        self.source = source or {}
        self.answer = answer  # request -> whether the fetch is served (False: the link is down)
        self.written = []
        self.requests = []
        self.offers = 0

    def apply(self, offer):
        self.written.extend(offer.write)
        self.requests.extend(offer.fetch)
        return offer

    def live(self, seq, stream=S):
        self.offers += 1
        return self.apply(self.f.offer(stream, seq, stamp(seq), (stream, seq), "live"))

    def serve(self):
        """Run the fetches asked for so far (and those they lead to)."""
        while self.requests:
            req = self.requests.pop(0)
            ok = self.answer(req)
            if ok:
                hi = max(self.source.get(req.stream, [-1])) if req.to_seq is None else req.to_seq
                for seq in range(req.after_seq + 1, hi + 1):
                    if seq in self.source.get(req.stream, ()):
                        assert req.from_ns is None or stamp(seq) >= req.from_ns
                        assert req.to_ns is None or stamp(seq) <= req.to_ns
                        self.offers += 1
                        self.apply(self.f.offer(req.stream, seq, stamp(seq), (req.stream, seq), "fetch"))
            self.apply(self.f.fetch_done(req.stream, ok))

    def seqs(self, stream=S):
        return [q for s, q in self.written if s == stream]


def test_seq_ranges():
    r = SeqRanges()
    for lo, hi in ((5, 7), (1, 2), (3, 3), (10, 12), (9, 9)):
        r.add(lo, hi)
    assert r.ranges() == [(1, 3), (5, 7), (9, 12)]
    r.add(4)
    assert r.ranges() == [(1, 7), (9, 12)]
    r.discard(11)
    assert r.ranges() == [(1, 7), (9, 10), (12, 12)] and r.count() == 10
    assert 4 in r and 8 not in r and 11 not in r and 12 in r


def test_a_gap_is_fetched_and_the_stream_written_once_in_seq_order():
    a = Archive(GapFiller(["raw/*"]), source={S: set(range(1000))})
    for seq in [*range(0, 173), *range(5258, 5300)]:
        a.live(seq)
    # the first message after the gap opened it; everything after it waits
    assert a.seqs() == list(range(173))
    assert len(a.requests) == 1
    req = a.requests[0]
    assert (req.after_seq, req.to_seq, req.from_ns, req.to_ns) == (172, 5257, stamp(172), stamp(5258))
    a.source[S] = set(range(6000))
    a.serve()
    assert a.seqs() == list(range(5300))
    st = a.f.stats
    assert (st.gaps_seen, st.gaps_closed, st.recovered, st.gaps_given_up, st.missing_given_up) == (1, 1, 5085, 0, 0)
    assert a.f.open_gaps() == {} and a.f.held_count() == 0
    # Zenoh's recovery may still deliver the samples it held: copies of recovered ones, not duplicates
    for seq in (200, 5000, 5299):
        assert a.live(seq).status in ("overlap", "duplicate")
    assert a.f.stats.overlap == 2 and a.f.stats.duplicates == 1  # 5299 came live twice


def test_messages_arriving_in_any_order_are_written_by_seq_without_duplicates():
    rng = random.Random(7)
    n = 3000
    arrivals = list(range(n))
    # reorder inside windows, drop a few ranges (fetched later), repeat some messages
    for i in range(0, n, 50):
        window = arrivals[i:i + 50]
        rng.shuffle(window)
        arrivals[i:i + 50] = window
    dropped = set(range(400, 700)) | set(range(1500, 1510)) | {2999}
    live = [q for q in arrivals if q not in dropped]
    live += rng.sample(live, 100)  # live duplicates
    a = Archive(GapFiller(["raw/*"]), source={S: set(range(n))})
    for q in live:
        a.live(q)
        if rng.random() < 0.05:
            a.serve()
    a.serve()
    a.apply(a.f.expect(S, n - 1))  # the publisher's final health: its last seq was n - 1
    a.serve()
    assert a.seqs() == list(range(n))
    # every offer past the first of a seq is a copy: of a fetched message (overlap) or a duplicate
    st = a.f.stats
    assert st.overlap + st.duplicates == a.offers - n
    assert 0 < st.duplicates <= 100 and st.recovered >= len(dropped)
    assert a.f.stats.missing_given_up == 0 and a.f.open_gaps() == {}


def test_a_gap_the_other_archive_cannot_fill_is_given_up_counted_and_the_rest_written():
    down = {"n": 0}

    def answer(req):
        down["n"] += 1
        return False  # the link stays down

    a = Archive(GapFiller(["raw/*"], max_attempts=3), source={}, answer=answer)
    for seq in [*range(0, 10), *range(20, 30)]:
        a.live(seq)
    a.serve()
    assert down["n"] == 3
    assert a.seqs() == [*range(0, 10), *range(20, 30)]
    st = a.f.stats
    assert (st.gaps_seen, st.gaps_given_up, st.missing_given_up, st.fetches_failed) == (1, 1, 10, 3)
    # a message of the abandoned range that turns up after all is kept (late, counted), not dropped
    assert a.live(15).status == "late"
    assert a.f.stats.missing_given_up == 9 and a.f.stats.late_written == 1
    assert a.seqs()[-1] == 15


def test_first_message_after_zero_and_missing_tail_are_gaps_too():
    a = Archive(GapFiller(["raw/*"]), source={S: set(range(100))})
    for seq in range(40, 90):
        a.live(seq)
    assert a.seqs() == [] and a.requests[0].after_seq == -1 and a.requests[0].to_seq == 39
    a.serve()
    assert a.seqs() == list(range(90))
    a.apply(a.f.expect(S, 99))
    assert a.requests[0].to_seq == 99 and a.requests[0].to_ns is None
    a.serve()
    assert a.seqs() == list(range(100))


def test_hold_bound_and_release_at_stop():
    a = Archive(GapFiller(["raw/*"], max_held=5), source={})
    for seq in [0, 1, *range(10, 17)]:
        a.live(seq)
    # more than 5 held behind the gap 2..9: it is given up without waiting for the fetch
    assert a.seqs() == [0, 1, *range(10, 17)] and a.f.stats.missing_given_up == 8
    b = Archive(GapFiller(["raw/*"]), source={})
    for seq in [0, 1, 5, 6]:
        b.live(seq)
    b.written.extend(b.f.release_all())
    assert b.seqs() == [0, 1, 5, 6] and b.f.stats.missing_given_up == 3 and b.f.open_gaps() == {}


def test_streams_are_independent_and_untracked_streams_are_not_checked():
    f = GapFiller(["raw/*"])
    assert f.tracks("raw/imu") and not f.tracks("analysis/defects") and not f.tracks("health/archiver")
    a = Archive(f, source={"raw/imu": set(range(50)), S: set(range(50))})
    for seq in range(0, 50, 2):
        a.live(seq, "raw/imu")
    for seq in range(50):
        a.live(seq, S)
    assert a.seqs(S) == list(range(50))  # raw/tvs never waits for raw/imu's gaps
    a.serve()
    assert a.seqs("raw/imu") == list(range(49))
