"""State from the log with the real cores: a whole simulated inspection (the short scenario, the
simulator and every service as processes on loopback), the defect classifier SIGKILLed mid-run
and restarted. It rebuilds its state from the archive (replay/restore.py) and the run ends with
exactly the derived streams of an uninterrupted run.

The uninterrupted reference is the in-process replay of the same raw streams (the determinism
tests show it equals a live run byte for byte); with PIPESCAN_DEPLOY_LONG=1 a second, uninterrupted
live run is the reference too, compared over every raw and derived stream.
"""
from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import pytest

from pipescan.demo_run import LiveInspection
from pipescan.launch import PipelineError
from replay.digest import DERIVED, RAW, compare_digests, stream_digests
from replay.recording import Recording

pytestmark = pytest.mark.integration
ROOT = Path(__file__).resolve().parents[2]
SHORT = ROOT / "services" / "simulator" / "scenarios" / "short.yaml"
LONG = os.environ.get("PIPESCAN_DEPLOY_LONG") == "1"


def log_events(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.startswith("{")]


def inspection(out: Path, kill: str | None = None, kill_after_rings: int = 30, down_s: float = 1.0,
               timeout_s: float = 300.0) -> dict:
    """One short inspection as the demo runs it (pipescan.demo_run.LiveInspection); optionally
    `kill` is SIGKILLed once it has taken `kill_after_rings` rings in, left down `down_s` (its
    inputs keep coming and are archived) and started again. Returns what happened."""
    run = LiveInspection(SHORT, out)
    pipeline = run.pipeline
    events: dict = {"killed": None, "restarted": None}
    try:
        monitor = run.start()
        deadline = time.monotonic() + timeout_s
        while True:
            run.check()
            with monitor._lock:
                state = monitor.state
                health = monitor.health.get(kill) if kill else None
            if kill and events["killed"] is None and health is not None and \
                    sum(health.messages_in.values()) >= kill_after_rings:
                events["killed"] = {"after_inputs": sum(health.messages_in.values()),
                                    "code": pipeline.kill_service(kill)}
                t_gone = time.monotonic() + 20
                while monitor.alive.get(kill) and time.monotonic() < t_gone:
                    time.sleep(0.05)
                time.sleep(down_s)
                pipeline.restart_service(kill)
                monitor.wait_alive([kill], 60, pipeline.check)
                events["restarted"] = True
            if state is not None and state.phase in ("done", "aborted"):
                events["phase"] = state.phase
                break
            if time.monotonic() > deadline:
                raise PipelineError(f"the inspection did not finish within {timeout_s:.0f} s")
            time.sleep(0.1)
    finally:
        _, events["exit_codes"] = run.stop()
        if run.monitor is not None:
            run.monitor.close()
    return events


@pytest.fixture(scope="module")
def restarted(tmp_path_factory):
    out = tmp_path_factory.mktemp("restart") / "run"
    events = inspection(out, kill="defect_classifier")
    return out, events


def test_the_classifier_killed_mid_inspection_rebuilds_from_the_archive(restarted):
    out, events = restarted
    assert events["phase"] == "done", events
    assert events["killed"] is not None and events["killed"]["code"] == -signal.SIGKILL and events["restarted"]
    failed = {name: code for name, code in events["exit_codes"].items() if code != 0}
    # a service killed for not stopping has its stacks at the end of its log (faulthandler)
    assert not failed, (failed, {name: (out / "logs" / f"{name}.log").read_text()[-3000:] for name in failed
                                 if (out / "logs" / f"{name}.log").exists()})
    log = log_events(out / "logs" / "defect_classifier.log")
    restored = [e for e in log if e["event"] == "restored"]
    assert len(restored) == 1, [e["event"] for e in log if e["event"].startswith("restor")]
    r = restored[0]
    # it re-derived what it had published before the kill without publishing it again, and the
    # last of those matched the archive's bytes
    assert r["suppressed"] > 0 and r["mismatched_last"] == [] and r["short"] == {}, r
    assert r["history_in"] >= events["killed"]["after_inputs"]
    archiver = next(e for e in log_events(out / "logs" / "archiver.log") if e["event"] == "stopped")
    assert "duplicate" not in archiver["rejected"] and "gap" not in archiver["rejected"], archiver["rejected"]
    rec = Recording(out / "recording.mcap")
    for stream in ("analysis/defects", "analysis/rescan"):
        seqs = [m.seq for m in rec.iter_file_order([stream])]
        assert seqs == list(range(len(seqs))), stream  # every seq once, none skipped


def test_the_final_defects_equal_an_uninterrupted_run(restarted, tmp_path):
    from replay.inprocess import replay_in_process
    from replay.plan import ReplayPlan, recorded_settings

    out, _ = restarted
    live = out / "recording.mcap"
    produced = [s for s in DERIVED]
    reference = tmp_path / "uninterrupted.mcap"
    replay_in_process(live, reference, ReplayPlan.make(settings=recorded_settings(live)))
    a, b = stream_digests(live, produced), stream_digests(reference, produced)
    assert a["analysis/defects"].count >= 2 and a["analysis/rescan"].count > 50
    assert compare_digests(a, b) == []


@pytest.mark.skipif(not LONG, reason="a second live inspection; PIPESCAN_DEPLOY_LONG=1")
def test_the_restarted_run_equals_an_uninterrupted_live_run(restarted, tmp_path):
    out, _ = restarted
    ref = tmp_path / "run"
    events = inspection(ref)
    assert events["phase"] == "done"
    streams = [*RAW, *DERIVED]
    assert compare_digests(stream_digests(ref / "recording.mcap", streams),
                           stream_digests(out / "recording.mcap", streams)) == []


@pytest.mark.skipif(not LONG, reason="another live inspection; PIPESCAN_DEPLOY_LONG=1")
def test_the_assembler_killed_mid_inspection_ends_with_the_uninterrupted_defects(tmp_path):
    """The assembler has async inputs (TVS samples, lights, scan commands) besides its ordered
    poses: its history is replayed in the archive's stamp order, which must rebuild the same state."""
    from replay.inprocess import replay_in_process
    from replay.plan import ReplayPlan, recorded_settings

    out = tmp_path / "run"
    events = inspection(out, kill="cloud_assembler", kill_after_rings=6000)
    assert events["phase"] == "done" and events["restarted"], events
    restored = [e for e in log_events(out / "logs" / "cloud_assembler.log") if e["event"] == "restored"]
    assert len(restored) == 1 and restored[0]["suppressed"] > 0 and restored[0]["mismatched_last"] == [], restored
    live = out / "recording.mcap"
    reference = tmp_path / "uninterrupted.mcap"
    replay_in_process(live, reference, ReplayPlan.make(settings=recorded_settings(live)))
    assert compare_digests(stream_digests(live), stream_digests(reference)) == []
