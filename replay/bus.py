"""Replay over the bus: the services as processes on Zenoh (loopback), fed from a recording at 1x,
N x or as fast as they take it, recorded by the archiver.

The driver is a Zenoh router on a free loopback port; the services and the archiver are its
clients. It stands in for the producers of the fed streams (the acquisition bridge, for raw
streams): it holds their liveliness tokens, publishes the recorded bytes unchanged, and at the end
publishes their final `stopped` health with the last seq of every stream, so that the services'
ordinary drain (docs/ARCHITECTURE.md, "Stopping cleanly") decides when everything has gone
through. Then every process gets SIGTERM at once.

`BusSession` is the reusable part (tests use it to kill and restart a service mid-run);
`replay_over_bus` is the command's whole run.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable

import yaml

from pipescan.bus import Bus, BusConfig, free_tcp_endpoint
from pipescan.errors import PipescanError
from pipescan.graph import load_graph
from schemas import Health
from schemas.keys import DEFAULT_ROBOT

from .inprocess import Progress, ReplayResult
from .plan import ReplayPlan
from .recording import Recording, RecordedMessage

ServiceArgv = Callable[[str, Path], list[str]]


class ReplayError(PipescanError):
    pass


def default_service_argv(name: str, config: Path) -> list[str]:
    return [sys.executable, "-m", "pipescan", "service", name, "--config", str(config)]


@dataclass
class ServiceProcess:
    name: str
    popen: subprocess.Popen
    log: Path

    def tail(self, lines: int = 15) -> str:
        try:
            return "\n".join(self.log.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""


class BusSession:
    """A router on loopback, service processes as its clients, and publishers standing in for the
    producers of `fed` streams."""

    def __init__(self, robot: str, services: list[str], fed: list[str], *, log_dir: str | Path | None = None,
                 service_argv: ServiceArgv = default_service_argv, drain_timeout_s: float = 60.0) -> None:
        self.robot = robot
        self.services = list(services)
        self.fed = list(fed)
        self.service_argv = service_argv
        self.service_of: dict[str, str] = {}  # process name -> service it runs
        self.drain_timeout_s = drain_timeout_s
        self.endpoint = free_tcp_endpoint()
        self.logs = Path(log_dir) if log_dir else Path(tempfile.mkdtemp(prefix="pipescan-replay-"))
        self.logs.mkdir(parents=True, exist_ok=True)
        graph = load_graph()
        self.impersonated: list[str] = []
        for stream in fed:
            for producer in graph.producers_of(stream):
                if producer not in self.impersonated:
                    self.impersonated.append(producer)
        self.procs: dict[str, ServiceProcess] = {}
        self.configs: dict[str, Path] = {}
        self.alive: set[str] = set()
        self._alive_changed = threading.Condition()
        self.last_seq: dict[str, int] = {}
        self.last_stamp = 0
        self.bus = Bus(BusConfig(mode="router", listen=[self.endpoint], connect=[]), robot)

    # -- configuration ---------------------------------------------------------------------------
    def common_config(self) -> dict[str, Any]:
        # clients of the driver's router: Zenoh peers with no listener of their own do not get each
        # other's traffic through a router, clients do
        return {"robot": self.robot, "bus": {"mode": "client", "connect": [self.endpoint]},
                "health_period_s": 0.5, "drain_timeout_s": self.drain_timeout_s,
                # Faster than real time, streams published in stamp order still arrive a little
                # apart, and a few ms of wall time are seconds of sensor time: the merge must wait
                # for the laggard instead of releasing past it (its skew release is for dead
                # sensors, which a recording replays as gaps in stamp order anyway).
                "max_skew_s": 1e6}

    def configure(self, name: str, settings: dict[str, Any], *, service: str | None = None, **extra: Any) -> Path:
        """Write the configuration of process `name`: the service of that name, or `service` when
        one service runs twice (a second archiver, `name` 'base-archiver'); `extra` are top-level
        fields (health_period_s, instance, ...)."""
        path = self.logs / f"{name}.yaml"
        path.write_text(yaml.safe_dump(dict(self.common_config(), settings=settings, **extra)))
        self.configs[name] = path
        self.service_of[name] = service or name
        return path

    # -- processes -------------------------------------------------------------------------------
    def open(self) -> None:
        self.bus.open()
        self.bus.watch_alive(self._on_alive)
        for name in self.impersonated:
            self.bus.declare_alive(name)
        self.publishers = {s: self.bus.publisher(s) for s in self.fed}
        self.health_pubs = {name: self.bus.health_publisher(name) for name in self.impersonated}

    def _on_alive(self, service: str, up: bool) -> None:
        with self._alive_changed:
            (self.alive.add if up else self.alive.discard)(service)
            self._alive_changed.notify_all()

    def start(self, name: str) -> ServiceProcess:
        log = self.logs / f"{name}.log"
        with open(log, "ab") as out:
            popen = subprocess.Popen(self.service_argv(self.service_of.get(name, name), self.configs[name]), stdout=out,
                                     stderr=subprocess.STDOUT, env=dict(os.environ, PYTHONUNBUFFERED="1"),
                                     start_new_session=True)
        self.procs[name] = ServiceProcess(name, popen, log)
        return self.procs[name]

    def wait_alive(self, names: Iterable[str], timeout_s: float = 60.0, gone: bool = False) -> None:
        wanted = set(names)
        deadline = time.monotonic() + timeout_s
        with self._alive_changed:
            while (wanted & self.alive) if gone else not wanted <= self.alive:
                if not gone:
                    self.check_running(starting=True)
                if time.monotonic() > deadline:
                    state = "still alive" if gone else "not alive"
                    missing = wanted & self.alive if gone else wanted - self.alive
                    raise ReplayError(f"{state} after {timeout_s} s: {sorted(missing)} (logs in {self.logs})")
                self._alive_changed.wait(0.2)

    def check_running(self, starting: bool = False) -> None:
        for p in self.procs.values():
            if p.popen.poll() is not None:
                when = "while starting" if starting else "during the replay"
                raise ReplayError(f"{p.name} exited with {p.popen.returncode} {when}:\n{p.tail()}")

    def kill(self, name: str, sig: int = signal.SIGKILL) -> None:
        p = self.procs.pop(name)
        p.popen.send_signal(sig)
        p.popen.wait(timeout=30)

    # -- data --------------------------------------------------------------------------------------
    def publish(self, m: RecordedMessage) -> None:
        self.publishers[m.topic].put_bytes(m.data)
        self.last_seq[m.topic] = m.seq
        self.last_stamp = m.stamp_ns

    def finish_inputs(self) -> None:
        """The stood-in producers say they have stopped, with the last seq of each stream."""
        graph = load_graph()
        for name in self.impersonated:
            outs = {s: self.last_seq[s] for s in graph.services[name].outputs if s in self.last_seq}
            self.health_pubs[name].put(Health(stamp_ns=self.last_stamp, service=name, state="stopped",
                                              uptime_s=0.0, last_seq_out=outs,
                                              note="replay driver standing in for this service"))

    def stop_all(self) -> None:
        """SIGTERM to every process at once; their drains order the shutdown."""
        for p in self.procs.values():
            p.popen.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + self.drain_timeout_s + 15
        for p in self.procs.values():
            try:
                p.popen.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                raise ReplayError(f"{p.name} did not stop within {self.drain_timeout_s + 15:.0f} s:\n{p.tail()}") from None
        failed = [p for p in self.procs.values() if p.popen.returncode != 0]
        if failed:
            raise ReplayError(f"{failed[0].name} exited with {failed[0].popen.returncode}:\n{failed[0].tail()}")

    def close(self) -> None:
        for p in self.procs.values():
            if p.popen.poll() is None:
                p.popen.kill()
                p.popen.wait()
        self.bus.close()

    def __enter__(self) -> "BusSession":
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def archiver_settings(rec: Recording, target: Path, views: bool, run_config: dict[str, Any]) -> dict[str, Any]:
    meta = rec.metadata()
    diameter = meta.get("pipe_nominal_diameter_mm", "")
    return {"path": str(target), "existing": "overwrite", "fsync": False, "flush_interval_s": 1.0,
            "foxglove": views, "scenario": meta.get("scenario", ""),
            "pipe_nominal_diameter_mm": float(diameter) if diameter else None, "run_config": run_config}


class Pacer:
    """Publishes by the stamps at `rate` x real time (None: no waiting)."""

    def __init__(self, rate: float | None) -> None:
        self.rate = rate
        self.t0_wall: float | None = None
        self.t0_stamp = 0

    def wait(self, stamp_ns: int) -> None:
        if not self.rate:
            return
        if self.t0_wall is None:
            self.t0_wall, self.t0_stamp = time.monotonic(), stamp_ns
            return
        ahead = self.t0_wall + (stamp_ns - self.t0_stamp) / 1e9 / self.rate - time.monotonic()
        if ahead > 0:
            time.sleep(ahead)


def replay_over_bus(source: str | Path, target: str | Path, plan: ReplayPlan, *, rate: float | None = None,
                    service_argv: ServiceArgv = default_service_argv, log_dir: str | Path | None = None,
                    views: bool = True, startup_timeout_s: float = 60.0, drain_timeout_s: float = 60.0,
                    on_progress: Callable[[Progress], None] | None = None,
                    progress_every_s: float = 0.5) -> ReplayResult:
    """`rate`: None for as fast as the bus takes it, else a factor over real time (1.0 = real time)."""
    rec = Recording(source)
    rec.load_channels()
    target = Path(target).resolve()
    target.parent.mkdir(parents=True, exist_ok=True)
    robot = rec.metadata().get("robot") or DEFAULT_ROBOT
    progress = Progress()
    result = ReplayResult("bus" + (f" {rate:g}x" if rate else " max"), str(source), str(target),
                          plan.services, plan.fed, progress)
    with BusSession(robot, plan.services, plan.fed, log_dir=log_dir, service_argv=service_argv,
                    drain_timeout_s=drain_timeout_s) as session:
        for name in plan.services:
            session.configure(name, plan.settings.get(name, {}))
        session.configure("archiver", archiver_settings(rec, target, views, {
            "replay_of": rec.path.name, "mode": "bus", "rate": rate, "services": plan.services,
            "settings": plan.settings, "from_ns": plan.start_ns, "to_ns": plan.end_ns}))
        session.start("archiver")
        session.wait_alive(["archiver"], startup_timeout_s)  # services find it when they start
        for name in plan.services:
            session.start(name)
        session.wait_alive(plan.services, startup_timeout_s)
        time.sleep(0.5)  # liveliness comes after the subscriptions; give their routes a moment
        pacer = Pacer(rate)
        next_report = time.monotonic() + progress_every_s
        for i, m in enumerate(rec.iter_ordered(plan.fed, start_ns=plan.start_ns, end_ns=plan.end_ns)):
            pacer.wait(m.stamp_ns)
            session.publish(m)
            progress.messages_in += 1
            if progress.first_ns is None:
                progress.first_ns = m.stamp_ns
            progress.last_ns = m.stamp_ns
            if i % 512 == 0:
                session.check_running()
                if on_progress is not None and time.monotonic() >= next_report:
                    on_progress(progress)
                    next_report = time.monotonic() + progress_every_s
        session.finish_inputs()
        session.stop_all()
    if on_progress is not None:
        on_progress(progress)
    return result
