"""The robot-base topology on one machine: network namespaces, a faulty link, real processes.

    sudo python -m deploy.netns storeforward --plan deploy/faults/short.yaml     # ~40 s
    sudo python -m deploy.netns storeforward --plan deploy/faults/field-30s.yaml # ~75 s
    sudo python -m deploy.netns security
    sudo python -m deploy.netns services --kill pose_estimator
    sudo python -m deploy.netns --max-runtime-s 1400 inspection        # clean, faults, kill: ~10 min
    sudo python -m deploy.netns cleanup --all

    robot ns                         link ns                          base ns
    10.77.1.1/30  ===veth===  10.77.1.2/30 | 10.77.2.1/30  ===veth===  10.77.2.2/30
    robot router (lo:7447)           fault proxy :7448  --------->    base router tls :7448
      dials tls/10.77.1.2:7448                                          + lo:7447 for base services
    robot services (lo)                                               base services (lo)

The link namespace has no IP forwarding: the proxy is the only path between the two sides, so
every byte crosses the faults. Everything started is torn down on exit, on an error, on SIGINT or
SIGTERM, and when `--max-runtime-s` runs out (SIGALRM); `cleanup` removes what a killed run left.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parent.parent
ZENOH_DIR = REPO / "deploy" / "zenoh"
ROBOT_ADDR, LINK_ROBOT_ADDR, LINK_BASE_ADDR, BASE_ADDR = "10.77.1.1", "10.77.1.2", "10.77.2.1", "10.77.2.2"
LINK_PORT = 7448
LOCAL_ENDPOINT = "tcp/127.0.0.1:7447"
NS_PREFIX = "pipescan-"


class Interrupted(Exception):
    pass


def sh(*argv: str, check: bool = True) -> subprocess.CompletedProcess:
    done = subprocess.run(list(argv), capture_output=True, text=True)
    if check and done.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)}: {done.stderr.strip()}")
    return done


def netns_available() -> str | None:
    """None when namespaces can be made here, else why not."""
    if os.geteuid() != 0:
        return "needs root"
    if shutil.which("ip") is None:
        return "no ip command (iproute2)"
    probe = f"{NS_PREFIX}probe-{os.getpid()}"
    done = sh("ip", "netns", "add", probe, check=False)
    if done.returncode != 0:
        return f"ip netns add failed: {done.stderr.strip()}"
    sh("ip", "netns", "del", probe, check=False)
    return None


@dataclass
class Proc:
    name: str
    ns: str
    popen: subprocess.Popen
    log: Path


@dataclass
class Topology:
    run_dir: Path
    tag: str = field(default_factory=lambda: f"{os.getpid() % 100000}")
    procs: list[Proc] = field(default_factory=list)
    made: list[str] = field(default_factory=list)

    @property
    def robot(self) -> str:
        return f"{NS_PREFIX}robot-{self.tag}"

    @property
    def link(self) -> str:
        return f"{NS_PREFIX}link-{self.tag}"

    @property
    def base(self) -> str:
        return f"{NS_PREFIX}base-{self.tag}"

    def up(self) -> None:
        (self.run_dir / "logs").mkdir(parents=True, exist_ok=True)
        for ns in (self.robot, self.link, self.base):
            sh("ip", "netns", "add", ns)
            self.made.append(ns)
            sh("ip", "-n", ns, "link", "set", "lo", "up")
        t = self.tag
        # veth names are at most 15 characters
        for a, b, ns_a, ns_b, addr_a, addr_b in (
                (f"psr{t}", f"psrl{t}", self.robot, self.link, ROBOT_ADDR, LINK_ROBOT_ADDR),
                (f"psbl{t}", f"psb{t}", self.link, self.base, LINK_BASE_ADDR, BASE_ADDR)):
            sh("ip", "link", "add", a, "netns", ns_a, "type", "veth", "peer", "name", b, "netns", ns_b)
            sh("ip", "-n", ns_a, "addr", "add", f"{addr_a}/30", "dev", a)
            sh("ip", "-n", ns_b, "addr", "add", f"{addr_b}/30", "dev", b)
            sh("ip", "-n", ns_a, "link", "set", a, "up")
            sh("ip", "-n", ns_b, "link", "set", b, "up")
        # no forwarding in the link namespace: the proxy is the only way across
        sh("ip", "netns", "exec", self.link, "sysctl", "-qw", "net.ipv4.ip_forward=0")
        self.event("topology_up", robot=self.robot, link=self.link, base=self.base)

    def spawn(self, ns: str, name: str, argv: list[str], cwd: Path | None = None,
              env: dict[str, str] | None = None) -> Proc:
        log = self.run_dir / "logs" / f"{name}.log"
        full_env = {**os.environ, "PYTHONUNBUFFERED": "1",
                    "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep),
                    **(env or {})}
        with open(log, "ab") as out:
            popen = subprocess.Popen(["ip", "netns", "exec", ns, *argv], stdout=out, stderr=subprocess.STDOUT,
                                     cwd=str(cwd or self.run_dir), env=full_env, start_new_session=True)
        proc = Proc(name, ns, popen, log)
        self.procs.append(proc)
        return proc

    def py(self, ns: str, name: str, *args: str, **kw) -> Proc:
        return self.spawn(ns, name, [sys.executable, *args], **kw)

    def wait(self, proc: Proc, timeout: float) -> int:
        try:
            return proc.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            raise RuntimeError(f"{proc.name} did not finish within {timeout:.0f} s (see {proc.log})") from None

    def stop(self, proc: Proc, grace_s: float = 8.0) -> None:
        if proc.popen.poll() is not None:
            return
        try:
            os.killpg(proc.popen.pid, signal.SIGTERM)  # its own session: the process and its children
            proc.popen.wait(grace_s)
        except subprocess.TimeoutExpired:
            os.killpg(proc.popen.pid, signal.SIGKILL)
            proc.popen.wait(5)
        except ProcessLookupError:
            pass

    def down(self) -> None:
        for proc in reversed(self.procs):
            try:
                self.stop(proc)
            except Exception as exc:  # keep tearing down whatever one process did
                self.event("stop_failed", name=proc.name, error=str(exc))
        for ns in reversed(self.made):
            sh("ip", "netns", "del", ns, check=False)  # deleting a namespace removes its veth ends
        self.made.clear()
        self.event("topology_down")

    def event(self, name: str, **fields) -> None:
        print(json.dumps({"t": round(time.time(), 3), "event": name, **fields}), flush=True)

    def __enter__(self) -> "Topology":
        try:
            self.up()
        except BaseException:
            self.down()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.down()


# -- the pieces ---------------------------------------------------------------------------------

def make_certs(run_dir: Path) -> Path:
    from pipescan.commands.certs import make_test_pki

    certs = run_dir / "certs"
    make_test_pki(certs, robot_sans=[f"IP:{ROBOT_ADDR}"], base_sans=[f"IP:{LINK_ROBOT_ADDR}", f"IP:{BASE_ADDR}"],
                  identities=["intruder"], foreign=True, days=2, force=True)
    return certs


def start_routers(topo: Topology, lease_ms: int | None = None) -> None:
    extra = [] if lease_ms is None else ["--set", f"transport/link/tx/lease={lease_ms}"]
    if os.environ.get("PIPESCAN_NO_ACL"):  # diagnosis only: is it the ACL that refuses something?
        extra += ["--set", "access_control/enabled=false"]
    topo.py(topo.base, "base-router", "-m", "deploy.zrouter", "--config", str(ZENOH_DIR / "base-router.json5"),
            "--set", f'listen/endpoints=["tls/{BASE_ADDR}:{LINK_PORT}","{LOCAL_ENDPOINT}"]', *extra)
    topo.py(topo.robot, "robot-router", "-m", "deploy.zrouter", "--config", str(ZENOH_DIR / "robot-router.json5"),
            "--set", f'connect/endpoints=["tls/{LINK_ROBOT_ADDR}:{LINK_PORT}"]', *extra)


def start_proxy(topo: Topology, plan: dict, armed: bool = True) -> Proc:
    """The proxy on the link; unless `armed`, its plan waits for `arm_proxy`."""
    plan_path = topo.run_dir / "plan.yaml"
    plan_path.write_text(yaml.safe_dump(plan))
    proc = topo.py(topo.link, "proxy", "-m", "deploy.faultproxy", "--listen", f"{LINK_ROBOT_ADDR}:{LINK_PORT}",
                   "--upstream", f"{BASE_ADDR}:{LINK_PORT}", "--plan", str(plan_path),
                   *([] if armed else ["--arm-on-sigusr1"]))
    wait_for_log(proc, "listening", 10)
    return proc


def arm_proxy(proc: Proc) -> float:
    """Start the plan's clock; returns the wall time it started at."""
    os.kill(proc.popen.pid, signal.SIGUSR1)
    return wait_for_log(proc, "armed", 5)["t"]


