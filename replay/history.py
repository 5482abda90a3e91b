"""Client of the archiver's history queryable (services/archiver/node.py describes the protocol)."""
from __future__ import annotations

import time
from typing import Iterable, Iterator

import zenoh

from pipescan.errors import PipescanError
from schemas.keys import ROOT, alive_key, archive_key


def archive_prefix(robot: str, name: str = "") -> str:
    """Key prefix of an archive's history queryable: the unnamed archive answers on
    pipescan/<robot>/archive/<stream>, a named one (a deployment runs one on the robot and one on
    the base station) on pipescan/<robot>/archives/<name>/<stream>, so a query reaches the archive
    it names and no other."""
    return archive_key(robot) if not name else f"{ROOT}/{robot}/archives/{name}"


def archive_alive_key(robot: str, name: str = "") -> str:
    """The liveliness token that says this archive is up (the unnamed one: the archiver service's)."""
    return alive_key(robot, "archiver") if not name else f"{ROOT}/{robot}/archives/{name}"


def archive_filler_key(robot: str, source: str, filler: str) -> str:
    """Liveliness token of an archive (`filler`) that fills its gaps from the archive `source`:
    the source keeps serving, when asked to stop, while one is up (services/archiver/node.py)."""
    return f"{ROOT}/{robot}/archives/{source}/fillers/{filler or 'unnamed'}"


class ArchiveError(PipescanError):
    """The archive could not answer, or its answer was cut."""


class ArchiveClient:
    def __init__(self, session: zenoh.Session, robot: str, timeout_s: float = 30.0, archive: str = "") -> None:
        self.session = session
        self.robot = robot
        self.timeout_s = timeout_s
        self.archive = archive  # which archive to ask ('': the unnamed one)

    def available(self, wait_s: float = 1.5) -> bool:
        """Is an archiver of this robot running (its liveliness token is up)? A session that has
        just opened may not know the tokens yet, so ask a few times within `wait_s`."""
        deadline = time.monotonic() + wait_s
        while True:
            replies = self.session.liveliness().get(archive_alive_key(self.robot, self.archive), timeout=wait_s)
            if any(r.ok is not None for r in replies):
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.25)

    def query(self, streams: Iterable[str], *, from_ns: int | None = None, to_ns: int | None = None,
              after_seq: int | None = None, to_seq: int | None = None,
              last: bool = False) -> Iterator[tuple[str, bytes]]:
        """(stream, message bytes) in the archive's order (merged by stamp), as the replies arrive."""
        streams = list(streams)
        if not streams:
            return
        key = archive_prefix(self.robot, self.archive) + (f"/{streams[0]}" if len(streams) == 1 else "")
        params: dict[str, str] = {}
        if len(streams) > 1:
            params["streams"] = ",".join(streams)
        for name, value in (("from_ns", from_ns), ("to_ns", to_ns), ("after_seq", after_seq), ("to_seq", to_seq)):
            if value is not None:
                params[name] = str(value)
        if last:
            params["last"] = ""
        t0 = time.monotonic()
        replies = self.session.get(zenoh.Selector(key, params), consolidation=zenoh.ConsolidationMode.NONE,
                                   target=zenoh.QueryTarget.BEST_MATCHING, timeout=self.timeout_s)
        replier = None  # should several archivers answer anyway, take one answer whole
        expected = 0
        held: dict[int, bytes] = {}
        total = 0
        announced: int | None = None
        for reply in replies:
            if reply.ok is None:
                raise ArchiveError(f"archive query {key} failed: {reply.err.payload.to_bytes().decode(errors='replace')}")
            sample = reply.ok
            if replier is None:
                replier = str(reply.replier_id)
            elif str(reply.replier_id) != replier:
                continue
            tag = sample.attachment.to_bytes().decode() if sample.attachment is not None else ""
            if tag.startswith("end:"):
                announced = int(tag[4:])
                continue
            held[int(tag)] = sample.payload.to_bytes()
            while expected in held:  # batches normally arrive in order; hold any that do not
                for line in held.pop(expected).splitlines():
                    stream, _, data = line.partition(b"\t")
                    total += 1
                    yield stream.decode(), data
                expected += 1
        if held:
            raise ArchiveError(f"archive query {key}: batches {sorted(held)} arrived without batch {expected}")
        if announced is None:
            waited = time.monotonic() - t0
            why = (f"no end of answer within {self.timeout_s} s" if waited >= self.timeout_s else
                   f"the query ended after {waited:.2f} s without the end of the answer"
                   + ("" if replier else " (no archive answered)"))
            raise ArchiveError(f"archive query {key}: {why}")
        if announced != total:
            raise ArchiveError(f"archive query {key}: {total} messages arrived, {announced} were sent")

    def last(self, streams: Iterable[str]) -> dict[str, bytes]:
        """The newest archived message of each stream that has one."""
        return dict(self.query(streams, last=True))
