"""`pipescan status` on loopback: the robot's and the base station's archivers are two rows, each on
its own side, and a graph service with no process is listed as missing.

The two archivers run as the same service; their instance names (their archive names by default)
keep their liveliness tokens and health apart. Before, both went by `archiver`, and status showed one.
"""
import json
import subprocess
import sys

import pytest

from replay.bus import BusSession
from replay.digest import RAW
from replay.history import ArchiveClient

pytestmark = pytest.mark.integration
ROBOT = "pig-07"


def test_status_lists_both_archivers_on_their_sides(tmp_path):
    with BusSession(ROBOT, [], list(RAW), log_dir=tmp_path / "logs", drain_timeout_s=5) as session:
        session.configure("archiver", {"path": str(tmp_path / "robot.mcap"), "archive": "robot"},
                          health_period_s=0.2)
        session.start("archiver")
        session.configure("base-archiver", {"path": str(tmp_path / "base.mcap"), "archive": "base"},
                          service="archiver", health_period_s=0.2)
        session.start("base-archiver")
        for name in ("robot", "base"):
            assert ArchiveClient(session.bus.session, ROBOT, archive=name).available(wait_s=30), name
        out = subprocess.run([sys.executable, "-m", "pipescan", "status", "--connect", session.endpoint,
                              "--robot", ROBOT, "--listen-s", "1.5", "--json"],
                             capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, out.stderr
        status = json.loads(out.stdout)
        table = subprocess.run([sys.executable, "-m", "pipescan", "status", "--connect", session.endpoint,
                                "--robot", ROBOT, "--listen-s", "1.0"], capture_output=True, text=True, timeout=60)
        session.stop_all()
    rows = {r["service"]: r for r in status["services"]}
    assert {"archiver.robot", "archiver.base"} <= set(rows), sorted(rows)
    assert "archiver" not in rows  # no shared row any more
    assert rows["archiver.robot"]["side"] == "robot" and rows["archiver.base"]["side"] == "base"
    for name in ("archiver.robot", "archiver.base"):
        assert rows[name]["alive"] and rows[name]["state"] == "running", rows[name]
    # the archiver is up (two instances of it); every other graph service has no process here
    assert "archiver" not in status["missing"]
    assert {"segmenter", "pose_estimator", "defect_classifier"} <= set(status["missing"])
    lines = table.stdout.splitlines()
    assert any(line.startswith("archiver.robot | robot | yes | running") for line in lines), table.stdout
    assert any(line.startswith("archiver.base | base | yes | running") for line in lines), table.stdout
    assert any(line.startswith("segmenter | base | NO | not seen") for line in lines), table.stdout