def wait_for_log(proc: Proc, event: str, timeout: float) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.log.exists():
            for line in proc.log.read_text().splitlines():
                if f'"event": "{event}"' in line:
                    return json.loads(line)
        if proc.popen.poll() is not None:
            raise RuntimeError(f"{proc.name} exited ({proc.popen.returncode}) before {event}: {proc.log}")
        time.sleep(0.1)
    raise RuntimeError(f"no {event} from {proc.name} within {timeout} s ({proc.log})")


def bus_file(run_dir: Path, name: str, **store_forward) -> Path:
    path = run_dir / f"{name}.yaml"
    bus = {"mode": "client", "connect": [LOCAL_ENDPOINT]}
    if store_forward:
        bus["store_forward"] = store_forward
    path.write_text(yaml.safe_dump({"robot": "pig-01", "bus": bus}))
    return path


def wait_link_up(topo: Topology, timeout: float = 60.0) -> None:
    """Until a message published on the robot reaches the base (routers connected, ACL passing)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        out = topo.run_dir / "linkcheck.json"
        out.unlink(missing_ok=True)
        listen = topo.py(topo.base, "linkcheck-listen", "-m", "deploy.probe", "listen", "--endpoint", LOCAL_ENDPOINT,
                         "--listen-key", "pipescan/pig-01/raw/battery", "--seconds", "15", "--until-count", "1",
                         "--out", str(out))
        _wait_file(Path(str(out) + ".ready"), 10)
        pub = topo.py(topo.robot, "linkcheck-publish", "-m", "deploy.probe", "publish", "--endpoint", LOCAL_ENDPOINT,
                      "--stream", "raw/battery", "--n", "5")
        topo.wait(pub, 15)
        topo.wait(listen, 15)
        Path(str(out) + ".ready").unlink(missing_ok=True)
        if json.loads(out.read_text()).get("received", 0) > 0:
            topo.event("link_up")
            return
    raise RuntimeError("the robot and base routers did not connect (see logs/*-router.log)")


def _wait_file(path: Path, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while not path.exists():
        if time.monotonic() > deadline:
            raise RuntimeError(f"{path} did not appear within {timeout} s")
        time.sleep(0.05)


# -- scenarios ----------------------------------------------------------------------------------

def scenario_storeforward(topo: Topology, args: argparse.Namespace) -> dict:
    plan = yaml.safe_load(Path(args.plan).read_text())
    # latency is the link's background condition; the workload outlasts the other faults
    fault_end = max((f["at_s"] + f.get("duration_s", 0) for f in plan.get("faults", []) if f["kind"] != "latency"),
                    default=0.0)
    make_certs(topo.run_dir)
    sf_on = not args.no_store_forward
    robot_bus = bus_file(topo.run_dir, "robot-bus", **({"publish": ["raw/*"], "cache_samples": args.cache_samples}
                                                          if sf_on else {}))
    base_bus = bus_file(topo.run_dir, "base-bus", **({"subscribe": ["raw/*"], "late_joiner_history": True,
                                                      "history_max_age_s": 120.0} if sf_on else {}))
    local_bus = bus_file(topo.run_dir, "robot-local-bus")
    start_routers(topo)
    proxy = start_proxy(topo, plan, armed=False)
    wait_link_up(topo)
    sent, received, local = (topo.run_dir / n for n in ("sent.json", "received.json", "robot-local.json"))
    lead_s = args.lead_s  # the workload runs this long on a clean link before the plan's t = 0
    duration = max(args.min_duration_s, lead_s + fault_end + args.tail_s)
    timeout = duration + args.recovery_timeout_s
    base_rx = topo.py(topo.base, "base-receiver", "-m", "deploy.workload", "receive", "--bus-config", str(base_bus),
                      "--expect", str(sent), "--out", str(received), "--timeout-s", str(timeout + 10),
                      "--fault-windows", str(topo.run_dir / "windows.json"))
    local_rx = topo.py(topo.robot, "robot-local-receiver", "-m", "deploy.workload", "receive", "--bus-config",
                       str(local_bus), "--expect", str(sent), "--out", str(local), "--timeout-s", str(timeout + 10))
    time.sleep(1.5)
    pub = topo.py(topo.robot, "robot-publisher", "-m", "deploy.workload", "publish", "--bus-config", str(robot_bus),
                  "--duration-s", f"{duration:.1f}", "--out", str(sent), "--linger-s", str(args.recovery_timeout_s))
    topo.event("workload_started", duration_s=round(duration, 1), store_forward=sf_on)
    time.sleep(lead_s)
    armed_wall = arm_proxy(proxy)
    windows = [[armed_wall + f["at_s"], armed_wall + f["at_s"] + f["duration_s"], f["kind"]]
               for f in plan.get("faults", []) if f["kind"] in ("partition", "stall")]
    (topo.run_dir / "windows.json").write_text(json.dumps(windows))
    rc_base = topo.wait(base_rx, timeout + 30)
    rc_local = topo.wait(local_rx, timeout + 30)
    topo.stop(pub)
    topo.stop(proxy)
    result = {
        "plan": plan, "store_forward": sf_on,
        "sent": json.loads(sent.read_text()),
        "base": json.loads(received.read_text()),
        "robot_local": json.loads(local.read_text()),
        "proxy": _proxy_summary(proxy.log),
        "ok": rc_base == 0 and rc_local == 0,
    }
    return result


def _proxy_summary(log: Path) -> dict:
    summary: dict = {}
    events = []
    for line in log.read_text().splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        if rec.get("event") == "summary":
            summary = rec
        elif rec.get("event") in ("partition", "stall", "flowing", "reset", "connected", "blackholed"):
            events.append({k: rec[k] for k in ("proxy_t_s", "event") if k in rec})
    return {"summary": summary, "events": events}


def scenario_security(topo: Topology, args: argparse.Namespace) -> dict:
    certs = make_certs(topo.run_dir)
    start_routers(topo)
    proxy = start_proxy(topo, {"max_runtime_s": 600, "faults": []})
    wait_link_up(topo)
    tls = f"tls/{BASE_ADDR}:{LINK_PORT}"
    checks: dict[str, dict] = {}

    def ident(name: str, where: Path = certs) -> list[str]:
        return ["--cert", str(where / f"{name}.pem"), "--key", str(where / f"{name}.key"), "--ca", str(certs / "ca.pem")]

    # 1. ways in that must not exist, tried from the link (where an intruder on the tether would be);
    #    in parallel, since each refused attempt waits for Zenoh's connect timeout
    attempts = {
        "plain_tcp_to_base_services_port": ["--endpoint", f"tcp/{BASE_ADDR}:7447"],
        "plain_zenoh_to_tls_port": ["--endpoint", f"tcp/{BASE_ADDR}:{LINK_PORT}"],
        "tls_without_client_certificate": ["--endpoint", tls, "--ca", str(certs / "ca.pem")],
        "tls_with_foreign_ca_robot_cert": ["--endpoint", tls, *ident("robot", certs / "foreign")],
        "robot_has_no_listener_on_link": ["--endpoint", f"tcp/{ROBOT_ADDR}:7447"],
    }
    running = {}
    for name, argv in attempts.items():
        out = topo.run_dir / f"{name}.json"
        running[name] = (topo.py(topo.link, name, "-m", "deploy.probe", "connect", *argv, "--out", str(out)), out)
    for name, (proc, out) in running.items():
        rc = topo.wait(proc, 30)
        checks[name] = {**(json.loads(out.read_text()) if out.exists() else {}), "rc": rc}

    # 2. an identity our CA signed but no policy names: its session opens, its messages go nowhere
    def phase(name: str, publishers: list[tuple[str, list[str]]], seconds: float = 60.0) -> dict:
        """Listeners on both sides and at the intruder, until every publisher is done (+ a margin)."""
        stop = topo.run_dir / f"{name}.stop"
        lb = topo.run_dir / f"{name}-base-raw.json"
        lr = topo.run_dir / f"{name}-robot-cmd.json"
        li = topo.run_dir / f"{name}-intruder-listen.json"
        for f in (lb, lr, li):
            f.unlink(missing_ok=True)
            Path(str(f) + ".ready").unlink(missing_ok=True)
        listeners = [
            topo.py(topo.base, f"{name}-listen-base", "-m", "deploy.probe", "listen", "--endpoint", LOCAL_ENDPOINT,
                    "--listen-key", "pipescan/pig-01/raw/**", "--seconds", str(seconds), "--out", str(lb),
                    "--stop-file", str(stop)),
            topo.py(topo.robot, f"{name}-listen-robot", "-m", "deploy.probe", "listen", "--endpoint", LOCAL_ENDPOINT,
                    "--listen-key", "pipescan/pig-01/cmd/**", "--seconds", str(seconds), "--out", str(lr),
                    "--stop-file", str(stop)),
            topo.py(topo.link, f"{name}-listen-intruder", "-m", "deploy.probe", "listen", "--endpoint", tls,
                    *ident("intruder"), "--listen-key", "pipescan/pig-01/**", "--seconds", str(seconds),
                    "--out", str(li), "--stop-file", str(stop)),
        ]
        for f in (lb, lr, li):
            _wait_file(Path(str(f) + ".ready"), 30)
        pubs = [topo.py(ns, f"{name}-pub-{i}", "-m", "deploy.probe", "publish", *argv)
                for i, (ns, argv) in enumerate(publishers)]
        for p in pubs:
            topo.wait(p, 60)
        time.sleep(1.5)  # the last messages are on their way (no latency on this link)
        stop.write_text("1")
        for p in listeners:
            topo.wait(p, seconds + 30)
        return {"base_raw": json.loads(lb.read_text()), "robot_cmd": json.loads(lr.read_text()),
                "intruder_heard": json.loads(li.read_text()) if li.exists() else {}}

    intruder = phase("intruder", [
        (topo.link, ["--endpoint", tls, *ident("intruder"), "--stream", "raw/imu", "--n", "20"]),
        (topo.link, ["--endpoint", tls, *ident("intruder"), "--stream", "cmd/motion", "--n", "20"]),
    ])
    control = phase("control", [
        (topo.robot, ["--endpoint", LOCAL_ENDPOINT, "--stream", "raw/tvs", "--n", "20"]),
        (topo.base, ["--endpoint", LOCAL_ENDPOINT, "--stream", "cmd/motion", "--n", "20"]),
        (topo.base, ["--endpoint", LOCAL_ENDPOINT, "--stream", "raw/light", "--n", "20"]),
    ])
    raw_key = "pipescan/pig-01/raw/{}"
    verdicts = {
        "plain TCP to the base services' port is refused": checks["plain_tcp_to_base_services_port"]["tcp"] == "refused"
        and checks["plain_tcp_to_base_services_port"]["session"] == "refused",
        "Zenoh over plain TCP to the TLS port gets no session": checks["plain_zenoh_to_tls_port"]["session"] == "refused",
        "TLS without a client certificate is refused": checks["tls_without_client_certificate"]["session"] == "refused",
        "a CN=robot certificate from another CA is refused": checks["tls_with_foreign_ca_robot_cert"]["session"] == "refused",
        "the robot has no listener on the link": checks["robot_has_no_listener_on_link"]["tcp"] in ("refused", "timeout"),
        "intruder raw/imu reaches no base subscriber": intruder["base_raw"].get("received", -1) == 0,
        "intruder cmd/motion reaches no robot subscriber": intruder["robot_cmd"].get("received", -1) == 0,
        "intruder hears nothing of the robot": intruder["intruder_heard"].get("received", -1) == 0,
        "control: robot raw/tvs reaches the base": control["base_raw"].get("by_key", {}).get(raw_key.format("tvs")) == 20,
        "control: base cmd/motion reaches the robot": control["robot_cmd"].get("received") == 20,
        "a base-station process may not publish raw/light": raw_key.format("light") not in control["base_raw"].get("by_key", {}),
        "intruder session itself opened (so the refusals above are the ACL)":
            intruder["intruder_heard"].get("session") == "open",
    }
    topo.stop(proxy)
    return {"checks": checks, "intruder": intruder, "control": control, "verdicts": verdicts,
            "ok": all(verdicts.values())}


def scenario_services(topo: Topology, args: argparse.Namespace) -> dict:
    """Both sides' supervisors from graph.yaml, `pipescan status` on the base, a killed service."""
    make_certs(topo.run_dir)
    start_routers(topo)
    proxy = start_proxy(topo, {"max_runtime_s": 600, "faults": [{"kind": "latency", "at_s": 0,
                                                                    "duration_s": 590, "delay_ms": 200}]})
    wait_link_up(topo)
    site = REPO / "deploy" / "site"
    sup_robot = topo.py(topo.robot, "supervise-robot", "-m", "pipescan", "supervise", "--side", "robot",
                        "--config-dir", str(site / "robot"), "--log-dir", str(topo.run_dir / "logs" / "robot"),
                        "--state-file", str(topo.run_dir / "robot-supervisor.json"))
    sup_base = topo.py(topo.base, "supervise-base", "-m", "pipescan", "supervise", "--side", "base",
                       "--config-dir", str(site / "base"), "--log-dir", str(topo.run_dir / "logs" / "base"),
                       "--state-file", str(topo.run_dir / "base-supervisor.json"))

    def status(name: str) -> dict:
        out = topo.run_dir / f"{name}.json"
        proc = topo.spawn(topo.base, name, [sys.executable, "-m", "pipescan", "status", "--config",
                                             str(site / "base" / "status.yaml"), "--listen-s", "3",
                                             "--json-out", str(out)])
        topo.wait(proc, 30)
        return json.loads(out.read_text())

    time.sleep(args.settle_s)
    before = status("status-before")
    killed: dict = {}
    after: dict = {}
    if args.kill:
        state = json.loads((topo.run_dir / "robot-supervisor.json").read_text())
        pid = state["services"][args.kill]["pid"]
        os.kill(pid, signal.SIGKILL)
        killed = {"service": args.kill, "pid": pid}
        topo.event("killed", **killed)
        time.sleep(args.settle_s)
        after = status("status-after")
        state = json.loads((topo.run_dir / "robot-supervisor.json").read_text())
        killed["restarts"] = state["services"][args.kill]["restarts"]
        killed["new_pid"] = state["services"][args.kill]["pid"]
    topo.stop(sup_robot, grace_s=20)
    topo.stop(sup_base, grace_s=20)
    topo.stop(proxy)
    # the deployment's processes: each side's services, and an archiver on each side (an instance
    # named after its archive, so `pipescan status` shows both)
    expected = {**{n: "robot" for n in _side_services("robot") if n != "archiver"},
                **{n: "base" for n in _side_services("base") if n != "archiver"},
                "archiver.robot": "robot", "archiver.base": "base"}
    alive_before = {s["service"] for s in before["services"] if s["alive"]}
    ok = set(expected) <= alive_before
    if args.kill:
        alive_after = {s["service"] for s in after["services"] if s["alive"]}
        ok = ok and set(expected) <= alive_after and killed["restarts"] >= 1 and killed["new_pid"] != killed["pid"]
    return {"expected": expected, "status_before": before, "status_after": after, "killed": killed,
            "supervisor_exit": {"robot": sup_robot.popen.returncode, "base": sup_base.popen.returncode}, "ok": ok}


