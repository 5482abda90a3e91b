"""A whole simulated inspection across the two namespaces: the robot stack in one, the base stack in
the other, over the fault proxy; the same inspection without faults; and a robot-side service
killed mid-run. Used by `python -m deploy.netns inspection`.

    robot ns   simulator (ptys, lockstep) -> acquisition_bridge, pose_estimator, inspection_controller,
               robot archiver (robot.mcap), a watcher of what the robot published (wall times)
    base ns    cloud_assembler, segmenter, defect_classifier, base archiver (base.mcap), a watcher of
               what crossed (wall times)

Each side runs under `pipescan supervise` with the site files of deploy/site/<side>/ plus the
scenario's settings (calibration, pipe blueprint, pty paths), as a site would configure them.

Verdicts, per run: the base archive holds every message of every stream that crosses the link
(raw/*, state/*, cmd/*, inspection/state) that the robot archive holds, exactly once, in seq order;
across runs: the robot's raw and derived streams and the base's derived streams (cloud, rings,
defects, rescans) have identical digests.

    python -m deploy.inspection watch --bus-config B.yaml --out W.json --ready-file R --stop-file S
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml

if TYPE_CHECKING:
    from deploy.netns import Proc, Topology

REPO = Path(__file__).resolve().parent.parent
SITE = REPO / "deploy" / "site"
SHORT_SCENARIO = REPO / "services" / "simulator" / "scenarios" / "short.yaml"
# every stream the robot publishes and the base consumes or records
CROSSING = ("raw/tvs", "raw/light", "raw/encoders", "raw/imu", "raw/battery", "raw/tvs_status", "raw/robot_status",
            "state/pose", "state/pose_baseline", "cmd/motion", "cmd/scan", "inspection/state")
RAW = CROSSING[:7]
ROBOT_CONSUMERS = ("pose_estimator", "inspection_controller", "archiver")
BASE_SERVICES = ("cloud_assembler", "segmenter", "defect_classifier", "archiver")
BASE_DERIVED = ("cloud/points", "analysis/rings", "analysis/defects", "analysis/rescan")


# -- the watcher: which (stream, seq) arrived when, on one side ------------------------------------

def watch(args: argparse.Namespace) -> int:
    from pipescan.bus import Bus
    from pipescan.errors import RejectedMessage
    from schemas import InspectionState, decode
    from schemas.keys import model_for_stream, split_key

    data = yaml.safe_load(Path(args.bus_config).read_text())
    from pipescan.bus import BusConfig

    bus_config = BusConfig.model_validate(data["bus"])
    lock = threading.Lock()
    arrivals: dict[str, list[list[float]]] = {s: [] for s in CROSSING}
    phase = {"phase": None}
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())

    def on_payload(key: str, payload: bytes) -> None:
        now = time.time()
        try:
            stream = split_key(key)[1]
            message = decode(payload, model_for_stream(stream))
        except (ValueError, RejectedMessage):
            return
        with lock:
            arrivals.setdefault(stream, []).append([message.seq, now])
            if isinstance(message, InspectionState) and message.phase in ("done", "aborted"):
                if phase["phase"] is None and args.done_file:
                    Path(args.done_file).write_text(json.dumps({"phase": message.phase, "t": now}))
                phase["phase"] = message.phase

    deadline = time.monotonic() + args.timeout_s
    with Bus(bus_config, data.get("robot", "pig-01")) as bus:
        for stream in CROSSING:
            bus.subscribe_stream(stream, on_payload)
        Path(args.ready_file).write_text("1")
        while not stop.is_set() and time.monotonic() < deadline:
            if args.stop_file and Path(args.stop_file).exists():
                break
            time.sleep(0.1)
            if args.progress_file:
                with lock:
                    counts = {s: len(v) for s, v in arrivals.items()}
                tmp = Path(args.progress_file + ".tmp")
                tmp.write_text(json.dumps(counts))
                tmp.replace(args.progress_file)
        with lock:
            out = {"arrivals": arrivals, "phase": phase["phase"]}
    Path(args.out).write_text(json.dumps(out))
    return 0


# -- one inspection across the namespaces ---------------------------------------------------------

def service_configs(run: Path, scenario_path: Path, ptys: dict[str, str], barrier_timeout_s: float,
                    drain_timeout_s: float, base_archiver_recovery: bool = True) -> dict[str, Path]:
    """RUN/config/{robot,base}/NAME.yaml: the site file with the scenario's settings merged in.
    `base_archiver_recovery` False: the base archiver subscribes without Zenoh's recovery (plain
    subscribers), so whatever the link loses can only come from its gap filling (the robot archive)."""
    from pipescan.config import deep_merge
    from services.simulator.scenario import Scenario, service_settings

    scenario = Scenario.load(scenario_path)
    settings = service_settings(scenario, tvs_port=ptys["tvs"], robot_port=ptys["robot"], recording="")
    dirs = {}
    for side, names in (("robot", ("acquisition_bridge", *ROBOT_CONSUMERS)), ("base", BASE_SERVICES)):
        d = run / "config" / side
        d.mkdir(parents=True, exist_ok=True)
        for name in names:
            site = yaml.safe_load((SITE / side / f"{name}.yaml").read_text())
            extra: dict[str, Any] = {"settings": dict(settings.get(name, {})), "drain_timeout_s": drain_timeout_s}
            if name == "archiver":
                extra["settings"].update(path=str(run / f"{side}.mcap"), flush_interval_s=0.2,
                                         pipe_nominal_diameter_mm=scenario.pipe.nominal_diameter_mm)
            if name == "inspection_controller":
                extra["barrier_timeout_s"] = barrier_timeout_s
            merged = deep_merge(site, extra)
            if name == "archiver" and side == "base" and not base_archiver_recovery:
                merged["bus"]["store_forward"]["subscribe"] = []
            (d / f"{name}.yaml").write_text(yaml.safe_dump(merged, sort_keys=False))
        dirs[side] = d
    return dirs


def _json_lines(path: Path) -> list[dict]:
    out = []
    if not path.exists():
        return out
    for line in path.read_text(errors="replace").splitlines():
        if line.startswith("{"):
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                pass
    return out


def _wait_event(path: Path, event: str, timeout: float, proc: "Proc | None" = None) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for rec in _json_lines(path):
            if rec.get("event") == event:
                return rec
        if proc is not None and proc.popen.poll() is not None:
            raise RuntimeError(f"{proc.name} exited ({proc.popen.returncode}) before {event}: {proc.log}")
        time.sleep(0.1)
    raise RuntimeError(f"no {event} in {path} within {timeout} s")


def _wait_file(path: Path, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not path.exists():
        if time.monotonic() > deadline:
            raise RuntimeError(f"{what}: {path} did not appear within {timeout:.0f} s")
        time.sleep(0.1)


def run_inspection(topo: "Topology", name: str, scenario_path: Path, plan: dict | None, kill: str = "",
                   kill_at_s: float = 0.0, barrier_timeout_s: float = 600.0, timeout_s: float = 400.0,
                   lead_s: float = 2.0, base_archiver_recovery: bool = True) -> dict:
    """One inspection in the namespaces with fresh routers, proxy and services; everything it
    started is stopped before it returns (and by the topology's teardown on any error)."""
    from deploy import netns

    run = topo.run_dir / name
    (run / "logs").mkdir(parents=True, exist_ok=True)
    started: list[Proc] = []

    def py(ns: str, pname: str, *argv: str) -> "Proc":
        p = topo.py(ns, f"{name}-{pname}", *argv)
        started.append(p)
        return p

    try:
        n0 = len(topo.procs)
        netns.start_routers(topo)
        started.extend(topo.procs[n0:])
        # the proxy outlives the inspection whatever the plan's own bound (a longer scenario)
        link_plan = dict(plan or {"faults": []})
        link_plan["max_runtime_s"] = max(float(link_plan.get("max_runtime_s", 0)), timeout_s + 300)
        proxy = netns.start_proxy(topo, link_plan, armed=False)
        started.append(proxy)
        netns.wait_link_up(topo)
        sim = py(topo.robot, "simulator", "-m", "pipescan", "simulate", "--scenario", str(scenario_path),
                 "--out", str(run / "sim"), "--pty-dir", str(run / "dev"), "--rate", "max")
        ready = netns.wait_for_log(sim, "ready", 30)
        dirs = service_configs(run, scenario_path, {"tvs": ready["tvs"], "robot": ready["robot"]},
                               barrier_timeout_s, drain_timeout_s=60.0, base_archiver_recovery=base_archiver_recovery)
        robot_bus = netns.bus_file(run, "robot-watch-bus")
        base_bus = netns.bus_file(run, "base-watch-bus", subscribe=list(CROSSING), late_joiner_history=True,
                                  history_max_age_s=600.0)
        watchers = {}
        for side, ns, bus in (("robot", topo.robot, robot_bus), ("base", topo.base, base_bus)):
            watchers[side] = py(ns, f"watch-{side}", "-m", "deploy.inspection", "watch", "--bus-config", str(bus),
                                "--out", str(run / f"watch-{side}.json"), "--ready-file", str(run / f"watch-{side}.ready"),
                                "--stop-file", str(run / "watch.stop"), "--done-file", str(run / f"done-{side}.json"),
                                "--progress-file", str(run / f"progress-{side}.json"), "--timeout-s", str(timeout_s + 120))
        sup = {}

        def supervise(key: str, ns: str, side: str, only: list[str], also: list[str]) -> "Proc":
            argv = ["-m", "pipescan", "supervise", "--side", side, "--config-dir", str(dirs[side]),
                    "--log-dir", str(run / "logs" / side), "--state-file", str(run / f"supervisor-{key}.json"),
                    "--stop-timeout-s", "90"]
            for o in only:
                argv += ["--only", o]
            for a in also:
                argv += ["--also", a]
            return py(ns, f"supervise-{key}", *argv)

        sup["base"] = supervise("base", topo.base, "base", [], [])
        sup["robot"] = supervise("robot", topo.robot, "robot", list(ROBOT_CONSUMERS), ["archiver"])
        for side, names in (("base", BASE_SERVICES), ("robot", ROBOT_CONSUMERS)):
            for service in names:
                _wait_event(run / "logs" / side / f"{service}.log", "started", 60, sup[side])
        for side in watchers:
            _wait_file(run / f"watch-{side}.ready", 30, f"{side} watcher")
        time.sleep(1.0)  # the declarations propagate through both routers
        # the source last, as in the demo: every robot-side consumer hears its first message
        sup["bridge"] = supervise("bridge", topo.robot, "robot", ["acquisition_bridge"], [])
        _wait_event(run / "logs" / "robot" / "acquisition_bridge.log", "started", 60, sup["bridge"])
        t_start = time.time()
        armed_wall = t_start
        if plan:
            # the faults start once the base has heard every raw stream, plus `lead_s`: see
            # docs/DEPLOYMENT.md, "A link that fails before the first contact"
            heard_deadline = time.monotonic() + 60
            while time.monotonic() < heard_deadline:
                try:
                    heard = json.loads((run / "progress-base.json").read_text())
                except (OSError, json.JSONDecodeError):
                    heard = {}
                if all(heard.get(s, 0) > 0 for s in RAW):
                    break
                time.sleep(0.1)
            time.sleep(lead_s)
            armed_wall = netns.arm_proxy(proxy)
        topo.event("inspection_started", run=name, faults=bool(plan), kill=kill,
                   faults_armed_after_s=round(armed_wall - t_start, 2))
        killed: dict = {}
        deadline = time.monotonic() + timeout_s
        while not (run / "done-robot.json").exists():
            if time.monotonic() > deadline:
                raise RuntimeError(f"{name}: the inspection did not finish within {timeout_s:.0f} s")
            if sim.popen.poll() is not None:
                raise RuntimeError(f"{name}: the simulator exited ({sim.popen.returncode}): {sim.log}")
            if kill and not killed and time.time() - t_start >= kill_at_s:
                key = "bridge" if kill == "acquisition_bridge" else "robot"
                state = json.loads((run / f"supervisor-{key}.json").read_text())
                pid = state["services"][kill]["pid"]
                os.kill(pid, signal.SIGKILL)
                killed = {"service": kill, "pid": pid, "at_s": round(time.time() - t_start, 2)}
                topo.event("killed", run=name, **killed)
            time.sleep(0.2)
        t_done = time.time()
        # the base has what the robot's watcher saw of every crossing stream (bounded)
        settle_deadline = time.monotonic() + 120
        while time.monotonic() < settle_deadline:
            try:
                r = json.loads((run / "progress-robot.json").read_text())
                b = json.loads((run / "progress-base.json").read_text())
            except (OSError, json.JSONDecodeError):
                r, b = {"x": 1}, {}
            if all(b.get(s, 0) >= n for s, n in r.items()):
                break
            time.sleep(0.5)
        t_settled = time.time()
        if killed:
            state = json.loads((run / "supervisor-robot.json").read_text())
            killed.update(restarts=state["services"][kill]["restarts"], new_pid=state["services"][kill]["pid"])
        # stop in graph order: the source, then the simulator, the robot's consumers, the base
        for key in ("bridge",):
            topo.stop(sup[key], grace_s=100)
        topo.stop(sim, grace_s=30)
        # both sides at once: the base drains until the robot's final health, the robot's archiver
        # until the base's (it records their streams too)
        for key in ("robot", "base"):
            os.killpg(sup[key].popen.pid, signal.SIGTERM)
        for key in ("robot", "base"):
            topo.stop(sup[key], grace_s=100)
        (run / "watch.stop").write_text("1")
        for w in watchers.values():
            topo.wait(w, 30)
        topo.stop(proxy)
        return analyse(run, name, plan, armed_wall, killed, timing={
            "inspection_s": round(t_done - t_start, 1), "base_caught_up_after_s": round(t_settled - t_done, 1)},
            supervisor_rc={k: p.popen.returncode for k, p in sup.items()})
    finally:
        for p in reversed(started):
            try:
                topo.stop(p)
            except Exception:  # keep stopping the rest; the topology tears down what is left
                pass


# -- what one run shows ----------------------------------------------------------------------------

def _seqs(path: Path, streams) -> dict[str, list[int]]:
    from replay.recording import Recording

    out: dict[str, list[int]] = {s: [] for s in streams}
    for m in Recording(path).iter_file_order(tuple(streams)):
        out[m.topic].append(m.seq)
    return out


def analyse(run: Path, name: str, plan: dict | None, armed_wall: float, killed: dict, timing: dict,
            supervisor_rc: dict) -> dict:
    from replay.digest import DERIVED, digest_table, stream_digests

    robot_seqs = _seqs(run / "robot.mcap", CROSSING)
    base_seqs = _seqs(run / "base.mcap", CROSSING)
    base_arch = next((e for e in _json_lines(run / "logs" / "base" / "archiver.log") if e.get("event") == "stopped"), {})
    robot_arch = next((e for e in _json_lines(run / "logs" / "robot" / "archiver.log") if e.get("event") == "stopped"), {})
    # what the base archiver fetched from the robot archive (services/archiver/gaps.py)
    base_fill = next((e for e in _json_lines(run / "logs" / "base" / "archiver.log")
                      if e.get("event") == "gap_fill_summary"), {})
    base_gaps = [{k: e.get(k) for k in ("event", "stream", "after_seq", "to_seq", "attempt", "messages", "complete",
                                         "seconds", "error", "missing_from", "missing_to")}
                 for e in _json_lines(run / "logs" / "base" / "archiver.log")
                 if e.get("event") in ("gap_seen", "gap_fetch", "gap_given_up", "gaps_open_at_stop")]
    windows = [(armed_wall + f["at_s"], armed_wall + f["at_s"] + f["duration_s"], f["kind"])
               for f in (plan or {}).get("faults", []) if f["kind"] in ("partition", "stall")]
    w_robot = json.loads((run / "watch-robot.json").read_text())["arrivals"]
    w_base = json.loads((run / "watch-base.json").read_text())["arrivals"]
    streams: dict[str, dict] = {}
    for s in CROSSING:
        sent, got = robot_seqs[s], base_seqs[s]
        published_at = {int(q): t for q, t in w_robot.get(s, [])}
        first_arrival: dict[int, float] = {}
        watcher_dups = 0
        for q, t in w_base.get(s, []):
            if int(q) in first_arrival:
                watcher_dups += 1
            else:
                first_arrival[int(q)] = t
        inside = [q for q, t in published_at.items() if any(a <= t <= b for a, b, _ in windows)]
        recovered = [q for q in inside if q in first_arrival and first_arrival[q] > next(
            b for a, b, _ in windows if a <= published_at[q] <= b)]
        waits = [first_arrival[q] - t for q, t in published_at.items() if q in first_arrival]
        fill = base_fill.get("per_stream", {}).get(s, {})
        streams[s] = {
            "archive_recovered": fill.get("recovered", 0), "archive_gaps": fill.get("gaps_seen", 0),
            "archive_missing_given_up": fill.get("missing_given_up", 0),
            "sent": len(sent), "sent_contiguous": sent == list(range(len(sent))),
            "received": len(got), "lost": len(set(sent) - set(got)), "extra": len(set(got) - set(sent)),
            "in_order": all(b > a for a, b in zip(got, got[1:])),
            "published_in_faults": len(inside), "recovered": len(recovered),
            "watcher_duplicates": watcher_dups,
            "longest_wait_s": round(max(waits), 2) if waits else None,
        }
    dup_total = sum(base_arch.get("rejected", {}).get(r, 0) for r in ("duplicate",))
    controller = _json_lines(run / "logs" / "robot" / "inspection_controller.log")
    restored = {svc: [e for e in _json_lines(run / "logs" / side / f"{svc}.log") if e.get("event") in ("restored", "restore_nothing", "restore_skipped", "restore_failed", "restore_incomplete", "restore_gap_left")]
                for side, names in (("robot", ROBOT_CONSUMERS), ("base", BASE_SERVICES)) for svc in names if svc != "archiver"}
    defects = defect_list(run / "base.mcap")
    ok = (all(v["lost"] == 0 and v["extra"] == 0 and v["in_order"] and v["sent_contiguous"] and v["sent"] > 0
              for v in streams.values()) and dup_total == 0
          and not any(e.get("event") == "barrier_timeout" for e in controller))
    return {
        "run": name, "plan": plan, "timing": timing, "killed": killed, "supervisor_rc": supervisor_rc,
        "streams": streams, "duplicates_rejected_by_base_archiver": dup_total,
        "base_archiver_rejected": base_arch.get("rejected", {}),
        "base_archiver_fill": {k: v for k, v in base_fill.items() if k not in ("event", "per_stream", "service", "t")},
        "base_archiver_gap_events": base_gaps, "robot_archiver_rejected": robot_arch.get("rejected", {}),
        "barrier_events": [e for e in controller if e.get("event") in ("barrier", "barrier_timeout")],
        "restore_events": restored,
        "robot_digests": digest_table(stream_digests(run / "robot.mcap", (*CROSSING, *[d for d in DERIVED if d not in CROSSING]))),
        "base_digests": digest_table(stream_digests(run / "base.mcap", (*CROSSING, *BASE_DERIVED))),
        "defects": defects, "ok": ok,
    }


def defect_list(path: Path) -> list[dict]:
    """The base station's final defects (last revision of each, retracted ones left out)."""
    from replay.recording import Recording
    from schemas import Defect, decode

    latest: dict[str, Defect] = {}
    for m in Recording(path).iter_file_order(("analysis/defects",)):
        d = decode(m.data, Defect)
        prev = latest.get(d.defect.defect_id)
        if prev is None or d.revision >= prev.revision:
            latest[d.defect.defect_id] = d
    return [{"id": d.defect.defect_id, "type": d.defect.type, "chainage_m": round(d.defect.chainage_m, 4),
             "revision": d.revision, "status": d.status}
            for d in sorted(latest.values(), key=lambda d: d.defect.chainage_m) if d.status != "retracted"]


def compare_runs(reference: dict, other: dict) -> dict:
    """Which digests differ between two runs (robot side: raw and derived; base: derived)."""
    def differ(a: dict, b: dict) -> list[str]:
        return sorted(s for s in set(a) | set(b) if a.get(s, {}).get("sha256") != b.get(s, {}).get("sha256")
                      or a.get(s, {}).get("count") != b.get(s, {}).get("count"))

    robot = differ(reference["robot_digests"], other["robot_digests"])
    base = differ({k: v for k, v in reference["base_digests"].items() if k in BASE_DERIVED},
                  {k: v for k, v in other["base_digests"].items() if k in BASE_DERIVED})
    return {"robot_streams_differing": robot, "base_derived_differing": base,
            "defects_equal": reference["defects"] == other["defects"], "identical": not robot and not base
            and reference["defects"] == other["defects"]}


def table(result: dict) -> str:
    """Per stream; `dup` counts second arrivals at the base watcher (the base archiver's rejected
    duplicates are in the result's `duplicates_rejected_by_base_archiver`)."""
    lines = [f"{'stream':<22}{'sent':>7}{'received':>10}{'lost':>6}{'dup':>5}{'in order':>10}"
             f"{'in faults':>11}{'recovered':>11}{'from archive':>14}{'longest wait s':>16}"]
    for s, v in result["streams"].items():
        lines.append(f"{s:<22}{v['sent']:>7}{v['received']:>10}{v['lost']:>6}{v['watcher_duplicates']:>5}"
                     f"{str(v['in_order']):>10}{v['published_in_faults']:>11}{v['recovered']:>11}"
                     f"{v.get('archive_recovered', 0):>14}{str(v['longest_wait_s']):>16}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m deploy.inspection")
    sub = p.add_subparsers(dest="cmd", required=True)
    w = sub.add_parser("watch", help="record which (stream, seq) arrived when")
    w.add_argument("--bus-config", required=True)
    w.add_argument("--out", required=True)
    w.add_argument("--ready-file", required=True)
    w.add_argument("--stop-file")
    w.add_argument("--done-file")
    w.add_argument("--progress-file")
    w.add_argument("--timeout-s", type=float, default=600)
    args = p.parse_args(argv)
    return watch(args)


if __name__ == "__main__":
    sys.exit(main())
