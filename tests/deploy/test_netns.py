"""The two-namespace topology with the real runtime (needs root and `ip netns`; skipped otherwise).

Default run: the security scenario and store and forward through the short fault plan.
PIPESCAN_DEPLOY_LONG=1 adds the issue's 30 s partition, the no-store-forward control run (which
must lose messages, or the store-and-forward test proves nothing), the supervised services and a
whole simulated inspection across the link: fault-free, through the 30 s partition plan and with a
robot service killed, compared digest for digest; and the default scenario through the same plan
with the base archive filling its gaps from the robot archive (`make bench-deploy` runs them all).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from deploy.netns import netns_available

ROOT = Path(__file__).resolve().parents[2]
WHY = netns_available()
pytestmark = [pytest.mark.integration, pytest.mark.slow,
              pytest.mark.skipif(WHY is not None, reason=f"network namespaces: {WHY}")]
LONG = pytest.mark.skipif(not os.environ.get("PIPESCAN_DEPLOY_LONG"), reason="set PIPESCAN_DEPLOY_LONG=1")


def netns(tmp_path: Path, *args: str, timeout: float = 280) -> dict:
    run_dir = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "deploy.netns", "--run-dir", str(run_dir),
                             "--max-runtime-s", str(int(timeout - 20)), *args],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        stdout, stderr = proc.communicate(timeout=timeout)
    except BaseException:
        # SIGTERM, not SIGKILL: the runner tears its namespaces and processes down on SIGTERM
        # (a SIGKILL, e.g. subprocess.run's on a test timeout, leaves them behind)
        proc.terminate()
        try:
            proc.communicate(timeout=90)
        except subprocess.TimeoutExpired:
            proc.kill()
        raise
    done = subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr)
    print(done.stdout[-4000:])
    result = json.loads((run_dir / "result.json").read_text())
    assert "error" not in result, result["error"] + "\n" + done.stderr[-2000:]
    # nothing left behind: the namespaces this run made are gone
    made = [json.loads(line) for line in done.stdout.splitlines() if '"topology_up"' in line]
    assert made, "the run never brought its topology up"
    left = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout.split()
    assert not {made[0]["robot"], made[0]["link"], made[0]["base"]} & set(left)
    return result


def _assert_exactly_once(result: dict) -> None:
    base = result["base"]
    for stream, v in base["streams"].items():
        assert v["expected"] == result["sent"]["sent"][stream]
        assert v["missing"] == 0, (stream, v["missing_ranges"])
        assert v["duplicates"] == 0 and v["out_of_order"] == 0 and v["rejected"] == 0, (stream, v)
    assert base["total"]["received"] == result["sent"]["total"] > 0
    assert result["robot_local"]["ok"]
    assert result["ok"]


def test_security_tls_is_the_only_way_in_and_acl_refuses_the_intruder(tmp_path):
    result = netns(tmp_path, "security")
    failed = [k for k, v in result["verdicts"].items() if not v]
    assert not failed, failed
    assert result["ok"]


def test_store_and_forward_short_plan_nothing_lost_nothing_twice(tmp_path):
    result = netns(tmp_path, "storeforward", "--plan", str(ROOT / "deploy" / "faults" / "short.yaml"))
    _assert_exactly_once(result)
    # the faults really happened and really held messages back
    events = [e["event"] for e in result["proxy"]["events"]]
    assert {"partition", "stall", "reset"} <= set(events)
    assert sum(v["late"] for v in result["base"]["streams"].values()) > 0
    # meanwhile the robot's own pipeline never waited for the link
    assert max(v["max_interarrival_s"] for v in result["robot_local"]["streams"].values()) < 1.0


@LONG
def test_store_and_forward_30s_partition(tmp_path):
    result = netns(tmp_path, "storeforward", "--plan", str(ROOT / "deploy" / "faults" / "field-30s.yaml"))
    _assert_exactly_once(result)
    partition = [w for w in result["base"]["windows"] if w["kind"] == "partition"][0]
    assert partition["duration_s"] >= 30 and partition["received_published_inside"] > 0


@LONG
def test_control_without_store_and_forward_loses_messages(tmp_path):
    result = netns(tmp_path, "storeforward", "--plan", str(ROOT / "deploy" / "faults" / "short.yaml"),
                   "--no-store-forward")
    assert result["base"]["total"]["missing"] > 0
    assert not result["ok"]


@LONG
def test_supervised_services_on_both_sides_and_a_killed_one_restarts(tmp_path):
    result = netns(tmp_path, "services", "--kill", "pose_estimator")
    assert result["ok"], result
    assert result["killed"]["restarts"] >= 1 and result["killed"]["new_pid"] != result["killed"]["pid"]


@LONG
@pytest.mark.timeout(1500)
def test_a_whole_inspection_across_the_faulty_link_equals_the_fault_free_one(tmp_path):
    """Issue 7: the short inspection with the robot stack in one namespace and the base stack in
    the other, fault-free, through the 30 s partition plan, and with pose_estimator SIGKILLed:
    every crossing message once and in order at the base, and identical digests of the robot's
    raw and derived streams and of the base's defects across the three runs."""
    result = netns(tmp_path, "inspection", "--runs", "clean,faults,kill", timeout=1400)
    for name, run in result["runs"].items():
        for stream, v in run["streams"].items():
            assert v["sent"] > 0 and v["sent_contiguous"], (name, stream, v)
            assert v["received"] == v["sent"] and v["lost"] == 0 and v["extra"] == 0 and v["in_order"], (name, stream, v)
        assert run["duplicates_rejected_by_base_archiver"] == 0, name
        assert not [e for e in run["barrier_events"] if e["event"] == "barrier_timeout"], name
        assert run["defects"], name
    faults = result["runs"]["faults"]
    assert sum(v["recovered"] for v in faults["streams"].values()) > 0  # the partition really held messages
    for name, cmp in result["comparisons"].items():
        assert cmp["identical"], (name, cmp)
    assert result["kill_ok"] and result["runs"]["kill"]["killed"]["restarts"] >= 1
    assert result["ok"]


@LONG
@pytest.mark.timeout(2500)
def test_default_inspection_base_archive_fills_what_the_link_lost_from_the_robot_archive(tmp_path):
    """The default scenario through the 30 s partition plan with the base archiver on plain
    subscribers (--base-archiver-no-recovery): everything the link lost for it can only come from
    its gap filling (services/archiver/gaps.py, the robot archive's queryable). Every crossing
    stream once and in seq order in the base archive, gaps counted and closed, digests and defects
    identical to the fault-free run."""
    result = netns(tmp_path, "inspection", "--sim-scenario",
                   str(ROOT / "services" / "simulator" / "scenarios" / "default.yaml"),
                   "--runs", "clean,faults", "--inspection-timeout-s", "900", "--base-archiver-no-recovery",
                   timeout=2400)
    for name, run in result["runs"].items():
        for stream, v in run["streams"].items():
            assert v["sent"] > 0 and v["sent_contiguous"], (name, stream, v)
            assert v["received"] == v["sent"] and v["lost"] == 0 and v["extra"] == 0 and v["in_order"], (name, stream, v)
            assert v["archive_missing_given_up"] == 0, (name, stream, v)
        assert run["duplicates_rejected_by_base_archiver"] == 0, name
    fill = result["runs"]["faults"]["base_archiver_fill"]
    assert fill["recovered"] > 1000 and fill["gaps_seen"] == fill["gaps_closed"] > 0, fill
    assert result["runs"]["clean"]["base_archiver_fill"]["gaps_seen"] == 0
    assert result["comparisons"]["faults"]["identical"], result["comparisons"]
    assert result["ok"]