def scenario_inspection(topo: Topology, args: argparse.Namespace) -> dict:
    """A whole simulated inspection across the namespaces: fault-free, with the plan's faults, and
    with a robot-side service SIGKILLed mid-run; the runs' digests compared (deploy/inspection.py)."""
    from deploy import inspection

    make_certs(topo.run_dir)
    scenario = Path(args.sim_scenario).resolve()  # the processes run in the run directory
    plan = yaml.safe_load(Path(args.plan).read_text())
    runs: dict[str, dict] = {}
    wanted = [r for r in args.runs.split(",") if r]
    unknown = set(wanted) - {"clean", "faults", "kill"}
    if unknown or "clean" not in wanted:
        raise RuntimeError(f"--runs: clean first, then any of faults, kill (got {args.runs})")
    for name in wanted:
        runs[name] = inspection.run_inspection(
            topo, name, scenario, plan if name == "faults" else None,
            kill=args.kill if name == "kill" else "", kill_at_s=args.kill_at_s,
            barrier_timeout_s=args.barrier_timeout_s, timeout_s=args.inspection_timeout_s, lead_s=args.lead_s,
            base_archiver_recovery=not args.base_archiver_no_recovery)
        topo.event("inspection_run", run=name, ok=runs[name]["ok"], timing=runs[name]["timing"])
    comparisons = {name: inspection.compare_runs(runs["clean"], r) for name, r in runs.items() if name != "clean"}
    kill_ok = True
    if "kill" in runs:
        k = runs["kill"]["killed"]
        restored = runs["kill"]["restore_events"].get(args.kill, [])
        kill_ok = (k.get("restarts", 0) >= 1 and k.get("new_pid") not in (None, k.get("pid"))
                   and any(e["event"] == "restored" and not e.get("mismatched_last") and not e.get("short")
                           for e in restored))
    ok = all(r["ok"] for r in runs.values()) and all(c["identical"] for c in comparisons.values()) and kill_ok
    return {"scenario": str(scenario), "runs": runs, "comparisons": comparisons, "kill_ok": kill_ok, "ok": ok}


