"""The archiver as a process on Zenoh (loopback): crash safety, rejects, history queries."""
import json
import signal
import time

import pytest

from replay.bus import BusSession, Pacer
from replay.digest import RAW
from replay.history import ArchiveClient
from replay.recording import Recording, RecordedMessage
from replay.recover import recover
from replay.synthetic import SyntheticInspection
from schemas import encode
from schemas.keys import data_key

pytestmark = pytest.mark.integration
ROBOT = "pig-01"


def recorded(inspection):
    for stream, m in inspection.messages():
        yield RecordedMessage(stream, m.stamp_ns, m.seq, encode(m))


def start_archiver(session, path, **settings):
    session.configure("archiver", dict({"path": str(path), "existing": "overwrite"}, **settings),
                      health_period_s=0.2)
    session.start("archiver")
    session.wait_alive(["archiver"], 60)
    time.sleep(0.3)


def test_kill_9_loses_at_most_the_open_chunk(tmp_path):
    path = tmp_path / "rec.mcap"
    inspection = SyntheticInspection(duration_s=60.0)
    chunk_age_s = 0.5
    with BusSession(ROBOT, [], list(RAW), log_dir=tmp_path / "logs") as session:
        start_archiver(session, path, chunk_max_bytes=1 << 20, chunk_max_age_s=chunk_age_s,
                       flush_interval_s=1.0, fsync=True)
        pacer = Pacer(8.0)  # 8x real time: 1500 messages a second
        sent = 0
        t0 = time.monotonic()
        for m in recorded(inspection):
            pacer.wait(m.stamp_ns)
            session.publish(m)
            sent += 1
            if time.monotonic() - t0 > 2.5:
                break
        time.sleep(0.2)  # let what is on the wire arrive: the loss we measure is the archiver's
        session.kill("archiver", signal.SIGKILL)
    fixed = tmp_path / "fixed.mcap"
    report = recover(path, fixed)
    lost = sent - report.kept
    per_chunk_bound = int(chunk_age_s * inspection.rate_per_s) + 1  # one chunk: 0.5 s of sensor time
    print(f"kill -9 after {sent} messages: kept {report.kept}, lost {lost} "
          f"(bound: one chunk = {per_chunk_bound} messages at {inspection.rate_per_s:.0f} msg/s)")
    assert report.kept > 0 and not report.was_complete
    assert 0 <= lost <= per_chunk_bound
    kept = list(Recording(fixed).iter_file_order())
    assert [m.seq for m in kept if m.topic == "raw/tvs"] == list(range(report.kept_by_topic["raw/tvs"]))


def test_rejects_are_counted_and_not_written_and_history_is_served(tmp_path):
    path = tmp_path / "rec.mcap"
    inspection = SyntheticInspection(duration_s=3.0)
    messages = list(recorded(inspection))
    with BusSession(ROBOT, [], list(RAW), log_dir=tmp_path / "logs") as session:
        start_archiver(session, path, flush_interval_s=0.5)
        raw = session.bus.session
        for i, m in enumerate(messages):
            session.publish(m)
            if i == 10:
                raw.put(data_key(ROBOT, "raw/battery"), b"{not json")
                raw.put(data_key(ROBOT, "raw/imu"), encode(inspection_battery()))  # wrong schema
        client = ArchiveClient(session.bus.session, ROBOT, timeout_s=20)
        assert client.available()
        imu = [m for m in messages if m.topic == "raw/imu"]
        last_tvs = [m for m in messages if m.topic == "raw/tvs"][-1]
        # the archiver has taken everything in once it has the last of each queried stream (on a
        # busy machine that can take longer than any fixed pause)
        deadline = time.monotonic() + 30
        while client.last(["raw/imu", "raw/tvs"]) != {"raw/imu": imu[-1].data, "raw/tvs": last_tvs.data}:
            assert time.monotonic() < deadline, "the archiver did not take every message in"
            time.sleep(0.1)
        got = list(client.query(["raw/imu"]))
        assert [d for _, d in got] == [m.data for m in imu]
        window = list(client.query(["raw/imu"], from_ns=imu[10].stamp_ns, to_ns=imu[20].stamp_ns))
        assert [d for _, d in window] == [m.data for m in imu[10:21]]
        assert [d for _, d in client.query(["raw/imu"], after_seq=imu[-3].seq)] == [m.data for m in imu[-2:]]
        last = client.last(["raw/imu", "raw/tvs", "state/pose"])
        assert set(last) == {"raw/imu", "raw/tvs"} and last["raw/imu"] == imu[-1].data
        both = list(client.query(["raw/tvs", "raw/imu"]))
        assert len(both) == len(imu) + sum(m.topic == "raw/tvs" for m in messages)
        stamps = [json.loads(d)["stamp_ns"] for _, d in both]
        assert stamps == sorted(stamps)
        session.stop_all()
    log = [json.loads(line) for line in (tmp_path / "logs" / "archiver.log").read_text().splitlines()
           if line.startswith("{")]
    stopped = next(e for e in log if e["event"] == "stopped")
    assert stopped["rejected"] == {"bad_json": 1, "wrong_schema": 1}
    rejected = [e for e in log if e["event"] == "rejected"]
    assert {e["reason"] for e in rejected} == {"bad_json", "wrong_schema"}
    assert all(e["key"].startswith("pipescan/pig-01/raw/") for e in rejected)
    written = list(Recording(path).iter_file_order(list(RAW)))
    assert len(written) == len(messages)
    assert Recording(path).scan.complete


def inspection_battery():
    from schemas import Battery
    return Battery(stamp_ns=1, device_t_us=0, voltage_v=12.0, state_of_charge=0.5)
