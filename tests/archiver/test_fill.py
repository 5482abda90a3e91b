"""Two named archives on loopback: the 'base' archiver fills what it missed from the 'robot' one.

The robot archive already holds the whole run (a segment written before it started, as an archiver
restarted mid-run keeps its predecessor's); the base archiver hears only part of it live: a range in
the middle of raw/tvs and one of raw/light, the first messages of raw/imu (a link down before the
first contact) are missing. It must end with every message of every stream once, in seq order in
the file, and count what it recovered. A range of raw/battery that the robot archive lacks too
stays a gap: the robot archive, told to stop, keeps serving while the base archive has it open;
at the base archive's stop the gap is given up and counted. (A missing tail, announced by the
producer's final health, is covered by tests/archiver/test_gaps.py.)
"""
import json
import signal
import time

import pytest

from replay.bus import BusSession
from replay.digest import RAW
from replay.history import ArchiveClient, archive_filler_key
from replay.recording import Recording, RecordedMessage
from replay.synthetic import SyntheticInspection
from schemas import encode
from services.archiver.writer import RecordingWriter

pytestmark = pytest.mark.integration
ROBOT = "pig-01"


def test_base_archive_fetches_missing_ranges_from_the_robot_archive(tmp_path):
    messages = [RecordedMessage(s, m.stamp_ns, m.seq, encode(m))
                for s, m in SyntheticInspection(duration_s=4.0).messages()]
    lost_everywhere = set(range(10, 15))  # raw/battery seqs neither archive will ever have
    with RecordingWriter(tmp_path / "robot.mcap") as w:
        for m in messages:
            if not (m.topic == "raw/battery" and m.seq in lost_everywhere):
                w.add(m.topic, m.data)
    counts = {s: sum(m.topic == s for m in messages) for s in RAW}
    skipped = {"raw/tvs": set(range(60, 120)), "raw/imu": set(range(30)),
               "raw/light": set(range(counts["raw/light"] - 40, counts["raw/light"] - 20))}
    live = [m for m in messages if m.seq not in skipped.get(m.topic, ())
            and not (m.topic == "raw/battery" and m.seq in lost_everywhere)]

    with BusSession(ROBOT, [], list(RAW), log_dir=tmp_path / "logs", drain_timeout_s=30) as session:
        session.configure("archiver", {"path": str(tmp_path / "robot.mcap"), "existing": "continue",
                                       "archive": "robot", "flush_interval_s": 0.2}, health_period_s=0.2)
        session.start("archiver")
        session.configure("base-archiver", {
            "path": str(tmp_path / "base.mcap"), "existing": "overwrite", "archive": "base", "fill_from": "robot",
            "fill_streams": ["raw/*"], "fill_retry_s": 0.1, "fill_max_attempts": 1000, "flush_interval_s": 0.2},
            service="archiver", health_period_s=0.2, drain_timeout_s=3)
        base = session.start("base-archiver").popen
        for name in ("robot", "base"):
            assert ArchiveClient(session.bus.session, ROBOT, archive=name).available(wait_s=30), name
        # the two archives answer for themselves only
        robot_has = list(ArchiveClient(session.bus.session, ROBOT, archive="robot").query(["raw/battery"]))
        assert len(robot_has) == counts["raw/battery"] - len(lost_everywhere)
        assert list(ArchiveClient(session.bus.session, ROBOT, archive="base").query(["raw/battery"])) == []
        for m in live:
            session.publish(m)
        session.finish_inputs()
        # stop the robot only once the base has seen the battery gap it can never fill and said
        # so on the bus (its filler token): a stop before that has nothing to wait for
        _wait_for_gap_seen(tmp_path / "logs" / "base-archiver.log", "raw/battery")
        filler = archive_filler_key(ROBOT, "robot", "base")
        deadline = time.monotonic() + 30
        while not any(r.ok is not None for r in session.bus.session.liveliness().get(filler, timeout=1.0)):
            assert time.monotonic() < deadline, "the base archive never announced that it is filling"
            time.sleep(0.1)
        time.sleep(0.5)  # the robot archive's liveliness subscriber hears it too
        robot = session.procs["archiver"].popen
        robot.send_signal(signal.SIGTERM)
        time.sleep(3.0)
        assert robot.poll() is None  # drained, but the base archive still has a gap open
        base.send_signal(signal.SIGTERM)
        session.stop_all()  # both archivers exit 0
        assert base.returncode == 0

    got: dict[str, list[int]] = {s: [] for s in RAW}
    for m in Recording(tmp_path / "base.mcap").iter_file_order(list(RAW)):
        got[m.topic].append(m.seq)
    for s in RAW:
        want = [q for q in range(counts[s]) if not (s == "raw/battery" and q in lost_everywhere)]
        assert got[s] == want, s  # every message once, in seq order in the file
    log = [json.loads(line) for line in (tmp_path / "logs" / "base-archiver.log").read_text().splitlines()
           if line.startswith("{")]
    summary = next(e for e in log if e["event"] == "gap_fill_summary")
    assert {s: v.get("recovered", 0) for s, v in summary["per_stream"].items() if v.get("recovered")} == \
        {s: len(v) for s, v in skipped.items()}
    assert summary["duplicates"] == 0
    assert summary["per_stream"]["raw/battery"]["missing_given_up"] == len(lost_everywhere)
    assert summary["missing_given_up"] == len(lost_everywhere) and summary["gaps_given_up"] == 1
    assert summary["recovered"] == sum(len(v) for v in skipped.values())
    base_stopped = next(e for e in log if e["event"] == "stopped")
    assert base_stopped["rejected"] == {}
    robot_log = [json.loads(line) for line in (tmp_path / "logs" / "archiver.log").read_text().splitlines()
                 if line.startswith("{")]
    assert next(e for e in robot_log if e["event"] == "drain_waits_for_fillers")["fillers"] == ["base"]
    assert next(e for e in robot_log if e["event"] == "stopped")["t"] >= base_stopped["t"]


def _wait_for_gap_seen(log_path, stream: str, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for line in log_path.read_text().splitlines():
            if line.startswith("{"):
                e = json.loads(line)
                if e.get("event") == "gap_seen" and e.get("stream") == stream:
                    return
        time.sleep(0.1)
    raise AssertionError(f"the base archive never saw the {stream} gap")