def _side_services(side: str) -> list[str]:
    from pipescan.graph import load_graph

    return [n for n, s in load_graph().services.items() if s.side == side]


def cleanup(args: argparse.Namespace) -> int:
    names = sh("ip", "netns", "list").stdout.split()
    mine = [n for n in names if n.startswith(NS_PREFIX) and (args.all or n.endswith(f"-{args.tag}"))]
    for n in mine:
        sh("ip", "netns", "del", n, check=False)
    print(json.dumps({"event": "cleanup", "deleted": mine}))
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m deploy.netns", description=__doc__.splitlines()[0])
    p.add_argument("--run-dir", default="runs/netns", help="certificates, configs, logs and results")
    p.add_argument("--max-runtime-s", type=float, default=None,
                   help="hard bound on the whole run (default 300 s; 1500 s for inspection)")
    p.add_argument("--out", help="write the result JSON here (default RUN_DIR/result.json)")
    sub = p.add_subparsers(dest="scenario", required=True)
    sf = sub.add_parser("storeforward", help="raw streams across a faulty link: nothing lost, nothing twice")
    sf.add_argument("--plan", default=str(REPO / "deploy" / "faults" / "short.yaml"))
    sf.add_argument("--lead-s", type=float, default=2.0, help="clean link this long before the plan starts "
                    "(0: the faults begin with the publisher, before the base has heard from it)")
    sf.add_argument("--tail-s", type=float, default=4.0, help="keep publishing this long after the last fault")
    sf.add_argument("--min-duration-s", type=float, default=10.0)
    sf.add_argument("--recovery-timeout-s", type=float, default=20.0)
    sf.add_argument("--cache-samples", type=int, default=20000)
    sf.add_argument("--no-store-forward", action="store_true", help="the control run: plain publishers")
    sub.add_parser("security", help="TLS is the only way in; ACL refuses an unauthorised peer")
    sv = sub.add_parser("services", help="supervisors on both sides, pipescan status, a killed service")
    sv.add_argument("--kill", default="pose_estimator", help="robot-side service to SIGKILL ('' for none)")
    sv.add_argument("--settle-s", type=float, default=6.0)
    ins = sub.add_parser("inspection", help="a whole simulated inspection across the link: clean, faults, a kill")
    ins.add_argument("--sim-scenario", default=str(REPO / "services" / "simulator" / "scenarios" / "short.yaml"))
    ins.add_argument("--plan", default=str(REPO / "deploy" / "faults" / "field-30s.yaml"))
    ins.add_argument("--runs", default="clean,faults,kill", help="comma-separated: clean (first), faults, kill")
    ins.add_argument("--kill", default="pose_estimator", help="robot-side service SIGKILLed in the kill run")
    ins.add_argument("--kill-at-s", type=float, default=12.0, help="seconds after the bridge started")
    ins.add_argument("--barrier-timeout-s", type=float, default=600.0,
                     help="the controller's wall-clock wait for a verdict; above the longest outage")
    ins.add_argument("--inspection-timeout-s", type=float, default=400.0)
    ins.add_argument("--base-archiver-no-recovery", action="store_true",
                     help="the base archiver without Zenoh's recovery: what the link loses must come from "
                          "its gap filling, the robot archive's queryable")
    ins.add_argument("--lead-s", type=float, default=2.0,
                     help="faults start this long after the base has heard every raw stream")
    cl = sub.add_parser("cleanup", help="delete namespaces a killed run left behind")
    cl.add_argument("--tag", default="")
    cl.add_argument("--all", action="store_true")
    return p


