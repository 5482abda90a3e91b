"""The platform over real Zenoh on loopback: service processes, rejection of malformed input,
drain on SIGTERM, a dead service noticed while the others keep running."""
from __future__ import annotations

import json
import signal
import time

import pytest

from pipescan.bus import Bus
from pipescan.launch import LocalPipeline, Monitor, PipelineError
from replay.recording import open_recording
from schemas import Imu, WheelEncoders, encode

pytestmark = pytest.mark.integration
ROBOT = "itest"


def imu(t, seq=0):
    return Imu(stamp_ns=t, seq=seq, device_t_us=t // 1000, accel_mps2=(0.0, 0.0, 9.81), gyro_radps=(0.0, 0.0, 0.0),
               temperature_c=25.0, accel_range_g=2, gyro_range_dps=250)


def enc(t, seq=0):
    return WheelEncoders(stamp_ns=t, seq=seq, device_t_us=t // 1000, left_ticks=0, right_ticks=0, left_rad=0.0,
                         right_rad=0.0, applied_v_mps=0.0, applied_w_radps=0.0, pwm_left=0.0, pwm_right=0.0)


@pytest.fixture
def pipeline(tmp_path):
    pipes = []

    def make(services, **kw):
        p = LocalPipeline(run_dir=tmp_path, robot=ROBOT, services=services, health_period_s=0.2,
                          drain_timeout_s=5.0, **kw)
        p.start_router()
        pipes.append(p)
        return p

    yield make
    for p in pipes:
        p.stop(10)


def wait_for(pred, timeout=15.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = pred()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError("condition not met in time")


def test_malformed_messages_are_rejected_counted_and_logged(pipeline):
    p = pipeline(["pose_estimator"])
    p.start_service("pose_estimator")
    mon = Monitor(p.bus_config(), ROBOT).start()
    try:
        mon.wait_alive(["pose_estimator"], 30, p.check)
        with Bus(p.bus_config(), ROBOT) as bus:
            key = f"pipescan/{ROBOT}/raw/imu"
            pub = bus.session.declare_publisher(key)
            wait_for(lambda: pub.matching_status.matching)  # the service's subscription has reached us
            good = json.loads(encode(imu(1_000)))
            pub.put(b"{this is not json")
            pub.put(json.dumps(dict(good, schema_name="pipescan.raw.Battery")).encode())
            pub.put(json.dumps(dict(good, schema_version=99)).encode())
            pub.put(json.dumps(dict(good, accel_range_g=3)).encode())
            pub.put(encode(imu(2_000, seq=0)))
            pub.put(encode(imu(3_000, seq=0)))  # a duplicate sequence number
            health = wait_for(lambda: (h := mon.health.get("pose_estimator")) and
                              sum(h.rejected.values()) >= 5 and h)
        assert health.rejected == {"bad_json": 1, "wrong_schema": 1, "wrong_version": 1, "invalid": 1,
                                   "duplicate": 1}
        assert p.procs["pose_estimator"].alive()
        log = (p.log_dir / "pose_estimator.log").read_text().splitlines()
        rejects = [json.loads(line) for line in log if '"rejected"' in line]
        assert {r["reason"] for r in rejects} == {"bad_json", "wrong_schema", "wrong_version", "invalid", "duplicate"}
        assert all(r["key"] == f"pipescan/{ROBOT}/raw/imu" and r["service"] == "pose_estimator" for r in rejects)
    finally:
        mon.close()


def test_sigterm_drains_in_graph_order_with_nothing_lost(pipeline, tmp_path):
    services = ["pose_estimator", "archiver"]
    recording = tmp_path / "recording.mcap"
    p = pipeline(services, settings={"archiver": {"path": str(recording)}})
    for s in services:
        p.start_service(s)
    mon = Monitor(p.bus_config(), ROBOT).start()
    try:
        mon.wait_alive(services, 30, p.check)
        with Bus(p.bus_config(), ROBOT) as bus:
            pub_i, pub_e = bus.publisher("raw/imu"), bus.publisher("raw/encoders")
            wait_for(lambda: pub_i.has_matching_subscribers() and pub_e.has_matching_subscribers())
            for i in range(200):
                pub_i.put(imu(i * 20_000_000))
                if i % 2 == 0:
                    pub_e.put(enc(i * 20_000_000))
            time.sleep(1.5)  # in flight on loopback: a stop drains the inbox, not the network
        codes = p.stop(30)
        assert codes["pose_estimator"] == 0 and codes["archiver"] == 0
        final = wait_for(lambda: (h := mon.health.get("pose_estimator")) and h.state == "stopped" and h)
        assert final.messages_in == {"raw/imu": 200, "raw/encoders": 100}  # the merge flushed on stop
        counts: dict[str, int] = {}
        for m in open_recording(recording).iter_file_order():
            counts[m.topic] = counts.get(m.topic, 0) + 1
        assert counts["state/pose"] == 100  # every pose the estimator drained reached the archive
    finally:
        mon.close()


def test_a_dead_service_is_named_and_the_others_keep_running(pipeline):
    services = ["pose_estimator", "cloud_assembler", "segmenter", "defect_classifier"]
    p = pipeline(services)
    for s in services:
        p.start_service(s)
    mon = Monitor(p.bus_config(), ROBOT).start()
    try:
        mon.wait_alive(services, 30, p.check)
        p.procs["segmenter"].signal(signal.SIGKILL)
        p.procs["segmenter"].wait(10)
        with pytest.raises(PipelineError, match="service segmenter died"):
            p.check()
        wait_for(lambda: mon.alive.get("segmenter") is False)
        time.sleep(1.0)
        for s in ("pose_estimator", "cloud_assembler", "defect_classifier"):
            assert p.procs[s].alive(), s
            assert mon.alive.get(s), s
    finally:
        mon.close()
