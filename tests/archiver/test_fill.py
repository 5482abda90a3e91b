"""Two named archives on loopback: the 'base' archiver fills what it missed from the 'robot' one.

The robot archive already holds the whole run (a segment written before it started, as an archiver
restarted mid-run keeps its predecessor's); the base archiver hears only part of it live: a range in
the middle of raw/tvs, the first messages of raw/imu (a link down before the first contact) and the
tail of raw/light (announced by the producer's final health) are missing. It must end with every
message of every stream once, in seq order in the file, and count what it recovered.
"""
import json
import os
import signal
import subprocess
import sys
import time

import pytest
import yaml

from replay.bus import BusSession
from replay.digest import RAW
from replay.history import ArchiveClient
from replay.recording import Recording, RecordedMessage
from replay.synthetic import SyntheticInspection
from schemas import encode
from services.archiver.writer import RecordingWriter

pytestmark = pytest.mark.integration
ROBOT = "pig-01"


def test_base_archive_fetches_missing_ranges_from_the_robot_archive(tmp_path):
    messages = [RecordedMessage(s, m.stamp_ns, m.seq, encode(m))
                for s, m in SyntheticInspection(duration_s=4.0).messages()]
    with RecordingWriter(tmp_path / "robot.mcap") as w:
        for m in messages:
            w.add(m.topic, m.data)
    counts = {s: sum(m.topic == s for m in messages) for s in RAW}
    skipped = {"raw/tvs": set(range(60, 120)), "raw/imu": set(range(30)),
               "raw/light": set(range(counts["raw/light"] - 20, counts["raw/light"]))}
    live = [m for m in messages if m.seq not in skipped.get(m.topic, ())]

    with BusSession(ROBOT, [], list(RAW), log_dir=tmp_path / "logs", drain_timeout_s=30) as session:
        session.configure("archiver", {"path": str(tmp_path / "robot.mcap"), "existing": "continue",
                                       "archive": "robot", "flush_interval_s": 0.2}, health_period_s=0.2)
        session.start("archiver")
        base_cfg = tmp_path / "logs" / "base-archiver.yaml"
        base_cfg.write_text(yaml.safe_dump(dict(
            session.common_config(), health_period_s=0.2, drain_timeout_s=30,
            settings={"path": str(tmp_path / "base.mcap"), "existing": "overwrite", "archive": "base",
                      "fill_from": "robot", "fill_streams": ["raw/*"], "fill_retry_s": 0.2,
                      "flush_interval_s": 0.2})))
        with open(tmp_path / "logs" / "base-archiver.log", "ab") as log:
            base = subprocess.Popen([sys.executable, "-m", "pipescan", "service", "archiver", "--config", str(base_cfg)],
                                    stdout=log, stderr=subprocess.STDOUT, env=dict(os.environ, PYTHONUNBUFFERED="1"),
                                    start_new_session=True)
        try:
            for name in ("robot", "base"):
                assert ArchiveClient(session.bus.session, ROBOT, archive=name).available(wait_s=30), name
            # the two archives answer for themselves only
            robot_has = list(ArchiveClient(session.bus.session, ROBOT, archive="robot").query(["raw/battery"]))
            assert len(robot_has) == counts["raw/battery"]
            assert list(ArchiveClient(session.bus.session, ROBOT, archive="base").query(["raw/battery"])) == []
            for m in live:
                session.publish(m)
            session.last_seq["raw/light"] = counts["raw/light"] - 1  # its tail never came live
            session.finish_inputs()
            time.sleep(1.0)
            base.send_signal(signal.SIGTERM)
            session.stop_all()
            assert base.wait(timeout=60) == 0
        finally:
            if base.poll() is None:
                base.kill()
                base.wait()

    got: dict[str, list[int]] = {s: [] for s in RAW}
    for m in Recording(tmp_path / "base.mcap").iter_file_order(list(RAW)):
        got[m.topic].append(m.seq)
    for s in RAW:
        assert got[s] == list(range(counts[s])), s  # every message once, in seq order in the file
    log = [json.loads(line) for line in (tmp_path / "logs" / "base-archiver.log").read_text().splitlines()
           if line.startswith("{")]
    summary = next(e for e in log if e["event"] == "gap_fill_summary")
    assert {s: v.get("recovered", 0) for s, v in summary["per_stream"].items() if v.get("recovered")} == \
        {s: len(v) for s, v in skipped.items()}
    assert summary["missing_given_up"] == 0 and summary["duplicates"] == 0
    assert summary["recovered"] == sum(len(v) for v in skipped.values())
    assert next(e for e in log if e["event"] == "stopped")["rejected"] == {}