SCENARIOS = {"storeforward": scenario_storeforward, "security": scenario_security, "services": scenario_services,
             "inspection": scenario_inspection}


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.scenario == "cleanup":
        return cleanup(args)
    why = netns_available()
    if why:
        print(f"netns: cannot run here: {why}", file=sys.stderr)
        return 77
    run_dir = Path(args.run_dir).resolve()
    marker = run_dir / ".pipescan-netns"
    if run_dir.exists() and any(run_dir.iterdir()):
        if not marker.exists():
            print(f"netns: {run_dir} is not empty and not a previous run directory", file=sys.stderr)
            return 2
        shutil.rmtree(run_dir)  # a previous run's results must not be read as this run's
    run_dir.mkdir(parents=True, exist_ok=True)
    marker.write_text("made by python -m deploy.netns; emptied at the next run\n")

    def interrupt(signum, _frame):
        raise Interrupted(signal.Signals(signum).name)

    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGALRM):
        signal.signal(sig, interrupt)
    if args.max_runtime_s is None:
        args.max_runtime_s = 1500 if args.scenario == "inspection" else 300
    signal.alarm(int(args.max_runtime_s))  # the bound: SIGALRM unwinds through the teardown below
    result: dict
    try:
        with Topology(run_dir) as topo:
            result = SCENARIOS[args.scenario](topo, args)
    except (Interrupted, RuntimeError) as exc:
        result = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
    finally:
        signal.alarm(0)
    out = Path(args.out) if args.out else run_dir / "result.json"
    out.write_text(json.dumps(result, indent=2, default=str))
    print(json.dumps({"event": "result", "scenario": args.scenario, "ok": result["ok"], "out": str(out),
                      **({"error": result["error"]} if "error" in result else {})}), flush=True)
    if args.scenario == "storeforward" and "base" in result:
        from deploy.workload import table
        print(table(result["base"]))
    if args.scenario == "inspection" and "runs" in result:
        from deploy.inspection import table as inspection_table
        for name, run in result["runs"].items():
            print(f"\n{name}: ok={run['ok']} {run['timing']} killed={run['killed'] or '-'}")
            print(inspection_table(run))
        print(json.dumps(result["comparisons"], indent=1))
    return 0 if result["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
