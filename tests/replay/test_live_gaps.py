"""A live input stream that skips sequence numbers (on the base station, a link fault longer than
Zenoh's recovery covers) has the missing messages fetched from the robot's archive before it goes
on (config fill_gaps, replay/restore.py LiveGapFiller): the service's outputs are those of a run
that missed nothing. Without it the same hole is a counted `gap`, and the outputs differ.

The pose estimator runs as a process on loopback; the robot archive holds every raw message; the
service hears raw/imu with a hole in the middle and raw/encoders with one near the start.
"""
import json

import pytest

from pipescan.inprocess import InProcessPipeline
from replay.bus import BusSession
from replay.digest import RAW
from replay.recording import RecordedMessage
from replay.synthetic import SYNTHETIC_SETTINGS, SyntheticInspection
from schemas import Pose, decode, encode, encode_json
from services.archiver.writer import RecordingWriter

pytestmark = pytest.mark.integration
ROBOT = "pig-03"
HOLES = {"raw/imu": set(range(120, 180)), "raw/encoders": set(range(3, 9))}


def _run(tmp_path, fill: bool) -> tuple[list[bytes], dict]:
    inputs = list(SyntheticInspection(duration_s=6.0).messages())
    messages = [RecordedMessage(s, m.stamp_ns, m.seq, encode(m)) for s, m in inputs]
    with RecordingWriter(tmp_path / "robot.mcap") as w:
        for m in messages:
            w.add(m.topic, m.data)
    got: list[bytes] = []
    with BusSession(ROBOT, [], list(RAW), log_dir=tmp_path / "logs", drain_timeout_s=30) as session:
        session.configure("archiver", {"path": str(tmp_path / "robot.mcap"), "existing": "continue",
                                       "archive": "robot"}, health_period_s=0.2)
        session.start("archiver")
        session.configure("pose_estimator", SYNTHETIC_SETTINGS.get("pose_estimator", {}), restore_timeout_s=0,
                          fill_gaps=fill, fill_gaps_archive="robot", fill_gaps_wait_s=5.0, health_period_s=0.2)
        session.bus.subscribe_stream("state/pose", lambda key, payload: got.append(payload))
        session.start("pose_estimator")
        session.wait_alive(["archiver.robot", "pose_estimator"], 60)
        for m in messages:
            if m.seq not in HOLES.get(m.topic, ()):
                session.publish(m)
        session.finish_inputs()
        session.stop_all()
    log = [json.loads(line) for line in (tmp_path / "logs" / "pose_estimator.log").read_text().splitlines()
           if line.startswith("{")]
    return got, {"stopped": next(e for e in log if e["event"] == "stopped"), "log": log, "inputs": inputs}


def _expected(inputs) -> list[bytes]:
    pipe = InProcessPipeline(["pose_estimator"], settings={"pose_estimator": SYNTHETIC_SETTINGS.get("pose_estimator", {})})
    pipe.feed_all(inputs)
    pipe.finish()
    return [encode_json(m) for m in pipe.outputs_of("state/pose")]


def test_gaps_are_fetched_from_the_robot_archive_and_the_outputs_are_a_whole_run_s(tmp_path):
    got, info = _run(tmp_path, fill=True)
    poses = [encode_json(decode(p, Pose)) for p in got]
    assert poses == _expected(info["inputs"])
    filled = [e for e in info["log"] if e["event"] == "gap_filled"]
    assert {e["stream"]: e["recovered"] for e in filled} == {s: len(h) for s, h in HOLES.items()}
    assert "gap" not in info["stopped"].get("rejected", {})


def test_without_filling_the_hole_is_a_counted_gap_and_the_outputs_differ(tmp_path):
    got, info = _run(tmp_path, fill=False)
    poses = [encode_json(decode(p, Pose)) for p in got]
    assert poses != _expected(info["inputs"])
    assert info["stopped"]["rejected"].get("gap") == len(HOLES)
